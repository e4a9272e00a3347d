"""The trajectory generator: limits, timing, programs, cones, refusals, stop and faults."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from controller.trajectory import (
    ConeSweep,
    Reference,
    RefusalKind,
    Segment,
    StrokeLimit,
    Target,
    TrajectoryFault,
    TrajectoryGenerator,
)
from rig.config import ControllerConfig, RigConfig
from rig.kinematics import (
    alpha_beta_from_theta_phi,
    in_workspace,
    theta_phi_from_alpha_beta,
)
from rig.model import RigModel
from rig.protocol import Axis

DT = 1e-3
REL = 1e-9  # float slack on the limits


def limits_of(cfg: ControllerConfig) -> tuple[tuple, tuple, tuple]:
    lim = cfg.limits
    return lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3


def with_velocity(cfg: ControllerConfig, v: float) -> ControllerConfig:
    """The shipped limits (1.5 rad/s) are too low for a 15 deg cone at 1 Hz (1.68 rad/s)."""
    return dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, velocity_rad_s=(v, v)))


def make(model: RigModel, cfg: ControllerConfig, alpha=0.0, beta=0.0) -> TrajectoryGenerator:
    gen = TrajectoryGenerator(model, cfg, DT)
    assert gen.reset(alpha, beta) is None
    return gen


def run_until_done(gen: TrajectoryGenerator, max_steps: int = 100_000) -> list[Reference]:
    refs = []
    for _ in range(max_steps):
        ref = gen.step()
        refs.append(ref)
        assert ref.fault is TrajectoryFault.NONE
        if ref.done:
            return refs
    raise AssertionError("the program did not finish")


def run_with_times(gen: TrajectoryGenerator, max_steps: int = 100_000) -> list[tuple]:
    """(reference, the formula's time the generator stepped to: its snapshot's
    sweep_time) per step, to the end (a sine's, a sweep's, a triangle's run)."""
    out = []
    for _ in range(max_steps):
        ref = gen.step()
        assert ref.fault is TrajectoryFault.NONE, gen.fault_message
        out.append((ref, gen.snapshot().sweep_time))
        if ref.done:
            return out
    raise AssertionError("the program did not finish")


def assert_within_limits(refs: list[Reference], cfg: ControllerConfig, start: Reference) -> None:
    """Reported values and their finite differences inside the limits, and consistent."""
    vmax, amax, jmax = limits_of(cfg)
    seq = [start, *refs]
    for prev, ref in itertools.pairwise(seq):
        for j in range(2):
            assert abs(ref.qd_ref[j]) <= vmax[j] * (1 + REL)
            assert abs(ref.qdd_ref[j]) <= amax[j] * (1 + REL)
            assert abs(ref.jerk_ref[j]) <= jmax[j] * (1 + 1e-6)
            dq = (ref.q_ref[j] - prev.q_ref[j]) / DT
            dqd = (ref.qd_ref[j] - prev.qd_ref[j]) / DT
            dqdd = (ref.qdd_ref[j] - prev.qdd_ref[j]) / DT
            assert abs(dq) <= vmax[j] * (1 + REL)
            assert abs(dqd) <= amax[j] * (1 + REL)
            assert abs(dqdd) <= jmax[j] * (1 + 1e-6)
            assert dqdd == pytest.approx(ref.jerk_ref[j], abs=1e-6)
            # position and velocity belong together: the mean velocity over the cycle
            # (exact for piecewise-constant jerk up to j dt^2 / 12)
            mean_v = 0.5 * (ref.qd_ref[j] + prev.qd_ref[j])
            assert dq == pytest.approx(mean_v, abs=jmax[j] * DT * DT / 12 + 1e-9)


def rest_to_rest_time(distance: float, v: float, a: float, j: float) -> float:
    """Time-optimal 1-DoF rest-to-rest duration with velocity, acceleration, jerk limits."""
    distance = abs(distance)

    def ramp(vp: float) -> float:  # time to go from rest to vp (and back), symmetric
        return vp / a + a / j if vp * j >= a * a else 2.0 * math.sqrt(vp / j)

    if distance >= v * ramp(v):  # two ramps of distance v * ramp / 2 each, then cruise
        return 2.0 * ramp(v) + (distance - v * ramp(v)) / v
    lo, hi = 0.0, v  # peak velocity below v: distance = vp * ramp(vp)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid * ramp(mid) < distance else (lo, mid)
    return 2.0 * ramp(lo)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


# --- plain targets ----------------------------------------------------------------


@pytest.mark.parametrize(
    "target",
    [(0.3, -0.2), (-0.25, 0.1), (0.02, 0.005), (0.0, -0.004)],
    ids=["cruise", "cruise-other-way", "short", "tiny"],
)
def test_step_target_reached_in_the_time_optimal_duration_within_limits(
    model: RigModel, cfg: ControllerConfig, target: tuple[float, float]
) -> None:
    gen = make(model, cfg)
    start = gen.reference
    assert gen.set_target(*target) is None
    refs = run_until_done(gen)
    vmax, amax, jmax = limits_of(cfg)
    expected = max(rest_to_rest_time(target[j], vmax[j], amax[j], jmax[j]) for j in range(2))
    arrival = refs[-1].t_s
    assert expected - 1e-9 <= arrival < expected + DT + 1e-9
    assert refs[-1].q_ref == pytest.approx(target, abs=1e-12)
    assert refs[-1].qd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    assert all(r.segment is Segment.MOVE and r.program_index == 0 for r in refs)
    assert_within_limits(refs, cfg, start)
    # then it holds
    for _ in range(50):
        ref = gen.step()
        assert ref.segment is Segment.HOLD and ref.done
        # settled exactly on the target: no drift from ruckig's round-off
        assert ref.q_ref == target and ref.qd_ref == (0.0, 0.0) and ref.qdd_ref == (0.0, 0.0)


def test_dwell_holds_at_rest_for_its_time(model: RigModel, cfg: ControllerConfig) -> None:
    gen = make(model, cfg)
    assert gen.run_program([Target(0.1, 0.05, dwell_s=0.2), Target(0.0, 0.0)]) is None
    refs = run_until_done(gen)
    dwell = [r for r in refs if r.segment is Segment.DWELL]
    assert len(dwell) == 200
    assert all(r.program_index == 0 for r in dwell)
    for r in dwell:
        assert r.q_ref == pytest.approx((0.1, 0.05), abs=1e-12)
        assert r.qd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
        assert r.qdd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    # the move before the dwell ends at the target, the one after starts from it
    i = refs.index(dwell[0])
    assert refs[i - 1].segment is Segment.MOVE and refs[i - 1].program_index == 0
    assert refs[i + 200].segment is Segment.MOVE and refs[i + 200].program_index == 1
    assert refs[-1].q_ref == pytest.approx((0.0, 0.0), abs=1e-12)


def test_program_of_targets_runs_in_order_and_reports_segments(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    program = [
        Target(0.2, 0.0, dwell_s=0.05),
        Target(0.2, 0.2),
        Target(-0.1, 0.1, dwell_s=0.01),
    ]
    start = gen.reference
    assert gen.run_program(program) is None
    assert gen.active_item == program[0] and gen.program_index == 0 and not gen.done
    seen: list[tuple[int, Segment]] = []
    refs = []
    while not gen.done:
        ref = gen.step()
        refs.append(ref)
        if not seen or seen[-1] != (ref.program_index, ref.segment):
            seen.append((ref.program_index, ref.segment))
        if ref.segment is Segment.DWELL:
            assert ref.q_ref == pytest.approx(
                (program[ref.program_index].alpha_rad, program[ref.program_index].beta_rad),
                abs=1e-12,
            )
    assert seen == [
        (0, Segment.MOVE),
        (0, Segment.DWELL),
        (1, Segment.MOVE),
        (2, Segment.MOVE),
        (2, Segment.DWELL),
    ]
    # the last MOVE step of each item arrives at that item's target
    for k, item in enumerate(program):
        last_move = [r for r in refs if r.program_index == k and r.segment is Segment.MOVE][-1]
        assert last_move.q_ref == pytest.approx((item.alpha_rad, item.beta_rad), abs=1e-12)
    assert gen.active_item is None and gen.program_index == -1
    assert gen.step().segment is Segment.HOLD
    assert_within_limits(refs, cfg, start)


# --- cones ------------------------------------------------------------------------


@pytest.mark.parametrize("rate", [1.0, 2.0 * math.pi], ids=["1rad_s", "1Hz"])
def test_cone_sweep_is_on_the_cone_with_the_right_number_of_turns(
    model: RigModel, cfg: ControllerConfig, rate: float
) -> None:
    cfg = with_velocity(cfg, 3.0) if rate > 5.0 else cfg
    theta, turns = math.radians(15.0), 2.0
    gen = make(model, cfg)
    start = gen.reference
    cone = ConeSweep(theta, rate, turns)
    assert gen.run_program([cone]) is None
    refs = run_until_done(gen)
    order = []
    for r in refs:
        if not order or order[-1] != r.segment:
            order.append(r.segment)
    assert order == [Segment.CONE_APPROACH, Segment.CONE_SWEEP, Segment.CONE_STOP]
    assert gen.step().segment is Segment.HOLD
    refs.append(gen.reference)

    sweep = [r for r in refs if r.segment is Segment.CONE_SWEEP]
    assert len(sweep) * DT == pytest.approx(cone.sweep_duration_s, abs=2 * DT)
    # on the cone: from the very start here (the approach arrives with the cone's
    # velocity and acceleration); asserted after the first turn, as required
    one_turn = round(2.0 * math.pi / rate / DT)
    worst = 0.0
    for r in sweep[one_turn:]:
        th, _ = theta_phi_from_alpha_beta(*r.q_ref)
        worst = max(worst, abs(th - theta))
    assert worst < 1e-4
    worst_all = max(abs(theta_phi_from_alpha_beta(*r.q_ref)[0] - theta) for r in sweep)
    assert worst_all < 1e-4
    # turns: unwrapped azimuth travelled during the sweep, in the direction of the rate
    travelled, last = 0.0, theta_phi_from_alpha_beta(*sweep[0].q_ref)[1]
    for r in sweep[1:]:
        phi = theta_phi_from_alpha_beta(*r.q_ref)[1]
        travelled += math.remainder(phi - last, 2.0 * math.pi)
        last = phi
    assert travelled / (2.0 * math.pi) == pytest.approx(turns, abs=2 * rate * DT / math.tau)
    # at rest at the last point of the cone
    end = alpha_beta_from_theta_phi(theta, cone.phi_end_rad)
    assert refs[-2].q_ref == pytest.approx(end, abs=1e-8)  # ruckig's precision
    assert refs[-2].qd_ref == pytest.approx((0.0, 0.0), abs=1e-9)
    assert refs[-1].q_ref == end and refs[-1].qd_ref == (0.0, 0.0)  # then settled exactly
    assert_within_limits(refs, cfg, start)


def test_cone_sweep_backwards_with_fractional_turns(model: RigModel, cfg: ControllerConfig) -> None:
    theta = math.radians(10.0)
    gen = make(model, cfg, 0.05, -0.05)
    cone = ConeSweep(theta, -2.0, 0.25, phi_start_rad=math.pi / 2)
    assert gen.run_program([Target(0.0, 0.1, dwell_s=0.01), cone, Target(0.0, 0.0)]) is None
    refs = run_until_done(gen)
    sweep = [r for r in refs if r.segment is Segment.CONE_SWEEP]
    assert {r.program_index for r in sweep} == {1}
    phis = [theta_phi_from_alpha_beta(*r.q_ref)[1] for r in sweep]
    assert phis[0] == pytest.approx(math.pi / 2, abs=3 * 2.0 * DT)
    assert phis[-1] == pytest.approx(0.0, abs=3 * 2.0 * DT)
    assert all(b < a for a, b in itertools.pairwise(phis))  # clockwise
    assert refs[-1].q_ref == pytest.approx((0.0, 0.0), abs=1e-12)


def test_cone_too_fast_for_the_limits_is_refused(model: RigModel, cfg: ControllerConfig) -> None:
    # 15 deg at 1 Hz needs tan(theta) * phi_dot = 1.68 rad/s on beta
    gen = make(model, with_velocity(cfg, 1.5))
    refusal = gen.run_program([ConeSweep(math.radians(15.0), 2.0 * math.pi, 1.0)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_LIMITS
    assert refusal.axis is Axis.BETA and refusal.point_index == 0
    assert "velocity" in refusal.message and "beta" in refusal.message
    assert gen.segment is Segment.IDLE and gen.program == ()


# --- refusals ---------------------------------------------------------------------


def _twin_runs(model, cfg, program, interfere, before=150, after=600):
    """The same program in two generators; `interfere` acts on one of them midway."""
    a, b = make(model, cfg), make(model, cfg)
    assert a.run_program(program) is None and b.run_program(program) is None
    for _ in range(before):
        assert a.step() == b.step()
    result = interfere(a)
    assert a.segment is b.segment and a.program_index == b.program_index
    ra = [a.step() for _ in range(after)]
    rb = [b.step() for _ in range(after)]
    assert ra == rb
    return result


def test_target_outside_the_workspace_is_refused_and_the_motion_goes_on(
    model: RigModel, cfg: ControllerConfig
) -> None:
    refusal = _twin_runs(
        model, cfg, [Target(0.3, -0.2), Target(0.0, 0.1)], lambda g: g.set_target(0.0, 0.7)
    )
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert refusal.actuator == 1 and refusal.stroke_limit is StrokeLimit.MAX
    assert "actuator 1" in refusal.message and "stroke maximum" in refusal.message
    assert "0.7000" in refusal.message


def test_cone_too_wide_is_refused_and_the_sweep_goes_on(
    model: RigModel, cfg: ControllerConfig
) -> None:
    ongoing = [ConeSweep(math.radians(15.0), 1.0, 1.0)]
    wide = [Target(0.0, 0.0), ConeSweep(math.radians(45.0), 1.0, 1.0)]
    refusal = _twin_runs(model, cfg, ongoing, lambda g: g.run_program(wide), before=800)
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert refusal.item_index == 1 and refusal.point_index == 0
    assert refusal.actuator == 2 and refusal.stroke_limit is StrokeLimit.MIN
    assert "cone point 0 of 72" in refusal.message
    assert "actuator 2" in refusal.message and "stroke minimum" in refusal.message


def test_path_leaving_the_workspace_is_refused(model: RigModel, cfg: ControllerConfig) -> None:
    # both ends inside, but the workspace is not convex: the move crosses its edge
    start, end = (0.315, 0.433), (0.0, 0.402)
    assert in_workspace(model, *start, cfg.workspace_margin_m)
    assert in_workspace(model, *end, cfg.workspace_margin_m)
    gen = make(model, cfg, *start)
    refusal = gen.set_target(*end)
    assert refusal is not None and refusal.kind is RefusalKind.PATH_OUTSIDE_WORKSPACE
    assert refusal.actuator == 1 and "actuator 1" in refusal.message
    assert gen.segment is Segment.IDLE and gen.step().q_ref == start


@pytest.mark.parametrize(
    "call",
    [
        lambda g: g.set_target(math.nan, 0.0),
        lambda g: g.set_target(0.0, math.inf),
        lambda g: g.run_program([Target(0.1, 0.1), Target(0.0, 0.0, dwell_s=math.nan)]),
        lambda g: g.run_program([ConeSweep(math.nan, 1.0, 1.0)]),
        lambda g: g.run_program([ConeSweep(0.2, 1.0, -math.inf)]),
        lambda g: g.reset(math.nan, 0.0),
    ],
    ids=["alpha", "beta", "dwell", "theta", "turns", "reset"],
)
def test_nan_and_inf_are_refused(model: RigModel, cfg: ControllerConfig, call) -> None:
    _check_refused_without_change(model, cfg, call, RefusalKind.NOT_FINITE)


@pytest.mark.parametrize(
    ("call", "kind"),
    [
        (lambda g: g.run_program([]), RefusalKind.EMPTY_PROGRAM),
        (lambda g: g.run_program([Target(0.1, 0.0, dwell_s=-1.0)]), RefusalKind.INVALID_ITEM),
        (lambda g: g.run_program([ConeSweep(0.0, 1.0, 1.0)]), RefusalKind.INVALID_ITEM),
        (lambda g: g.run_program([ConeSweep(0.2, 0.0, 1.0)]), RefusalKind.INVALID_ITEM),
        (lambda g: g.run_program([ConeSweep(0.2, 1.0, 0.0)]), RefusalKind.INVALID_ITEM),
        (lambda g: g.run_program(["0.1, 0.2"]), RefusalKind.INVALID_ITEM),
        (lambda g: g.run_program(None), RefusalKind.INVALID_ITEM),
    ],
    ids=["empty", "negative-dwell", "theta-0", "rate-0", "turns-0", "str", "none"],
)
def test_invalid_programs_are_refused(model: RigModel, cfg: ControllerConfig, call, kind) -> None:
    _check_refused_without_change(model, cfg, call, kind)


def _check_refused_without_change(model, cfg, call, kind) -> None:
    a, b = make(model, cfg), make(model, cfg)
    for g in (a, b):
        assert g.set_target(0.2, 0.1) is None
        for _ in range(100):
            g.step()
    refusal = call(a)
    assert refusal is not None and refusal.kind is kind and refusal.message
    assert [a.step() for _ in range(300)] == [b.step() for _ in range(300)]


# --- stop and faults --------------------------------------------------------------


def test_stop_brakes_to_rest_within_limits(model: RigModel, cfg: ControllerConfig) -> None:
    cfg = with_velocity(cfg, 1.5)  # low enough to be cruising after 150 cycles
    vmax, amax, jmax = limits_of(cfg)
    gen = make(model, cfg)
    gen.set_target(0.3, -0.2)
    for _ in range(150):
        start = gen.step()
    assert abs(start.qd_ref[0]) == pytest.approx(vmax[0])  # cruising
    gen.stop()
    assert gen.segment is Segment.STOP and not gen.done and gen.active_item is None
    refs = run_until_done(gen)
    assert refs[-1].segment is Segment.STOP and gen.segment is Segment.STOPPED
    assert refs[-1].qd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    assert refs[-1].qdd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    # the shortest jerk-limited stop from full speed and zero acceleration
    shortest = vmax[0] / amax[0] + amax[0] / jmax[0]
    assert len(refs) * DT == pytest.approx(shortest, abs=DT + 1e-9)
    assert_within_limits(refs, cfg, start)
    held = [gen.step() for _ in range(20)]
    assert all(r.segment is Segment.STOPPED and r.q_ref == refs[-1].q_ref for r in held)
    # and a new target runs from there
    assert gen.set_target(0.0, 0.0) is None
    assert run_until_done(gen)[-1].q_ref == pytest.approx((0.0, 0.0), abs=1e-12)


def test_stop_during_a_cone_sweep(model: RigModel, cfg: ControllerConfig) -> None:
    cfg = with_velocity(cfg, 3.0)
    gen = make(model, cfg)
    gen.run_program([ConeSweep(math.radians(15.0), 2.0 * math.pi, 3.0)])
    while gen.segment is not Segment.CONE_SWEEP:
        gen.step()
    for _ in range(333):
        start = gen.step()
    gen.stop()
    refs = run_until_done(gen)
    assert refs[-1].qd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    assert len(refs) < 200
    assert_within_limits(refs, cfg, start)


def test_invalid_limits_are_rejected_at_construction(
    model: RigModel, cfg: ControllerConfig
) -> None:
    bad = dataclasses.replace(
        cfg, limits=dataclasses.replace(cfg.limits, jerk_rad_s3=(math.nan, 1000.0))
    )
    with pytest.raises(ValueError, match="jerk_rad_s3"):
        TrajectoryGenerator(model, bad, DT)
    with pytest.raises(ValueError, match="period_s"):
        TrajectoryGenerator(model, cfg, 0.0)


def test_a_ruckig_error_becomes_a_fault_without_raising(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    gen.set_target(0.3, -0.2)
    for _ in range(100):
        good = gen.step()
    # inject invalid limits into the live ruckig input (fault injection, private)
    gen._input.max_jerk = [-1.0, 1000.0]
    faulted = gen.step()
    assert (
        faulted.fault is TrajectoryFault.INVALID_INPUT
        and gen.fault is TrajectoryFault.INVALID_INPUT
    )
    assert "jerk" in gen.fault_message
    assert faulted.q_ref == good.q_ref and faulted.qd_ref == good.qd_ref
    assert faulted.qdd_ref == good.qdd_ref and faulted.jerk_ref == (0.0, 0.0)
    assert not faulted.done and faulted.t_s == pytest.approx(good.t_s + DT)
    for _ in range(10):  # latched: the last good state, every cycle
        again = gen.step()
        assert again.fault is TrajectoryFault.INVALID_INPUT and again.q_ref == good.q_ref
    # a new target is checked with the configured limits (a separate ruckig input):
    # accepted, but the broken live input faults again at the next step, without raising
    assert gen.set_target(0.0, 0.0) is None and gen.fault is TrajectoryFault.NONE
    assert gen.step().fault is TrajectoryFault.INVALID_INPUT
    gen.stop()
    assert gen.step().fault is TrajectoryFault.INVALID_INPUT
    assert gen.reference.q_ref == good.q_ref
    # repaired, stop() brakes from the last good state
    gen._input.max_jerk = list(cfg.limits.jerk_rad_s3)
    gen.stop()
    refs = run_until_done(gen)
    assert refs[-1].qd_ref == pytest.approx((0.0, 0.0), abs=1e-12)
    assert_within_limits(refs, cfg, good)


def test_reset_starts_at_rest_at_the_measured_state(model: RigModel, cfg: ControllerConfig) -> None:
    gen = make(model, cfg)
    gen.set_target(0.3, -0.2)
    for _ in range(100):
        gen.step()
    # outside the margin is accepted as a measurement; the way back is a checked target
    assert gen.reset(0.0, 0.415) is None
    ref = gen.step()
    assert ref.q_ref == (0.0, 0.415) and ref.qd_ref == (0.0, 0.0) and ref.jerk_ref == (0.0, 0.0)
    assert ref.segment is Segment.IDLE and ref.done and ref.t_s == pytest.approx(DT)
    assert gen.set_target(0.0, 0.2) is None
    assert run_until_done(gen)[-1].q_ref == pytest.approx((0.0, 0.2), abs=1e-12)


# --- force feasibility (issue 12, point 4) --------------------------------------------


@pytest.fixture(scope="module")
def hydraulics(config: RigConfig):
    from rig.hydraulics import hydraulic_params

    return hydraulic_params(config)


def make_hydraulic(model, cfg, hydraulics, alpha=0.0, beta=0.0) -> TrajectoryGenerator:
    gen = TrajectoryGenerator(model, cfg, DT, hydraulics)
    assert gen.reset(alpha, beta) is None
    return gen


def test_actuator_forces_are_the_inverse_dynamics(model: RigModel) -> None:
    """The vectorized forces along a path are rig.dynamics.inverse_dynamics, sample by
    sample (seeded states across the workspace, with rates and accelerations)."""
    import numpy as np

    from controller.trajectory import actuator_forces
    from rig.dynamics import inverse_dynamics
    from rig.kinematics import actuator_lengths

    rng = np.random.default_rng(12)
    states = rng.uniform([-0.3, -0.3, -3, -3, -40, -40], [0.3, 0.3, 3, 3, 40, 40], (50, 6))
    d1, d2, f1, f2 = actuator_forces(model, *states.T)
    for k, s in enumerate(states):
        ref = inverse_dynamics(model, *s)
        assert f1[k] == pytest.approx(ref.force_1_n, rel=1e-9, abs=1e-9)
        assert f2[k] == pytest.approx(ref.force_2_n, rel=1e-9, abs=1e-9)
        assert (d1[k], d2[k]) == pytest.approx(actuator_lengths(model, s[0], s[1]), abs=1e-12)


def test_force_capacity_is_area_times_pressure_drop_less_friction(hydraulics) -> None:
    from controller.trajectory import ForceCapacity

    cap = ForceCapacity.of(hydraulics, 0.8)
    supply = 6.0e6
    available = hydraulics.piston_area_m2 * (supply - hydraulics.tank_pressure_pa)
    available -= hydraulics.coulomb_friction_n
    assert cap.available_n(supply) == pytest.approx(available)
    assert cap.allowed_n(supply) == pytest.approx(0.8 * available)
    assert cap.allowed_n(cap.supply_for(300.0)) == pytest.approx(300.0)
    assert cap.available_n(hydraulics.tank_pressure_pa) == 0.0  # never negative
    with pytest.raises(ValueError, match=r"max_force_share = 1\.5: expected a number in \(0, 1\]"):
        ForceCapacity.of(hydraulics, 1.5)


def test_a_program_beyond_the_force_share_at_the_supply_is_refused(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """The demo's moves need ~100 N (17.7 bar with the 0.8 share): accepted at the rated
    70 bar; at a measured 17 bar the same program is refused (at item 1), naming the item, the time
    and the place along its path, the actuator and both forces, and nothing changes."""
    program = [Target(0.1, 0.0, 0.2), Target(0.3, 0.3, 0.2), Target(0.0, 0.0)]
    gen = make_hydraulic(model, cfg, hydraulics)
    planned = gen.plan_program(program, gen.current_state())
    assert len(planned.needs) == 3
    worst = max(planned.needs, key=lambda n: n.supply_pa)
    assert planned.needs[0] is worst and worst.item_index in (1, 2)  # the rest of it
    assert planned.needs[2].item_index == 2  # the last item's own
    assert 1.7e6 < worst.supply_pa < 7.0e6
    gen.set_supply(1.7e6)
    refusal = gen.run_program(program)
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE
    print(refusal)
    assert refusal.item_index == 1 and refusal.actuator in (1, 2)
    assert refusal.force_n > refusal.limit_n
    assert refusal.limit_n == pytest.approx(gen.capacity.allowed_n(1.7e6))
    assert 0.0 < refusal.time_s < 0.5
    text = str(refusal)
    assert text.startswith("program item 1 (target): actuator ")
    assert f"needs {refusal.force_n:.1f} N at t = {refusal.time_s:.3f} s in the move" in text
    assert f"= {refusal.limit_n:.1f} N at the measured supply 17.0 bar" in text
    assert gen.segment is Segment.IDLE and gen.program == ()  # nothing changed
    gen.set_supply(7.0e6)
    assert gen.run_program(program) is None


def test_a_fast_cone_is_refused_for_force_before_its_limits_allow(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """A cone within the velocity/acceleration/jerk limits but at 19 bar measured: its
    refusal says the point is on the cone or its approach, with alpha and beta."""
    gen = make_hydraulic(model, with_velocity(cfg, 3.0), hydraulics)
    gen.set_supply(1.9e6)
    refusal = gen.run_program([ConeSweep(math.radians(20.0), 2.0 * math.pi, 2.0)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE
    assert "program item 0 (cone_sweep)" in str(refusal) and " deg, beta " in str(refusal)


def test_without_hydraulics_no_force_is_checked(model: RigModel, cfg: ControllerConfig) -> None:
    gen = make(model, cfg)
    gen.set_supply(1.0e5)
    assert gen.run_program([Target(0.3, 0.3)]) is None and gen.needs == ()


def test_a_supply_drop_during_a_program_is_a_force_fault(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """The rest of the program from each item on is held against the measured supply
    every step: above its need it runs on; below, FORCE_INFEASIBLE, latched, naming the
    item whose path needs it; a NaN supply faults too. stop() clears it."""
    program = [Target(0.3, 0.3, 0.05), Target(0.28, 0.3, 0.05), Target(0.27, 0.3)]
    gen = make_hydraulic(model, cfg, hydraulics)
    assert gen.run_program(program) is None
    needs = gen.needs
    assert needs[1].supply_pa < needs[0].supply_pa  # the big move is behind item 1
    while gen.program_index == 0:
        assert gen.step().fault is TrajectoryFault.NONE
    gen.set_supply(0.5 * (needs[0].supply_pa + needs[1].supply_pa))  # enough for the rest
    for _ in range(10):
        assert gen.step().fault is TrajectoryFault.NONE
    gen.set_supply(needs[1].supply_pa * 0.99)
    ref = gen.step()
    assert (
        ref.fault is TrajectoryFault.FORCE_INFEASIBLE
        and gen.fault is TrajectoryFault.FORCE_INFEASIBLE
    )
    message = gen.fault_message
    print(message)
    assert message.startswith(f"{needs[1].label}")
    assert "the supply fell below what the rest of the program needs: actuator" in message
    assert gen.step().fault is TrajectoryFault.FORCE_INFEASIBLE  # latched
    gen.stop()
    assert gen.fault is TrajectoryFault.NONE and gen.needs == ()
    gen2 = make_hydraulic(model, cfg, hydraulics)
    assert gen2.run_program(program) is None
    gen2.set_supply(math.nan)
    assert gen2.step().fault is TrajectoryFault.FORCE_INFEASIBLE


def test_check_program_off_the_loop_hands_back_the_needs(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """plan_program from an explicit state returns a CheckedProgram: a Sequence of the
    items (what carries a program carries it) whose needs start_checked installs; a
    snapshot carries needs, supply and a shaped stop's scale to a restored copy."""
    from controller.trajectory import CheckedProgram, ForceNeed

    gen = make_hydraulic(model, cfg, hydraulics)
    program = (Target(0.2, 0.1), Target(0.0, 0.0))
    planned = gen.plan_program(program, gen.current_state(), 6.0e6)
    assert isinstance(planned, CheckedProgram) and tuple(planned) == program
    assert [ForceNeed(*n.row()) for n in planned.needs] == list(planned.needs)
    assert gen.check_program(program, gen.current_state(), 1.0e5) is not None
    gen.set_supply(6.5e6)
    gen.start_checked(planned)
    assert gen.needs == planned.needs
    copy = make_hydraulic(model, cfg, hydraulics)
    copy.restore(gen.snapshot())
    assert copy.needs == planned.needs and copy.supply_pa == 6.5e6


# --- the stop's braking path (issue 12, point 5) ----------------------------------------


def _deepest_mm(model: RigModel, refs: list[Reference], margin_m: float) -> float:
    """How far (mm) the references went beyond the stroke limits less the margin."""
    from rig.kinematics import actuator_lengths

    depth = 0.0
    for r in refs:
        for d in actuator_lengths(model, *r.q_ref):
            depth = max(depth, model.stroke_min_m + margin_m - d, d - model.stroke_max_m + margin_m)
    return depth * 1e3


def test_a_stop_that_would_leave_the_workspace_is_shaped_to_stay_inside(
    model: RigModel, cfg: ControllerConfig, hydraulics, monkeypatch
) -> None:
    """From alpha 0.33 rad (actuator 2 at 205.7 mm, 2.7 mm inside the 5 mm margin) at
    1.2 rad/s outward, the configured stop runs ~0.033 rad on: past the margin. Shaped,
    it brakes harder (acceleration x s, jerk x s^2, the smallest s that fits, s > 1)
    within the scaled limits and stays inside; the next program runs at the configured
    limits again."""
    import controller.trajectory as trajectory

    start, rate = (0.33, 0.0), (1.2, 0.0)
    margin = cfg.workspace_margin_m
    scales = trajectory.STOP_SCALES

    def stop_refs(scales) -> tuple[list[Reference], float]:
        monkeypatch.setattr(trajectory.stopping, "STOP_SCALES", scales)
        gen = make_hydraulic(model, cfg, hydraulics)
        gen.stop(start, rate)
        scale = gen.limits_scale
        return run_until_done(gen), scale

    plain, plain_scale = stop_refs((1.0,))
    assert plain_scale == 1.0 and _deepest_mm(model, plain, margin) > 0.5
    shaped, scale = stop_refs(scales)
    assert 1.0 < scale <= scales[-1]
    assert _deepest_mm(model, shaped, margin) == 0.0
    assert shaped[-1].segment is Segment.STOP and shaped[-1].qd_ref == (0.0, 0.0)
    scaled = dataclasses.replace(
        cfg,
        limits=dataclasses.replace(
            cfg.limits,
            acceleration_rad_s2=tuple(scale * a for a in cfg.limits.acceleration_rad_s2),
            jerk_rad_s3=tuple(scale * scale * j for j in cfg.limits.jerk_rad_s3),
        ),
    )
    assert_within_limits(shaped[1:], scaled, shaped[0])
    gen = make_hydraulic(model, cfg, hydraulics)
    gen.stop(start, rate)
    run_until_done(gen)
    assert gen.run_program([Target(0.0, 0.0)]) is None and gen.limits_scale == 1.0


def test_a_stop_inside_the_workspace_is_not_shaped(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    gen = make_hydraulic(model, cfg, hydraulics)
    gen.stop((0.0, 0.0), (1.5, -1.0))
    assert gen.limits_scale == 1.0


def test_a_shaped_stop_brakes_no_harder_than_the_supply_allows(
    model: RigModel, cfg: ControllerConfig, hydraulics
) -> None:
    """At a supply that makes even the configured stop's forces exceed the share, no
    harder stop is taken: the stop stays the configured one (the actuators could not
    brake harder), even though it leaves the margin."""
    gen = make_hydraulic(model, cfg, hydraulics)
    gen.set_supply(1.2e6)
    gen.stop((0.33, 0.0), (1.2, 0.0))
    assert gen.limits_scale == 1.0
