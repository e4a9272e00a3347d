"""`rigctl run --sim` in real time, end to end: what its output is connected to never
costs the run its evidence, its loop or its exit, and its simulator never outlives it.

- redirected to a file (`> f 2>&1`) and through a pipe: every FAULT line the run
  reported is there, whole, on a line of its own, and the summary after them;
- stdout and stderr on a pipe nobody reads (full before the run starts): the loop keeps
  publishing its state and answering commands, and SIGINT still ends the run promptly;
- SIGKILL of the run, or a failure of its start-up after the simulator was spawned:
  the simulator process is gone soon after (design target: within 1 s); a crash with
  its output stuck still ends the run (exit 1) and its simulator;
- `--hw` towards a socketcand port where nothing listens: one line, exit 2.

Wall-clock runs on a shared 2-core machine: the host-tolerant configuration
(tests/host_tolerant.py), loose bounds (5 s where the design says 1 s: this host's
hypervisor takes the CPU away for tens of ms at a time, and the start of a Python
process costs seconds under load), and no timing figure asserted.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from rig.config import load_config
from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config, wait_connected
from tests.host_tolerant import tolerant_config

RIG = load_config()  # the rig's own settings, overridden where a test says so

zenoh.init_log_from_env_or("error")
# a reply to us never holds up the controller (see rigctl's own queries)
DROP = zenoh.CongestionControl.DROP

START_S = 120.0  # a first start compiles the plant (numba), a minute on a busy host
GONE_S = 5.0  # the design target is 1 s (module docstring: why looser here)

STATUS = re.compile(
    r"t +\d+\.\d\d s  \w+ +.{24} alpha +[+-]\d+\.\d{3} beta +[+-]\d+\.\d{3} deg"
    r"  err +\d+\.\d\d mrad  spool [+-]\d\.\d{3} [+-]\d\.\d{3}  misses \d+"
)
FAULT = re.compile(
    r"FAULT at t = \d+\.\d{3} s: (?P<fault>.+) -> \w+ \(mode \w+\)"
    r"(?:; flight record (?:\S+\.csv|not written \(.*\)))?"
)

# The simulator's clock starts when it serves, 1-3 s before the controller's loop: a
# silent bus at 2 s (config/scenarios/silent_bus.toml) may be over before the loop
# starts. At 4.5 s it falls inside a 6 s run, longer than the 0.2 s transducer timeout
# of the tolerant configuration: a SENSOR_TIMEOUT fault, with a flight record.
LATE_SILENT_BUS = """\
name = "late silent bus"
description = "Nothing crosses the bus for 0.5 s from t = 4.5 s"

[[event]]
at_s = 4.5
fault = "silent_bus"
duration_s = 0.5
"""


def _command(tmp_path: Path, *extra: str, endpoint: str | None = None) -> list[str]:
    command = [sys.executable, "-m", "rig.cli", "run", "--sim"]
    command += ["--zenoh-listen", endpoint or free_loopback_endpoint()]
    command += ["--flight-dir", str(tmp_path / "flight")]
    command += ["--config", str(tolerant_config(tmp_path))]
    return [*command, *extra]


def _gone(pid: int) -> bool:
    """No such process, or a zombie nobody reaped (it has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.02)
    return _gone(pid)


class _Lines:
    """A process's stdout, read line by line with a deadline (never blocking past it)."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.fd = process.stdout.fileno()
        self.text = ""

    def until(self, pattern: str, timeout_s: float) -> re.Match | None:
        deadline = time.monotonic() + timeout_s
        while (found := re.search(pattern, self.text, re.M)) is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self.fd], [], [], remaining)[0]:
                return None
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                return re.search(pattern, self.text, re.M)
            self.text += chunk.decode(errors="replace")
        return found

    def rest(self, timeout_s: float) -> str:
        """Everything up to EOF (or timeout_s)."""
        self.until(r"(?!)", timeout_s)  # a pattern that never matches: read to the end
        return self.text


def _kill(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
    process.wait()


def _simulators_of(tmp_path: Path) -> list[int]:
    """The `rigctl sim` processes a test's runs started: their command lines name the
    test's own configuration file, under tmp_path (exited ones included until reaped)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sim" in argv and any(str(tmp_path).encode() in arg for arg in argv):
            found.append(int(entry.name))
    return found


def _end_simulators_of(tmp_path: Path) -> None:
    """SIGKILL to any simulator of this test's still running (a test that failed must
    not leave one at SCHED_FIFO on a shared host)."""
    for pid in _simulators_of(tmp_path):
        if not _gone(pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# --- the evidence -------------------------------------------------------------------


def _check_evidence(text: str) -> str | None:
    """What is wrong with a run's output, or None: every fault of the summary has its
    FAULT line, whole, before the summary; no line is a fragment or a redraw."""
    if "\r" in text:
        return "a carriage return in redirected output"
    lines = text.splitlines()
    summary = [i for i, line in enumerate(lines) if line.startswith("run: ")]
    if len(summary) != 1:
        return f"{len(summary)} summary lines"
    faults = [line.removeprefix("fault: ") for line in lines if line.startswith("fault: ")]
    if not faults:
        return "no fault"  # the run did not fault: no evidence to look for (retried)
    reported = []
    for i, line in enumerate(lines):
        if "FAULT" in line:
            match = FAULT.fullmatch(line)
            if match is None:
                return f"a FAULT line not whole: {line!r}"
            if i > summary[0]:
                return f"a FAULT line after the summary: {line!r}"
            reported.append(match["fault"])
        elif line.startswith("t ") and STATUS.fullmatch(line) is None:
            return f"a status line not whole: {line!r}"
    if reported != faults:
        return f"FAULT lines {reported} against the summary's faults {faults}"
    if not any(line.startswith("plant simulator stopped") for line in lines[: summary[0]]):
        return "the simulator's last line is missing"
    if not any(STATUS.fullmatch(line) for line in lines):
        return "no status line"
    return None


def _faulting_run(tmp_path: Path, run) -> None:
    """`run(command)` -> (exit status, output), up to three times until the run faulted
    (a host that never let it arm cannot fault on the bus); then the evidence checked."""
    scenario = tmp_path / "late_silent_bus.toml"
    scenario.write_text(LATE_SILENT_BUS)
    outcomes = []
    try:
        for attempt in range(3):
            command = _command(
                tmp_path / str(attempt), "--duration", "6", "--scenario", str(scenario)
            )
            code, text = run(command)
            # a run that ended in a latched fault exits 1 (0: it never faulted)
            problem = _check_evidence(text) if code in (0, 1) else f"exit status {code}"
            if problem is None and code != 1:
                problem = f"exit status {code} after a run that faulted"
            if problem is None:
                return
            outcomes.append(f"run {attempt + 1}: {problem}\n{text[-4000:]}")
            if problem != "no fault":
                break
    finally:
        _end_simulators_of(tmp_path)
    pytest.fail("\n\n".join(outcomes))


@pytest.mark.realtime
def test_redirected_to_a_file_the_output_holds_every_fault_line_and_the_summary(tmp_path):
    def run(command: list[str]) -> tuple[int, str]:
        path = tmp_path / f"run-{time.monotonic_ns()}.txt"
        with path.open("w") as out:  # `> file 2>&1`: one open file for both
            code = subprocess.run(command, stdout=out, stderr=out, timeout=180).returncode
        return code, path.read_bytes().decode(errors="replace")  # (no newline translation)

    _faulting_run(tmp_path, run)


@pytest.mark.realtime
def test_through_a_pipe_every_line_is_whole_and_on_its_own(tmp_path):
    def run(command: list[str]) -> tuple[int, str]:
        done = subprocess.run(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=180
        )
        return done.returncode, done.stdout.decode(errors="replace")

    _faulting_run(tmp_path, run)


# --- a reader that never reads ---------------------------------------------------------


def _stuck_pipe() -> tuple[int, int]:
    """A pipe of one page, full before anyone writes to it, never read."""
    read_fd, write_fd = os.pipe()
    fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, 4096)
    os.set_blocking(write_fd, False)
    with pytest.raises(BlockingIOError):
        while True:
            os.write(write_fd, b"x" * 512)
    os.set_blocking(write_fd, True)
    return read_fd, write_fd


@pytest.mark.realtime
def test_with_its_output_stuck_the_loop_serves_and_sigint_ends_the_run(tmp_path):
    endpoint = free_loopback_endpoint()
    read_fd, write_fd = _stuck_pipe()
    try:
        process = subprocess.Popen(
            _command(tmp_path, "--no-demo", endpoint=endpoint),
            stdout=write_fd,
            stderr=write_fd,
            stdin=subprocess.DEVNULL,
        )
    finally:
        os.close(write_fd)
    samples: list[dict] = []
    replies: list = []
    try:
        session = zenoh.open(
            session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,)))
        )
        try:
            # every start-up line was written into the full pipe: before rig.console, the
            # first of them blocked the run for good
            connected = wait_connected(session, START_S)
            session.declare_subscriber(
                "rig/tvc/state", lambda s: samples.append(json.loads(s.payload.to_bytes()))
            )
            deadline = time.monotonic() + 30.0
            while len(samples) < 50 and time.monotonic() < deadline:
                time.sleep(0.05)
            first = len(samples)
            time.sleep(1.0)
            later = len(samples)  # the loop still runs, its status lines dropped meanwhile
            for reply in session.get(
                "rig/tvc/cmd/estop", payload=b"{}", timeout=5.0, congestion_control=DROP
            ):
                replies.append(json.loads(reply.ok.payload.to_bytes()) if reply.ok else None)
        finally:
            session.close()
        process.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        try:
            code = process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            code = None
        took = time.monotonic() - signalled
    finally:  # whatever raised above: no run, and no simulator, left behind
        _kill(process)
        os.close(read_fd)
        _end_simulators_of(tmp_path)
    detail = f"connected {connected}, samples {first} then {later}, replies {replies}"
    assert connected and first >= 50 and later > first, detail
    assert len(replies) == 1 and replies[0] is not None and replies[0]["mode"] == "estop", detail
    # the run ended with ESTOP latched: exit 1 (rigctl run's status after a fault)
    assert code == 1, f"exit status {code} ({detail})"
    # the design target is 1 s (nulls, bounded teardown); 5 s: this host's stalls
    assert took < 5.0, f"SIGINT took {took:.1f} s to end the run"


# --- no orphans ---------------------------------------------------------------------


def _simulator_pid(process: subprocess.Popen, lines: _Lines) -> int:
    """The simulator's pid, once the run says it started: the run's only child."""
    found = lines.until(r"^plant simulator listening on ", START_S)
    assert found is not None, f"no simulator start-up line: {lines.text[-2000:]!r}"
    children = [
        int(pid)
        for task in Path(f"/proc/{process.pid}/task").iterdir()
        for pid in (task / "children").read_text().split()
    ]
    assert len(children) == 1, children
    return children[0]


def _run_to_its_end(command: list[str], tmp_path: Path, timeout: float = 60.0) -> tuple:
    """Start `command` (a `rigctl run --sim`), find its simulator, wait for the run to
    end by itself: (exit status, its output, the simulator's pid, whether it is gone);
    whatever happens, nothing of the test's is left running."""
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        lines = _Lines(process)
        pid = _simulator_pid(process, lines)
        code = process.wait(timeout=timeout)
        lines.rest(5.0)
        gone = _wait_gone(pid, GONE_S)
    finally:
        _kill(process)
        _end_simulators_of(tmp_path)
    return code, lines.text, pid, gone


@pytest.mark.realtime
def test_sigkill_of_the_run_ends_its_simulator(tmp_path):
    process = subprocess.Popen(
        _command(tmp_path, "--no-demo"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        lines = _Lines(process)
        pid = _simulator_pid(process, lines)
        assert lines.until(r"^zenoh: ", 60.0), lines.text[-2000:]
        time.sleep(1.0)  # the loop runs, the simulator serves at SCHED_FIFO
        assert not _gone(pid)
        process.kill()
        assert _wait_gone(pid, GONE_S), f"simulator {pid} still running after the run's SIGKILL"
    finally:
        _kill(process)
        _end_simulators_of(tmp_path)


@pytest.mark.realtime
def test_a_start_up_that_fails_after_the_simulator_started_stops_it(tmp_path):
    # a Zenoh listen endpoint already in use: cmd_run fails after spawning the simulator
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        code, text, pid, gone = _run_to_its_end(_command(tmp_path, endpoint=endpoint), tmp_path)
    assert code == 2 and "rigctl: cannot start Zenoh on" in text, text[-2000:]
    assert gone, f"simulator {pid} left running"


CRASH_AFTER_SPAWN = """\
import sys
import controller.recorder

class FlightRecorder:
    def __init__(self, *args, **kwargs):
        raise RuntimeError("a bug in the flight recorder")

controller.recorder.FlightRecorder = FlightRecorder  # cmd_run imports it when it gets there
from rig.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.realtime
def test_a_crash_after_the_simulator_started_stops_it(tmp_path):
    # an exception nobody handles, between the start of the simulator, the bus and Zenoh
    # and the loop: the traceback, exit 1, and no simulator left (cmd_run's ExitStack)
    command = _command(tmp_path)
    command[1:3] = ["-c", CRASH_AFTER_SPAWN]  # `python -c SCRIPT run --sim ...`
    code, text, pid, gone = _run_to_its_end(command, tmp_path)
    assert code == 1 and "RuntimeError: a bug in the flight recorder" in text, text
    assert gone, f"simulator {pid} left running"


CRASH_WITH_OUTPUT_STUCK = """\
import os
import sys
from pathlib import Path
import controller.recorder

class FlightRecorder:
    def __init__(self, *args, **kwargs):
        # the run's output is a pipe nobody reads: say the simulator's pid in a file
        children = [
            pid for task in Path("/proc/self/task").iterdir()
            for pid in (task / "children").read_text().split()
        ]
        Path(os.environ["SIMULATOR_PIDS"]).write_text(" ".join(children))
        raise RuntimeError("a bug in the flight recorder")

controller.recorder.FlightRecorder = FlightRecorder  # cmd_run imports it when it gets there
from rig.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.realtime
def test_a_crash_with_its_output_stuck_exits_1_and_stops_the_simulator(tmp_path):
    # the traceback of a crash was written to the real stderr, blocking, once the
    # console session had restored it: into a pipe nobody reads, it never returned
    pids_file = tmp_path / "simulator-pids"
    command = _command(tmp_path)
    command[1:3] = ["-c", CRASH_WITH_OUTPUT_STUCK]
    read_fd, write_fd = _stuck_pipe()
    try:
        process = subprocess.Popen(
            command, stdout=write_fd, stderr=write_fd, stdin=subprocess.DEVNULL,
            env={**os.environ, "SIMULATOR_PIDS": str(pids_file)},
        )  # fmt: skip
    finally:
        os.close(write_fd)
    try:
        try:
            code = process.wait(timeout=START_S)  # (the start-up, then the crash)
        except subprocess.TimeoutExpired:
            code = None
        pids = [int(pid) for pid in pids_file.read_text().split()] if pids_file.exists() else []
        left = [pid for pid in pids if not _wait_gone(pid, GONE_S)]
    finally:
        _kill(process)
        os.close(read_fd)
        _end_simulators_of(tmp_path)
    assert code == 1, f"exit status {code} (None: still running, stuck in a write)"
    assert len(pids) == 1, f"the simulator's pid not found before the crash: {pids}"
    assert not left, f"simulator {left} left running"


@pytest.mark.realtime
def test_sigint_during_start_up_ends_the_run_and_its_simulator(tmp_path):
    process = subprocess.Popen(_command(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        lines = _Lines(process)
        pid = _simulator_pid(process, lines)
        process.send_signal(signal.SIGINT)  # before (or just as) the loop starts
        code = process.wait(timeout=30)
        lines.rest(5.0)
        gone = _wait_gone(pid, GONE_S)
    finally:
        _kill(process)
        _end_simulators_of(tmp_path)
    assert code == 0, lines.text[-2000:]
    assert gone, f"simulator {pid} left running"


@pytest.mark.parametrize("moment", ["imports", "zenoh up"])
@pytest.mark.realtime
def test_sigint_at_any_moment_of_the_start_ends_it_quietly(tmp_path, moment):
    """Ctrl-C while the command line is still being imported (0.3 s after the start:
    no handler of the run's installed yet on this host, or just installed) or once the
    run's own start-up is under way (its `zenoh:` line, the loop not started): exit 0
    within GONE_S, no traceback, and a line that says the start was stopped. Run
    through the installed `rigctl` script, whose entry point is rig.rigctl (as a
    user's Ctrl-C reaches it)."""
    rigctl = Path(sys.executable).parent / "rigctl"
    assert rigctl.exists(), f"{rigctl}: the test runs in the venv rigctl is installed in"
    command = [str(rigctl), *_command(tmp_path)[3:]]
    # faulthandler on: if the run hangs, a SIGABRT makes it print every thread's stack
    # (seen once in CI, 2026-12-18, not reproduced: no exit within 30 s of the SIGINT)
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        lines = _Lines(process)
        if moment == "imports":
            time.sleep(0.3)
        else:
            assert lines.until(r"^zenoh: ", START_S), lines.text[-2000:]
        process.send_signal(signal.SIGINT)
        sent = time.monotonic()
        try:
            code = process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGABRT)
            lines.rest(5.0)
            raise AssertionError(
                f"no exit within 30 s of the SIGINT; its stacks:\n{lines.text[-8000:]}"
            ) from None
        took = time.monotonic() - sent
        lines.rest(5.0)
    finally:
        _kill(process)
        _end_simulators_of(tmp_path)
    print(f"SIGINT at {moment}: exit {code} after {took:.2f} s")
    assert code == 0, lines.text[-2000:]
    assert took < GONE_S, f"{took:.1f} s from SIGINT to exit"
    assert "Traceback" not in lines.text, lines.text[-2000:]
    assert re.search(
        r"^rigctl: (interrupted \(Ctrl-C\) before run started|SIGINT during start-up)",
        lines.text,
        re.M,
    ), lines.text[-2000:]
    assert not [pid for pid in _simulators_of(tmp_path) if not _gone(pid)]


# --- the start-up's and the stop's own rules (in this process) --------------------------


@pytest.fixture
def own_signal_handlers(monkeypatch):
    """SIGINT's and SIGTERM's handlers and sys.unraisablehook put back after the test
    (the run's and the simulator's handlers are installed in this process)."""
    monkeypatch.setattr(sys, "unraisablehook", sys.unraisablehook)
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for number, handler in saved.items():
        signal.signal(number, handler)


def _in_a_weakref_callback(call) -> None:
    """`call()` run as a weakref callback, where Python cannot raise an exception on (it
    reports it to sys.unraisablehook and carries on), as importlib's module locks' are."""
    import weakref

    class Held:
        pass

    held = Held()
    ref = weakref.ref(held, lambda _: call())  # noqa: F841
    del held  # the callback runs here


def test_a_signal_whose_raise_python_loses_still_abandons_the_start(capfd, own_signal_handlers):
    """A SIGINT whose StartupInterrupted is raised inside a weakref callback (as
    importlib's module locks' are, during an import: seen in CI, a Ctrl-C 0.3 s into
    the start): Python cannot raise it on and carries on. Nothing of it is printed, and
    the start-up's next step abandons the start, naming the signal: `loop_starting`,
    just before the loop, for `rigctl run`; the same check after the simulator's
    preparation for `rigctl sim`."""
    from rig.cli.run import StartupInterrupted, StopFlag, raise_if_interrupted
    from rig.cli.run_assembly import _install_shutdown
    from rig.cli.sim_command import _Signals

    stop = StopFlag()
    loop_starting = _install_shutdown(stop, None, [])  # (its output: a second signal's)
    handler = signal.getsignal(signal.SIGINT)
    _in_a_weakref_callback(lambda: handler(signal.SIGINT, None))
    assert stop.is_set() and stop.by == "SIGINT"
    with pytest.raises(StartupInterrupted, match=r"^SIGINT$"):
        loop_starting()
    signals = _Signals()
    _in_a_weakref_callback(lambda: signals._on_signal(signal.SIGINT, None))
    with pytest.raises(StartupInterrupted, match=r"^SIGINT$"):
        raise_if_interrupted(signals.stop)
    assert capfd.readouterr().err == ""


def test_a_signal_inside_numba_or_llvmlite_is_raised_at_the_next_step(own_signal_handlers):
    """A start-up's SIGINT that finds the main thread inside numba's or llvmlite's code
    (their Python code frees native resources: a raise halfway leaves them half-freed)
    only sets the stop flag, at any depth below them; `loop_starting` then abandons the
    start. Elsewhere it raises at once."""
    from rig.cli.run import StartupInterrupted, StopFlag
    from rig.cli.run_assembly import _install_shutdown

    for package in ("numba", "llvmlite"):
        stop = StopFlag()
        loop_starting = _install_shutdown(stop, None, [])
        handler = signal.getsignal(signal.SIGINT)
        # a frame of the package's, and the handler called from a frame below it
        below = {"__name__": "rig.somewhere", "handler": handler, "signal": signal, "sys": sys}
        exec("def below():\n    handler(signal.SIGINT, sys._getframe())", below)
        inside = {"__name__": f"{package}.core.somewhere", "below": below["below"]}
        exec("def inside():\n    below()", inside)
        inside["inside"]()  # no raise here
        assert stop.is_set() and stop.by == "SIGINT"
        with pytest.raises(StartupInterrupted, match=r"^SIGINT$"):
            loop_starting()
    stop = StopFlag()
    _install_shutdown(stop, None, [])
    with pytest.raises(StartupInterrupted, match=r"^SIGINT$"):
        signal.getsignal(signal.SIGINT)(signal.SIGINT, sys._getframe())


def test_only_a_lost_startup_interrupt_is_hushed(monkeypatch):
    """hush_lost_interrupts drops the report of a StartupInterrupted Python could not
    raise on, and passes on every other unraisable exception, once however often it is
    installed."""
    from rig.cli.run import StartupInterrupted, hush_lost_interrupts

    reported: list[BaseException] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: reported.append(u.exc_value))
    hush_lost_interrupts()
    hush_lost_interrupts()
    for exception in (StartupInterrupted("SIGTERM"), other := ValueError("not a signal's")):

        def raised(exception=exception):
            raise exception

        _in_a_weakref_callback(raised)
    assert reported == [other]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_start_interrupted_while_taking_real_time_still_nulls_and_closes(monkeypatch):
    """A signal between the node's construction and the real-time setup (here: during
    the setup) abandons the start: the node is closed all the same (its program
    checker's thread ends) and the valve nodes get their null commands."""
    import threading
    import uuid

    import can

    import controller.os_realtime
    from rig import protocol
    from rig.cli.run import StartupInterrupted, StopFlag, run_realtime
    from rig.config import DEFAULT_CONFIG_PATH, load_config

    def interrupted(config):  # what the SIGINT handler raises, arriving just then
        raise StartupInterrupted("SIGINT")

    monkeypatch.setattr(controller.os_realtime, "setup_realtime", interrupted)
    config = load_config(DEFAULT_CONFIG_PATH)
    channel = f"interrupted-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    valves = can.Bus(interface="virtual", channel=channel)  # what the valve nodes receive
    checkers = [t for t in threading.enumerate() if t.name == "program-checker"]
    try:
        with pytest.raises(StartupInterrupted):
            run_realtime(config, bus, [], 1.0, StopFlag(), null_frames_at_stop=3)
        left = [t for t in threading.enumerate() if t.name == "program-checker"]
        received = []
        while (frame := valves.recv(timeout=0.2)) is not None:
            received.append(protocol.decode(frame))
    finally:
        valves.shutdown()
        bus.shutdown()
    assert [t for t in left if t not in checkers] == [], "the node was not closed"
    commands = [m for m in received if isinstance(m, protocol.ValveCommand)]
    assert len(commands) == 6, received  # 3 nulls for each valve
    assert all(c.mode is protocol.ValveMode.NULL and c.spool == 0.0 for c in commands)


def test_the_teardown_steps_share_one_deadline_after_a_signal():
    from rig.cli.run import STOP_BUDGET_S, step_bound

    assert STOP_BUDGET_S < 1.0  # "SIGINT ends the run within a second" (issue 11)
    # the run ended by itself: each step its own bound
    assert step_bound(5.0, None, 100.0) == 5.0
    # after a signal at t = 100 s: the lesser of its bound and what is left
    assert step_bound(0.4, 100.0, 100.1) == 0.4
    assert step_bound(0.5, 100.0, 100.6) == pytest.approx(STOP_BUDGET_S - 0.6)
    assert step_bound(0.5, 100.0, 100.0 + STOP_BUDGET_S) == 0.0
    assert step_bound(0.5, 100.0, 105.0) == 0.0  # spent: never negative


# --- library noise ------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_socketcand_port_nobody_listens_on_is_one_line_and_exit_2(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # free, and nothing listens on it
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--hw", f"socketcand://127.0.0.1:{port}/can0",
         "--zenoh-listen", free_loopback_endpoint()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    took = time.monotonic() - started
    output = (done.stdout + done.stderr).splitlines()
    # the whole command, its Python start-up included (the refusal itself is at once:
    # tests/test_socketcand_client.py); python-can's own client retried for 10 s
    print(f"refused socketcand connection: exit {done.returncode} after {took:.2f} s")
    assert done.returncode == 2, output[:20]
    # python-can's own client retried for 10 s, logging each of ~150,000 attempts
    assert len(output) == 1, f"{len(output)} lines: {output[:5]}"
    assert output[0].startswith(f"rigctl: cannot open CAN bus 'socketcand://127.0.0.1:{port}/can0'")
