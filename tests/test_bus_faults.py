"""What the bus itself can do to the loop, in lockstep (issue 11): a lost link, bus
errors, another commander on our ids, and a sensor's sustained false reading.

Timing as in tests/fault_bench.py (its bench is reused): in lockstep cycle k (t = k ms)
the controller reads what the plant (and the test's `sniffer`, a second handle on the
virtual bus) sent up to t, sends SYNC k and both valve commands; a frame the sniffer
sends after cycle k is read in cycle k + 1. The rig is armed at 0.1 s and holds
(3 deg, -2 deg) from ~0.2 s (`hold_program`); the faults start at 0.3 s.
"""

from __future__ import annotations

import math

import can
import pytest

from controller.safety import FaultKind, Mode, Reaction
from rig import protocol
from rig.kinematics import reachable_angle_bounds
from rig.protocol import ValveCommand, ValveMode
from tests.fault_bench import (
    FAULT_AT_S,
    PERIOD_S,
    Bench,
    all_active,
    all_null,
    event,
    hold_program,
    kinds,
    since,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)

# what rig.socketcand hands on for a line it cannot parse: a CAN form error
FORM_ERROR = can.Message(
    is_error_frame=True, arbitration_id=0x008, is_extended_id=True,
    data=bytes([0, 0, 0x02, 0, 0, 0, 0, 0]),
)  # fmt: skip


class _LinkThatDies(can.BusABC):
    """The lockstep bus behind a switch: while `dead`, recv and send raise as a dead
    socketcand connection does (python-can's contract for a bus that failed)."""

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(channel="switched")
        self._bus = bus
        self.dead = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.dead:
            raise can.CanOperationError("link lost: test: connection reset by peer")
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        if self.dead:
            raise can.CanOperationError("link lost: test: connection reset by peer")
        return self._bus.recv(timeout), True


@pytest.fixture
def bench(config):
    made = Bench(config)
    yield made
    made.close()


def test_a_lost_link_faults_in_the_cycle_it_is_seen_and_recovers_once_frames_flow(bench):
    """The link dies after cycle 0.299 s: the read of cycle 0.300 raises, and
    BUS_LINK_LOST latches there, named with the read's error, NULL_SPOOLS (the null
    commands cannot go out either: the valve nodes fall to fail-safe on their 20 ms
    command timeout). Reset is refused while the link is down; 50 ms later it is back:
    the frames flow, the watchdogs see fresh samples, reset and arm work, a target is
    reached."""
    link = _LinkThatDies(bench.controller.io.bus)
    bench.controller.io.bus = link
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S)
    link.dead = True
    bench.run_to(FAULT_AT_S + 0.05)
    c = bench.controller
    first = c.fault_history[0]
    assert first.kind is FaultKind.BUS_LINK_LOST
    assert first.cause == "link lost: test: connection reset by peer"
    assert first.reaction is Reaction.NULL_SPOOLS
    assert first.t_s == pytest.approx(FAULT_AT_S, abs=1e-9)
    assert c.link_error == first.cause
    assert all(r.rec.spool == (0.0, 0.0) for r in since(bench.cycles, FAULT_AT_S))
    refusal = c.reset()
    assert refusal is not None and "BUS_LINK_LOST: still lost: link lost: test" in refusal
    link.dead = False
    bench.run_to(FAULT_AT_S + 0.15)  # the valve nodes re-armed by our null commands
    assert c.link_error is None
    assert c.reset() is None and c.mode is Mode.IDLE
    bench.run_to(FAULT_AT_S + 0.3)  # 100 healthy cycles
    assert c.arm() is None
    assert c.set_target(math.radians(1.0), 0.0) is None
    bench.run_to(FAULT_AT_S + 0.8)
    assert c.mode is Mode.ARMED  # the target reached, held
    assert abs(bench.cycles[-1].truth[0] - math.radians(1.0)) < 1e-3
    assert c.io.link_errors == 50  # one failed read per cycle while it was down
    assert c.io.bus_errors == 0  # the failed sends were the lost link's, said once
    link.shutdown()


def test_arm_is_refused_while_the_link_is_down(bench):
    """Idle (nothing latches there), a dead link refuses arming, naming the error; the
    link back, arming works."""
    link = _LinkThatDies(bench.controller.io.bus)
    bench.controller.io.bus = link
    bench.run_to(0.15)
    link.dead = True
    bench.step()
    refusal = bench.controller.arm()
    assert refusal is not None and "bus link lost: link lost: test" in refusal
    link.dead = False
    bench.run_to(0.3)
    assert bench.controller.arm() is None
    link.shutdown()


def test_bus_errors_beyond_the_limit_stop_the_rig_jerk_limited(bench):
    """One form error (a malformed socketcand line, as rig.socketcand hands it on) per
    cycle from 0.300 s: 20 within 0.1 s ride through, the 21st (read in cycle 0.321)
    latches BUS_ERRORS with a HOLD_STOP, the sensors being fresh; the good frames kept
    flowing meanwhile and no E2E error was counted."""
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S)

    def inject(bench_: Bench, plant_frames: list[can.Message]) -> None:
        if not bench_.controller.fault_history:
            bench_.sniffer.send(FORM_ERROR)

    bench.tap = inject
    bench.run_to(FAULT_AT_S + 0.05)
    faults = bench.controller.fault_history
    assert kinds(bench) == [FaultKind.BUS_ERRORS]
    assert faults[0].reaction is Reaction.HOLD_STOP
    assert faults[0].t_s == pytest.approx(FAULT_AT_S + 0.021, abs=1e-9)
    assert faults[0].cause.startswith("21 bus errors (error frames, malformed frames or lines")
    io = bench.controller.io
    assert io.bus_errors == 21 and io.e2e_errors == 0
    before = [c for c in bench.cycles if FAULT_AT_S <= c.t < faults[0].t_s]
    assert all_active(before) and all(c.rec.q_meas[0] is not None for c in before)


def test_a_foreign_valve_command_nulls_the_spools_and_blocks_reset_for_a_while(bench, config):
    """Another node sends VALVE_CMD_2 (id 0x202) after cycle 0.299 s: FOREIGN_COMMANDER
    latches in cycle 0.300, naming the message and id, NULL_SPOOLS in that cycle. Reset
    is refused until none came for foreign_frame_hold_s (1 s), then works."""
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S)
    bench.sniffer.send(protocol.encode(ValveCommand(2, ValveMode.NULL, 0.0, 5, 1)))
    bench.run_to(FAULT_AT_S + 0.05)
    c = bench.controller
    fault = c.fault_history[0]
    assert kinds(bench) == [FaultKind.FOREIGN_COMMANDER]
    assert fault.reaction is Reaction.NULL_SPOOLS
    assert fault.t_s == pytest.approx(FAULT_AT_S, abs=1e-9)
    assert fault.cause == (
        "a VALVE_CMD_2 frame (id 0x202) we did not send, this cycle: another commander on the bus"
    )
    assert all_null(since(bench.cycles, FAULT_AT_S))
    refusal = c.reset()
    assert refusal is not None and "FOREIGN_COMMANDER" in refusal and "1 s without one" in refusal
    hold = config.safety.foreign_frame_hold_s
    bench.run_to(FAULT_AT_S + hold - 2 * PERIOD_S)
    assert c.reset() is not None
    bench.run_to(FAULT_AT_S + hold + 2 * PERIOD_S)
    assert c.reset() is None and c.mode is Mode.IDLE
    assert c.io.foreign_frames == 1


def test_a_foreign_sync_refuses_arming(bench):
    """A SYNC (0x080) from another master while idle: no fault latches (nothing is
    commanded in IDLE), but arming is refused, naming it, for foreign_frame_hold_s."""
    bench.run_to(0.15)
    bench.sniffer.send(protocol.encode(protocol.Sync(9)))
    bench.step()
    refusal = bench.controller.arm()
    assert refusal is not None and "a SYNC frame (id 0x080) we did not send" in refusal
    assert bench.controller.fault_history == []


def test_a_sustained_false_reading_never_takes_the_estimate_beyond_the_workspace(config):
    """A 0.3 rad offset on alpha's transducer from 0.3 s while holding: the samples are
    refused (ESTIMATE_INVALID at 0.320 s, null). The estimate once ran away (19.9 rad at
    10 rad/s): fused after the gap with the covariance grown over it, the offset turned
    into a rate. Now it stays within the platform's reach, and the axis starts over,
    at rest, from the first sample the gate lets through: the rates stay those of a
    platform locked on its oil."""
    bench = Bench(config, event(config, "sensor_offset_step", axis="alpha", offset_rad=0.3))
    try:
        bench.start(hold_program())
        bench.run_to(3.0)
        bound = reachable_angle_bounds(bench.model)
        assert kinds(bench) == [FaultKind.ESTIMATE_INVALID]
        assert max(abs(c.rec.q_est[0]) for c in bench.cycles) <= bound[0]
        assert max(abs(c.rec.q_est[1]) for c in bench.cycles) <= bound[1]
        after = since(bench.cycles, FAULT_AT_S + 0.02)
        assert max(abs(c.rec.qd_est[0]) for c in after) < 0.5  # was 10.17 rad/s
        assert all_null(after)
    finally:
        bench.close()
