"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the loop's own limits:
following error, stroke and angle limits, a heavy load, missed deadlines.

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import math
import re

import pytest

from controller.safety import FaultKind, Mode, Reaction, SafetyConfig, following_error_limit
from controller.trajectory import ConeSweep, Target
from plant_sim.scenario import load_scenario
from rig.cli.bench_robustness import previous_law
from rig.config import RigConfig
from rig.shipped import SCENARIOS
from tests.fault_bench import (
    ARM_AT_S,
    FAULT_AT_S,
    NULL,
    PERIOD_S,
    Bench,
    Cycle,
    all_active,
    all_null,
    assert_stop_within_limits,
    first,
    hold_program,
    latched,
    scenario,
    since,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- following error, limits, timing --------------------------------------------------


def following_violation(config: RigConfig, cycle: Cycle, factor: float = 1.0) -> bool:
    """Whether the cycle's record breaks the (velocity-scaled) following error limit."""
    s = config.safety
    vmax = config.controller.limits.velocity_rad_s
    r = cycle.rec
    return any(
        abs(r.q_ref[i] - r.q_est[i])
        > factor
        * following_error_limit(
            s.min_following_error_rad, s.max_following_error_rad, r.qd_ref[i], vmax[i]
        )
        for i in (0, 1)
    )


def test_following_error_holds_a_stop(config, bench_factory):
    """weak_valves.toml (the valves pass 60 % of the modelled flow), a 20 deg step on
    alpha: the platform falls behind until FOLLOWING_ERROR latches with HOLD_STOP in the
    very first cycle whose record breaks the velocity-scaled limit (0.284 s). The stop
    starts from the measured state, decelerates within the limits and reaches rest
    (45 ms here) without escalating; then the spools are null. Under the law before the
    robust one: the robust law learns the weak valves' gain and follows (no fault)."""
    config = previous_law(config)
    bench = bench_factory(
        load_scenario(SCENARIOS / "weak_valves.toml", config.plant.mismatch), rig_config=config
    )
    bench.start([Target(math.radians(20.0), 0.0, 0.3)])
    bench.run_to(0.4)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR]
    assert faults[0].reaction is Reaction.HOLD_STOP
    assert faults[0].cause.startswith("alpha following error")
    first_fault = latched(bench.cycles)
    running = [c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t]
    assert not any(following_violation(config, c) for c in running)
    assert following_violation(config, first_fault)
    assert first_fault.t == pytest.approx(0.284, abs=1e-9)
    stop = [c for c in bench.cycles if c.t > first_fault.t and c.rec.segment in ("stop", "stopped")]
    est, qd = first_fault.rec.q_est, first_fault.rec.qd_est
    assert abs(stop[0].rec.q_ref[0] - est[0]) <= abs(qd[0]) * PERIOD_S + 1e-4
    assert_stop_within_limits(config, stop)
    end = first(stop, lambda c: c.rec.spool == NULL)
    assert end.t - first_fault.t < config.safety.hold_stop_timeout_s
    assert all_active([c for c in stop if c.t < end.t])
    assert all_null(since(bench.cycles, end.t))
    assert all(c.rec.mode is Mode.FAULT for c in since(bench.cycles, first_fault.t))


def test_a_following_error_that_grows_during_its_stop_escalates(config, bench_factory):
    """Oil 20 times softer than modelled (bulk_modulus_factor 0.05), a 15 deg cone: the
    actuators lag, FOLLOWING_ERROR latches with HOLD_STOP, and the error keeps growing
    during the stop: STOP_FAILED latches with NULL_SPOOLS in the first stop cycle whose
    error exceeds following_error_escalation_factor (2) times the limit; the spools are
    null from that cycle. Under the law before the robust one (whose slower feedback on
    this plant, 8x softer than its envelope, loses the estimate first)."""
    config = previous_law(config)
    bench = bench_factory(
        scenario(config, "[mismatch]\nbulk_modulus_factor = 0.05\n"), rig_config=config
    )
    bench.start([ConeSweep(math.radians(15.0), 2.0 * math.pi, 2.0)])
    bench.run_to(0.3)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR, FaultKind.STOP_FAILED]
    assert [f.reaction for f in faults] == [Reaction.HOLD_STOP, Reaction.NULL_SPOOLS]
    assert faults[1].cause.startswith("during the HOLD_STOP, beta following error")
    fe_at, failed_at = faults[0].t_s, faults[1].t_s
    stop = [c for c in bench.cycles if fe_at < c.t < failed_at]
    assert stop and all(c.rec.segment == "stop" for c in stop) and all_active(stop)
    assert not any(following_violation(config, c, factor=2.0) for c in stop)
    escalated = first(bench.cycles, lambda c: c.t == failed_at)
    assert following_violation(config, escalated, factor=2.0)
    assert all_null(since(bench.cycles, failed_at))


def test_stroke_limit_nulls_the_spools(config, bench_factory):
    """No fault kind of the simulator pushes the platform past the strokes while the
    trajectory keeps 5 mm inside them (`workspace_margin_m`; a plant far heavier than
    modelled does, below). Here the safety layer's margin is 8 mm instead of 2, so a
    target the trajectory accepts (alpha 0.34 rad: actuator 2 at
    204.4 mm, 6.4 mm inside) lies beyond it. STROKE_LIMIT latches with NULL_SPOOLS in the
    first cycle whose estimated stroke is below 198 + 8 mm; the platform stops within the
    oil's compliance, far from the true end stop. reset() is refused while it still
    moves; at rest it is accepted, and arming there is a recovery: the limit follows the
    platform back in, and a target inside takes it there."""
    safety = SafetyConfig.from_rig(config, stroke_margin_m=8e-3)
    bench = bench_factory(safety=safety)
    bench.start([Target(0.34, 0.0, 1.0)])
    bench.run_to(0.35)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.STROKE_LIMIT]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause.startswith("actuator 2 length 205.")
    low = config.actuators.stroke_min_m + 8e-3
    first_fault = latched(bench.cycles)
    assert first_fault is first(bench.cycles, lambda c: c.rec.d_m[1] < low)
    assert all_null(since(bench.cycles, first_fault.t))
    assert min(bench.strokes(c.truth)[1] for c in bench.cycles) > low - 1e-3
    refusal = bench.controller.reset()
    assert refusal is not None and refusal.startswith("cause persists: STROKE_LIMIT: still moving")
    bench.run_to(0.9)  # at rest where the null spools locked it, beyond the 8 mm margin
    assert bench.cycles[-1].rec.d_m[1] < low
    assert bench.controller.reset() is None
    assert bench.controller.arm() is None and bench.controller.safety.recovering
    assert bench.controller.set_target(0.0, 0.0) is None
    bench.run_to(1.6)
    assert bench.controller.mode is Mode.ARMED and bench.controller.faults == ()
    assert not bench.controller.safety.recovering
    assert max(abs(x) for x in bench.cycles[-1].truth) < 0.5e-3


def test_angle_limit_nulls_the_spools(config, bench_factory):
    """As for the strokes: max_angle_rad is set to 0.1 rad (the workspace ends near 0.48)
    and the target is 0.12 rad. ANGLE_LIMIT latches with NULL_SPOOLS in the first cycle
    whose estimated |alpha| exceeds 0.1 rad; moving at ~1.2 rad/s, the platform stops
    within 10 mrad of it (6.4 here)."""
    bench = bench_factory(safety=SafetyConfig.from_rig(config, max_angle_rad=(0.1, 0.1)))
    bench.start([Target(0.12, 0.0, 1.0)])
    bench.run_to(0.25)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ANGLE_LIMIT]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert re.match(r"alpha 5\.7[4-9] deg beyond the limit ±5\.73 deg", faults[0].cause)
    first_fault = latched(bench.cycles)
    assert first_fault is first(bench.cycles, lambda c: abs(c.rec.q_est[0]) > 0.1)
    assert all_null(since(bench.cycles, first_fault.t))
    assert max(c.truth[0] for c in bench.cycles) < 0.1 + 10e-3


def test_a_heavy_load_stopped_by_the_stroke_limit(config):
    """A plant 10 times heavier than modelled (load mass and inertias), a 20 deg step on
    alpha, under the law before the robust one (which faults SATURATION first on this
    plant, far outside its envelope): FOLLOWING_ERROR latches with HOLD_STOP while the
    platform runs ahead at ~2 rad/s; no stop from that state stays inside (the shaped
    stop brakes harder and still ends past it: tests/test_feasibility.py), so
    STROKE_LIMIT latches during the stop, escalating to NULL_SPOOLS in that cycle."""
    cfg = previous_law(config)
    bench = Bench(
        cfg, scenario(cfg, "[mismatch]\nload_mass_factor = 10.0\ninertia_factor = 10.0\n")
    )
    bench.start([Target(math.radians(20.0), 0.0, 0.3)])
    bench.run_to(0.3)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR, FaultKind.STROKE_LIMIT]
    assert [f.reaction for f in faults] == [Reaction.HOLD_STOP, Reaction.NULL_SPOOLS]
    low = config.actuators.stroke_min_m + config.safety.stroke_margin_m
    escalated = first(bench.cycles, lambda c: c.t == faults[1].t_s)
    assert escalated is first(bench.cycles, lambda c: c.rec.d_m[1] < low)
    assert all(c.rec.segment == "stop" for c in bench.cycles if faults[0].t_s < c.t < faults[1].t_s)
    assert all_null(since(bench.cycles, faults[1].t_s))
    bench.close()


def test_a_stalled_loop_faults_on_missed_deadlines(config, bench_factory):
    """The loop stalls for 25 periods while holding (the plant runs on with the last
    commands; the late cycle is at 0.325 s, 25 deadlines after 0.299 s). In that cycle
    DEADLINE_MISSES (25 >= 20 in a row) latches, and so does VALVE_FAILSAFE: the valve
    nodes, without a command for 20 ms, went to fail-safe and their heartbeats, read in
    the same cycle, say so; and ESTIMATE_INVALID: the estimate, carried over the 25
    skipped periods, has gone 25 ms without a sample (limit 20). NULL_SPOOLS in that
    cycle."""
    bench = bench_factory()
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S)
    stalled_to = FAULT_AT_S + 0.025
    bench.lockstep.plant.step_to(stalled_to)
    bench.lockstep.k = round(stalled_to / PERIOD_S)
    late = bench.step()
    bench.run_to(stalled_to + 0.02)
    assert late.t == pytest.approx(stalled_to, abs=1e-9)
    faults = bench.controller.fault_history
    assert {f.kind for f in faults} == {
        FaultKind.DEADLINE_MISSES,
        FaultKind.VALVE_FAILSAFE,
        FaultKind.ESTIMATE_INVALID,
    }
    assert all(f.t_s == late.t and f.reaction is Reaction.NULL_SPOOLS for f in faults)
    by_kind = {f.kind: f.cause for f in faults}
    assert by_kind[FaultKind.DEADLINE_MISSES] == "25 consecutive missed deadlines (limit 20)"
    assert "FAILSAFE" in by_kind[FaultKind.VALVE_FAILSAFE]
    assert late.rec.mode is Mode.FAULT and all_null([c for c in bench.cycles if c.t >= late.t])
