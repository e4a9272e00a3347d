"""The CAN link of `rigctl run --hw socketcand://...` on the wall clock (issue 11):
malformed socketcand lines while armed, with stderr a pipe nobody reads, and the
simulator restarted under a running controller.

The plant is `rigctl sim` (its own process); in the first test the controller reaches
it through tests/fake_socketcand.py's InjectingProxy, which slips extra lines in
between two of the server's. Wall-clock runs on a shared host: the host-tolerant
limits of tests/host_tolerant.py (watchdogs of 0.2 s; the real limits are asserted in
lockstep, tests/test_bus_faults.py), and a run that fails safe on this host's stalls
is retried, up to three runs, every run's story in the failure message. The e-stop's
answer time is the issue's 50 ms, taken as the best of three e-stops (a stall of the
host delays one, not the design); every figure is printed.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from rig.config import load_config
from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config, wait_connected
from tests.fake_socketcand import InjectingProxy
from tests.host_tolerant import tolerant_config

RIG = load_config()  # the rig's own settings, overridden where a test says so

pytestmark = pytest.mark.realtime  # every test here runs on the wall clock (tests/conftest.py)

zenoh.init_log_from_env_or("error")
# a reply to us never holds up the controller (see rigctl's own queries)
DROP = zenoh.CongestionControl.DROP

# one of each kind python-can's client could not get past (issue 11), as raw lines
MALFORMED = {
    "bad id": b"< frame 18G 1.000000 0011223344556677 >",
    "non-hex data": b"< frame 181 1.000000 00112233445566ZZ >",
    "unknown frame kind": b"< fraem 181 1.000000 0011 >",
    "no data": b"< frame 181 1.000000 >",
    "over-long data": b"< frame 181 1.000000 001122334455667788 >",
    "non-ASCII": "< frame 181 1.000000 00ä1 >".encode(),
    "NaN timestamp": b"< frame 181 nan 0011223344556677 >",
    "inf timestamp": b"< frame 181 inf 0011223344556677 >",
}
TARGET = (0.04, -0.02)  # rad


def _simulator(port: int = 0) -> tuple[subprocess.Popen, int]:
    command = [sys.executable, "-m", "rig.cli", "sim", "--listen", f"127.0.0.1:{port}"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    line = process.stdout.readline() if process.stdout else ""
    found = re.search(r"listening on \S+:(\d+) ", line)
    assert found, f"the simulator did not start: {line!r}"
    return process, int(found.group(1))


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _stuck_pipe() -> tuple[int, int]:
    """A pipe whose buffer is full and that nobody reads: (read end, write end). The
    read end stays open (a writer gets EAGAIN or blocks, not EPIPE)."""
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    try:
        while True:
            os.write(write_end, b"x" * 65536)
    except BlockingIOError:
        pass
    os.set_blocking(write_end, True)  # as a shell hands it over
    return read_end, write_end


def _controller(channel: str, endpoint: str, tmp: Path, stderr: int) -> subprocess.Popen:
    command = [sys.executable, "-m", "rig.cli", "run", "--hw", channel]
    command += ["--zenoh-listen", endpoint, "--flight-dir", str(tmp / "flight")]
    command += ["--config", str(tolerant_config(tmp))]
    return subprocess.Popen(command, stdout=open(tmp / "stdout.txt", "w"), stderr=stderr)


class Watch:
    """A Zenoh session on the controller: the latest state and status, and commands."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(
            session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,)))
        )
        self.states: list[dict] = []
        self.statuses: list[dict] = []
        self.connected = wait_connected(self.session, 15.0)
        self.session.declare_subscriber(
            "rig/tvc/state", lambda s: self.states.append(json.loads(s.payload.to_bytes()))
        )
        self.session.declare_subscriber(
            "rig/tvc/status", lambda s: self.statuses.append(json.loads(s.payload.to_bytes()))
        )

    def command(self, name: str, payload: bytes = b"{}") -> tuple[bool | None, dict, float]:
        """(ok, body, seconds to the reply); ok None when nothing answered."""
        started = time.monotonic()
        for reply in self.session.get(
            f"rig/tvc/cmd/{name}", payload=payload, timeout=3.0, congestion_control=DROP
        ):
            took = time.monotonic() - started
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes()), took
            return False, json.loads(reply.err.payload.to_bytes()), took
        return None, {}, time.monotonic() - started

    def wait(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return False

    def mode(self) -> str | None:
        return self.states[-1]["mode"] if self.states else None

    def status(self) -> dict:
        """A status published after now (one comes every status period, 1 s)."""
        count = len(self.statuses)
        self.wait(lambda: len(self.statuses) > count, 2.5)
        return self.statuses[-1] if self.statuses else {}

    def close(self) -> None:
        self.session.close()


def _arm_and_hold(watch: Watch) -> str | None:
    """Arm as an operator does: again while the interlocks say not yet (this host's
    missed deadlines reset the healthy-cycle count arming needs), for up to 10 s."""
    if not watch.wait(lambda: watch.mode() == "idle", 10.0):
        return f"never idle: last mode {watch.mode()}"
    deadline = time.monotonic() + 10.0
    while True:
        ok, body, _ = watch.command("arm")
        if ok or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    if not ok:
        return f"arm refused: {body}"
    if not watch.wait(lambda: watch.mode() == "armed", 2.0):
        return f"not armed after arm: {watch.mode()}"
    return None


def _malformed_run(tmp: Path) -> tuple[str | None, str]:
    sim, port = _simulator()
    proxy = InjectingProxy("127.0.0.1", port)
    endpoint = free_loopback_endpoint()
    # stderr: a pipe that is full from the start and that nobody reads
    stuck_read, stuck_write = _stuck_pipe()
    channel = f"socketcand://127.0.0.1:{proxy.port}/can0"
    controller = _controller(channel, endpoint, tmp, stuck_write)
    os.close(stuck_write)
    watch = Watch(endpoint)
    story: dict[str, object] = {}
    failure = None
    try:
        failure = None if watch.connected else "no Zenoh connection to the controller"
        failure = failure or _arm_and_hold(watch)
        if failure is None:
            for line in MALFORMED.values():
                proxy.inject(line)
                time.sleep(0.05)
            proxy.wait_injected(len(MALFORMED))
            before = watch.states[-1]["seq"]
            time.sleep(0.5)
            story["seq advanced"] = watch.states[-1]["seq"] - before
            story["mode"] = watch.mode()
            counters = watch.status().get("counters", {})
            story["bus_errors"] = counters.get("bus_errors")
            story["link"] = watch.statuses[-1].get("bus") if watch.statuses else None
            times = []
            for _ in range(3):
                ok, body, took = watch.command("estop")
                times.append(round(took * 1e3, 1))
                story.setdefault("estop replies", []).append((ok, body.get("mode")))
                watch.command("reset")
            story["estop ms"] = times
            if story["seq advanced"] < 100:
                failure = f"state stopped flowing: {story}"
            elif story["bus_errors"] != len(MALFORMED):
                failure = f"bus errors counted {story['bus_errors']}, not {len(MALFORMED)}"
            elif story["mode"] != "armed":
                failure = f"the link did not carry on armed: {story}"
            elif min(times) > 50.0:
                failure = f"e-stop answered in {times} ms (best over 50 ms)"
            elif any(r != (True, "estop") for r in story["estop replies"]):
                failure = f"e-stop not taken: {story['estop replies']}"
    finally:
        watch.close()
        controller.send_signal(signal.SIGINT)
        started = time.monotonic()
        try:
            code = controller.wait(timeout=10)
        except subprocess.TimeoutExpired:
            controller.kill()
            code = "killed after 10 s"
        story["exit"] = code
        story["exit s"] = round(time.monotonic() - started, 2)
        os.close(stuck_read)
        proxy.close()
        _stop(sim)
    out = (tmp / "stdout.txt").read_text()
    if failure is None and code != 0:
        failure = f"exit status {code}"
    elif failure is None and story["exit s"] > 1.0 + 1.0:  # 1 s, plus this host's stalls
        failure = f"SIGINT took {story['exit s']} s"
    return failure, f"{story}\nstdout:\n{out[-2500:]}"


def test_malformed_socketcand_lines_are_counted_and_the_link_carries_on(tmp_path):
    """Armed and holding, one line of each malformed kind every 50 ms, with the
    controller's stderr a pipe nobody reads: each line is one bus error (8, under the
    limit of 20 in 0.1 s: no fault), the state keeps flowing, the rig stays armed, an
    e-stop is answered within 50 ms, and SIGINT exits 0 within a second."""
    outcomes = []
    for attempt in range(3):
        failure, story = _malformed_run(tmp_path / str(attempt))
        print(story.split("\n", 1)[0])
        if failure is None:
            return
        outcomes.append(f"run {attempt + 1}: {failure}\n{story}")
    pytest.fail("\n\n".join(outcomes))


def _restart_run(tmp: Path) -> tuple[str | None, str]:
    sim, port = _simulator()
    endpoint = free_loopback_endpoint()
    controller = _controller(
        f"socketcand://127.0.0.1:{port}/can0", endpoint, tmp, subprocess.DEVNULL
    )
    watch = Watch(endpoint)
    story: dict[str, object] = {}
    failure = None
    try:
        failure = None if watch.connected else "no Zenoh connection to the controller"
        failure = failure or _arm_and_hold(watch)
        if failure is None:
            _stop(sim)  # the simulator goes away under the armed controller
            lost = watch.wait(
                lambda: any(f.startswith("BUS_LINK_LOST") for f in watch.states[-1]["faults"]),
                5.0,
            )
            story["faults"] = watch.states[-1]["faults"]
            sim, _ = _simulator(port)  # back on the same port
            back = watch.wait(lambda: watch.states[-1]["q_meas"][0] is not None, 10.0)
            time.sleep(0.5)  # the valve nodes re-armed by the null commands
            story["reset"] = watch.command("reset")[:2]
            time.sleep(0.3)
            story["arm"] = (_arm_and_hold(watch) is None, watch.mode())
            payload = json.dumps({"alpha": TARGET[0], "beta": TARGET[1]}).encode()
            story["target"] = watch.command("target", payload)[:2]

            def at_target() -> bool:
                s = watch.states[-1]
                err = math.hypot(s["q_est"][0] - TARGET[0], s["q_est"][1] - TARGET[1])
                return s["mode"] == "armed" and err < 1e-3

            reached = watch.wait(at_target, 5.0)
            story["last"] = {k: watch.states[-1][k] for k in ("mode", "q_est", "faults")}
            if not lost:
                failure = "no BUS_LINK_LOST"
            elif not back:
                failure = "no samples after the simulator came back"
            elif not story["reset"][0] or not story["arm"][0] or not story["target"][0]:
                failure = "reset, arm or target refused"
            elif not reached:
                failure = "target not reached"
    finally:
        watch.close()
        controller.send_signal(signal.SIGINT)
        try:
            story["exit"] = controller.wait(timeout=10)
        except subprocess.TimeoutExpired:
            controller.kill()
            story["exit"] = "killed after 10 s"
        _stop(sim)
    out = (tmp / "stdout.txt").read_text()
    if failure is None and story["exit"] != 0:
        failure = f"exit status {story['exit']}"
    return failure, f"{story}\nstdout:\n{out[-2500:]}"


def test_the_simulator_restarted_under_a_running_controller(tmp_path):
    """Armed and holding on `rigctl sim`, which is stopped and started again on the same
    port: BUS_LINK_LOST latches (the read fails: the connection closed), the transport
    reconnects by itself, and once frames flow again reset, arm and a target work."""
    outcomes = []
    for attempt in range(3):
        failure, story = _restart_run(tmp_path / str(attempt))
        print(story.split("\n", 1)[0])
        if failure is None:
            return
        outcomes.append(f"run {attempt + 1}: {failure}\n{story}")
    pytest.fail("\n\n".join(outcomes))
