"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the arming interlocks:
arm() is refused until sensors and nodes are heard for 100 healthy cycles, and
while any fault's cause is present.

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import can
import pytest

from controller.safety import Mode
from rig import protocol
from rig.protocol import ValveMode
from tests.fault_bench import Bench, scenario

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- arming interlocks -----------------------------------------------------------------


def _bad_frame() -> can.Message:
    frame = protocol.encode(
        protocol.TransducerSample(protocol.Axis.ALPHA, 0.0, protocol.TransducerStatus.OK, 0, 0)
    )
    frame.data[0] ^= 0xFF
    return frame


@pytest.fixture(scope="module")
def interlocks(config):
    """Never moving: arm() tried before and after each interlock's cause, then disarmed.

    0.030-0.033 s: the loop stalls (4 missed deadlines, late cycle 0.034 s);
    cycle 0.150 s: 21 bad frames at once (E2E errors);
    0.270-0.370 s: valve node 1 silent; 0.400-0.430 s: TRANSDUCER_BETA reports ERROR;
    0.500 s: supply loss (ramp 50 ms).
    """
    bench = Bench(
        config,
        scenario(
            config,
            """
            [[event]]
            at_s = 0.27
            fault = "silent_valve_node"
            valve = 1
            duration_s = 0.1
            [[event]]
            at_s = 0.4
            fault = "transducer_error"
            axis = "beta"
            duration_s = 0.03
            [[event]]
            at_s = 0.5
            fault = "supply_loss"
            ramp_s = 0.05
            """,
        ),
    )
    c = bench.controller
    arm: dict[str, object] = {}
    mode: dict[str, Mode] = {}

    def attempt(name: str, disarm: bool = True) -> None:
        mode[name] = c.mode
        arm[name] = c.arm()
        if arm[name] is None and disarm:
            assert c.disarm() is None and c.mode is Mode.IDLE

    attempt("before any cycle")
    bench.step()
    attempt("after cycle 0")
    bench.run_to(0.02)
    attempt("after cycle 0.019")
    bench.run_to(0.03)
    bench.lockstep.plant.step_to(0.034)  # the stall: deadlines 0.030-0.033 s missed
    bench.lockstep.k = 34
    bench.step()
    attempt("after the late cycle 0.034")
    bench.run_to(0.134)
    attempt("after cycle 0.133")
    bench.step()
    attempt("after cycle 0.134", disarm=False)
    mode["armed"] = c.mode
    assert c.disarm() is None
    mode["disarmed"] = c.mode
    bench.step()
    mode["cycle after disarm"] = bench.cycles[-1].rec.mode
    arm["commands after disarm"] = bench.cycles[-1].commands
    bench.run_to(0.15)
    for _ in range(21):
        bench.sniffer.send(_bad_frame())
    bench.step()
    attempt("after the bad frames")
    bench.run_to(0.26)
    attempt("0.1 s after the bad frames")
    bench.run_to(0.34)
    attempt("valve node 1 silent")
    bench.run_to(0.39)
    attempt("valve node 1 back")
    bench.run_to(0.42)
    attempt("beta reports ERROR")
    bench.run_to(0.45)
    attempt("beta back")
    bench.run_to(0.501)
    attempt("supply lost")
    bench.run_to(0.56)
    attempt("supply at tank pressure")
    arm["faults"] = tuple(bench.controller.fault_history)
    yield arm, mode
    bench.close()


def test_arm_is_refused_until_the_sensors_and_nodes_are_heard(interlocks):
    """Before any cycle there is nothing to judge; after cycle 0 (INIT: no sample yet)
    every missing stream is named, and the timing count (1 of 100 cycles); once all are
    heard (IDLE by 0.019 s) only the timing is left."""
    arm, mode = interlocks
    assert arm["before any cycle"] == "no cycle has run yet"
    assert mode["after cycle 0"] is Mode.INIT
    refusal = arm["after cycle 0"]
    for name in (
        "TRANSDUCER_ALPHA: never received",
        "TRANSDUCER_BETA: never received",
        "estimate invalid: alpha: no measurement yet",
        "VALVE_STATUS_1: never received",
        "VALVE_STATUS_2: never received",
        "HPU_STATUS: never received",
        "timing: 1 cycles since the last missed deadline or start (needs 100)",
    ):
        assert name in refusal
    assert mode["after cycle 0.019"] is Mode.IDLE
    assert arm["after cycle 0.019"] == (
        "timing: 20 cycles since the last missed deadline or start (needs 100)"
    )


def test_arm_needs_100_healthy_cycles(interlocks):
    """A stall (4 missed deadlines before cycle 0.034 s) restarts the count: refused at
    0 cycles after the late cycle and at 99 (after cycle 0.133 s), accepted at exactly
    100 (after cycle 0.134 s). disarm() at rest: IDLE at once, NULL from the next cycle."""
    arm, mode = interlocks
    assert arm["after the late cycle 0.034"] == (
        "timing: 0 cycles since the last missed deadline or start (needs 100)"
    )
    assert arm["after cycle 0.133"] == (
        "timing: 99 cycles since the last missed deadline or start (needs 100)"
    )
    assert arm["after cycle 0.134"] is None and mode["armed"] is Mode.ARMED
    assert mode["disarmed"] is Mode.IDLE and mode["cycle after disarm"] is Mode.IDLE
    commands = arm["commands after disarm"]
    assert len(commands) == 2 and all(m.mode is ValveMode.NULL for m in commands)
    # missed deadlines while not armed are no fault: nothing is commanded
    assert arm["faults"] == ()


def test_arm_is_refused_with_too_many_e2e_errors(interlocks):
    """21 bad frames in one cycle: refused naming the E2E errors; accepted once they are
    older than e2e_window_s (0.1 s)."""
    arm, _ = interlocks
    refusal = arm["after the bad frames"]
    assert isinstance(refusal, str) and refusal.startswith("21 E2E errors")
    assert arm["0.1 s after the bad frames"] is None


def test_arm_is_refused_with_a_silent_valve_node(interlocks):
    """Valve node 1 silent since 0.270 s: refused after cycle 0.339 s naming its stale
    heartbeat; accepted again once it is back (READY) by 0.389 s."""
    arm, mode = interlocks
    refusal = arm["valve node 1 silent"]
    assert isinstance(refusal, str) and refusal.startswith("VALVE_STATUS_1: no valid frame for")
    assert "(timeout 50.0 ms)" in refusal and "VALVE_STATUS_2" not in refusal
    assert mode["valve node 1 silent"] is Mode.IDLE
    assert arm["valve node 1 back"] is None


def test_arm_is_refused_with_a_sensor_timed_out(interlocks):
    """TRANSDUCER_BETA reporting ERROR since 0.400 s (its frames are refused): after
    cycle 0.419 s the rig is back in INIT and arm() names the transducer; accepted again
    once it is back."""
    arm, mode = interlocks
    assert mode["beta reports ERROR"] is Mode.INIT
    assert (
        arm["beta reports ERROR"] == "TRANSDUCER_BETA: no valid frame for 19.0 ms (timeout 15.0 ms)"
    )
    assert mode["beta back"] is Mode.IDLE and arm["beta back"] is None


def test_arm_is_refused_with_the_supply_lost(interlocks):
    """The HPU reports FAULT from 0.500 s: refused naming it, with the pressure, in the
    same cycle, and still once the supply is down to tank pressure."""
    arm, _ = interlocks
    assert arm["supply lost"] == "HPU reports FAULT (supply 70.0 bar)"
    assert arm["supply at tank pressure"] == "HPU reports FAULT (supply 2.0 bar)"
