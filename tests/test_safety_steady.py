"""The supervisor's steady path (an update in the quiet ARMED/RUNNING state returns the
last decision unless a check fails) held to its reference, the full update: the same
synthetic cycles (tests/safety_bench.py, 1 kHz on simulated time) and commands played
into both give the same decision every cycle, and the same latched faults."""

from __future__ import annotations

from collections.abc import Callable

from controller.safety import (
    FaultKind,
    Mode,
    SafetyDecision,
    SafetyInputs,
    SafetySupervisor,
)
from rig.protocol import ValveState
from tests.safety_bench import LIMITS, TIMEOUT_CYCLES, Bench, cone


class FullUpdate(SafetySupervisor):
    """The reference: every update takes the full path (the steady path never runs)."""

    def update(self, t_s: float, x: SafetyInputs) -> SafetyDecision:
        self._steady = False
        return super().update(t_s, x)


def _script(b: Bench, log: Callable[[str, object], None]) -> None:
    """Arm, move, and break one thing after another, resetting and re-arming between;
    every cycle's decision and every command's answer goes to `log`."""

    def cycles(n: int, **over: object) -> None:
        for _ in range(n):
            d = b.step(**over)
            log("decision", (d.mode, d.new_faults, d.reaction, d.motion_allowed, d.stopping))

    def rearm() -> None:
        cycles(300)  # a stop to rest and the healthy cycles arming needs
        log("reset", b.sup.reset(b.t))
        cycles(200)
        log("arm", b.sup.arm(b.t))
        b.valve_state = ValveState.ACTIVE
        cycles(5)
        log("start", b.sup.start_motion())

    cycles(150)
    log("arm", b.sup.arm(b.t))
    b.valve_state = ValveState.ACTIVE
    cycles(20)  # ARMED, steady
    log("start", b.sup.start_motion())
    b.motion = cone(0.05, 0.5)
    cycles(500)  # RUNNING, steady
    cycles(TIMEOUT_CYCLES + 2, alpha_sample=False)  # SENSOR_TIMEOUT
    b.motion = None
    rearm()
    cycles(100)
    cycles(1, e2e_errors=LIMITS.e2e_error_limit + 1)  # E2E_ERRORS: a HOLD_STOP
    rearm()
    cycles(100)
    cycles(1, foreign_frame=0x080)  # FOREIGN_COMMANDER
    cycles(int(LIMITS.foreign_frame_hold_s * 1e3) + 10)
    rearm()
    cycles(50)
    log("done", b.sup.motion_done())  # RUNNING -> ARMED between steady cycles
    cycles(50)
    log("start", b.sup.start_motion())
    cycles(round(LIMITS.saturation_time_s * 1e3) + 5, saturated=(True, False))  # SATURATION
    rearm()
    cycles(50)
    log("disarm", b.sup.disarm())
    cycles(50)
    log("arm", b.sup.arm(b.t))
    cycles(50)
    log("estop", b.sup.estop(b.t))
    cycles(20)
    log("latched", tuple(b.sup.latched_faults))


def _played(sup: SafetySupervisor) -> list[tuple[str, object]]:
    b = Bench(seed=7)
    b.sup = sup
    out: list[tuple[str, object]] = []
    _script(b, lambda what, value: out.append((what, value)))
    return out


def test_steady_path_decides_as_the_full_update():
    steady = _played(SafetySupervisor(LIMITS))
    full = _played(FullUpdate(LIMITS))
    assert len(steady) == len(full) > 2000
    for i, (a, b) in enumerate(zip(steady, full, strict=True)):
        assert a == b, f"entry {i}: steady {a} != full {b}"
    faults = [f.kind for what, d in steady if what == "decision" for f in d[1]]
    # the script broke what it meant to, each in turn
    assert faults == [
        FaultKind.SENSOR_TIMEOUT,
        FaultKind.E2E_ERRORS,
        FaultKind.FOREIGN_COMMANDER,
        FaultKind.SATURATION,
        FaultKind.ESTOP,
    ], faults
    assert steady[-1] == ("latched", full[-1][1]) and steady[-2][1][0] is Mode.ESTOP


def test_the_checks_unpack_the_inputs_in_their_field_order():
    """Checks.observe unpacks SafetyInputs by position (one unpack a cycle): a field
    added makes the unpack raise, but one moved would be read as another; this order
    is the one its unpack is written for."""
    assert SafetyInputs._fields == (
        "alpha_sample", "beta_sample", "valve_1", "valve_2", "hpu_state",
        "supply_pressure_pa", "e2e_errors", "bus_errors", "link_error", "foreign_frame",
        "estimate_valid", "estimate_reason", "q_est", "qd_est", "q_ref", "qd_ref", "spool",
        "saturated", "d_m", "missed_deadlines", "trajectory_fault", "non_finite", "q_meas",
        "pressure_samples",
    )  # fmt: skip
