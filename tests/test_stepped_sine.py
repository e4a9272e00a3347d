"""The stepped-sine program item (issue 17, Build 1): `rig.program.SteppedSine`, a
series of Sines run and checked as exactly those Sine items in order (the n-th `sine`
segment the n-th frequency), its refusals, its payload and rows, the checker's process
and a lockstep run tracking it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller.trajectory import (
    RefusalKind,
    Segment,
    Sine,
    SteppedSine,
    Target,
    TrajectoryGenerator,
    item_from_row,
    item_kind,
    item_row,
)
from rig.config import ControllerConfig, RigConfig
from rig.model import RigModel
from rig.telemetry import CommandError, parse_program, program_items
from tests.checker_process import checked_in_the_checkers_process
from tests.test_trajectory import limits_of, make, run_until_done, run_with_times

STEPPED = SteppedSine(0.01, 0.004, (1.0, 3.0, 2.0), 1, 2, 0.02, -0.01, 0.3, 1.1)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


def within_limits(refs, cfg: ControllerConfig) -> None:
    """Velocity, acceleration and jerk of every reference within the limits. (Not
    test_trajectory's assert_within_limits: its check of the mean velocity over a cycle
    is exact to j dt^2 / 12 and a move from rest meets it to ~1e-8 rad/s beyond.)"""
    vmax, amax, jmax = limits_of(cfg)
    for ref in refs:
        for j in range(2):
            assert abs(ref.qd_ref[j]) <= vmax[j] * (1 + 1e-9)
            assert abs(ref.qdd_ref[j]) <= amax[j] * (1 + 1e-9)
            assert abs(ref.jerk_ref[j]) <= jmax[j] * (1 + 1e-6)


def _runs(refs, segment: Segment) -> list[list[int]]:
    """The indices of each contiguous run of `segment`, in order."""
    runs: list[list[int]] = []
    for k, r in enumerate(refs):
        if r.segment is segment:
            if k == 0 or refs[k - 1].segment is not segment:
                runs.append([])
            runs[-1].append(k)
    return runs


def test_its_sines_are_one_a_frequency_with_its_cycles_amplitude_offset_and_phase() -> None:
    assert STEPPED.sines() == (
        Sine(0.01, 0.004, 1.0, 3, 0.02, -0.01, 0.3, 1.1),
        Sine(0.01, 0.004, 3.0, 3, 0.02, -0.01, 0.3, 1.1),
        Sine(0.01, 0.004, 2.0, 3, 0.02, -0.01, 0.3, 1.1),
    )
    assert STEPPED.end_point == STEPPED.sines()[0].end_point


def test_a_stepped_sine_runs_bit_for_bit_as_the_program_of_its_sines(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """From a point away from it, between two targets: sine_approach, sine, sine_stop
    per frequency, in order; every reference the program of its sines' bit for bit
    (its item index aside: one item, not three); on the n-th `sine` run the reference
    is the n-th frequency's formula at the generator's time on it, bit for bit;
    within the limits all the way."""
    program = [Target(0.03, 0.0, 0.05), STEPPED, Target(0.0, 0.0)]
    gen = make(model, cfg, 0.1, -0.1)
    assert gen.run_program(program) is None
    steps = run_with_times(gen)
    refs = [r for r, _ in steps]
    twin = make(model, cfg, 0.1, -0.1)
    assert twin.run_program([program[0], *STEPPED.sines(), program[2]]) is None
    twins = run_until_done(twin)
    index = {0: 0, 1: 1, 2: 1, 3: 1, 4: 2, -1: -1}
    assert [r._replace(program_index=index[r.program_index]) for r in twins] == refs
    on_item = [r.segment for k, r in enumerate(refs) if r.program_index == 1
               and (k == 0 or r.segment != refs[k - 1].segment)]  # fmt: skip
    assert on_item == [Segment.SINE_APPROACH, Segment.SINE, Segment.SINE_STOP] * 3
    runs = _runs(refs, Segment.SINE)
    assert len(runs) == 3
    for sine, run in zip(STEPPED.sines(), runs, strict=True):
        assert len(run) == pytest.approx(sine.duration_s / 1e-3, abs=1)
        for k in run:
            ref, s = steps[k]
            pa, pb, va, vb, aa, ab = sine.state_at(s)
            assert ref.q_ref == (pa, pb) and ref.qd_ref == (va, vb) and ref.qdd_ref == (aa, ab)
    within_limits(refs, cfg)
    assert gen.step().q_ref == (0.0, 0.0)


def test_a_stepped_sine_with_a_frequency_too_fast_is_refused_naming_it_and_the_limit(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """The third of 2, 5, 40 Hz at 2 mrad: the jerk limit, 15.88 x (as the Sine's)."""
    gen = make(model, cfg)
    item = SteppedSine(0.002, 0.0, (2.0, 5.0, 40.0), 0, 2)
    refusal = gen.run_program([Target(0.0, 0.0), item])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.item_index == 1
    assert refusal.message.startswith("item 1 (SteppedSine), frequency 2 of 3 (40 Hz): ")
    assert "needs peak jerk 3.175e+04 rad/s^3, 15.88 x its limit 2000" in refusal.message
    for bad, words in (
        (SteppedSine(0.01, 0.0, (), 0, 2), "no frequencies"),
        (SteppedSine(0.01, 0.0, (1.0,), -1, 2), "settling_cycles -1 is not a whole number >= 0"),
        (SteppedSine(0.01, 0.0, (1.0,), 0, 0), "measuring_cycles 0 is not a whole number >= 1"),
        (SteppedSine(0.01, 0.0, (1.0, -2.0), 0, 1), "frequency 1 (-2.0 Hz): frequency -2.0 Hz"),
    ):
        refusal = gen.run_program([bad])
        assert refusal is not None and refusal.kind is RefusalKind.INVALID_ITEM
        assert words in refusal.message, refusal.message
    refusal = gen.run_program([SteppedSine(0.01, 0.0, (1.0, float("inf")), 0, 1)])
    assert refusal is not None and refusal.kind is RefusalKind.NOT_FINITE


def test_a_stepped_sine_beyond_the_force_share_is_refused_naming_the_frequency(model, config):
    from rig.hydraulics import hydraulic_params
    from tests.test_trajectory import make_hydraulic

    gen = make_hydraulic(model, config.controller, hydraulic_params(config))
    gen.set_supply(3.0e5)
    refusal = gen.run_program([SteppedSine(0.01, 0.0, (1.0, 6.0), 0, 2)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE, refusal
    assert "program item 0 (stepped_sine), frequency" in refusal.message


def test_a_snapshot_restored_in_its_second_sine_steps_on_as_the_original(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    assert gen.run_program([STEPPED, Target(0.0, 0.0)]) is None
    while len(_runs([gen.step() for _ in range(1)], Segment.SINE)) == 0 or gen.snapshot().part < 1:
        pass
    for _ in range(200):
        gen.step()
    assert gen.segment is Segment.SINE and gen.snapshot().part == 1
    copy = make(model, cfg)
    copy.restore(gen.snapshot())
    ahead = [gen.step() for _ in range(3000)]
    again = [copy.step() for _ in range(3000)]
    assert again == ahead
    assert Segment.SINE_STOP in {r.segment for r in ahead}


def test_stepped_sine_rows_carry_its_frequencies_and_kind() -> None:
    """Its row: kind 3, its eight scalars, then its frequencies (as many as the row is
    longer than 9)."""
    row = item_row(STEPPED)
    assert row[0] == 3.0 and len(row) == 9 + 3 and row[9:] == (1.0, 3.0, 2.0)
    back = item_from_row(row)
    assert back == STEPPED and isinstance(back.settling_cycles, int)
    assert item_kind(STEPPED) == "stepped_sine"
    one = SteppedSine(0.01, 0.0, (7.0,), 0, 1)
    assert item_from_row(item_row(one)) == one


# --- the payload ------------------------------------------------------------------


def test_the_stepped_sine_payload_parses_and_round_trips() -> None:
    items = parse_program(
        b'[{"stepped_sine": {"alpha_amplitude": 0.01, "frequencies_hz": [1, 2.5],'
        b' "measuring_cycles": 4}}]'
    )
    assert items == [SteppedSine(0.01, 0.0, (1.0, 2.5), 0, 4)]
    again = parse_program(json.dumps(program_items([STEPPED, *items])).encode())
    assert again == [STEPPED, *items]


_BASE = '"alpha_amplitude": 0.01, "frequencies_hz": [1, 2], "measuring_cycles": 2'


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        (_BASE + ', "cycles": 1', "program[0].stepped_sine.cycles", "unknown field 'cycles'"),
        ('"alpha_amplitude": 0.01, "measuring_cycles": 2', "program[0].stepped_sine.frequencies_hz",
         "missing field 'frequencies_hz'"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": [1]',
         "program[0].stepped_sine.measuring_cycles", "missing field 'measuring_cycles'"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": [], "measuring_cycles": 2',
         "program[0].stepped_sine.frequencies_hz", "expected a list of 1 to 1000 frequencies"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": 2, "measuring_cycles": 2',
         "program[0].stepped_sine.frequencies_hz", "expected a list of 1 to 1000 frequencies"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": [1, 0], "measuring_cycles": 2',
         "program[0].stepped_sine.frequencies_hz[1]", "outside (0, 1000] Hz"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": [1, "x"], "measuring_cycles": 2',
         "program[0].stepped_sine.frequencies_hz[1]", "expected a number (Hz)"),
        (_BASE + ', "settling_cycles": -1', "program[0].stepped_sine.settling_cycles",
         "expected a whole number in [0, 1000000]"),
        ('"alpha_amplitude": 0.01, "frequencies_hz": [1], "measuring_cycles": 0.5',
         "program[0].stepped_sine.measuring_cycles", "expected a whole number in [1, 1000000]"),
        ('"frequencies_hz": [1], "measuring_cycles": 1', "program[0].stepped_sine",
         "alpha_amplitude and beta_amplitude both 0"),
        (_BASE + ', "beta_offset": 9', "program[0].stepped_sine.beta_offset",
         "outside [-1.5708, 1.5708] rad"),
        (_BASE + ', "alpha_phase": NaN', "program[0].stepped_sine.alpha_phase",
         "not a finite number (rad)"),
    ],
)  # fmt: skip
def test_each_bad_stepped_sine_field_is_named(body: str, field: str, words: str) -> None:
    error = parse_program(('[{"stepped_sine": {' + body + "}}]").encode())
    assert isinstance(error, CommandError), error
    assert error.field == field and words in error.reason, error


def test_a_program_file_with_a_stepped_sine_reads_from_toml_and_json(tmp_path) -> None:
    from rig.cli.client.commands import read_program_file

    toml = tmp_path / "p.toml"
    toml.write_text(
        "[[items]]\nstepped_sine = {alpha_amplitude = 0.01, frequencies_hz = [1.0, 2.0, 4.0],"
        " settling_cycles = 2, measuring_cycles = 5}\n"
    )
    payload, items = read_program_file(toml)
    assert items == [SteppedSine(0.01, 0.0, (1.0, 2.0, 4.0), 2, 5)]
    assert parse_program(payload) == items
    js = tmp_path / "p.json"
    js.write_text(json.dumps(program_items(items)))
    assert read_program_file(js)[1] == items
    toml.write_text("[[items]]\nstepped_sine = {alpha_amplitude = 0.01, measuring_cycles = 5}\n")
    with pytest.raises(ValueError, match=r"program\[0\]\.stepped_sine\.frequencies_hz"):
        read_program_file(toml)


# --- the checker's process and the closed loop ---------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_checker_s_process_checks_from_a_snapshot_in_a_stepped_sine(config: RigConfig) -> None:
    """A program sent while the second sine of a stepped sine runs: the snapshot (its
    program as rows, the frequencies among them, and its part) crosses to the checker's
    process, which steps a copy ahead and checks from that state, the state this
    process gets, bit for bit; a stepped sine with a 40 Hz step comes back refused
    naming it and the jerk limit."""
    from rig.hydraulics import hydraulic_params

    period = 1.0 / config.controller.rate_hz
    model = RigModel.from_config(config)
    gen = TrajectoryGenerator(model, config.controller, period, hydraulic_params(config))
    assert gen.reset(0.0, 0.0) is None and gen.run_program([STEPPED]) is None
    while not (gen.snapshot().part == 1 and gen.segment is Segment.SINE):
        gen.step()
    for _ in range(100):
        gen.step()
    snapshot, lead = gen.snapshot(), 50
    for _ in range(lead):
        gen.step()
    expected = gen.current_state()
    new = SteppedSine(0.0, 0.01, (3.0, 4.0), 1, 1)
    first, second = checked_in_the_checkers_process(
        config, snapshot, lead, [[new], [SteppedSine(0.002, 0.0, (2.0, 40.0), 0, 2)]]
    )
    assert first.refusal is None, first.refusal
    assert first.start == expected and first.start_step == snapshot.steps + lead
    assert tuple(first.items.items) == (new,)
    assert "frequency 1 of 2 (40 Hz)" in second.refusal and "15.88 x its limit" in second.refusal


@pytest.mark.lockstep
def test_a_stepped_sine_is_tracked_in_lockstep_one_frequency_a_sine_segment(
    config: RigConfig,
) -> None:
    """10 mrad on alpha at 1, 2 and 4 Hz, 1 settling + 3 measuring cycles each, nominal
    plant, seeded: no fault; '0 sine_approach', '0 sine', '0 sine_stop' per frequency;
    the n-th run of '0 sine' measured at the n-th frequency against the plant's true
    angle (15:2x UTC run: gain +0.0024 / +0.0146 / +0.0946 dB, phase +0.022 / +0.101 /
    +0.069 deg, RMS 0.015 / 0.024 / 0.083 mrad), held with a margin: within 0.2 dB and
    0.5 deg, RMS below 0.15 mrad."""
    from rig.analysis import sine_response
    from rig.cli.lockstep import run_lockstep

    item = SteppedSine(0.01, 0.0, (1.0, 2.0, 4.0), 1, 3)
    result = run_lockstep(config, [item], 8.0)
    assert result.faults == () and result.final_mode == "armed"
    names = [r.segment for r in result.records]
    order = [n for k, n in enumerate(names) if k == 0 or n != names[k - 1]]
    assert [n for n in order if n.startswith("0 ")] == [
        "0 sine_approach",
        "0 sine",
        "0 sine_stop",
    ] * 3
    runs: list[list[int]] = []
    for k, n in enumerate(names):
        if n == "0 sine":
            if names[k - 1] != "0 sine":
                runs.append([])
            runs[-1].append(k)
    assert len(runs) == 3
    for f, run in zip(item.frequencies_hz, runs, strict=True):
        assert len(run) == pytest.approx(4000 / f, abs=1)
        t = np.array([result.records[i].t_s for i in run])
        ref = np.array([result.records[i].q_ref[0] for i in run])
        alpha = np.array([result.truth[i][0] for i in run])
        one = sine_response(t, ref, alpha, frequency_hz=f, settle_cycles=1)
        rms = float(np.sqrt(np.mean((alpha - ref) ** 2)))
        print(f"{f:g} Hz: gain {one.gain_db:+.4f} dB, phase {one.phase_deg:+.4f} deg,"
              f" RMS {rms * 1e3:.4f} mrad")  # fmt: skip
        assert abs(one.gain_db) < 0.2 and abs(one.phase_deg) < 0.5 and rms < 0.15e-3
