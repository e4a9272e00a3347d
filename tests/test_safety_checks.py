"""The safety layer (controller/safety/) driven with synthetic inputs on simulated time
(the bench: tests/safety_bench.py): one test per check (its cycle, kind, cause text and reaction), and a HOLD_STOP's convergence and escalation.

Each test breaks one thing and checks the cycle, kind, cause text and reaction of the
fault it raises, or the refusal and its reason."""

from __future__ import annotations

import math

import pytest

from controller.safety import (
    REACTION,
    FaultKind,
    Mode,
    Reaction,
    following_error_limit,
)
from rig.protocol import HpuState, ValveState
from tests.safety_bench import (
    E2E_FAULT,
    LIMITS,
    PERIOD_S,
    TIMEOUT_CYCLES,
    TIMEOUT_MS,
    Bench,
    armed,
    following_error_stop,
    only,
)

# --- one test per check -------------------------------------------------------------


def test_sensor_timeout_after_the_timeout_a_shorter_dropout_ridden_through():
    """A dropout one frame shorter than [safety] transducer_timeout_s rides through; a
    longer one faults in the first cycle whose sample is older than the timeout."""
    b = armed()
    lost = TIMEOUT_CYCLES - 1
    assert not any(d.new_faults for d in b.run(lost, alpha_sample=False))
    b.run(10)
    last = b.k - 1  # the last beta sample
    k, d = b.run_until_fault(TIMEOUT_CYCLES + 10, beta_sample=False)
    assert k == last + TIMEOUT_CYCLES + 1  # older than the timeout; at it still fresh
    f = only(d)
    assert f.kind is FaultKind.SENSOR_TIMEOUT and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == (
        f"TRANSDUCER_BETA: no valid frame for {TIMEOUT_MS + 1:.1f} ms (timeout {TIMEOUT_MS:.1f} ms)"
    )
    assert f.t_s == pytest.approx(k * PERIOD_S)
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and d.mode is Mode.FAULT


def test_valve_heartbeat_lost():
    b = armed()
    b.run(20)
    last = max(k for k in range(b.k) if k % 10 == 5)
    k, d = b.run_until_fault(100, valve_2=None)
    assert k == last + 51
    f = only(d)
    assert f.kind is FaultKind.VALVE_HEARTBEAT_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "VALVE_STATUS_2: no valid frame for 51.0 ms (timeout 50.0 ms)"
    assert not d.motion_allowed


def test_chamber_pressures_are_not_watched_when_the_law_does_not_use_them():
    b = armed()
    assert not any(d.new_faults for d in b.run(100))  # pressure_samples None
    assert not any(d.new_faults for d in b.run(100, pressure_samples=(True, True)))
    # the law stops using them: not watched from this cycle on
    assert not any(d.new_faults for d in b.run(100, pressure_samples=None))


def test_pressure_timeout_after_15_ms_and_a_stop():
    b = armed()
    b.run(10, pressure_samples=(True, True))
    last = b.k - 1
    assert not any(d.new_faults for d in b.run(5, pressure_samples=(False, True)))
    b.run(1, pressure_samples=(True, True))
    last = b.k - 1
    k, d = b.run_until_fault(30, pressure_samples=(True, False))
    assert k == last + 16  # 16 ms > 15 ms
    f = only(d)
    assert f.kind is FaultKind.PRESSURE_TIMEOUT and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed


def test_pressure_timeout_reset_waits_for_the_pressures_or_a_law_without_them():
    b = armed()
    b.run(10, pressure_samples=(True, True))
    b.run_until_fault(30, pressure_samples=(False, False))
    d = b.step(pressure_samples=(False, False))  # at rest: the stop is over
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping
    assert b.sup.reset(b.t) == (
        "cause persists: PRESSURE_TIMEOUT: VALVE_PRESSURE_1: no valid frame for 18.0 ms"
        " (timeout 15.0 ms); VALVE_PRESSURE_2: no valid frame for 18.0 ms (timeout 15.0 ms)"
    )
    b.step(pressure_samples=(True, True))
    assert b.sup.reset(b.t) is None and b.sup.mode is Mode.IDLE
    # again, and this time the law gives the pressures up (None): nothing to wait for
    assert b.sup.arm(b.t) is None
    b.run(10, pressure_samples=(True, True))
    b.run_until_fault(30, pressure_samples=(True, False))
    b.step(pressure_samples=None)
    assert b.sup.reset(b.t) is None


def test_arm_refused_while_a_pressure_stream_is_stale():
    b = Bench()
    b.run(150, pressure_samples=(False, False))
    assert b.sup.arm(b.t) == "VALVE_PRESSURE_1: never received; VALVE_PRESSURE_2: never received"
    b.run(5, pressure_samples=(True, True))
    b.run(15, pressure_samples=(True, False))
    assert b.sup.arm(b.t) == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    b.step(pressure_samples=(True, True))
    assert b.sup.arm(b.t) is None
    # a law that does not use them arms without them
    b = Bench()
    b.run(150, pressure_samples=None)
    assert b.sup.arm(b.t) is None


@pytest.mark.parametrize("state", [ValveState.FAILSAFE, ValveState.FAULT, ValveState.BOOT])
def test_valve_failsafe_in_the_same_cycle(state):
    b = armed()
    b.run(10 + (5 - b.k) % 10)
    assert b.k % 10 == 5
    d = b.step(valve_2=state)
    f = only(d)
    assert f.kind is FaultKind.VALVE_FAILSAFE and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == f"VALVE_STATUS_2 reports {state.name}"
    assert not d.motion_allowed


def test_hpu_heartbeat_lost():
    b = armed()
    b.run(20)
    last = max(k for k in range(b.k) if k % 10 == 0)
    k, d = b.run_until_fault(100, hpu_state=None)
    assert k == last + 51
    f = only(d)
    assert f.kind is FaultKind.HPU_HEARTBEAT_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "HPU_STATUS: no valid frame for 51.0 ms (timeout 50.0 ms)"


def test_supply_lost_on_a_pressure_ramp():
    """70 bar to 2 bar over 0.2 s (the supply_loss scenario): the first HPU frame below
    40 bar faults."""
    b = armed()
    b.noise = False
    b.run(10)
    k0 = b.k
    for _ in range(300):
        b.supply_pa = max(2e5, 7.0e6 - (b.k - k0) * PERIOD_S * (6.8e6 / 0.2))
        k = b.k
        d = b.step()
        if d.new_faults:
            break
    f = only(d)
    assert f.kind is FaultKind.SUPPLY_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert k % 10 == 0  # an HPU frame's cycle
    p_bar = b.supply_pa / 1e5
    assert p_bar < 40.0 < p_bar + 10 * PERIOD_S * 6.8e6 / 0.2 / 1e5  # the first below 40
    assert f.cause == f"supply pressure {p_bar:.1f} bar below the minimum 40.0 bar"


def test_supply_lost_when_the_hpu_stops():
    b = armed()
    b.run(10)
    d = b.step(hpu_state=HpuState.FAULT, supply_pressure_pa=6.9e6)
    f = only(d)
    assert f.kind is FaultKind.SUPPLY_LOST
    assert f.cause == "HPU reports FAULT (supply 69.0 bar)"


def test_e2e_errors_counted_over_a_sliding_window():
    """Up to [safety] e2e_error_limit errors within e2e_window_s are counted, not a
    fault, however fast they come; the next one within the window faults in its cycle."""
    limit, window_ms = LIMITS.e2e_error_limit, LIMITS.e2e_window_s * 1e3
    assert window_ms / 20 <= limit  # one every 20 ms (below) stays within the limit
    b = armed()
    # the limit's count, one a cycle (as the bad_crc scenario): counted, no fault
    assert not any(d.new_faults for d in b.run(limit, e2e_errors=1))
    b.run(100)
    # one every 20 ms for a second: never more than window / 20 ms within the window
    for i in range(1000):
        assert not b.step(e2e_errors=1 if i % 20 == 0 else 0).new_faults
    b.run(100)
    pairs, single = divmod(limit, 2)  # the limit's count in half as many cycles
    assert not any(d.new_faults for d in b.run(pairs, e2e_errors=2))
    assert not any(d.new_faults for d in b.run(single, e2e_errors=1))
    k0 = b.k
    k, d = b.run_until_fault(3, e2e_errors=1)
    assert k == k0  # the one beyond the limit faults in its own cycle
    f = only(d)
    assert f.kind is FaultKind.E2E_ERRORS and f.reaction is Reaction.HOLD_STOP
    span_ms = (pairs + single) * PERIOD_S * 1e3  # from the first of them to this cycle
    assert f.cause == (
        f"{limit + 1} E2E errors (bad CRC, length or range, repeated counters) within"
        f" {span_ms:.1f} ms (limit {limit} in {window_ms:.0f} ms)"
    )
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed


def test_following_error_limit_is_velocity_scaled_as_linuxcnc():
    assert following_error_limit(0.01, 0.06, 0.0, 3.0) == 0.01  # MIN_FERROR at rest
    assert following_error_limit(0.01, 0.06, 0.3, 3.0) == 0.01  # the floor holds
    assert following_error_limit(0.01, 0.06, -1.5, 3.0) == pytest.approx(0.03)
    assert following_error_limit(0.01, 0.06, 3.0, 3.0) == pytest.approx(0.06)  # FERROR


def test_following_error_small_at_rest():
    b = armed(running=False)
    b.noise = False
    q = b.pose
    assert not b.step(q_est=(q[0] + 0.0099, q[1])).new_faults
    d = b.step(q_est=(q[0] + 0.011, q[1]))
    f = only(d)
    assert f.kind is FaultKind.FOLLOWING_ERROR and f.reaction is Reaction.HOLD_STOP
    assert f.cause == (
        "alpha following error 11.00 mrad exceeds the limit 10.00 mrad at reference speed"
        " 0.000 rad/s"
    )


def test_following_error_larger_allowed_at_speed():
    b = armed()
    b.noise = False
    b.motion = lambda t: ((0.0, 0.1), (0.0, -1.5))  # beta at 1.5 rad/s: limit 30 mrad
    assert not any(d.new_faults for d in b.run(10, q_est=(0.0, 0.1 + 0.025)))
    d = b.step(q_est=(0.0, 0.1 - 0.031))
    f = only(d)
    assert f.kind is FaultKind.FOLLOWING_ERROR
    assert f.cause == (
        "beta following error 31.00 mrad exceeds the limit 30.00 mrad at reference speed"
        " 1.500 rad/s"
    )


def test_stroke_limit():
    b = armed()
    assert not b.step(d_m=(0.25, 0.2959)).new_faults
    d = b.step(d_m=(0.25, 0.2965))
    f = only(d)
    assert f.kind is FaultKind.STROKE_LIMIT and f.reaction is Reaction.NULL_SPOOLS
    assert (
        f.cause == "actuator 2 length 296.50 mm above the stroke maximum 298.0 mm - margin 2.0 mm"
    )
    b2 = armed()
    f = only(b2.step(d_m=(0.1995, 0.25)))
    assert (
        f.cause == "actuator 1 length 199.50 mm below the stroke minimum 198.0 mm + margin 2.0 mm"
    )


def test_angle_limit():
    b = armed()
    b.noise = False
    b.pose = (0.61, 0.0)  # reference there too: no following error
    d = b.step(d_m=(0.25, 0.25))
    f = only(d)
    assert f.kind is FaultKind.ANGLE_LIMIT and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "alpha 34.95 deg beyond the limit ±34.38 deg"


def test_saturation_that_persists():
    b = armed()
    # saturated 40 ms, a cycle off, 40 ms again: the timer restarts, no fault
    assert not any(d.new_faults for d in b.run(40, saturated=(False, True)))
    b.step()
    assert not any(d.new_faults for d in b.run(40, saturated=(False, True)))
    b.step()
    k0 = b.k
    k, d = b.run_until_fault(100, saturated=(False, True), spool=(0.3, -1.0))
    assert k == k0 + 51  # saturated for 51 ms > 50 ms
    f = only(d)
    assert f.kind is FaultKind.SATURATION and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "actuator 2 spool saturated (-1.00) for 51.0 ms (limit 50.0 ms)"


def test_non_finite_anywhere():
    b = armed()
    d = b.step(q_ref=(math.nan, 0.0))
    f = only(d)
    assert f.kind is FaultKind.NON_FINITE and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "non-finite value: q_ref[0] = nan"
    assert not d.motion_allowed
    b2 = armed()
    f = only(b2.step(non_finite="force_1_n = inf", spool=(math.inf, 0.0)))
    assert f.cause == "non-finite value: force_1_n = inf, spool[0] = inf"


def test_consecutive_missed_deadlines():
    b = armed()
    assert not b.step(missed_deadlines=19).new_faults
    assert not b.step().new_faults  # an on-time cycle ends the run
    assert not b.step(missed_deadlines=10).new_faults
    d = b.step(missed_deadlines=10)  # no on-time cycle between: a run of 20
    f = only(d)
    assert f.kind is FaultKind.DEADLINE_MISSES and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "20 consecutive missed deadlines (limit 20)"


def test_estimate_invalid():
    b = armed()
    reason = "beta: no fused measurement for 0.021 s (limit 0.02 s)"
    d = b.step(estimate_valid=False, estimate_reason=reason)
    f = only(d)
    assert f.kind is FaultKind.ESTIMATE_INVALID and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == f"estimate invalid: {reason}"


def test_trajectory_fault_holds_stop():
    b = armed()
    d = b.step(trajectory_fault="execution_time_calculation (ruckig)")
    f = only(d)
    assert f.kind is FaultKind.TRAJECTORY_FAULT and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "trajectory: execution_time_calculation (ruckig)"


def test_hold_stop_downgraded_when_a_sensor_is_lost_in_the_same_cycle():
    b = armed()
    b.run(10)
    b.run(TIMEOUT_CYCLES, beta_sample=False)
    d = b.step(beta_sample=False, e2e_errors=E2E_FAULT)
    kinds = {f.kind for f in d.new_faults}
    assert kinds == {FaultKind.SENSOR_TIMEOUT, FaultKind.E2E_ERRORS}
    assert all(f.reaction is Reaction.NULL_SPOOLS for f in d.new_faults)
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping


def test_every_kind_has_a_reaction():
    assert set(REACTION) == set(FaultKind)


# --- HOLD_STOP: convergence and escalation --------------------------------------------


def test_hold_stop_that_reaches_rest_nulls_the_spools():
    b = armed()
    following_error_stop(b)
    for i in range(100):
        v = max(0.0, 0.5 * (1 - (i + 1) / 80))
        d = b.step(q_est=(-0.015, 0.0), qd_est=(v, 0.0), qd_ref=(v, 0.0))
        assert not d.new_faults
        if not d.stopping:
            break
        assert d.motion_allowed and d.reaction is None and d.mode is Mode.FAULT
    assert i == 79  # the reference at rest, the estimate below 0.05 rad/s
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping and not d.motion_allowed
    assert d.mode is Mode.FAULT and not d.new_faults


def test_hold_stop_that_does_not_converge_escalates():
    b = armed()
    following_error_stop(b)
    k0 = b.k - 1
    k, d = b.run_until_fault(1000, q_est=(-0.015, 0.0), qd_est=(0.5, 0.0), qd_ref=(0.0, 0.0))
    assert k == k0 + 501  # 501 ms > 500 ms
    f = only(d)
    assert f.kind is FaultKind.STOP_FAILED and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause.startswith(
        "HOLD_STOP not at rest after 501.0 ms (timeout 500.0 ms): alpha_dot +0.500 rad/s"
    )
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and not d.stopping


def test_hold_stop_escalates_when_the_following_error_grows():
    b = armed()
    following_error_stop(b)
    assert not b.step(q_est=(-0.019, 0.0), qd_est=(0.4, 0.0), qd_ref=(0.4, 0.0)).new_faults
    d = b.step(q_est=(-0.021, 0.0), qd_est=(0.4, 0.0), qd_ref=(0.4, 0.0))
    f = only(d)
    assert f.kind is FaultKind.STOP_FAILED and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == (
        "during the HOLD_STOP, alpha following error 21.00 mrad exceeds 2 x the limit"
        " 10.00 mrad at reference speed 0.400 rad/s"
    )


def test_a_second_fault_during_a_hold_stop_escalates():
    b = armed()
    d = b.step(e2e_errors=E2E_FAULT)
    assert only(d).reaction is Reaction.HOLD_STOP
    d = b.step(trajectory_fault="error")  # itself a HOLD_STOP kind
    f = only(d)
    assert f.kind is FaultKind.TRAJECTORY_FAULT and f.reaction is Reaction.NULL_SPOOLS
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and not d.stopping
