"""The service around the Controller (controller.node) in lockstep: commands arrive over
a real Zenoh session, are applied between cycles on simulated time, and are answered;
state and status are published; a fault writes a flight record named in its line.

The loop is stepped on simulated time while a client thread waits for its reply, so
what a command does is deterministic; only when it arrives depends on the network.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from controller.recorder import FlightRecorder, read_flight_csv
from controller.safety import Mode
from controller.trajectory import ConeSweep
from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ZenohService
from plant_sim.scenario import parse_scenario
from rig.cli.lockstep import Lockstep
from rig.config import config_hash, load_config
from rig.journal import Call, Event
from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config, wait_connected

RIG = load_config()  # the rig's own settings, overridden where a test says so

zenoh.init_log_from_env_or("error")
# a reply to us never holds up the controller (see rigctl's own queries)
DROP = zenoh.CongestionControl.DROP


class Client:
    """A client session; `ask` sends a query from a thread so the loop can keep stepping."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(
            session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,)))
        )
        wait_connected(self.session, 5.0)

    def ask(self, name: str, payload: bytes = b"{}", timeout_s: float = 5.0) -> dict:
        box: dict = {}

        def run() -> None:
            replies = []
            for reply in self.session.get(
                f"rig/tvc/cmd/{name}", payload=payload, timeout=timeout_s, congestion_control=DROP
            ):
                if reply.ok is not None:
                    replies.append((True, json.loads(reply.ok.payload.to_bytes())))
                else:
                    # the controller's refusal (JSON), or zenoh's own error (a timeout:
                    # no JSON): kept as it came, for the test's assertion to show
                    raw = reply.err.payload.to_bytes()
                    try:
                        replies.append((False, json.loads(raw)))
                    except ValueError:
                        replies.append((False, {"zenoh_error": raw.decode(errors="replace")}))
            box["replies"] = replies

        box["thread"] = threading.Thread(target=run, daemon=True)
        box["thread"].start()
        return box

    def close(self) -> None:
        self.session.close()


def serve_until_answered(ls: Lockstep, box: dict, max_cycles: int = 20000) -> list:
    """Step the loop (simulated time) until the client's query got its reply."""
    for _ in range(max_cycles):
        ls.step()
        if not box["thread"].is_alive():
            return box["replies"]
        time.sleep(0.0002)  # let zenoh's threads deliver the query and the reply
    raise AssertionError("no reply")


@pytest.fixture
def rig(config, tmp_path: Path) -> Iterator[tuple[Lockstep, Client]]:
    endpoint = free_loopback_endpoint()
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False))
    service.open()
    recorder = FlightRecorder(2000, directory=tmp_path)
    ls = Lockstep(config, zenoh=service, recorder=recorder)
    client = Client(endpoint)
    try:
        yield ls, client
    finally:
        client.close()
        ls.close()
        service.close()
        recorder.close(timeout=5.0)


@pytest.mark.realtime
def test_arm_target_and_refusals_over_zenoh(rig):
    ls, client = rig
    ls.run_for(0.05)
    # too early: fewer than 100 healthy cycles; the refusal says why and nothing moves.
    # The loop is held while the query crosses the network (milliseconds on loopback):
    # stepped meanwhile, it once passed 100 cycles first on a busy host, and armed
    asked = client.ask("arm")
    time.sleep(0.5)
    ((ok, body),) = serve_until_answered(ls, asked)
    assert not ok and "cycles since the last missed deadline" in body["error"], body
    assert ls.controller.mode is Mode.IDLE
    ls.run_for(0.1)
    ((ok, body),) = serve_until_answered(ls, client.ask("arm"))
    assert ok and body == {"v": 1, "ok": True, "command": "arm", "mode": "armed"}

    target = (math.radians(4.0), math.radians(-3.0))
    ((ok, body),) = serve_until_answered(
        ls, client.ask("target", json.dumps({"alpha": target[0], "beta": target[1]}).encode())
    )
    assert ok and body["mode"] == "running"
    records = ls.run_for(1.0)
    assert records[-1].mode is Mode.ARMED  # reached and holding
    truth = ls.simulator.true_angles()
    assert math.hypot(truth[0] - target[0], truth[1] - target[1]) < 0.5e-3

    # malformed and unreachable targets: error replies naming the problem; nothing changes
    before = ls.controller.trajectory.reference.q_ref
    for payload, words in (
        (b'{"alpha": 0.1}', "beta"),
        (b'{"alpha": NaN, "beta": 0.0}', "alpha"),
        (b'{"alpha": 0.1, "beta": 0.0, "gamma": 1}', "gamma"),
        (b'{"alpha": 0.0, "beta": 0.7}', "stroke"),
    ):
        ((ok, body),) = serve_until_answered(ls, client.ask("target", payload))
        assert not ok and words in body["error"], (payload, body)
    ls.run_for(0.2)
    assert ls.controller.trajectory.reference.q_ref == before
    assert ls.controller.mode is Mode.ARMED and ls.controller.faults == ()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_estop_over_zenoh_nulls_at_once_and_reset_releases_it(rig):
    ls, client = rig
    ls.run_for(0.15)
    assert ls.controller.arm() is None
    assert ls.controller.set_target(math.radians(8.0), 0.0) is None
    ls.run_for(0.05)  # moving
    assert ls.controller.mode is Mode.RUNNING and ls.controller.estimator.velocity[0] > 0.5
    ((ok, body),) = serve_until_answered(ls, client.ask("estop"))
    assert ok and body["mode"] == "estop"
    # the null frames went out when the command was taken; every cycle since: null
    node = ls.simulator.valves
    assert all(node[i].spool_command == 0.0 for i in (1, 2))
    records = ls.run_for(0.1)
    assert all(r.spool == (0.0, 0.0) and r.mode is Mode.ESTOP for r in records)
    assert any("ESTOP" in line for line in ls.log_lines)
    ((ok, body),) = serve_until_answered(ls, client.ask("reset"))
    assert ok and body["mode"] == "idle"
    # a motion command in IDLE is refused: arm first
    ((ok, body),) = serve_until_answered(ls, client.ask("target", b'{"alpha": 0.0, "beta": 0.0}'))
    assert not ok and "arm first" in body["error"]


@pytest.mark.lockstep
def test_a_fault_writes_a_flight_record_named_in_its_line(config, tmp_path):
    scenario = parse_scenario(
        """
        [[event]]
        at_s = 0.4
        fault = "supply_loss"
        ramp_s = 0.01
        """,
        config.plant.mismatch,
    )
    recorder = FlightRecorder(200, directory=tmp_path)
    try:
        with Lockstep(config, scenario, recorder=recorder, autostart=[]) as ls:
            ls.run_for(0.6)
            assert ls.controller.mode is Mode.FAULT
            lines = [line for line in ls.log_lines if line.startswith("FAULT")]
        assert len(lines) == 1 and "SUPPLY_LOST" in lines[0] and "flight record" in lines[0]
        path = Path(lines[0].rsplit("flight record ", 1)[1])
        assert recorder.join(timeout=10.0)
        rows = read_flight_csv(path)
        assert len(rows) == 200  # the last 200 cycles, the fault's the last one
        assert rows["mode"][-1] == "fault" and rows["mode"][-2] == "armed"
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert sidecar["reason"] == "supply_lost"
        # the configuration that ran, named (Lockstep gives the recorder its hash)
        assert sidecar["config_hash"] == config_hash(config)
    finally:
        recorder.close(timeout=5.0)


@pytest.mark.lockstep
def test_a_trajectory_fault_brakes_in_the_same_cycle_without_a_null(config):
    """TRAJECTORY_FAULT's reaction is HOLD_STOP: the stop's reference replaces the
    faulted one in the very cycle, so the valves go from motion to braking with no
    null between (a null would lock the platform hard, then the stop would drive)."""
    from controller.safety import FaultKind, Reaction
    from controller.trajectory import TrajectoryFault

    with Lockstep(config, autostart=[]) as ls:
        ls.run_for(0.15)
        assert ls.controller.set_target(math.radians(10.0), 0.0) is None
        ls.run_for(0.06)  # moving fast
        assert ls.controller.estimator.velocity[0] > 1.0
        ls.controller.trajectory._set_fault(TrajectoryFault.ERROR, "injected for the test")
        records = ls.run_for(0.6)
        faults = ls.controller.fault_history
        assert [(f.kind, f.reaction) for f in faults] == [
            (FaultKind.TRAJECTORY_FAULT, Reaction.HOLD_STOP)
        ]
        latch = next(i for i, r in enumerate(records) if r.mode is Mode.FAULT)
        assert records[latch].segment == "stop" and records[latch].spool != (0.0, 0.0)
        nulled = next(i for i, r in enumerate(records) if r.spool == (0.0, 0.0))
        assert nulled > latch + 10  # braked under control, then null at rest
        assert abs(records[nulled].qd_est[0]) < 0.05


@pytest.mark.lockstep
def test_a_trajectory_faults_cycle_runs_the_law_once_on_the_stops_first_step(config, monkeypatch):
    """1 ms lockstep cycles: in the cycle a trajectory fault latches, the control law
    runs once, on the stop's first step (the faulted step gave no reference), as in
    every other cycle before and after it."""
    from controller.trajectory import TrajectoryFault

    calls: list[int] = []

    with Lockstep(config, autostart=[]) as ls:
        law = ls.controller.law_step

        def counted(*args, **kwargs):
            calls.append(1)
            return law(*args, **kwargs)

        ls.run_for(0.15)
        assert ls.controller.set_target(math.radians(10.0), 0.0) is None
        ls.run_for(0.06)
        monkeypatch.setattr(ls.controller, "law_step", counted)
        per_cycle = []
        for k in range(5):
            if k == 2:
                ls.controller.trajectory._set_fault(TrajectoryFault.ERROR, "injected")
            calls.clear()
            record = ls.step()
            per_cycle.append((len(calls), record.mode, record.segment))
    assert [n for n, _, _ in per_cycle] == [1, 1, 1, 1, 1]
    assert per_cycle[2][1:] == (Mode.FAULT, "stop") and per_cycle[1][1] is Mode.RUNNING


@pytest.mark.lockstep
def test_an_exception_in_the_cycle_nulls_latches_and_the_service_goes_on(config, monkeypatch):
    with Lockstep(config, autostart=[]) as ls:
        ls.run_for(0.15)
        assert ls.controller.set_target(math.radians(5.0), 0.0) is None
        ls.run_for(0.05)

        def broken(*args, **kwargs):
            raise ZeroDivisionError("injected for the test")

        monkeypatch.setattr(ls.controller, "law_step", broken)
        assert ls.step() is None  # the node caught it
        assert ls.controller.mode is Mode.FAULT
        assert ls.controller.faults == ("INTERNAL_ERROR: ZeroDivisionError: injected for the test",)
        assert ls.simulator.valves[1].last_mode.name == "NULL"
        line = [x for x in ls.log_lines if x.startswith("FAULT")][-1]
        assert "INTERNAL_ERROR" in line and "null_spools" in line
        monkeypatch.undo()
        records = ls.run_for(0.3)
        assert all(r.spool == (0.0, 0.0) for r in records)
        assert ls.controller.reset() is None and ls.controller.mode is Mode.IDLE


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_long_program_is_checked_off_the_loop(config, tmp_path):
    """A program's whole check costs up to ~1 ms a target: with the checker thread it
    is planned by the checker's own generator, never on the loop, and then runs."""
    from controller.node import ControllerNode

    endpoint = free_loopback_endpoint()
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False))
    service.open()
    client = Client(endpoint)
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(ls.controller, zenoh=service, check_off_loop=True)
            assert ls.node.checker.wait_ready(60.0)
            ls.run_for(0.15)
            assert ls.controller.mode is Mode.IDLE and ls.controller.arm() is None
            items = [
                {"target": {"alpha": 0.02 * (i % 3), "beta": -0.01 * (i % 2)}, "dwell_s": 0.0}
                for i in range(200)
            ]
            checks = {"loop": 0}
            original = ls.controller.trajectory._check_all

            def counting(*args):
                checks["loop"] += 1
                return original(*args)

            ls.controller.trajectory._check_all = counting
            box = client.ask("program", json.dumps(items).encode())
            replies = serve_until_answered(ls, box)
            assert replies[0][0], replies
            # checked by the checker's process; the loop's generator never planned it
            assert checks == {"loop": 0} and ls.node.checker.pid != os.getpid()
            assert ls.controller.mode is Mode.RUNNING
            assert len(ls.controller.trajectory.program) == 200
            ls.node.close()
    finally:
        client.close()
        service.close()


def _paced(ls: Lockstep, box: dict, max_cycles: int = 30000) -> list:
    """Step about as fast as real time (one period of wall time a step) until the
    client's query got its reply: the checker thread then works at its real speed
    against the loop's steps, as in `rigctl run`."""
    next_at = time.monotonic()
    for _ in range(max_cycles):
        ls.step()
        if not box["thread"].is_alive():
            return box["replies"]
        next_at += ls.period_s
        time.sleep(max(0.0, next_at - time.monotonic()))
    raise AssertionError("no reply")


@pytest.mark.realtime
def test_a_1000_item_program_sent_while_moving_is_taken_over_at_its_step(config):
    """A 1000-target program sent over Zenoh while a cone is swept (the reference moving
    at ~1 rad/s): parsed on zenoh's thread, checked in the checker's process from the
    state the loop's reference reaches `lead` steps ahead (never in the loop's process:
    the cycle only compares two states), and started right after that step: the
    reference goes on without a jump, from exactly the state it was checked from."""
    from controller.node import ControllerNode

    endpoint = free_loopback_endpoint()
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=True))
    service.open()
    client = Client(endpoint)
    journal: list[Event] = []
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(
                ls.controller, zenoh=service, check_off_loop=True, journal=journal.append
            )
            assert ls.node.checker.wait_ready(60.0)
            ls.run_for(0.15)
            cone = ConeSweep(math.radians(10.0), 2.0 * math.pi, 20.0)
            assert ls.controller.arm() is None and ls.controller.run_program([cone]) is None
            ls.run_for(0.4)  # on the cone: moving
            assert ls.controller.trajectory.segment.value == "cone_sweep"
            on_the_loop: list[int] = []
            original_check = ls.controller.trajectory._check_all

            def watched(*args):
                on_the_loop.append(threading.get_ident())
                return original_check(*args)

            ls.controller.trajectory._check_all = watched
            taken_over: list[tuple] = []  # the loop's reference state at the take-over
            original_start = ls.controller.trajectory.start_checked

            def start_checked(items):
                taken_over.append(ls.controller.trajectory.current_state())
                original_start(items)

            ls.controller.trajectory.start_checked = start_checked
            items = [
                {"target": {"alpha": 0.02 * (i % 3), "beta": -0.01 * (i % 2)}, "dwell_s": 0.0}
                for i in range(1000)
            ]
            # a 1000-item check takes ~0.35 s in the checker's process, and the paced loop
            # must then reach the step it was checked for: on a loaded 2-core host that
            # took longer than a 5 s query (a loose real-time smoke test: room to spare)
            box = client.ask("program", json.dumps(items).encode(), timeout_s=30.0)
            replies = _paced(ls, box)
            assert replies[0][0], replies
            # checked in the checker's process, never in this one (the loop's)
            assert on_the_loop == [] and ls.node.checker.pid != os.getpid()
            assert len(ls.controller.trajectory.program) == 1000
            started = [e for e in journal if isinstance(e, Call) and e.cmd == "start_checked"]
            assert len(started) == 1 and started[0].refusal is None
            (state,) = taken_over
            checked_from = started[0].details["start"]
            assert abs(state[1][0]) + abs(state[1][1]) > 0.5  # still moving then
            for now, planned in zip(state, checked_from, strict=True):
                assert max(abs(a - b) for a, b in zip(now, planned, strict=True)) < 1e-9
            # no jump: the reference's next step moves by about its velocity times a period
            before = ls.controller.trajectory.reference.q_ref
            after = ls.step().q_ref
            assert math.dist(before, after) < 3.0 * ls.period_s
            ls.node.close()
    finally:
        client.close()
        service.close()


CHARACTERISATION_PROGRAM = [  # every characterisation item, small and slow (rad, Hz, s)
    {"stepped_sine": {"alpha_amplitude": 0.002, "beta_amplitude": 0.0,
                      "frequencies_hz": [2.0, 4.0], "settling_cycles": 1,
                      "measuring_cycles": 1}},
    {"swept_sine": {"alpha_amplitude": 0.0, "beta_amplitude": 0.002,
                    "start_frequency_hz": 1.0, "end_frequency_hz": 4.0, "duration_s": 1.0,
                    "spacing": "logarithmic"}},
    {"triangle": {"alpha_amplitude": 0.01, "beta_amplitude": 0.0, "rate": 0.05,
                  "cycles": 1}},
    {"hold": {"alpha": 0.005, "beta": -0.005, "duration_s": 0.2}},
    {"sine": {"alpha_amplitude": 0.002, "beta_amplitude": 0.002, "frequency_hz": 2.0,
              "cycles": 1, "beta_phase": 1.5707963267948966}},
]  # fmt: skip


@pytest.mark.realtime
def test_a_characterisation_program_sent_while_on_a_sine_is_checked_off_the_loop(config):
    """A program of every characterisation item (a stepped sine, a swept sine, a
    triangle, a hold, a sine) sent over Zenoh while the platform is on a sine (the
    reference moving, 1 ms lockstep steps paced at about real time): checked in the
    checker's process from the state the loop's reference reaches ahead, started at that
    step from exactly that state without a jump, and then run through every item's
    segments in order to the end, no fault."""
    from controller.node import ControllerNode
    from rig.program import Sine

    endpoint = free_loopback_endpoint()
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=True))
    service.open()
    client = Client(endpoint)
    journal: list[Event] = []
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(
                ls.controller, zenoh=service, check_off_loop=True, journal=journal.append
            )
            assert ls.node.checker.wait_ready(60.0)
            ls.run_for(0.15)
            sine = Sine(0.02, 0.0, 1.0, 20)
            assert ls.controller.arm() is None and ls.controller.run_program([sine]) is None
            ls.run_for(1.0)  # on the sine: moving
            assert ls.controller.trajectory.segment.value == "sine"
            on_the_loop: list[int] = []
            original_check = ls.controller.trajectory._check_all

            def watched(*args):
                on_the_loop.append(threading.get_ident())
                return original_check(*args)

            ls.controller.trajectory._check_all = watched
            taken_over: list[tuple] = []
            original_start = ls.controller.trajectory.start_checked

            def start_checked(items):
                taken_over.append(ls.controller.trajectory.current_state())
                original_start(items)

            ls.controller.trajectory.start_checked = start_checked
            box = client.ask("program", json.dumps(CHARACTERISATION_PROGRAM).encode(), 30.0)
            replies = _paced(ls, box)
            assert replies[0][0], replies
            assert on_the_loop == [] and ls.node.checker.pid != os.getpid()
            started = [e for e in journal if isinstance(e, Call) and e.cmd == "start_checked"]
            assert len(started) == 1 and started[0].refusal is None
            (state,) = taken_over
            assert abs(state[1][0]) > 0.01  # still moving then (the sine's peak 0.126 rad/s)
            for now, planned in zip(state, started[0].details["start"], strict=True):
                assert max(abs(a - b) for a, b in zip(now, planned, strict=True)) < 1e-9
            before = ls.controller.trajectory.reference.q_ref
            after = ls.step().q_ref
            assert math.dist(before, after) < 3.0 * ls.period_s
            phases: list[str] = []
            for _ in range(20000):
                record = ls.step()
                phase = record.segment.split(" ", 1)[-1]
                if not phases or phases[-1] != phase:
                    phases.append(phase)
                if ls.controller.trajectory.done:
                    break
            assert ls.controller.trajectory.done, phases
            assert ls.controller.fault_history == []
            wanted = ["sine_approach", "sine", "sine_stop", "sine_approach", "sine", "sine_stop",
                      "sweep_approach", "sweep", "sweep_stop",
                      "triangle_approach", "triangle", "triangle_stop",
                      "hold_approach", "hold", "sine_approach", "sine", "sine_stop"]  # fmt: skip
            seen = iter(phases)
            assert all(w in seen for w in wanted), phases  # in this order
            ls.node.close()
    finally:
        client.close()
        service.close()


def _within(condition, timeout_s: float = 5.0) -> bool:
    """Whether condition() holds within timeout_s (polled): for what travels over
    Zenoh, whose delivery time is the host's."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_estop_goes_first_and_the_others_wait_their_turn(config):
    """Six targets and then an e-stop arrive while the loop is not stepping: the next
    step applies the e-stop first (the spools null in that step), then two of the
    targets (commands_per_cycle = 2), refused in ESTOP; the other four wait for the
    following steps, two a step."""
    from controller.node import ControllerNode

    endpoint = free_loopback_endpoint()
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=True))
    service.open()
    client = Client(endpoint)
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(ls.controller, zenoh=service, commands_per_cycle=2)
            ls.run_for(0.15)
            assert ls.controller.arm() is None
            target = json.dumps({"alpha": 0.01, "beta": 0.0}).encode()
            boxes = [client.ask("target", target) for _ in range(6)]
            assert _within(lambda: service.waiting == 6)  # all six queued, none taken
            estop = client.ask("estop")
            assert _within(lambda: service.waiting == 7)

            def answered() -> int:
                return sum(not b["thread"].is_alive() for b in boxes)

            time.sleep(0.2)
            assert answered() == 0 and estop["thread"].is_alive()
            ls.step()
            assert ls.controller.mode is Mode.ESTOP
            assert _within(lambda: answered() == 2 and not estop["thread"].is_alive())
            assert estop["replies"][0][0] and estop["replies"][0][1]["mode"] == "estop"
            time.sleep(0.2)  # no more answers come without a step
            assert answered() == 2 and service.waiting == 4
            ls.step()
            assert _within(lambda: answered() == 4)
            ls.step()
            assert _within(lambda: answered() == 6)
            for box in boxes:
                ((ok, body),) = box["replies"]
                assert not ok and body["error"].startswith("ESTOP: latched ESTOP")
    finally:
        client.close()
        service.close()


@pytest.mark.lockstep
def test_a_flight_record_that_cannot_be_written_is_said_and_never_listed(config, tmp_path):
    """Supply lost at 0.4 s with the flight directory read-only: the FAULT line names the
    record being written; within 0.1 s of the recorder's failure a line says it was NOT
    written and why; the status lists it under evidence.flight_records_failed, never
    under flight_records."""
    from tests.test_recorder import _unwritable_directory

    scenario = parse_scenario(
        """
        [[event]]
        at_s = 0.4
        fault = "supply_loss"
        ramp_s = 0.01
        """,
        config.plant.mismatch,
    )
    recorder = FlightRecorder(200, directory=_unwritable_directory(tmp_path))
    try:
        with Lockstep(config, scenario, recorder=recorder, autostart=[]) as ls:
            ls.run_for(0.45)
            assert ls.controller.mode is Mode.FAULT
            assert recorder.join(timeout=10.0)
            ls.run_for(0.15)
            failed = [line for line in ls.log_lines if "NOT written" in line]
            assert len(failed) == 1 and failed[0].startswith("flight record ")
            status = json.loads(ls.node.status_payload(ls.node.last_record))
            assert status["flight_records"] == []
            (entry,) = status["evidence"]["flight_records_failed"]
            assert entry["path"].endswith(".csv") and entry["error"]
    finally:
        recorder.close(timeout=5.0)


class _Asked:
    """A command as the node sees one (controller.zenoh_service.PendingCommand's
    face), keeping its answer."""

    def __init__(self, command: str, parsed) -> None:
        self.command = command
        self.parsed = parsed
        self.answers: list[tuple[bool, dict]] = []

    def reply_ok(self, **fields) -> bool:
        self.answers.append((True, fields))
        return True

    def reply_error(self, reason, **fields) -> bool:
        self.answers.append((False, {"error": str(reason), **fields}))
        return True


class _Inbox:
    """The node's Zenoh face, with commands put in by the test."""

    keys = type("Keys", (), {"rig_id": "tvc"})()

    def __init__(self) -> None:
        self.waiting: list[_Asked] = []

    def publish_state(self, *args) -> bool:
        return True

    def status_wanted(self, key) -> bool:
        return False

    def publish_status(self, *args, **kwargs) -> bool:
        return True

    def take_commands(self, max_count: int) -> list[_Asked]:
        taken, self.waiting = self.waiting[:max_count], self.waiting[max_count:]
        return taken


def _until(ls: Lockstep, done, max_steps: int = 20000) -> None:
    """Step (paced like real time) until done()."""
    next_at = time.monotonic()
    for _ in range(max_steps):
        if done():
            return
        ls.step()
        next_at += ls.period_s
        time.sleep(max(0.0, next_at - time.monotonic()))
    raise AssertionError("never done")


@pytest.fixture
def checked(config):
    """A lockstep rig whose node checks programs on its thread, armed, and the inbox."""
    from controller.node import ControllerNode

    inbox = _Inbox()
    with Lockstep(config, autostart=[]) as ls:
        ls.node = ControllerNode(ls.controller, zenoh=inbox, check_off_loop=True)
        assert ls.node.checker.wait_ready(60.0)  # a process: a second or two to start
        ls.run_for(0.15)
        assert ls.controller.arm() is None
        yield ls, inbox
        ls.node.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_program_sent_before_a_disarm_never_starts_after_the_next_arm(checked):
    """A program sent while a move runs, then a disarm (a stop, then idle) before its
    check comes back, then arm again: the program is refused, never started, although
    the rig is armed by the time it could start (it was meant for the rig as it was)."""
    from controller.trajectory import Target

    ls, inbox = checked
    assert ls.controller.set_target(0.25, -0.1) is None
    ls.run_for(0.05)  # moving
    program = _Asked("program", [Target(0.0, 0.0, 0.0)])
    inbox.waiting.append(program)
    ls.step()  # taken: handed to the checker
    assert ls.controller.disarm() is None
    _until(ls, lambda: ls.controller.mode is Mode.IDLE)
    _until(ls, lambda: ls.controller.arm() is None)
    _until(ls, lambda: program.answers != [])
    ((ok, body),) = program.answers
    assert not ok and body["error"].startswith("motion stopped since the program was sent")
    assert ls.controller.mode is Mode.ARMED
    assert ls.controller.trajectory.program == ()  # held where it was armed


@pytest.mark.realtime
def test_a_program_waiting_for_its_step_is_refused_at_once_by_an_estop(checked):
    """A program checked ahead while the reference moves waits for its step; an e-stop
    meanwhile answers it at once (refused), without waiting for that step."""
    from controller.trajectory import Target

    ls, inbox = checked
    assert ls.controller.set_target(0.25, -0.1) is None
    ls.run_for(0.05)
    program = _Asked("program", [Target(0.0, 0.0, 0.0)])
    inbox.waiting.append(program)
    _until(ls, lambda: bool(ls.node._waiting))  # checked, waiting for its step
    ls.controller.estop()
    ls.step()
    ((ok, body),) = program.answers
    assert not ok and "motion stopped" in body["error"]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_an_older_program_never_replaces_a_newer_one(checked):
    """Programs take over in the order they were sent: the check of the first may come
    back after the second started (a long check), and is then refused, superseded."""
    from controller.node import CheckJob, CheckResult
    from controller.trajectory import Target

    ls, _ = checked
    node, controller = ls.node, ls.controller
    snapshot = controller.trajectory.snapshot()
    assert snapshot.settled  # holding: a checked program starts from the state as it is
    first = _Asked("program", [Target(0.05, 0.0, 0.0)])
    second = _Asked("program", [Target(-0.05, 0.0, 0.0)])

    def checked_result(asked, order):
        job = CheckJob(asked, tuple(asked.parsed), snapshot, 0, order, controller.motion_epoch)
        return CheckResult(job, job.items, snapshot.current, None, None, None)

    node._take_check(checked_result(second, 1))
    node._take_check(checked_result(first, 0))
    assert second.answers[0][0] and controller.trajectory.program == tuple(second.parsed)
    ((ok, body),) = first.answers
    assert not ok and body["error"] == "superseded by a program sent after it"


@pytest.mark.realtime
def test_a_program_sent_during_a_move_takes_over_from_the_state_it_was_checked_from(checked):
    """The reference in the middle of a state-to-state move (where a copy's fresh ruckig
    plan may differ from the loop's): the program starts only from the very state it
    was checked from, after one or more checks, and is answered ok."""
    from controller.trajectory import Target

    ls, inbox = checked
    controller = ls.controller
    assert controller.set_target(0.3, -0.15) is None
    ls.run_for(0.03)
    assert controller.trajectory.segment.value == "move"
    taken_over: list[tuple] = []
    original = controller.trajectory.start_checked

    def start_checked(items):
        taken_over.append(controller.trajectory.current_state())
        original(items)

    controller.trajectory.start_checked = start_checked
    journal: list[Event] = []
    ls.node.journal = journal.append
    program = _Asked("program", [Target(-0.1, 0.05, 0.0)])
    inbox.waiting.append(program)
    _until(ls, lambda: program.answers != [])
    assert program.answers[0][0], program.answers
    (state,) = taken_over
    (event,) = [e for e in journal if isinstance(e, Call) and e.cmd == "start_checked"]
    assert abs(state[1][0]) > 0.1  # still moving when it took over
    for now, planned in zip(state, event.details["start"], strict=True):
        assert max(abs(a - b) for a, b in zip(now, planned, strict=True)) < 1e-9


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_runs_path_parses_targets_and_programs_in_the_checkers_process(config):
    """As `rigctl run` has it, but with nothing parsed on zenoh's thread
    (ServiceConfig.parse_motion_up_to_bytes 0; `rigctl run` keeps payloads up to 4 KiB
    there): the service hands a program's payload on unread, the checker's process
    parses and checks it. A malformed one is refused there, naming the field; a good
    one starts; neither is decoded in the loop's process (telemetry.parse_program never
    called here)."""
    from controller.node import ControllerNode
    from rig import telemetry

    endpoint = free_loopback_endpoint()
    service = ZenohService(
        ServiceConfig.from_rig(
            RIG, listen=(endpoint,), command_callbacks=True, parse_motion_up_to_bytes=0
        )
    )
    service.open()
    client = Client(endpoint)
    decoded_here: list[int] = []
    original = telemetry.parse_program
    telemetry.parse_program = lambda *a, **k: decoded_here.append(1) or original(*a, **k)
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(ls.controller, zenoh=service, check_off_loop=True)
            assert ls.node.checker.wait_ready(60.0)
            ls.run_for(0.15)
            assert ls.controller.arm() is None
            bad = [
                {"target": {"alpha": 0.01, "beta": 0.0}},
                {"cone": {"theta": 0.1, "phi_rate": 1.0, "turns": -1}},
            ]
            ((ok, body),) = serve_until_answered(
                ls, client.ask("program", json.dumps(bad).encode())
            )
            assert not ok and body["field"] == "program[1].cone.turns", body
            assert body["error"].startswith("program[1].cone.turns = -1.0")
            good = [{"target": {"alpha": 0.02, "beta": -0.01}, "dwell_s": 0.1}]
            ((ok, body),) = serve_until_answered(
                ls, client.ask("program", json.dumps(good).encode())
            )
            assert ok and body["mode"] == "running", body
            assert ls.controller.trajectory.program[0].alpha_rad == 0.02
            ((ok, body),) = serve_until_answered(ls, client.ask("target", b'{"alpha": 0.0}'))
            assert not ok and body["error"] == "target: payload: missing field 'beta'", body
            assert body["field"] == "beta"
            assert decoded_here == []
            ls.node.close()
    finally:
        telemetry.parse_program = original
        client.close()
        service.close()
