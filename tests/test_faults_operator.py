"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the operator's commands:
an e-stop, a disarm while moving, and the motion commands refused unless armed.

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import math

import pytest

from controller.safety import FaultKind, Mode, Reaction
from rig.protocol import ValveMode
from tests.fault_bench import (
    FAULT_AT_S,
    Bench,
    all_active,
    all_null,
    assert_stop_within_limits,
    cone_program,
    kinds,
    moved,
    since,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- operator commands ---------------------------------------------------------------


@pytest.fixture(scope="module")
def estop(config):
    """estop() between cycles 0.299 and 0.300 s of a cone sweep; reset 0.3 s later."""
    bench = Bench(config)
    notes: dict[str, object] = {}
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S)
    bench.drain()
    bench.controller.estop()
    notes["frames of estop()"] = bench.drain()[0]
    notes["mode"] = bench.controller.mode
    notes["set_target right after estop()"] = bench.controller.set_target(0.0, 0.0)
    notes["faults right after estop()"] = bench.controller.faults
    bench.step()
    notes["faults in ESTOP"] = bench.controller.faults
    notes["set_target in ESTOP"] = bench.controller.set_target(0.0, 0.0)
    bench.run_to(0.6)
    notes["reset"] = bench.controller.reset()
    notes["mode after reset"] = bench.controller.mode
    notes["arm"] = bench.controller.arm()
    bench.run_to(0.65)
    yield bench, notes
    bench.close()


def test_estop_nulls_the_spools_at_once(estop):
    """estop() itself puts NULL commands (spool 0) for both valves on the bus, before the
    next cycle; mode ESTOP (a latched ESTOP fault, NULL_SPOOLS), and every later cycle
    writes NULL. The platform, moving at ~1.1 rad/s, stops within the valves' closing
    time and the oil's compliance: at most 8 mrad from where it was (5.6 here), and the
    compliance oscillation dies out (the last 50 ms within 1 mrad)."""
    bench, notes = estop
    frames = notes["frames of estop()"]
    assert sorted(m.valve for m in frames) == [1, 2]
    assert all(m.mode is ValveMode.NULL and m.spool == 0.0 for m in frames)
    assert notes["mode"] is Mode.ESTOP
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ESTOP]
    assert faults[0].reaction is Reaction.NULL_SPOOLS and faults[0].cause == "e-stop commanded"
    after = [c for c in bench.cycles if FAULT_AT_S <= c.t < 0.6]
    assert all(c.rec.mode is Mode.ESTOP for c in after) and all_null(after)
    assert notes["faults in ESTOP"] == ("ESTOP: e-stop commanded",)
    assert "FAULT at t = 0.300 s: ESTOP: e-stop commanded -> null_spools (mode estop)" in (
        bench.lockstep.log_lines
    )
    where = bench.at(FAULT_AT_S).truth
    assert moved(after, where) < 8e-3
    last = [c for c in after if c.t >= 0.55]
    for i in (0, 1):
        assert max(c.truth[i] for c in last) - min(c.truth[i] for c in last) < 1e-3


def test_reset_after_estop_and_arm_again(estop):
    """Nothing of an e-stop persists: reset() succeeds (IDLE), arm() holds the pose, and
    the platform does not move (0.1 mrad over 50 ms)."""
    bench, notes = estop
    assert notes["reset"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm"] is None
    held = since(bench.cycles, 0.6)
    assert all(c.rec.mode is Mode.ARMED for c in held) and all_active(held)
    assert moved(held, held[0].truth) < 0.1e-3
    assert len(bench.controller.fault_history) == 1


@pytest.fixture(scope="module")
def disarm_moving(config):
    """disarm() between cycles 0.299 and 0.300 s of a cone sweep."""
    bench = Bench(config)
    c = bench.controller
    notes: dict[str, object] = {}
    notes["set_target in INIT"] = c.set_target(0.0, 0.0)
    bench.run_to(0.05)
    notes["set_target in IDLE"] = c.set_target(0.0, 0.0)
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S)
    notes["disarm"] = c.disarm()
    notes["mode after disarm"] = c.mode
    notes["stopping"] = c.safety.stopping
    notes["set_target during stop"] = c.set_target(0.0, 0.0)
    notes["arm during stop"] = c.arm()
    bench.run_to(0.45, until=lambda cycle: cycle.rec.mode is Mode.IDLE)
    notes["idle at"] = bench.cycles[-1].t
    bench.run_to(0.45)
    notes["set_target after"] = c.set_target(0.0, 0.0)
    yield bench, notes
    bench.close()


def test_disarm_while_moving_stops_then_idles_with_null_spools(config, disarm_moving):
    """disarm() while sweeping at ~1.1 rad/s: still ARMED while a jerk-limited stop runs
    (ACTIVE commands, reference within the acceleration and jerk limits), then IDLE in
    the cycle rest is reached (43 ms here, within hold_stop_timeout), with NULL commands
    from that cycle on. No fault."""
    bench, notes = disarm_moving
    assert notes["disarm"] is None
    assert notes["mode after disarm"] is Mode.ARMED and notes["stopping"] is True
    idle = notes["idle at"]
    stop = [c for c in bench.cycles if FAULT_AT_S < c.t <= idle]
    assert all(c.rec.segment == "stop" for c in stop)
    assert all(c.rec.mode is Mode.ARMED for c in stop[:-1]) and all_active(stop[:-1])
    assert_stop_within_limits(config, stop)
    assert math.hypot(*stop[0].rec.qd_ref) > 0.9
    assert all(abs(v) <= config.safety.rest_velocity_rad_s / 10 for v in stop[-1].rec.qd_ref)
    assert idle - FAULT_AT_S < config.safety.hold_stop_timeout_s
    after = since(bench.cycles, idle)
    assert all(c.rec.mode is Mode.IDLE for c in after) and all_null(after)
    assert kinds(bench) == []


def test_motion_commands_are_refused_unless_armed(disarm_moving, long_dropout, e2e_stop, estop):
    """set_target / run_program are refused, naming why, in INIT and IDLE (not armed),
    in FAULT and ESTOP (reset and arm first) and while a stop runs (a disarm's or a
    HOLD_STOP); arm() is refused during either stop and in FAULT."""
    _, d = disarm_moving
    assert d["set_target in INIT"] == "not armed (mode INIT); arm first"
    assert d["set_target in IDLE"] == "not armed (mode IDLE); arm first"
    assert d["set_target after"] == "not armed (mode IDLE); arm first"
    assert d["set_target during stop"] == "a stop is running; wait until the rig is at rest"
    assert d["arm during stop"] == "a stop is still running (disarm in progress)"
    _, f = long_dropout
    refusal = f["set_target in FAULT"]
    assert refusal.startswith("FAULT: latched SENSOR_TIMEOUT: TRANSDUCER_BETA")
    assert refusal.endswith("reset and arm first")
    assert f["arm in FAULT"].startswith("FAULT: latched SENSOR_TIMEOUT")
    _, e = e2e_stop
    assert e["set_target during stop"] == "a stop is running; wait until the rig is at rest"
    assert e["run_program during stop"] == "a stop is running; wait until the rig is at rest"
    assert e["arm during stop"].startswith("FAULT: latched E2E_ERRORS")
    assert e["reset during stop"] == "a HOLD_STOP is still running; reset once the rig is at rest"
    _, s = estop
    assert s["set_target in ESTOP"] == (
        "ESTOP: latched ESTOP: e-stop commanded; reset and arm first"
    )


def test_estop_is_named_at_once(estop):
    """Between estop() and the next cycle, Controller.faults and a refused set_target
    already name the ESTOP (the status published right after the command shows it)."""
    _, notes = estop
    assert notes["faults right after estop()"] == ("ESTOP: e-stop commanded",)
    assert notes["set_target right after estop()"] == (
        "ESTOP: latched ESTOP: e-stop commanded; reset and arm first"
    )
