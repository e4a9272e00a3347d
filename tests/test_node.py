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
from controller.zenoh_service import ZenohConfig, ZenohService, session_config
from plant_sim.scenario import parse_scenario
from rig.cli.run import Lockstep
from tests.conftest import free_zenoh_endpoint

zenoh.init_log_from_env_or("error")


class Client:
    """A client session; `ask` sends a query from a thread so the loop can keep stepping."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(session_config(ZenohConfig(listen=(), connect=(endpoint,))))
        deadline = time.monotonic() + 5.0
        while not list(self.session.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.01)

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
    endpoint = free_zenoh_endpoint()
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
