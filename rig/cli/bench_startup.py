"""`rigctl bench startup`: how long a newcomer waits, as the operator's own commands.

Times, from outside and as separate processes (as a user runs them), per trial:

- the baseline measured in the same run: the interpreter alone (`python -c pass`, the
  interpreter that runs `rigctl`), whose start no change here can remove;
- `rigctl run --sim` (its own Zenoh port): its first line, the simulator's `listening
  on` line, its first status line, and from a SIGINT sent after that to its exit;
- `rigctl status` against that run, three times per trial.

`--cold` makes each trial's run a first run: an empty compiled-code cache of its own
(`RIG_CACHE_DIR`), so the simulator compiles the plant. `--rigctl PATH` times another
install's `rigctl` (an older checkout's virtualenv, say), so that before and after are
measured side by side on the same host in the same session. Prints p50 and max per
figure over the trials; nothing is asserted (timing belongs to benchmarks).
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

STATUS_LINE = re.compile(r"^t +\d+\.\d\d s  ", re.M)
LISTENING = re.compile(r"^plant simulator listening on ", re.M)
RUN_PATIENCE_S = 180.0  # a cold start compiles: a minute on a busy 2-core host


@dataclass
class Trial:
    """One trial's figures, s (None: not seen)."""

    interpreter_s: float | None = None
    first_line_s: float | None = None
    listening_s: float | None = None
    first_status_s: float | None = None
    sigint_to_exit_s: float | None = None
    status_s: list[float] = field(default_factory=list)
    exit_status: int | None = None
    said_compiling: bool = False


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _interpreter_of(rigctl: Path) -> str:
    """The interpreter a `rigctl` script runs with (its #! line)."""
    first = rigctl.read_text(errors="replace").splitlines()[0]
    return first.removeprefix("#!").strip().split()[0]


def _timed(command: list[str], env: dict[str, str]) -> float:
    started = time.monotonic()
    subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.monotonic() - started


def trial(rigctl: Path, cold: bool, status_queries: int = 3) -> Trial:
    """One `rigctl run --sim`, timed from its start (see the module docstring)."""
    result = Trial()
    env = dict(os.environ)
    result.interpreter_s = _timed([_interpreter_of(rigctl), "-c", "pass"], env)
    endpoint = _free_endpoint()
    with contextlib.ExitStack() as stack:
        workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rig-startup-")))
        if cold:
            env["RIG_CACHE_DIR"] = str(workdir / "cache")
        command = [str(rigctl), "run", "--sim", "--zenoh-listen", endpoint]
        command += ["--flight-dir", str(workdir / "flight")]
        started = time.monotonic()
        process = subprocess.Popen(
            command, cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        stack.callback(_kill, process)
        text = ""
        fd = process.stdout.fileno() if process.stdout else -1
        deadline = started + RUN_PATIENCE_S
        while result.first_status_s is None and time.monotonic() < deadline:
            if not select.select([fd], [], [], max(0.0, deadline - time.monotonic()))[0]:
                break
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            now = time.monotonic() - started
            text += chunk.decode(errors="replace")
            if result.first_line_s is None and text.strip():
                result.first_line_s = now
            if result.listening_s is None and LISTENING.search(text):
                result.listening_s = now
            if STATUS_LINE.search(text):
                result.first_status_s = now
        result.said_compiling = "compiling" in text
        if result.first_status_s is not None:
            for _ in range(status_queries):
                query = [str(rigctl), "status", "--zenoh-connect", endpoint]
                result.status_s.append(_timed(query, env))
        process.send_signal(signal.SIGINT)
        sent = time.monotonic()
        with contextlib.suppress(subprocess.TimeoutExpired):
            # drain while it stops: a full pipe must not hold up its exit
            while process.poll() is None and time.monotonic() - sent < 30:
                if select.select([fd], [], [], 0.05)[0] and not os.read(fd, 1 << 16):
                    break
            process.wait(timeout=max(0.0, 30 - (time.monotonic() - sent)))
        result.sigint_to_exit_s = time.monotonic() - sent
        result.exit_status = process.poll()
    return result


def _kill(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
        process.wait()


def default_rigctl() -> Path | None:
    """This install's rigctl: the script running now, else the one beside this
    interpreter (a venv's bin/), else the one on PATH (which may be another install's:
    a venv not activated)."""
    running = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    if running is not None and running.name == "rigctl" and running.is_file():
        return running.resolve()
    beside = Path(sys.executable).with_name("rigctl")
    if beside.is_file():
        return beside
    found = shutil.which("rigctl")
    return Path(found) if found else None


def _figure(values: list[float | None]) -> str:
    seen = [v for v in values if v is not None]
    if not seen:
        return "      -          -"
    missing = len(values) - len(seen)
    tail = f"  ({missing} not seen)" if missing else ""
    return f"{statistics.median(seen):7.2f} s  {max(seen):7.2f} s{tail}"


def print_trials(rigctl: Path, trials: list[Trial], cold: bool) -> None:
    kind = "first runs (an empty compiled-code cache each)" if cold else "later runs"
    print(f"rigctl bench startup: {rigctl}, {len(trials)} trials, {kind}")
    print(f"  {'figure':<50} {'p50':>9} {'max':>10}")
    rows = [
        ("baseline: the interpreter alone (python -c pass)", [t.interpreter_s for t in trials]),
        ("rigctl run --sim: first line", [t.first_line_s for t in trials]),
        ("rigctl run --sim: simulator listening", [t.listening_s for t in trials]),
        ("rigctl run --sim: first status line", [t.first_status_s for t in trials]),
        ("rigctl run --sim: SIGINT to exit", [t.sigint_to_exit_s for t in trials]),
        ("rigctl status (the run up)", [s for t in trials for s in t.status_s] or [None]),
    ]
    for name, values in rows:
        print(f"  {name:<50} {_figure(values)}")
    statuses = sorted({t.exit_status for t in trials}, key=str)
    said = sum(t.said_compiling for t in trials)
    print(f"  exit status of the runs: {statuses}; said it compiles: {said} of {len(trials)}")
