"""The swept-sine program item (issue 17, Build 1): `rig.program.SweptSine` (a chirp,
linear or logarithmic) run by the trajectory generator (approach, the formula, stop),
its analytic state and peaks, its refusals, its payload and rows, the checker's
process and a lockstep run tracking it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller.trajectory import (
    RefusalKind,
    Segment,
    SweepSpacing,
    SweptSine,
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
from tests.test_stepped_sine import within_limits
from tests.test_trajectory import DT, make, run_with_times

LOG = SweptSine(0.01, 0.004, 0.5, 4.0, 3.0, SweepSpacing.LOGARITHMIC, 0.02, -0.01, 0.3, 1.1)
LIN = SweptSine(0.008, 0.0, 1.0, 5.0, 2.0, SweepSpacing.LINEAR, 0.0, 0.01)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


def test_the_frequency_and_phase_are_the_sweep_s_known_answers() -> None:
    """Linear: f = f0 + (f1 - f0) s / T, theta = 2 pi (f0 s + k s^2 / 2); logarithmic:
    f = f0 (f1/f0)^(s/T) (the geometric mean at half time, equal time per octave),
    theta = 2 pi f0 T (r^(s/T) - 1) / ln r."""
    assert LIN.frequency_at(0.0) == 1.0 and LIN.frequency_at(2.0) == 5.0
    assert LIN.frequency_at(0.5) == 2.0
    assert LIN.sweep_phase_at(2.0) == pytest.approx(2 * math.pi * (2.0 + 0.5 * 2.0 * 4.0))
    assert LOG.frequency_at(0.0) == 0.5 and LOG.frequency_at(3.0) == pytest.approx(4.0, rel=1e-15)
    assert LOG.frequency_at(1.5) == pytest.approx(math.sqrt(2.0), rel=1e-15)
    assert LOG.frequency_at(1.0) == pytest.approx(1.0, rel=1e-15)  # one octave a second
    r = 8.0
    assert LOG.sweep_phase_at(3.0) == pytest.approx(2 * math.pi * 0.5 * 3.0 * (r - 1) / math.log(r))
    flat = SweptSine(0.01, 0.0, 2.0, 2.0, 1.0, SweepSpacing.LOGARITHMIC)
    assert flat.sweep_phase_at(0.75) == pytest.approx(2 * math.pi * 1.5)


@pytest.mark.parametrize("sweep", [LOG, LIN], ids=["log", "linear"])
def test_the_state_s_derivatives_and_peaks_are_those_of_its_position(sweep: SweptSine) -> None:
    """Velocity and acceleration (with the df/ds term) are the central differences of
    position and velocity (to 1e-6 relative, h = 1e-5 s); the jerk of the acceleration's
    differences never exceeds the analytic peak `peaks_at` gives, and reaches it within
    1 % (dense samples)."""
    h = 1e-5
    for s in np.linspace(h, sweep.duration_s - h, 37):
        q, ahead, behind = sweep.state_at(s), sweep.state_at(s + h), sweep.state_at(s - h)
        for j in (0, 1):
            scale_v = (sweep.alpha_amplitude_rad, sweep.beta_amplitude_rad)[j] * 2 * math.pi * 5
            assert (ahead[j] - behind[j]) / (2 * h) == pytest.approx(q[2 + j], abs=1e-6 * scale_v)
            assert (ahead[2 + j] - behind[2 + j]) / (2 * h) == pytest.approx(
                q[4 + j], abs=1e-6 * scale_v * 2 * math.pi * 5
            )
    s = np.arange(0.0, sweep.duration_s, 1e-5)
    acc = np.array([sweep.state_at(x)[4] for x in s])
    jerk = np.abs(np.diff(acc)) / 1e-5
    bound = np.array([sweep.peaks_at(x)[2] for x in s[:-1]]) * sweep.alpha_amplitude_rad
    assert np.all(jerk <= bound * (1 + 1e-4))
    assert np.max(jerk / bound) > 0.99  # the bound is the peak: met where the phase lets it


def test_the_sweep_is_approached_run_by_its_formula_and_stopped_at_its_end(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """sweep_approach, sweep, sweep_stop; on the sweep the reference is its formula at
    the generator's time on it, bit for bit, for its duration; within the limits all
    the way; at rest at the end point (state_at(T)'s position) at the end."""
    for sweep in (LOG, LIN):
        gen = make(model, cfg, 0.1, -0.1)
        assert gen.run_program([sweep]) is None
        steps = run_with_times(gen)
        refs = [r for r, _ in steps]
        order = [
            r.segment for k, r in enumerate(refs) if k == 0 or r.segment != refs[k - 1].segment
        ]
        assert order == [Segment.SWEEP_APPROACH, Segment.SWEEP, Segment.SWEEP_STOP]
        on = [(r, s) for r, s in steps if r.segment is Segment.SWEEP]
        assert len(on) * DT == pytest.approx(sweep.duration_s, abs=DT)
        assert 0.0 < on[0][1] <= 2 * DT
        for ref, s in on:
            pa, pb, va, vb, aa, ab = sweep.state_at(s)
            assert ref.q_ref == (pa, pb) and ref.qd_ref == (va, vb) and ref.qdd_ref == (aa, ab)
        within_limits(refs, cfg)
        assert refs[-1].done and refs[-1].q_ref == pytest.approx(sweep.end_point, abs=1e-8)
        assert gen.step().q_ref == sweep.end_point


def test_a_sweep_to_40_hz_at_2_mrad_is_refused_naming_the_jerk_limit_where_it_breaks(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """Linear 1 -> 40 Hz over 4 s: its jerk peak at the end is A sqrt(w^6 + 9 w^2 w'^2)
    ~ A (2 pi 40)^3 = 3.175e4 rad/s^3, 15.9 x the 2000 limit; named with the time and
    frequency where it is."""
    gen = make(model, cfg)
    refusal = gen.run_program([Target(0.0, 0.0), SweptSine(0.002, 0.0, 1.0, 40.0, 4.0)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.item_index == 1 and refusal.message.startswith("item 1 (SweptSine): ")
    assert "a sweep of 0.002 rad from 1 to 40 Hz on alpha needs peak jerk 3.175e+04" in (
        refusal.message
    )
    assert "(at t = 4.000 s, 40 Hz), 15.88 x its limit 2000 rad/s^3" in refusal.message
    refusal = gen.run_program([SweptSine(0.0, 1e-9, 600.0, 10.0, 1.0)])
    assert refusal is not None and "frequency 600 Hz is at or above half the loop's rate" in (
        refusal.message
    )
    refusal = gen.run_program([SweptSine(0.6, 0.0, 0.2, 0.25, 4.0)])
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert "sweep point at phase" in refusal.message and refusal.actuator in (1, 2)
    for bad, words in (
        (SweptSine(0.01, 0.0, 0.0, 2.0, 1.0), "frequency 0.0 to 2.0 Hz: not both positive"),
        (SweptSine(0.01, 0.0, 1.0, 2.0, 0.0), "duration 0.0 s is not positive"),
        (SweptSine(0.0, 0.0, 1.0, 2.0, 1.0), "amplitude is 0 on both axes"),
    ):
        refusal = gen.run_program([bad])
        assert refusal is not None and refusal.kind is RefusalKind.INVALID_ITEM
        assert words in refusal.message, refusal.message
    refusal = gen.run_program([SweptSine(0.01, 0.0, 1.0, 2.0, 1.0, "log")])  # type: ignore[arg-type]
    assert refusal is not None and refusal.kind is RefusalKind.NOT_FINITE


def test_a_sweep_beyond_the_force_share_is_refused_naming_the_item(model, config) -> None:
    from rig.hydraulics import hydraulic_params
    from tests.test_trajectory import make_hydraulic

    gen = make_hydraulic(model, config.controller, hydraulic_params(config))
    gen.set_supply(3.0e5)
    refusal = gen.run_program([SweptSine(0.01, 0.0, 1.0, 6.0, 2.0)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE, refusal
    assert refusal.message.startswith("program item 0 (swept_sine): actuator ")


def test_the_sweep_s_force_samples_are_its_formula() -> None:
    """The check's vectorized states (`_sweep_states`, what the force on the sweep is
    taken from) are `state_at`'s, to 1e-15 relative."""
    from controller.trajectory.acceptance import _sweep_states

    for sweep in (LOG, LIN, SweptSine(0.01, 0.0, 3.0, 3.0, 1.0, SweepSpacing.LOGARITHMIC)):
        s = np.linspace(0.0, sweep.duration_s, 501)
        vector = np.array(_sweep_states(sweep, s)).T
        scalar = np.array([sweep.state_at(x) for x in s])
        assert np.allclose(vector, scalar, rtol=1e-12, atol=1e-15)


def test_a_snapshot_restored_in_the_sweep_steps_on_as_the_original(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    assert gen.run_program([LOG, Target(0.0, 0.0)]) is None
    for _ in range(1500):
        gen.step()
    assert gen.segment is Segment.SWEEP
    copy = make(model, cfg)
    copy.restore(gen.snapshot())
    assert [copy.step() for _ in range(3000)] == [gen.step() for _ in range(3000)]


def test_swept_sine_rows_and_kind() -> None:
    for sweep in (LOG, LIN):
        assert item_from_row(item_row(sweep)) == sweep
    assert item_row(LOG)[0] == 4.0 and item_kind(LOG) == "swept_sine"


# --- the payload ------------------------------------------------------------------


def test_the_swept_sine_payload_parses_and_round_trips() -> None:
    items = parse_program(
        b'[{"swept_sine": {"beta_amplitude": 0.01, "start_frequency_hz": 0.5,'
        b' "end_frequency_hz": 20, "duration_s": 30, "spacing": "logarithmic"}},'
        b' {"swept_sine": {"alpha_amplitude": 0.01, "start_frequency_hz": 5,'
        b' "end_frequency_hz": 1, "duration_s": 3}}]'
    )
    assert items == [
        SweptSine(0.0, 0.01, 0.5, 20.0, 30.0, SweepSpacing.LOGARITHMIC),
        SweptSine(0.01, 0.0, 5.0, 1.0, 3.0, SweepSpacing.LINEAR),
    ]
    again = parse_program(json.dumps(program_items([LOG, LIN, *items])).encode())
    assert again == [LOG, LIN, *items]


_BASE = '"alpha_amplitude": 0.01, "start_frequency_hz": 1, "end_frequency_hz": 5'


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        (_BASE, "program[0].swept_sine.duration_s", "missing field 'duration_s'"),
        ('"alpha_amplitude": 0.01, "end_frequency_hz": 5, "duration_s": 1',
         "program[0].swept_sine.start_frequency_hz", "missing field 'start_frequency_hz'"),
        (_BASE + ', "duration_s": 0', "program[0].swept_sine.duration_s", "outside (0, 3600] s"),
        (_BASE + ', "duration_s": 1, "spacing": "log"', "program[0].swept_sine.spacing",
         "expected one of 'linear', 'logarithmic'"),
        (_BASE + ', "duration_s": 1, "spacing": 1', "program[0].swept_sine.spacing",
         "expected one of 'linear', 'logarithmic'"),
        ('"alpha_amplitude": 0.01, "start_frequency_hz": 0, "end_frequency_hz": 5,'
         ' "duration_s": 1', "program[0].swept_sine.start_frequency_hz", "outside (0, 1000] Hz"),
        ('"alpha_amplitude": 0.01, "start_frequency_hz": 1, "end_frequency_hz": 2000,'
         ' "duration_s": 1', "program[0].swept_sine.end_frequency_hz", "outside (0, 1000] Hz"),
        (_BASE + ', "duration_s": 1, "frequency_hz": 1', "program[0].swept_sine.frequency_hz",
         "unknown field 'frequency_hz'"),
        ('"start_frequency_hz": 1, "end_frequency_hz": 5, "duration_s": 1',
         "program[0].swept_sine", "alpha_amplitude and beta_amplitude both 0"),
        (_BASE + ', "duration_s": 1, "alpha_offset": -3', "program[0].swept_sine.alpha_offset",
         "outside [-1.5708, 1.5708] rad"),
        (_BASE + ', "duration_s": 1, "beta_phase": Infinity', "program[0].swept_sine.beta_phase",
         "not a finite number (rad)"),
    ],
)  # fmt: skip
def test_each_bad_swept_sine_field_is_named(body: str, field: str, words: str) -> None:
    error = parse_program(('[{"swept_sine": {' + body + "}}]").encode())
    assert isinstance(error, CommandError), error
    assert error.field == field and words in error.reason, error


def test_a_program_file_with_a_swept_sine_reads_from_toml_and_json(tmp_path) -> None:
    from rig.cli.client.commands import read_program_file

    toml = tmp_path / "p.toml"
    toml.write_text(
        "[[items]]\nswept_sine = {alpha_amplitude = 0.01, start_frequency_hz = 0.5,"
        ' end_frequency_hz = 10.0, duration_s = 20.0, spacing = "logarithmic"}\n'
    )
    payload, items = read_program_file(toml)
    assert items == [SweptSine(0.01, 0.0, 0.5, 10.0, 20.0, SweepSpacing.LOGARITHMIC)]
    assert parse_program(payload) == items
    js = tmp_path / "p.json"
    js.write_text(json.dumps(program_items(items)))
    assert read_program_file(js)[1] == items
    toml.write_text(toml.read_text().replace('"logarithmic"', '"exponential"'))
    with pytest.raises(ValueError, match=r"program\[0\]\.swept_sine\.spacing"):
        read_program_file(toml)


# --- the checker's process and the closed loop ---------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_checker_s_process_checks_from_a_snapshot_in_a_sweep(config: RigConfig) -> None:
    """A program sent while a sweep runs: the snapshot (the sweep as a row) crosses to
    the checker's process, which steps a copy ahead and checks from that state, the
    state this process gets, bit for bit; a sweep to 40 Hz comes back refused naming
    the jerk limit."""
    from rig.hydraulics import hydraulic_params

    period = 1.0 / config.controller.rate_hz
    model = RigModel.from_config(config)
    gen = TrajectoryGenerator(model, config.controller, period, hydraulic_params(config))
    assert gen.reset(0.0, 0.0) is None and gen.run_program([LOG]) is None
    for _ in range(1200):
        gen.step()
    assert gen.segment is Segment.SWEEP
    snapshot, lead = gen.snapshot(), 50
    for _ in range(lead):
        gen.step()
    expected = gen.current_state()
    new = SweptSine(0.0, 0.01, 1.0, 3.0, 2.0, SweepSpacing.LOGARITHMIC)
    first, second = checked_in_the_checkers_process(
        config, snapshot, lead, [[new], [SweptSine(0.002, 0.0, 1.0, 40.0, 4.0)]]
    )
    assert first.refusal is None, first.refusal
    assert first.start == expected and first.start_step == snapshot.steps + lead
    assert tuple(first.items.items) == (new,)
    assert "needs peak jerk 3.175e+04" in second.refusal and "15.88 x its limit" in second.refusal


@pytest.mark.lockstep
def test_a_logarithmic_sweep_is_tracked_in_lockstep(config: RigConfig) -> None:
    """10 mrad on alpha, 0.5 -> 5 Hz logarithmic over 6 s, nominal plant, seeded: no
    fault; '0 sweep_approach', '0 sweep', '0 sweep_stop'; on the sweep the plant's true
    angle against the reference (15:20 UTC run: RMS 0.042 mrad, max 0.220 mrad; beta
    within 0.049 mrad of 0), held with a margin: < 0.1, < 0.5, < 0.2 mrad."""
    from rig.cli.lockstep import run_lockstep

    sweep = SweptSine(0.01, 0.0, 0.5, 5.0, 6.0, SweepSpacing.LOGARITHMIC)
    result = run_lockstep(config, [sweep], 8.0)
    assert result.faults == () and result.final_mode == "armed"
    names = [r.segment for r in result.records]
    order = [n for k, n in enumerate(names) if (k == 0 or n != names[k - 1]) and n[:2] == "0 "]
    assert order == ["0 sweep_approach", "0 sweep", "0 sweep_stop"]
    on = [i for i, n in enumerate(names) if n == "0 sweep"]
    assert len(on) == pytest.approx(6000, abs=1)
    ref = np.array([result.records[i].q_ref[0] for i in on])
    alpha = np.array([result.truth[i][0] for i in on])
    beta = np.array([result.truth[i][1] for i in on])
    err = alpha - ref
    rms, peak = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    print(f"sweep: RMS {rms * 1e3:.4f} mrad, max {peak * 1e3:.4f} mrad,"
          f" beta max {np.max(np.abs(beta)) * 1e3:.4f} mrad")  # fmt: skip
    assert rms < 0.1e-3 and peak < 0.5e-3 and np.max(np.abs(beta)) < 0.2e-3
