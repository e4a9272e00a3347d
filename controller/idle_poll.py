"""Keep one CPU out of idle: a spinner process at SCHED_IDLE pinned to it (`IdlePoller`).

Why: a CPU with nothing to run halts (``hlt``); in a virtual machine the hypervisor then
gives the physical core to other work, and a thread that wakes on it a millisecond later
finds the caches and the TLB it left cold. The control loop sleeps most of each period,
so every cycle paid that: on the 2-core VM this project runs on, `rigctl bench timing
--seconds 30` with `[controller.realtime] idle_poll` false and true in turn, twice
(2026-12-18, 09:58-10:02 UTC, nothing else running), gave 224 and 212 us p50 of compute
a cycle with its CPU halting between cycles, 146 and 142 us with it kept awake. How much
it gives depends on what else the physical host runs: on a quieter one the same day,
111 against 107. Linux's ``idle=poll``
(a boot parameter, for the whole host) does the same; this is the one CPU's, asked for
at run time.

The spinner is a separate process (a Python thread spinning would hold the GIL), started
by the loop's thread, which it inherits its affinity from (the loop's CPU; it then sets
it itself, to be sure) and, through SCHED_RESET_ON_FORK, normal scheduling, which it turns
into SCHED_IDLE before it spins: it runs only when nothing else on that CPU wants to, so
the loop (SCHED_FIFO) and every other thread preempt it at once. It cannot outlive this
process: the kernel kills it when the thread that started it ends
(``PR_SET_PDEATHSIG``, checked against a parent that died before it was set), and
`stop` kills it at once. What it costs is the CPU's idle time, all of it: on a host
shared with other machines' work, the hypervisor sees that CPU busy.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from dataclasses import dataclass

__all__ = ["IdlePoller", "IdlePollerError"]

READY = b"spinning"
"""What the spinner writes once it is pinned and at SCHED_IDLE, before it spins."""
_START_TIMEOUT_S = 10.0  # an interpreter's start: ~30 ms here, seconds on a loaded host

# The spinner's whole program: -I -S (no site, no user paths), so it starts in ~20 ms and
# touches nothing of this project. A bare `while True: pass` is one jump in the
# interpreter: a few cache lines, which is what leaves the loop's caches as it left them.
_PROGRAM = """
import ctypes, os, signal, sys
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
if ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0) != 0:
    raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")
if os.getppid() != parent:
    sys.exit(0)
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
os.write(1, b"spinning\\n")
os.close(1)
while True:
    pass
"""


class IdlePollerError(Exception):
    """The spinner did not start; the message says why (what it printed, or the OS)."""


@dataclass(slots=True)
class IdlePoller:
    """The spinner on `cpu` (`start` it from the loop's thread, `stop` it after the loop)."""

    cpu: int
    process: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def start(self) -> None:
        """Start it and wait until it spins on `cpu` at SCHED_IDLE; raises
        IdlePollerError (nothing left running) when it does not."""
        try:
            process = subprocess.Popen(
                [sys.executable, "-I", "-S", "-c", _PROGRAM, str(self.cpu), str(os.getpid())],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                close_fds=True,
            )
        except OSError as exc:
            raise IdlePollerError(f"could not start it: {exc}") from exc
        self.process = process
        try:
            line = _read_line(process, _START_TIMEOUT_S)
        except BaseException:
            self.stop()
            raise
        if line != READY:
            error = b""
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=2.0)  # it ended (its stdout did): what it said
                error = process.stderr.read()  # type: ignore[union-attr]
            self.stop()
            last = error.decode(errors="replace").strip().splitlines()[-1:] or [
                f"it said {line!r}" if line else "it said nothing"
            ]
            raise IdlePollerError(last[0])

    def stop(self) -> None:
        """Kill it (it holds nothing) and reap it; never raises."""
        process, self.process = self.process, None
        if process is None:
            return
        with contextlib.suppress(OSError):
            process.kill()
        with contextlib.suppress(Exception):
            process.wait(timeout=5.0)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()


def _read_line(process: subprocess.Popen[bytes], timeout_s: float) -> bytes:
    """Its first line (without the newline), or b"" if it ended or `timeout_s` passed."""
    import select

    stdout = process.stdout
    assert stdout is not None
    fd = stdout.fileno()
    deadline = time.monotonic() + timeout_s
    got = b""
    while b"\n" not in got:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            break
        chunk = os.read(fd, 256)
        if not chunk:
            break
        got += chunk
    return got.split(b"\n", 1)[0]
