"""The safety layer (controller/safety/) driven with synthetic inputs on simulated time
(the bench: tests/safety_bench.py): the e-stop from every mode, and reset (refused while a cause persists, recovery inside the limits).

Each test breaks one thing and checks the cycle, kind, cause text and reaction of the
fault it raises, or the refusal and its reason."""

from __future__ import annotations

import pytest

from controller.safety import (
    FaultKind,
    Mode,
    Reaction,
)
from tests.safety_bench import (
    E2E_FAULT,
    TIMEOUT_CYCLES,
    TIMEOUT_MS,
    Bench,
    armed,
    cone,
    following_error_stop,
    only,
)

# --- e-stop --------------------------------------------------------------------------


def _bench_in(mode: str) -> Bench:
    if mode == "INIT":
        b = Bench()
        b.step(estimate_valid=False, estimate_reason="no measurement yet")
    elif mode == "IDLE":
        b = Bench()
        b.run(10)
    elif mode == "ARMED":
        b = armed(running=False)
    elif mode == "RUNNING":
        b = armed()
    elif mode == "FAULT":
        b = armed()
        b.step(estimate_valid=False, estimate_reason="x")
    elif mode == "FAULT stopping":
        b = armed()
        b.step(e2e_errors=E2E_FAULT)
        assert b.sup.stopping
    elif mode == "ARMED disarming":
        b = armed()
        b.motion = cone()
        b.run(100)
        b.sup.disarm()
        b.step()
        assert b.sup.stopping
    else:
        b = armed()
        b.sup.estop(b.t)
        b.step()
    return b


@pytest.mark.parametrize(
    "mode",
    ["INIT", "IDLE", "ARMED", "RUNNING", "FAULT", "FAULT stopping", "ARMED disarming", "ESTOP"],
)
def test_estop_from_every_mode_nulls_the_spools_in_the_same_cycle(mode):
    b = _bench_in(mode)
    assert b.sup.mode.name == mode.split()[0]
    b.sup.estop(b.t)
    assert b.sup.mode is Mode.ESTOP and not b.sup.motion_allowed
    d = b.step()
    assert d.mode is Mode.ESTOP and not d.motion_allowed and not d.stopping
    if mode == "ESTOP":
        assert d.reaction is None and not d.new_faults  # already null
    else:
        assert d.reaction is Reaction.NULL_SPOOLS
        f = only(d)
        assert f.kind is FaultKind.ESTOP and f.cause == "e-stop commanded"
        assert f.reaction is Reaction.NULL_SPOOLS
    assert b.sup.arm(b.t).startswith("ESTOP: latched")
    assert b.step().mode is Mode.ESTOP


def test_estop_released_by_reset():
    b = armed()
    b.sup.estop(b.t)
    b.step()
    assert b.sup.reset(b.t) is None
    assert b.step().mode is Mode.IDLE
    assert not b.sup.latched_faults


# --- reset ---------------------------------------------------------------------------


def test_reset_refused_while_a_sensor_is_lost_then_accepted():
    b = armed()
    b.run(10)
    b.run_until_fault(TIMEOUT_CYCLES + 10, beta_sample=False)
    b.run(10, beta_sample=False)
    reason = b.sup.reset(b.t)
    assert reason == (  # the fault at timeout + 1 ms, 10 cycles more, now one later
        "cause persists: SENSOR_TIMEOUT: TRANSDUCER_BETA: no valid frame for"
        f" {TIMEOUT_MS + 12:.1f} ms (timeout {TIMEOUT_MS:.1f} ms)"
    )
    assert b.sup.mode is Mode.FAULT
    b.run(3)
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.IDLE and not b.sup.latched_faults
    assert b.step().mode is Mode.IDLE


def test_reset_refused_while_supply_is_low():
    b = armed()
    b.run(10)
    b.supply_pa = 2e5
    b.noise = False
    b.run_until_fault(20)
    assert b.sup.reset(b.t) == (
        "cause persists: SUPPLY_LOST: supply pressure 2.0 bar below the minimum 40.0 bar"
    )
    b.supply_pa = 7e6
    b.run(10)
    assert b.sup.reset(b.t) is None


def test_a_limit_fault_resets_at_rest_and_arms_in_recovery():
    """Null spools lock the platform where the limit check failed, maybe beyond the
    margin; reset needs it at rest, and arming there allows only the way back in."""
    b = armed()
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert b.sup.mode is Mode.FAULT
    assert b.sup.latched_faults[0].cause == (
        "actuator 2 length 296.50 mm above the stroke maximum 298.0 mm - margin 2.0 mm"
    )
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert b.sup.reset(b.t).startswith("cause persists: STROKE_LIMIT: still moving")
    b.run(150, d_m=(0.25, 0.2965))  # at rest where it locked, and timing healthy again
    assert b.sup.reset(b.t) is None and b.sup.mode is Mode.IDLE
    # arming out there while moving is refused; at rest it arms in recovery
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert "and moving" in b.sup.arm(b.t)
    b.step(d_m=(0.25, 0.2965))
    assert b.sup.arm(b.t) is None and b.sup.recovering
    b.step(d_m=(0.25, 0.2966))  # within the recovery's 0.5 mm
    assert b.sup.mode is Mode.ARMED
    for d2 in (0.2964, 0.2962):  # back in, not yet inside 296 mm: the limit follows
        b.step(d_m=(0.25, d2))
    assert b.sup.recovering and b.sup.mode is Mode.ARMED
    b.step(d_m=(0.25, 0.2969))  # out again, 0.7 mm past where it came back to
    assert b.sup.mode is Mode.FAULT
    assert "farther out than the recovery allows" in b.sup.latched_faults[0].cause


def test_recovery_ends_inside_the_limits():
    b = armed()
    b.step(d_m=(0.25, 0.2965))
    b.run(150, d_m=(0.25, 0.2965))
    assert b.sup.reset(b.t) is None and b.sup.arm(b.t) is None and b.sup.recovering
    b.step(d_m=(0.25, 0.2900))
    assert not b.sup.recovering and b.sup.mode is Mode.ARMED
    b.step(d_m=(0.25, 0.2965))  # the normal limit again
    assert b.sup.mode is Mode.FAULT


def test_reset_refused_during_a_stop_and_while_moving():
    b = armed()
    following_error_stop(b)
    assert b.sup.reset(b.t) == "a HOLD_STOP is still running; reset once the rig is at rest"
    b.run_until_fault(1000, q_est=(-0.015, 0.0), qd_est=(0.5, 0.0), qd_ref=(0.0, 0.0))
    reason = b.sup.reset(b.t)
    assert reason.startswith(
        "cause persists: FOLLOWING_ERROR: still moving: alpha_dot +0.500 rad/s"
    )
    assert "; STOP_FAILED: still moving" in reason
    b.step(qd_est=(0.0, 0.0), qd_ref=(0.0, 0.0), q_est=(0.0, 0.0))
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.IDLE


def test_reset_with_nothing_latched_is_a_no_op():
    b = armed()
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.RUNNING
