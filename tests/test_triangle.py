"""The triangle program item (issue 17, Build 1): `rig.program.Triangle`, strokes at a
constant rate with analytic constant-jerk turnarounds (`TriangleProfile`), run by the
trajectory generator (approach, the formula, stop), its refusals, its payload and
rows, the checker's process and a lockstep run tracking it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller.trajectory import (
    CONE_LIMIT_FRACTION,
    AxisLimits,
    RefusalKind,
    Segment,
    Target,
    TrajectoryGenerator,
    Triangle,
    item_from_row,
    item_kind,
    item_row,
    triangle_profile,
)
from rig.config import ControllerConfig, RigConfig
from rig.model import RigModel
from rig.telemetry import CommandError, parse_program, program_items
from tests.checker_process import checked_in_the_checkers_process
from tests.test_stepped_sine import within_limits
from tests.test_trajectory import DT, make, run_until_done, run_with_times

TRI = Triangle(0.02, 0.01, 0.2, 2, 0.01, -0.005)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


def test_the_profile_s_strokes_turnarounds_and_period_are_its_known_answers() -> None:
    """At a jerk j too low to reach the acceleration a: a triangular acceleration pulse
    of t1 = sqrt(2 v / j) a side, its apex (2/3) v t1 past its start; at a higher jerk,
    t1 = a / j and t2 = 2 v / a - t1 at -a. The apexes are at offset +- amplitude; the
    strokes at +-rate; period 2 (stroke + turn), stroke 2 (A - overshoot) / v."""
    v = 0.2
    low = TRI.profile(100.0, 200.0)
    t1 = math.sqrt(2 * v / 200.0)
    assert low.t1_s == pytest.approx(t1) and low.t2_s == 0.0
    assert low.overshoot_rad == pytest.approx(2.0 / 3.0 * v * t1, rel=1e-12)
    high = TRI.profile(10.0, 2000.0)
    assert high.t1_s == 10.0 / 2000.0 and high.t2_s == pytest.approx(2 * v / 10.0 - 0.005)
    for p in (low, high):
        assert p.stroke_s == pytest.approx(2 * (0.02 - p.overshoot_rad) / v, rel=1e-12)
        assert p.period_s == pytest.approx(2 * (p.stroke_s + p.turn_s), rel=1e-12)
        top = p.state_at(0.5 * p.stroke_s + 0.5 * p.turn_s)
        bottom = p.state_at(1.5 * p.stroke_s + 1.5 * p.turn_s)
        assert top[0] == pytest.approx(0.03, abs=1e-15) and top[2] == pytest.approx(0, abs=1e-15)
        assert bottom[0] == pytest.approx(-0.01, abs=1e-15)
        assert top[1] == pytest.approx(0.005, abs=1e-15)  # beta: half the amplitude
        assert p.state_at(0.25 * p.stroke_s)[2:4] == (v, 0.5 * v)
        assert p.state_at(p.stroke_s + p.turn_s)[2:4] == (-v, -0.5 * v)
        assert p.state_at(p.duration_s)[:4] == (0.01, -0.005, v, 0.5 * v)
        # continuous in position, velocity and acceleration, jerk within j (dense)
        s = np.arange(0.0, p.period_s, 1e-5)
        st = np.array([p.state_at(x) for x in s])
        assert np.max(np.abs(np.diff(st[:, 0]))) <= v * 1e-5 * (1 + 1e-9)
        assert np.max(np.abs(np.diff(st[:, 2]))) <= p.acceleration * 1e-5 * (1 + 1e-9)
        assert np.max(np.abs(np.diff(st[:, 4]))) <= p.jerk * 1e-5 * (1 + 1e-6)
        # the peak acceleration, j t1 (a when reached); the dense samples miss it by < 1e-4
        assert np.max(np.abs(st[:, 4])) == pytest.approx(p.jerk * p.t1_s, rel=1e-4)


def test_the_generator_s_turnarounds_keep_each_axis_within_its_limits(cfg) -> None:
    """At CONE_LIMIT_FRACTION of the limits of the axis that binds: alpha has the
    larger amplitude; beta at half of it moves at half its acceleration and jerk."""
    limits = AxisLimits.of(cfg.limits)
    p = triangle_profile(TRI, limits)
    assert p.acceleration == CONE_LIMIT_FRACTION * limits.acceleration[0]
    assert p.jerk == CONE_LIMIT_FRACTION * limits.jerk[0]
    lopsided = AxisLimits(limits.velocity, (40.0, 10.0), (2000.0, 400.0))
    p = triangle_profile(TRI, lopsided)  # beta's limits bind, doubled onto alpha's scale
    assert p.acceleration == CONE_LIMIT_FRACTION * 20.0 and p.jerk == CONE_LIMIT_FRACTION * 800.0


def test_the_triangle_is_approached_run_by_its_formula_and_stopped_at_its_offset(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg, 0.1, -0.1)
    profile = triangle_profile(TRI, AxisLimits.of(cfg.limits))
    assert gen.run_program([TRI]) is None
    steps = run_with_times(gen)
    refs = [r for r, _ in steps]
    order = [r.segment for k, r in enumerate(refs) if k == 0 or r.segment != refs[k - 1].segment]
    assert order == [Segment.TRIANGLE_APPROACH, Segment.TRIANGLE, Segment.TRIANGLE_STOP]
    on = [(r, s) for r, s in steps if r.segment is Segment.TRIANGLE]
    assert len(on) * DT == pytest.approx(profile.duration_s, abs=2 * DT)
    for ref, s in on:
        pa, pb, va, vb, aa, ab = profile.state_at(s)
        assert ref.q_ref == (pa, pb) and ref.qd_ref == (va, vb) and ref.qdd_ref == (aa, ab)
    q = np.array([r.q_ref for r, _ in on])
    # (at 1 ms samples the apex is missed by up to a dt^2 / 2 ~ 2e-5 rad)
    assert q[:, 0].max() == pytest.approx(0.03, abs=2e-5)
    assert q[:, 0].min() == pytest.approx(-0.01, abs=2e-5)
    within_limits(refs, cfg)
    assert refs[-1].done and refs[-1].q_ref == pytest.approx(TRI.end_point, abs=1e-8)
    assert gen.step().q_ref == TRI.end_point


def test_a_triangle_too_fast_or_turning_beyond_its_amplitude_is_refused_naming_the_limit(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    refusal = gen.run_program([Target(0.0, 0.0), Triangle(0.1, 0.0, 3.5, 1)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.message.startswith("item 1 (Triangle): a stroke at 3.5 rad/s on alpha needs")
    assert "velocity 1.17 x its limit 3 rad/s (at most 98% of it allowed)" in refusal.message
    # 1 mrad at 1 rad/s: turning at 39.2 rad/s^2 takes v^2 / a + ... ~ 25 mrad
    refusal = gen.run_program([Triangle(0.001, 0.0, 1.0, 1)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert "turning at 1 rad/s within the acceleration and jerk limits (39.2 rad/s^2" in (
        refusal.message
    )
    assert "more than the amplitude 0.001 rad (" in refusal.message
    refusal = gen.run_program([Triangle(0.6, 0.0, 0.5, 1)])
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert "triangle point" in refusal.message and refusal.actuator in (1, 2)
    for bad, words in (
        (Triangle(0.01, 0.0, 0.0, 1), "rate 0.0 rad/s is not positive"),
        (Triangle(0.01, 0.0, 0.1, 0), "cycles 0 is not a whole number >= 1"),
        (Triangle(0.0, 0.0, 0.1, 1), "amplitude is 0 on both axes"),
    ):
        refusal = gen.run_program([bad])
        assert refusal is not None and refusal.kind is RefusalKind.INVALID_ITEM
        assert words in refusal.message, refusal.message


def test_a_snapshot_restored_in_the_triangle_steps_on_as_the_original(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    assert gen.run_program([TRI, Target(0.0, 0.0)]) is None
    for _ in range(300):
        gen.step()
    assert gen.segment is Segment.TRIANGLE
    copy = make(model, cfg)
    copy.restore(gen.snapshot())
    assert [copy.step() for _ in range(2000)] == [gen.step() for _ in range(2000)]


def test_triangle_rows_kind_and_payload_round_trip() -> None:
    back = item_from_row(item_row(TRI))
    assert back == TRI and isinstance(back.cycles, int) and item_kind(TRI) == "triangle"
    items = parse_program(b'[{"triangle": {"alpha_amplitude": 0.05, "rate": 0.1, "cycles": 3}}]')
    assert items == [Triangle(0.05, 0.0, 0.1, 3)]
    assert parse_program(json.dumps(program_items([TRI, *items])).encode()) == [TRI, *items]


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ('"alpha_amplitude": 0.05, "cycles": 3', "program[0].triangle.rate", "missing field 'rate'"),
        ('"alpha_amplitude": 0.05, "rate": 0.1', "program[0].triangle.cycles",
         "missing field 'cycles'"),
        ('"alpha_amplitude": 0.05, "rate": 0, "cycles": 3', "program[0].triangle.rate",
         "outside (0, 100] rad/s"),
        ('"alpha_amplitude": 0.05, "rate": 0.1, "cycles": 1.5', "program[0].triangle.cycles",
         "expected a whole number in [1, 1000000]"),
        ('"alpha_amplitude": 0.05, "rate": 0.1, "cycles": 1, "phase": 1',
         "program[0].triangle.phase", "unknown field 'phase'"),
        ('"rate": 0.1, "cycles": 1', "program[0].triangle",
         "alpha_amplitude and beta_amplitude both 0"),
        ('"alpha_amplitude": 0.05, "rate": 0.1, "cycles": 1, "beta_offset": 2',
         "program[0].triangle.beta_offset", "outside [-1.5708, 1.5708] rad"),
    ],
)  # fmt: skip
def test_each_bad_triangle_field_is_named(body: str, field: str, words: str) -> None:
    error = parse_program(('[{"triangle": {' + body + "}}]").encode())
    assert isinstance(error, CommandError), error
    assert error.field == field and words in error.reason, error


def test_a_program_file_with_a_triangle_reads_from_toml_and_json(tmp_path) -> None:
    from rig.cli.client.commands import read_program_file

    toml = tmp_path / "p.toml"
    toml.write_text("[[items]]\ntriangle = {beta_amplitude = 0.02, rate = 0.05, cycles = 2}\n")
    payload, items = read_program_file(toml)
    assert items == [Triangle(0.0, 0.02, 0.05, 2)] and parse_program(payload) == items
    js = tmp_path / "p.json"
    js.write_text(json.dumps(program_items(items)))
    assert read_program_file(js)[1] == items


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_checker_s_process_checks_from_a_snapshot_in_a_triangle(config: RigConfig) -> None:
    """The snapshot (the triangle as a row) crosses to the checker's process, which
    steps a copy ahead (its profile rebuilt from the same limits) and checks from that
    state, the state this process gets, bit for bit; a triangle too fast comes back
    refused naming the velocity limit."""
    from rig.hydraulics import hydraulic_params

    period = 1.0 / config.controller.rate_hz
    model = RigModel.from_config(config)
    gen = TrajectoryGenerator(model, config.controller, period, hydraulic_params(config))
    assert gen.reset(0.0, 0.0) is None and gen.run_program([TRI]) is None
    for _ in range(300):
        gen.step()
    assert gen.segment is Segment.TRIANGLE
    snapshot, lead = gen.snapshot(), 150  # (across the top turnaround)
    for _ in range(lead):
        gen.step()
    expected = gen.current_state()
    new = Triangle(0.0, 0.01, 0.05, 1)
    first, second = checked_in_the_checkers_process(
        config, snapshot, lead, [[new], [Triangle(0.1, 0.0, 3.5, 1)]]
    )
    assert first.refusal is None, first.refusal
    assert first.start == expected and first.start_step == snapshot.steps + lead
    assert tuple(first.items.items) == (new,)
    assert "velocity 1.17 x its limit 3 rad/s" in second.refusal


@pytest.mark.lockstep
def test_a_slow_triangle_is_tracked_in_lockstep_at_its_rate(config: RigConfig) -> None:
    """20 mrad on alpha at 0.05 rad/s, 2 cycles (3.2 s), nominal plant, seeded: no
    fault; '0 triangle_approach', '0 triangle', '0 triangle_stop'; the plant's true
    angle against the reference, and its slope (least squares) over the middle of
    each stroke against the rate (15:25 UTC run: RMS 0.022 mrad, max 0.139 mrad, 5
    strokes at 0.050012 to 0.050140 rad/s), held with a margin: < 0.1 and < 0.5 mrad,
    each stroke within 0.5 % of the rate."""
    from rig.cli.lockstep import run_lockstep

    item = Triangle(0.02, 0.0, 0.05, 2)
    result = run_lockstep(config, [item], 5.5)
    assert result.faults == () and result.final_mode == "armed"
    names = [r.segment for r in result.records]
    order = [n for k, n in enumerate(names) if (k == 0 or n != names[k - 1]) and n[:2] == "0 "]
    assert order == ["0 triangle_approach", "0 triangle", "0 triangle_stop"]
    on = [i for i, n in enumerate(names) if n == "0 triangle"]
    t = np.array([result.records[i].t_s for i in on])
    ref = np.array([result.records[i].q_ref[0] for i in on])
    qd = np.array([result.records[i].qd_ref[0] for i in on])
    alpha = np.array([result.truth[i][0] for i in on])
    err = alpha - ref
    rms, peak = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    # each stroke's middle half (|q| < A/2, at the rate), contiguous, fitted alone
    middle = np.abs(ref) < 0.01
    edges = np.flatnonzero(np.diff(middle.astype(int))) + 1
    slopes = []
    for part in np.split(np.arange(len(on)), edges):
        if middle[part[0]] and len(part) > 100:
            sign = 1.0 if qd[part[0]] > 0 else -1.0
            slopes.append(sign * float(np.polyfit(t[part], alpha[part], 1)[0]))
    print(f"triangle: RMS {rms * 1e3:.4f} mrad, max {peak * 1e3:.4f} mrad, {len(slopes)} strokes"
          f" at {min(slopes):.6f} to {max(slopes):.6f} rad/s")  # fmt: skip
    assert rms < 0.1e-3 and peak < 0.5e-3 and len(slopes) >= 4
    assert all(x == pytest.approx(0.05, rel=5e-3) for x in slopes)


def test_a_triangle_beyond_the_force_share_is_refused_naming_the_item(model, config) -> None:
    from rig.hydraulics import hydraulic_params
    from tests.test_trajectory import make_hydraulic

    gen = make_hydraulic(model, config.controller, hydraulic_params(config))
    gen.set_supply(3.0e5)
    refusal = gen.run_program([Triangle(0.05, 0.0, 0.5, 2)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE, refusal
    assert refusal.message.startswith("program item 0 (triangle): actuator ")


@pytest.mark.parametrize("segment", [Segment.TRIANGLE, Segment.SWEEP])
def test_a_stop_in_a_triangle_s_or_sweep_s_middle_brakes_from_where_it_is(
    model: RigModel, cfg: ControllerConfig, segment: Segment
) -> None:
    """400 steps into the run (the triangle's top turnaround near), stop(): braking
    from the formula's state, continuous (no jump in position, velocity or
    acceleration) and within the limits, to rest."""
    from controller.trajectory import SweepSpacing, SweptSine

    item = TRI if segment is Segment.TRIANGLE else SweptSine(0.01, 0.0, 1.0, 4.0, 2.0,
                                                              SweepSpacing.LOGARITHMIC)  # fmt: skip
    gen = make(model, cfg)
    assert gen.run_program([item]) is None
    refs = []
    while len([r for r in refs if r.segment is segment]) < 400:
        refs.append(gen.step())
    last = refs[-1]
    gen.stop()
    refs += run_until_done(gen)
    first = refs[[r.segment for r in refs].index(Segment.STOP)]
    for j in (0, 1):
        assert abs(first.q_ref[j] - last.q_ref[j]) <= abs(last.qd_ref[j]) * DT + 1e-9
        assert abs(first.qd_ref[j] - last.qd_ref[j]) <= 40.0 * DT * (1 + 1e-9)
    assert gen.segment is Segment.STOPPED and gen.step().qd_ref == (0.0, 0.0)
    within_limits(refs, cfg)
