"""`rigctl sim --listen` in its own process, reached with python-can's socketcand client
exactly as a remote socketcand daemon would be (a short real-time smoke test)."""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import time

import can
import cantools
import pytest

from rig import protocol
from rig.protocol import Sync, ValveCommand, ValveMode

pytestmark = pytest.mark.realtime  # every test here runs on the wall clock (tests/conftest.py)

STARTUP_TIMEOUT_S = 60.0  # the first run compiles the plant's physics
SIM = [sys.executable, "-m", "rig.cli", "sim"]


class _Output:
    """A process's stdout (bytes, unbuffered), read with a deadline: a simulator that
    hangs fails the test instead of hanging it."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.fd = proc.stdout.fileno()
        self.text = ""

    def until(self, pattern: str, timeout_s: float) -> re.Match | None:
        """The first match of `pattern` in what it printed, reading until then (None at
        EOF or after timeout_s)."""
        deadline = time.monotonic() + timeout_s
        while (found := re.search(pattern, self.text)) is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self.fd], [], [], remaining)[0]:
                return None
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                return None
            self.text += chunk.decode(errors="replace")
        return found

    def rest(self, timeout_s: float) -> str:
        """Everything it printed, up to EOF (or timeout_s)."""
        self.until(r"(?!)", timeout_s)  # a pattern that never matches: read to the end
        return self.text


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


@pytest.fixture
def sim_process():
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0", "--duration", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        bufsize=0,  # read with os.read after select: no buffer of Python's between
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        output = _Output(proc)
        match = output.until(r"listening on 127\.0\.0\.1:(\d+)", STARTUP_TIMEOUT_S)
        if match is None:
            pytest.fail(f"rigctl sim did not start: {output.text[-2000:]!r}")
        yield proc, int(match.group(1)), output
    finally:
        _end(proc)


def test_socketcand_client_exchanges_frames_with_the_simulator(sim_process):
    # python-can's own client on purpose: the simulator speaks the protocol as a real
    # socketcand daemon does (the controller uses rig.socketcand's client)
    proc, port, output = sim_process
    database = cantools.database.load_file(protocol.DBC_PATH)
    bus = can.Bus(
        interface="socketcand", host="127.0.0.1", port=port, channel="can0", tcp_tune=True
    )
    received = []
    try:
        for k in range(300):  # ~0.6 s of SYNC and commands at ~500 Hz
            bus.send(protocol.encode(Sync(k % 256)))
            bus.send(protocol.encode(ValveCommand(1, ValveMode.ACTIVE, 0.05, k % 16, k % 256)))
            bus.send(protocol.encode(ValveCommand(2, ValveMode.ACTIVE, 0.0, k % 16, k % 256)))
            deadline = time.monotonic() + 0.002
            while (frame := bus.recv(timeout=max(0.0, deadline - time.monotonic()))) is not None:
                received.append(frame)
                if time.monotonic() >= deadline:
                    break
        end = time.monotonic() + 0.2
        while time.monotonic() < end and (frame := bus.recv(timeout=0.05)) is not None:
            received.append(frame)
    finally:
        bus.shutdown()

    by_id: dict[int, list[can.Message]] = {}
    for frame in received:
        by_id.setdefault(frame.arbitration_id, []).append(frame)
    alpha = by_id.get(protocol.TRANSDUCER_IDS[protocol.Axis.ALPHA], [])
    beta = by_id.get(protocol.TRANSDUCER_IDS[protocol.Axis.BETA], [])
    assert len(alpha) >= 200 and len(beta) >= 200, {hex(k): len(v) for k, v in by_id.items()}
    # the frames decode with the DBC through cantools, as any other tool would read them
    for frame in alpha[-20:] + beta[-20:]:
        values = database.decode_message(frame.arbitration_id, frame.data)
        assert set(values) >= {"crc", "counter", "status", "angle", "sync_counter"}
        assert abs(values["angle"]) < 0.5
        assert isinstance(protocol.decode(frame), protocol.TransducerSample)
    # actuator 1 was driven open: beta (which it drives) moved; valve node 1 reported
    # ACTIVE while commanded, then FAILSAFE once the commands stopped (the 20 ms command
    # timeout of config/rig.toml, [valve] command_timeout_s)
    first = database.decode_message(beta[0].arbitration_id, beta[0].data)["angle"]
    last = database.decode_message(beta[-1].arbitration_id, beta[-1].data)["angle"]
    assert last - first > 0.005
    statuses = [protocol.decode(f) for f in by_id.get(protocol.VALVE_STATUS_IDS[1], [])]
    states = [s.state for s in statuses]
    assert protocol.ValveState.ACTIVE in states
    assert states[-1] is protocol.ValveState.FAILSAFE
    assert protocol.HPU_STATUS_ID in by_id

    proc.send_signal(signal.SIGTERM)
    out = output.rest(10.0)
    assert proc.wait(timeout=10) == 0  # (the fixture kills it, if it is still there)
    assert "plant simulator stopped" in out


@pytest.mark.loop_free
def test_bad_listen_address_is_one_line_and_exit_2():
    result = subprocess.run(
        [sys.executable, "-m", "rig.cli", "sim", "--listen", "nonsense"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "expected HOST:PORT" in result.stderr


def _start_with_lifeline(*extra: str) -> tuple[subprocess.Popen, int]:
    """`rigctl sim --parent-fd FD` as `rigctl run --sim` starts it: this process holds
    the pipe's write end (returned), the child its read end."""
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(
        [*SIM, "--listen", "127.0.0.1:0", "--parent-fd", str(read_end), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        bufsize=0,
        pass_fds=(read_end,),
    )
    os.close(read_end)
    return proc, write_end


def _wait_listening(output: _Output) -> None:
    assert output.until(r"listening on ", STARTUP_TIMEOUT_S), output.text[-2000:]


def _exit_status(proc: subprocess.Popen, timeout_s: float) -> int | None:
    """Its exit status, or None if it is still running after timeout_s."""
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def test_the_simulator_stops_when_its_parent_s_lifeline_closes():
    proc, lifeline = _start_with_lifeline("--duration", "60")
    try:
        output = _Output(proc)
        _wait_listening(output)
        os.close(lifeline)  # what the parent's death does, however it dies
        lifeline = None
        # the design target is 1 s (a thread blocked on the pipe wakes at EOF and sends
        # SIGTERM: the serving loop ends within a period); 5 s: a shared host
        out = output.rest(5.0)
        code = _exit_status(proc, 5.0)
    finally:
        if lifeline is not None:
            os.close(lifeline)
        _end(proc)
    assert code == 0, f"exit status {code} (None: still running): {out[-2000:]}"
    assert "plant simulator stopped" in out


@pytest.mark.loop_free
def test_a_simulator_whose_parent_is_already_gone_does_not_start():
    proc, lifeline = _start_with_lifeline()
    try:
        os.close(lifeline)  # gone before the child could ask for a parent-death signal
        output = _Output(proc)
        out = output.rest(60.0)
        code = _exit_status(proc, 10.0)
    finally:
        _end(proc)
    assert code == 0, f"exit status {code} (None: still running): {out[-2000:]}"
    assert "listening on" not in out


def test_two_signals_at_once_stop_the_simulator():
    # the kernel's parent-death SIGTERM and the lifeline's can arrive together: the
    # second handler runs inside the first (a threading.Event's lock there deadlocked)
    proc, lifeline = _start_with_lifeline("--duration", "60")
    try:
        output = _Output(proc)
        _wait_listening(output)
        for _ in range(3):
            os.kill(proc.pid, signal.SIGTERM)
        out = output.rest(10.0)
        code = _exit_status(proc, 10.0)
    finally:
        os.close(lifeline)
        _end(proc)
    assert code == 0, f"exit status {code} (None: still running): {out[-2000:]}"
    assert "plant simulator stopped" in out
