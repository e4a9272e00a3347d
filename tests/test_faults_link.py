"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the link:
frames that fail the end-to-end protection (a bad CRC, too many E2E errors), a
valve node and the whole bus gone silent.

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import itertools
import math

import pytest

from controller.safety import FaultKind, Mode, Reaction
from rig.protocol import ValveState
from tests.fault_bench import (
    ARM_AT_S,
    FAULT_AT_S,
    NULL,
    PERIOD_S,
    all_active,
    all_null,
    assert_stop_within_limits,
    cone_program,
    first,
    hold_program,
    kinds,
    latched,
    moved,
    shipped,
    since,
    tracking_error,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- end-to-end protection -------------------------------------------------------------


def test_bad_crc_frames_are_ignored_and_counted(config, bench_factory):
    """bad_crc.toml (10 TRANSDUCER_ALPHA frames with a corrupted CRC from t = 2 s), during
    a cone sweep.

    The 10 frames are counted as E2E errors (bad CRC) and not fused: cycles t + 1 to
    t + 10 ms fuse beta alone; the next good frame's counter shows the gap (10 lost). No
    fault: 10 consecutive bad frames are a 10 ms gap, under the 15 ms watchdog, and 10
    errors are under the E2E limit of 20 in 0.1 s. Tracking stays below 0.5 mrad.
    """
    scenario_, at = shipped(config, "bad_crc")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.1)
    window = since(bench.cycles, at)
    io = bench.controller.io
    assert kinds(bench) == []
    assert all(c.rec.mode is Mode.RUNNING for c in window) and all_active(window)
    assert io.e2e_errors == 10 and io.frame_faults == {"bad CRC": 10}
    assert io.lost_frames == {"ALPHA": 10}
    missing = [round(c.t - at, 3) for c in window if c.rec.q_meas[0] is None]
    assert missing == [round((i + 1) * PERIOD_S, 3) for i in range(10)]
    steps = [b.fused - a.fused for a, b in itertools.pairwise(window)]
    assert steps.count(1) == 10 and steps.count(2) == len(steps) - 10
    assert max(tracking_error(c) for c in window) < 0.5e-3


def test_too_many_e2e_errors_fault_with_a_jerk_limited_stop(config, e2e_stop):
    """E2E_ERRORS latches with HOLD_STOP in cycle 0.320 s: the 21st error within 0.1 s
    (one per cycle from 0.300 s), 20 cycles after the first. Both sensors stay fresh, so
    the stop runs: from the measured state (the first stop sample is one period of the
    estimate's motion away from the latch cycle's estimate), the reference decelerating
    within the acceleration (40 rad/s^2) and jerk (2000 rad/s^3) limits, the control law
    active (ACTIVE commands) until rest, then spools null (NULL commands) from the
    cycle rest is reached, within hold_stop_timeout (0.5 s): no escalation."""
    bench, notes = e2e_stop
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.E2E_ERRORS]
    fault = faults[0]
    assert fault.reaction is Reaction.HOLD_STOP
    assert fault.cause.startswith("21 E2E errors")
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(FAULT_AT_S + 0.020, abs=1e-9) == fault.t_s
    assert first_fault.e2e == 21 and bench.controller.io.frame_faults == {"bad CRC": 21}
    assert bench.at(FAULT_AT_S - PERIOD_S).e2e == 0
    # no stream starved: both transducers were read in every cycle
    window = [c for c in bench.cycles if FAULT_AT_S <= c.t <= first_fault.t]
    assert all(None not in c.rec.q_meas for c in window) and all_active(window)
    assert notes["stopping after latch"] is True
    end = notes["stop ended"]
    # the stop samples: from the cycle after the latch to the cycle rest is found
    stop = [c for c in bench.cycles if first_fault.t < c.t <= end]
    assert stop and all(c.rec.mode is Mode.FAULT and c.rec.segment == "stop" for c in stop)
    assert all_active([first_fault, *stop[:-1]])
    est, qd = first_fault.rec.q_est, first_fault.rec.qd_est
    for i in (0, 1):
        assert abs(stop[0].rec.q_ref[i] - est[i]) <= abs(qd[i]) * PERIOD_S + 1e-4
    assert_stop_within_limits(config, stop)
    rest_v = config.safety.rest_velocity_rad_s
    assert math.hypot(*stop[0].rec.qd_ref) > 0.9  # braking from ~1.1 rad/s
    assert all(abs(v) <= rest_v / 10 for v in stop[-1].rec.qd_ref)
    assert all(abs(v) <= rest_v for v in stop[-1].rec.qd_est)
    assert end - first_fault.t < config.safety.hold_stop_timeout_s
    rest = [c for c in bench.cycles if end <= c.t < 0.4]
    assert all(c.rec.mode is Mode.FAULT for c in rest) and all_null(rest)


def test_reset_after_e2e_errors_waits_for_the_window(e2e_stop):
    """After the stop, reset() is refused naming E2E_ERRORS while the 21 errors lie within
    e2e_window_s (the oldest at 0.300 s: refused after cycle 0.399 s) and accepted after
    cycle 0.400 s; then arm() works and the rig holds without a new fault."""
    bench, notes = e2e_stop
    refusal = notes["reset at 0.399"]
    assert isinstance(refusal, str) and refusal.startswith(
        "cause persists: E2E_ERRORS: 21 E2E errors"
    )
    assert "within 99.0 ms" in refusal
    assert notes["reset at 0.400"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm after reset"] is None
    held = since(bench.cycles, 0.401)
    assert all(c.rec.mode is Mode.ARMED for c in held) and all_active(held)
    assert len(bench.controller.fault_history) == 1


# --- valve nodes and bus -----------------------------------------------------------


def test_silent_valve_node_nulls_the_spools(config, bench_factory):
    """silent_valve_node.toml (valve node 2 off the bus for 1 s from t = 2 s) while
    holding a target.

    The node's chamber pressures are the first of its streams to be missed: its last
    VALVE_PRESSURE_2 (of SYNC t - 1 ms) was read in cycle t, and PRESSURE_TIMEOUT
    latches with HOLD_STOP 16 cycles later (15 ms watchdog + 1 cycle), 30 ms before its
    heartbeat's 50 ms watchdog would. At the hold the stop is at rest at once: the
    spools are null within 5 ms. The silent node's own spool went to its fail-safe
    centre at once; node 1 gets NULL commands from then on; reset() is refused while the
    node stays silent.
    """
    scenario_, at = shipped(config, "silent_valve_node")
    bench = bench_factory(scenario_)
    bench.start(hold_program())
    bench.run_to(at + 0.07)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.PRESSURE_TIMEOUT]
    assert faults[0].reaction is Reaction.HOLD_STOP
    assert faults[0].cause == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9) == faults[0].t_s
    assert all_active([c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t])
    nulled = first(since(bench.cycles, first_fault.t), lambda c: c.rec.spool == NULL)
    assert nulled.t - first_fault.t <= 0.005
    assert all_null(since(bench.cycles, nulled.t))
    assert all(c.rec.mode is Mode.FAULT for c in since(bench.cycles, first_fault.t))
    node_1, node_2 = bench.simulator.valves[1], bench.simulator.valves[2]
    assert node_1.state is ValveState.READY and node_1.spool_command == 0.0
    assert node_2.silent(bench.simulator.t_s)
    assert moved(since(bench.cycles, at), bench.at(at).truth) < 0.5e-3
    refusal = bench.controller.reset()
    assert refusal is not None and refusal.startswith("cause persists: PRESSURE_TIMEOUT:")
    assert "VALVE_PRESSURE_2: no valid frame for" in refusal


def test_silent_bus_nulls_the_spools(config, bench_factory):
    """silent_bus.toml (nothing crosses the bus for 0.5 s from t = 2 s) during a cone
    sweep.

    The last samples (of SYNC t - 1 ms) are read in cycle t; SENSOR_TIMEOUT on both
    transducers latches with NULL_SPOOLS 16 cycles later (the 15 ms watchdog + 1 cycle),
    before the 50 ms heartbeat watchdogs. The NULL commands from then on are lost on the
    silent bus too: the valve nodes, without a command since t - 1 ms, go to their
    fail-safe spool (centre) 20 ms later (valve_nodes.command_timeout_s). The chamber
    pressures time out in the same cycle (PRESSURE_TIMEOUT, named second)."""
    scenario_, at = shipped(config, "silent_bus")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.04)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.SENSOR_TIMEOUT, FaultKind.PRESSURE_TIMEOUT]
    assert faults[1].t_s == faults[0].t_s
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause == (
        "TRANSDUCER_ALPHA: no valid frame for 16.0 ms (timeout 15.0 ms);"
        " TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    )
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9)
    assert all(c.rec.q_meas == (None, None) for c in since(bench.cycles, at + 0.001))
    assert all_null(since(bench.cycles, first_fault.t))
    for node in bench.simulator.valves.values():
        assert node.state is ValveState.FAILSAFE and node.spool_command == 0.0
        assert node.last_command_s == pytest.approx(at - PERIOD_S, abs=1e-9)
    assert bench.simulator.received["lost on a silent bus"] > 0
