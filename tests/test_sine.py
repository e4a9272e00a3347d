"""The sine program item (issue 17, Build 1): `rig.program.Sine` run by the trajectory
generator (approach, the formula, stop), its refusals, its payload, the checker's
process and a lockstep run tracking it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller.trajectory import (
    RefusalKind,
    Segment,
    Sine,
    Target,
    TrajectoryGenerator,
    item_from_row,
    item_kind,
    item_row,
)
from rig.config import ControllerConfig, RigConfig
from rig.model import RigModel
from rig.protocol import Axis
from rig.telemetry import CommandError, parse_program, program_items
from tests.checker_process import checked_in_the_checkers_process
from tests.test_trajectory import DT, assert_within_limits, make, run_until_done, run_with_times

SINE = Sine(0.02, 0.01, 2.0, 3, 0.05, -0.02, 0.3, 1.2)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


@pytest.fixture(scope="module")
def hydraulics(config: RigConfig):
    from rig.hydraulics import hydraulic_params

    return hydraulic_params(config)


def test_the_sine_is_approached_run_by_its_formula_and_stopped_at_its_end(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """From a point away from it: sine_approach, sine, sine_stop, in that order; on the
    run segment the reference is the formula at s = s0 + k dt, bit for bit (and to
    1e-15 against numpy's); 3 cycles at 2 Hz are 1.5 s of it; velocity, acceleration and
    jerk within the limits all the way; at rest at the end point at the end."""
    gen = make(model, cfg, 0.1, -0.1)
    start = gen.reference
    assert gen.run_program([SINE]) is None
    steps = run_with_times(gen)
    refs = [r for r, _ in steps]
    order = [s for k, s in enumerate(r.segment for r in refs) if k == 0 or s != refs[k - 1].segment]
    assert order == [Segment.SINE_APPROACH, Segment.SINE, Segment.SINE_STOP]
    on = [(r, s) for r, s in steps if r.segment is Segment.SINE]
    assert len(on) * DT == pytest.approx(SINE.duration_s, abs=DT)
    w = 2.0 * math.pi * SINE.frequency_hz
    times = np.array([s for _, s in on])
    assert np.diff(times) == pytest.approx(DT, abs=1e-12)
    assert 0.0 < times[0] <= 2 * DT  # the approach ended within the cycle before
    for ref, s in on:
        pa, pb, va, vb, aa, ab = SINE.state_at(s)
        assert ref.q_ref == (pa, pb) and ref.qd_ref == (va, vb) and ref.qdd_ref == (aa, ab)
    q = np.array([r.q_ref for r, _ in on])
    qd = np.array([r.qd_ref for r, _ in on])
    amp = np.array([SINE.alpha_amplitude_rad, SINE.beta_amplitude_rad])
    off = np.array([SINE.alpha_offset_rad, SINE.beta_offset_rad])
    ph = np.array([SINE.alpha_phase_rad, SINE.beta_phase_rad])
    x = w * times[:, None] + ph
    assert np.max(np.abs(q - (off + amp * np.sin(x)))) < 1e-15
    assert np.max(np.abs(qd - amp * w * np.cos(x))) < 1e-14
    assert_within_limits(refs, cfg, start)
    # (ruckig's last sample: to its own precision, ~1e-9 rad)
    assert refs[-1].done and refs[-1].q_ref == pytest.approx(SINE.end_point, abs=1e-8)
    held = gen.step()  # then held there exactly, at rest
    assert held.q_ref == SINE.end_point and held.qd_ref == held.qdd_ref == (0.0, 0.0)


def test_a_sine_on_one_axis_leaves_the_other_at_its_offset(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    sine = Sine(0.0, 0.015, 5.0, 4, 0.03, 0.01)
    assert gen.run_program([Target(0.0, 0.0, 0.05), sine, Target(0.0, 0.0)]) is None
    refs = run_until_done(gen)
    on = [r for r in refs if r.segment is Segment.SINE]
    assert on and all(r.q_ref[0] == 0.03 and r.qd_ref[0] == 0.0 for r in on)
    assert max(r.q_ref[1] for r in on) == pytest.approx(0.025, abs=1e-6)
    assert gen.step().q_ref == (0.0, 0.0)


def test_the_jump_in_jerk_at_the_sine_s_start_and_end_is_within_a_ruckig_profile_s_own(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """ruckig hands over with its own jerk (up to the limit), the sine goes on with its
    own (A w^3 cos): the jerk reference steps by at most the limit plus the sine's peak
    jerk, below the 2 x the limit a ruckig profile's own bang-bang switches make."""
    jmax = cfg.limits.jerk_rad_s3
    sine = Sine(0.004, 0.004, 10.0, 5, 0.0, 0.0, 0.0, 0.7)  # peak jerk 992 rad/s^3
    gen = make(model, cfg)
    assert gen.run_program([sine]) is None
    refs = run_until_done(gen)
    edges = [
        i for i in range(1, len(refs) - 1)
        if (refs[i - 1].segment, refs[i].segment)
        in ((Segment.SINE_APPROACH, Segment.SINE), (Segment.SINE, Segment.SINE_STOP))
    ]  # fmt: skip
    assert len(edges) == 2
    for i in edges:
        for j in (0, 1):
            step = abs(refs[i + 1].jerk_ref[j] - refs[i - 1].jerk_ref[j])
            assert step <= jmax[j] + 0.004 * (2 * math.pi * 10.0) ** 3 + 1e-6


def test_a_2_mrad_sine_at_40_hz_is_refused_naming_the_jerk_limit_and_the_figures(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """Its peak jerk is A (2 pi f)^3 = 0.002 * 251.3^3 = 31750 rad/s^3, 15.9 x the 2000
    limit (the acceleration limit, 3.2 x, is broken less and named after it)."""
    gen = make(model, cfg)
    refusal = gen.run_program([Target(0.0, 0.0), Sine(0.002, 0.0, 40.0, 10)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.item_index == 1 and refusal.axis is Axis.ALPHA
    text = str(refusal)
    print(text)
    assert text.startswith("item 1 (Sine): a sine of 0.002 rad at 40 Hz on alpha")
    assert "needs peak jerk 3.175e+04 rad/s^3, 15.88 x its limit 2000 rad/s^3" in text
    assert "also acceleration 126.3 rad/s^2 on alpha (3.16 x 40)" in text
    assert gen.segment is Segment.IDLE and gen.program == ()


def test_a_sine_too_fast_for_the_velocity_limit_is_refused_naming_it(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    refusal = gen.run_program([Sine(0.0, 0.6, 1.0, 1)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.axis is Axis.BETA
    assert "on beta needs peak velocity 3.77 rad/s, 1.26 x its limit 3 rad/s" in str(refusal)


def test_a_sine_at_or_above_half_the_loop_s_rate_is_refused(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """A 1 nrad sine at 600 Hz is within the jerk limit (8.8 rad/s^3), but sampled at
    1 kHz it is no sine."""
    gen = make(model, cfg)
    refusal = gen.run_program([Sine(1e-9, 0.0, 600.0, 3)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert str(refusal) == (
        "item 0 (Sine): frequency 600 Hz is at or above half the loop's rate, 500 Hz (1.20 x it)"
    )
    assert gen.run_program([Sine(1e-9, 0.0, 400.0, 3)]) is None


def test_a_sine_leaving_the_workspace_is_refused_naming_the_actuator_and_the_point(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """Offset 0.40 rad on beta is inside, its sine's way up to 0.45 is not: the first
    point out is named, above 0.40."""
    gen = make(model, cfg)
    refusal = gen.run_program([Sine(0.0, 0.05, 1.0, 2, 0.0, 0.40)])
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert refusal.actuator in (1, 2) and refusal.stroke_limit is not None
    text = str(refusal)
    assert text.startswith("item 0 (Sine): sine point at t = ")
    beta = float(text.split("beta = ")[1].split(" rad")[0])
    assert 0.40 < beta <= 0.45 and "outside the workspace: actuator" in text
    assert "margin 5.0 mm" in text


def test_a_sine_beyond_the_force_share_is_refused_naming_the_item_and_actuator(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    gen = TrajectoryGenerator(model, cfg, DT, hydraulics)
    assert gen.reset(0.0, 0.0) is None
    sine = Sine(0.05, 0.05, 2.5, 3, 0.0, 0.0, 0.5 * math.pi, 0.5 * math.pi)
    planned = gen.plan_program([sine], gen.current_state())
    assert len(planned.needs) == 1
    need = planned.needs[0]
    gen.set_supply(need.supply_pa - 1e5)  # 1 bar short of what it needs
    refusal = gen.run_program([sine])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE
    assert refusal.actuator == need.actuator and refusal.force_n > refusal.limit_n
    assert str(refusal).startswith(f"program item 0 (sine): actuator {need.actuator} needs")
    assert need.phase in str(refusal) and "at the measured supply" in str(refusal)
    gen.set_supply(need.supply_pa + 1e5)
    assert gen.run_program([sine]) is None


def test_the_force_need_on_the_sine_itself_is_its_inverse_dynamics(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """The need the check finds on the sine is the largest |force| of
    rig.dynamics.inverse_dynamics over a cycle (sampled finer here)."""
    from controller.trajectory import ForceCapacity
    from controller.trajectory.acceptance import ProgramChecks
    from controller.trajectory.limits import AxisLimits, Envelope, WorkspaceBand
    from rig.dynamics import inverse_dynamics

    envelope = Envelope(
        WorkspaceBand(model, cfg.workspace_margin_m),
        AxisLimits.of(cfg.limits),
        ForceCapacity.of(hydraulics, cfg.max_force_share),
    )
    checks = ProgramChecks(envelope, DT)
    sine = Sine(0.05, 0.03, 2.5, 3, 0.02, 0.0, 0.0, 1.0)
    need = checks._sine_need(0, "program item 0 (sine)", sine, 0.0)
    worst = max(
        max(abs(f.force_1_n), abs(f.force_2_n))
        for f in (inverse_dynamics(model, *sine.state_at(s)) for s in np.linspace(0, 0.4, 4001))
    )
    assert need.phase == "on the sine"
    assert need.force_n == pytest.approx(worst, rel=2e-3)


def test_item_domain_and_bad_fields_are_refused(model: RigModel, cfg: ControllerConfig) -> None:
    gen = make(model, cfg)
    for sine, kind, words in [
        (Sine(math.nan, 0.0, 1.0, 1), RefusalKind.NOT_FINITE, "expected finite numbers"),
        (Sine(0.01, 0.0, 1.0, True), RefusalKind.NOT_FINITE, "cycles = True"),
        (Sine(0.0, 0.0, 1.0, 1), RefusalKind.INVALID_ITEM, "amplitude is 0 on both axes"),
        (Sine(-0.01, 0.0, 1.0, 1), RefusalKind.INVALID_ITEM, "negative"),
        (Sine(0.01, 0.0, 0.0, 1), RefusalKind.INVALID_ITEM, "frequency 0.0 Hz is not positive"),
        (Sine(0.01, 0.0, 1.0, 2.5), RefusalKind.INVALID_ITEM, "not a whole number"),
        (Sine(0.01, 0.0, 1.0, 0), RefusalKind.INVALID_ITEM, "not a whole number"),
    ]:
        refusal = gen.run_program([sine])
        assert refusal is not None and refusal.kind is kind, sine
        assert refusal.message.startswith("item 0 (Sine): ") and words in refusal.message


def test_a_stop_in_the_sine_s_middle_brakes_from_where_the_sine_is(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    start = gen.reference
    assert gen.run_program([SINE]) is None
    refs = []
    while len([r for r in refs if r.segment is Segment.SINE]) < 400:
        refs.append(gen.step())
    gen.stop()
    refs += run_until_done(gen)
    assert gen.segment is Segment.STOPPED and gen.step().qd_ref == (0.0, 0.0)
    assert_within_limits(refs, cfg, start)  # no jump from the sine into the stop


def test_a_snapshot_restored_in_the_sine_steps_on_as_the_original(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """Bit for bit on the sine (the formula both sides), to 1e-12 rad in its stop."""
    gen = make(model, cfg)
    assert gen.run_program([SINE, Target(0.0, 0.0)]) is None
    for _ in range(600):
        gen.step()
    assert gen.segment is Segment.SINE
    twin = make(model, cfg)
    twin.restore(gen.snapshot())
    a, b = run_until_done(gen), run_until_done(twin)
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.segment is rb.segment
        if ra.segment is Segment.SINE:
            assert ra == rb
        assert ra.q_ref == pytest.approx(rb.q_ref, abs=1e-12)


def test_item_rows_and_kind() -> None:
    assert item_from_row(item_row(SINE)) == SINE
    assert item_kind(SINE) == "sine"
    assert isinstance(item_from_row(item_row(SINE)).cycles, int)


# --- the payload ------------------------------------------------------------------


def test_the_sine_payload_parses_and_round_trips() -> None:
    items = parse_program(
        b'[{"sine": {"alpha_amplitude": 0.01, "frequency_hz": 2, "cycles": 5}},'
        b' {"target": {"alpha": 0.0, "beta": 0.0}}]'
    )
    assert items[0] == Sine(0.01, 0.0, 2.0, 5)
    assert isinstance(items[0].cycles, int)
    again = parse_program(json.dumps(program_items([SINE, *items])).encode())
    assert again == [SINE, *items]
    assert parse_program(b'[{"sine": {"beta_amplitude": 0.01, "frequency_hz": 2, "cycles": 5.0}}]')[
        0
    ] == Sine(0.0, 0.01, 2.0, 5)


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ('"alpha_amplitude": 0.01, "frequency_hz": 2, "cycles": 5, "amp": 1', "program[0].sine.amp",
         "unknown field 'amp'"),
        ('"alpha_amplitude": 0.01, "cycles": 5', "program[0].sine.frequency_hz",
         "missing field 'frequency_hz'"),
        ('"alpha_amplitude": 0.01, "frequency_hz": 2', "program[0].sine.cycles",
         "missing field 'cycles'"),
        ('"alpha_amplitude": 0.01, "frequency_hz": 2, "cycles": 2.5', "program[0].sine.cycles",
         "expected a whole number in [1, 1000000]"),
        ('"alpha_amplitude": 0.01, "frequency_hz": 2, "cycles": 0', "program[0].sine.cycles",
         "expected a whole number"),
        ('"alpha_amplitude": 0.01, "frequency_hz": 0, "cycles": 1', "program[0].sine.frequency_hz",
         "outside (0, 1000] Hz"),
        ('"alpha_amplitude": -0.01, "frequency_hz": 2, "cycles": 1',
         "program[0].sine.alpha_amplitude", "outside [0, 1.5708] rad"),
        ('"frequency_hz": 2, "cycles": 1', "program[0].sine",
         "alpha_amplitude and beta_amplitude both 0"),
        ('"beta_amplitude": NaN, "frequency_hz": 2, "cycles": 1', "program[0].sine.beta_amplitude",
         "not a finite number (rad)"),
        ('"beta_amplitude": true, "frequency_hz": 2, "cycles": 1',
         "program[0].sine.beta_amplitude", "expected a number (rad)"),
        ('"beta_amplitude": 0.01, "frequency_hz": 2, "cycles": 1, "alpha_offset": 2.0',
         "program[0].sine.alpha_offset", "outside [-1.5708, 1.5708] rad"),
        ('"beta_amplitude": 0.01, "frequency_hz": 2, "cycles": 1, "beta_phase": "x"',
         "program[0].sine.beta_phase", "expected a number (rad)"),
        # (the decoder names a duplicate by its key alone, as in every item)
        ('"beta_amplitude": 0.01, "frequency_hz": 2, "cycles": 1, "cycles": 2',
         "cycles", "duplicate field 'cycles'"),
    ],
)  # fmt: skip
def test_each_bad_sine_field_is_named(body: str, field: str, words: str) -> None:
    error = parse_program(('[{"sine": {' + body + "}}]").encode())
    assert isinstance(error, CommandError), error
    assert error.field == field and words in error.reason, error


def test_a_sine_beside_another_key_is_refused() -> None:
    error = parse_program(b'[{"sine": {"alpha_amplitude": 0.1, "frequency_hz": 1, "cycles": 1},'
                          b' "dwell_s": 1}]')  # fmt: skip
    assert isinstance(error, CommandError) and error.field == "program[0].dwell_s"


def test_a_program_file_with_a_sine_reads_from_toml_and_json(tmp_path) -> None:
    from rig.cli.client.commands import read_program_file

    toml = tmp_path / "p.toml"
    toml.write_text(
        "[[items]]\nsine = {alpha_amplitude = 0.01, frequency_hz = 2.0, cycles = 5,"
        " beta_phase = 0.5}\n"
    )
    payload, items = read_program_file(toml)
    assert items == [Sine(0.01, 0.0, 2.0, 5, 0.0, 0.0, 0.0, 0.5)]
    assert parse_program(payload) == items  # what is sent is what was read
    js = tmp_path / "p.json"
    js.write_text(json.dumps(program_items(items)))
    assert read_program_file(js)[1] == items
    toml.write_text("[[items]]\nsine = {alpha_amplitude = 0.01, frequency_hz = 2.0}\n")
    with pytest.raises(ValueError, match=r"program\[0\]\.sine\.cycles"):
        read_program_file(toml)


# --- the checker's process and the closed loop ---------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_checker_s_process_checks_a_sine_from_a_snapshot_in_a_sine(config: RigConfig) -> None:
    """A program sent while a sine runs: the snapshot (its sine as a row) crosses to the
    checker's process, which steps a copy ahead `lead` steps and checks the new sine
    (parsed there from the payload) from that state: the state this process gets by
    stepping the same way, bit for bit on the sine; a 40 Hz one comes back refused
    naming the jerk limit."""
    from rig.hydraulics import hydraulic_params

    period = 1.0 / config.controller.rate_hz
    model = RigModel.from_config(config)
    gen = TrajectoryGenerator(model, config.controller, period, hydraulic_params(config))
    assert gen.reset(0.0, 0.0) is None and gen.run_program([SINE]) is None
    for _ in range(300):
        gen.step()
    assert gen.segment is Segment.SINE
    snapshot, lead = gen.snapshot(), 50
    for _ in range(lead):
        gen.step()
    expected = gen.current_state()
    first, second = checked_in_the_checkers_process(
        config, snapshot, lead, [[Sine(0.0, 0.01, 3.0, 2)], [Sine(0.002, 0.0, 40.0, 2)]]
    )
    assert first.refusal is None, first.refusal
    assert first.start == expected and first.start_step == snapshot.steps + lead
    assert tuple(first.items.items) == (Sine(0.0, 0.01, 3.0, 2),)
    assert "needs peak jerk 3.175e+04 rad/s^3, 15.88 x its limit 2000" in second.refusal


@pytest.mark.lockstep
def test_a_small_2_hz_sine_is_tracked_in_lockstep(config: RigConfig) -> None:
    """10 mrad at 2 Hz on alpha, 6 cycles, nominal plant, seeded: no fault; against the
    plant's true angle on the sine segment (13:5x UTC run: RMS 0.024 mrad, max 0.127
    mrad, gain +0.015 dB, phase +0.066 deg, beta within 0.048 mrad of 0), held with a
    margin: RMS < 0.05 mrad, max < 0.3 mrad, gain within 0.1 dB, phase within 0.5 deg."""
    from rig.analysis import sine_response
    from rig.cli.lockstep import run_lockstep

    sine = Sine(0.01, 0.0, 2.0, 6)
    result = run_lockstep(config, [sine], 5.5)
    assert result.faults == () and result.final_mode == "armed"
    names = list(result.segments)
    assert names[:3] == ["0 sine_approach", "0 sine", "0 sine_stop"]
    on = [i for i, r in enumerate(result.records) if r.segment == "0 sine"]
    assert len(on) == pytest.approx(3000, abs=1)
    t = np.array([result.records[i].t_s for i in on])
    ref = np.array([result.records[i].q_ref[0] for i in on])
    alpha = np.array([result.truth[i][0] for i in on])
    beta = np.array([result.truth[i][1] for i in on])
    err = alpha - ref
    rms, peak = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    print(f"RMS {rms * 1e3:.4f} mrad, max {peak * 1e3:.4f} mrad")
    assert rms < 0.05e-3 and peak < 0.3e-3
    assert np.max(np.abs(beta)) < 0.2e-3
    one = sine_response(t, ref, alpha, frequency_hz=2.0, settle_cycles=1)
    print(f"gain {one.gain_db:+.4f} dB, phase {one.phase_deg:+.4f} deg")
    assert abs(one.gain_db) < 0.1 and abs(one.phase_deg) < 0.5


def test_a_campaign_reads_a_sine_program_file_and_bounds_its_tracking(config, tmp_path) -> None:
    """A campaign's program file with a sine is read as `rigctl program` reads it and
    checked as a run would be; `pass.tracking.sine` is a phase it may bound; a 40 Hz
    sine is refused under the key that names its file, naming the jerk limit."""
    from rig.cli.campaign_run import load
    from rig.config import ConfigError

    (tmp_path / "sine.toml").write_text(
        "[[items]]\nsine = {alpha_amplitude = 0.01, frequency_hz = 2.0, cycles = 4}\n"
    )
    (tmp_path / "fast.toml").write_text(
        "[[items]]\nsine = {alpha_amplitude = 0.002, frequency_hz = 40.0, cycles = 4}\n"
    )
    campaign = tmp_path / "c.toml"
    campaign.write_text(
        'duration_s = 3.0\n[[matrix]]\nscenarios = ["nominal"]\nprograms = ["sine.toml"]\n'
        "pass.tracking.sine = { rms_mrad = 0.1, max_mrad = 0.5 }\n"
    )
    loaded = load(campaign, config)
    (matrix,) = loaded.matrices
    assert matrix.programs[0].path == tmp_path / "sine.toml"
    assert [phase for phase, _ in matrix.criteria.tracking] == ["sine"]
    campaign.write_text(campaign.read_text().replace("sine.toml", "fast.toml"))
    with pytest.raises(ConfigError) as caught:
        load(campaign, config)
    (issue,) = caught.value.issues
    assert issue.key == "matrix[0].programs[0]"
    assert "a program the rig accepts (" in str(issue) and "peak jerk 3.175e+04" in str(issue)
