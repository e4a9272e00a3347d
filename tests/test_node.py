"""The service around the Controller (controller.node) in lockstep: commands arrive over
a real Zenoh session, are applied between cycles on simulated time, and are answered;
state and status are published; a fault writes a flight record named in its line.

The loop is stepped on simulated time while a client thread waits for its reply, so
what a command does is deterministic; only when it arrives depends on the network.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from controller.recorder import FlightRecorder, read_flight_csv
from controller.safety import Mode
from controller.zenoh_service import (
    ZenohConfig,
    ZenohService,
    free_loopback_endpoint,
    session_config,
    wait_connected,
)
from plant_sim.scenario import parse_scenario
from rig.cli.run import Lockstep

zenoh.init_log_from_env_or("error")


class Client:
    """A client session; `ask` sends a query from a thread so the loop can keep stepping."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(session_config(ZenohConfig(listen=(), connect=(endpoint,))))
        wait_connected(self.session, 5.0)

    def ask(self, name: str, payload: bytes = b"{}") -> dict:
        box: dict = {}

        def run() -> None:
            replies = []
            for reply in self.session.get(f"rig/tvc/cmd/{name}", payload=payload, timeout=5.0):
                if reply.ok is not None:
                    replies.append((True, json.loads(reply.ok.payload.to_bytes())))
                else:
                    replies.append((False, json.loads(reply.err.payload.to_bytes())))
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
    service = ZenohService(ZenohConfig(listen=(endpoint,), command_callbacks=False))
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


def test_arm_target_and_refusals_over_zenoh(rig):
    ls, client = rig
    ls.run_for(0.05)
    # too early: fewer than 100 healthy cycles; the refusal says why and nothing moves
    ((ok, body),) = serve_until_answered(ls, client.ask("arm"))
    assert not ok and "cycles since the last missed deadline" in body["error"]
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
        assert rows["mode"][-1] == "FAULT" and rows["mode"][-2] == "ARMED"
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert sidecar["reason"] == "supply_lost"
    finally:
        recorder.close(timeout=5.0)


def test_a_trajectory_fault_brakes_in_the_same_cycle_without_a_null(config):
    """TRAJECTORY_FAULT's reaction is HOLD_STOP: the stop's reference replaces the
    faulted one in the very cycle, so the valves go from motion to braking with no
    null between (a null would lock the platform hard, then the stop would drive)."""
    from controller.safety import FaultKind, Reaction
    from controller.trajectory import Fault as TrajectoryFault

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


def test_an_exception_in_the_cycle_nulls_latches_and_the_service_goes_on(config, monkeypatch):
    import controller.service as service

    with Lockstep(config, autostart=[]) as ls:
        ls.run_for(0.15)
        assert ls.controller.set_target(math.radians(5.0), 0.0) is None
        ls.run_for(0.05)

        def broken(*args, **kwargs):
            raise ZeroDivisionError("injected for the test")

        monkeypatch.setattr(service, "control", broken)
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


def test_a_long_program_is_checked_off_the_loop(config, tmp_path):
    """A program's whole check costs up to ~1 ms a target: with the checker thread it
    is planned by the checker's own generator, never on the loop, and then runs."""
    from controller.node import ControllerNode

    endpoint = free_loopback_endpoint()
    service = ZenohService(ZenohConfig(listen=(endpoint,), command_callbacks=False))
    service.open()
    client = Client(endpoint)
    try:
        with Lockstep(config, autostart=[]) as ls:
            ls.node = ControllerNode(ls.controller, zenoh=service, check_in_thread=True)
            ls.run_for(0.15)
            assert ls.controller.mode is Mode.IDLE and ls.controller.arm() is None
            items = [
                {"target": {"alpha": 0.02 * (i % 3), "beta": -0.01 * (i % 2)}, "dwell_s": 0.0}
                for i in range(200)
            ]
            checks = {"loop": 0, "checker": 0}

            def counting(generator, who):
                original = generator._check_all

                def wrapper(*args):
                    checks[who] += 1
                    return original(*args)

                generator._check_all = wrapper

            counting(ls.controller.trajectory, "loop")
            counting(ls.node.checker._generator, "checker")
            box = client.ask("program", json.dumps(items).encode())
            replies = serve_until_answered(ls, box)
            assert replies[0][0], replies
            # checked once, by the checker's own generator; the loop's never planned it
            assert checks == {"loop": 0, "checker": 1}
            assert ls.controller.mode is Mode.RUNNING
            assert len(ls.controller.trajectory.program) == 200
            ls.node.close()
    finally:
        client.close()
        service.close()
