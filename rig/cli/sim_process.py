"""`rigctl run --sim`'s simulator: `rigctl sim` as a child process that cannot outlive
the run (`SimulatorProcess`), and the child's side of that lifeline (`exit_with_parent`)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    # for the checker only: at run time imported where used, as this module's other
    # imports are (rigctl's start-up pays for none of them)
    import subprocess


class SimulatorStartError(Exception):
    """`rigctl sim` did not come up; the message says what it printed or why."""


SIMULATOR_START_TIMEOUT_S = 180.0

"""Its first start compiles the plant's physics (numba: ~10 s alone, a minute on a busy
2-core host); later starts load the cache in about a second."""

PR_SET_PDEATHSIG = 1  # linux/prctl.h


class SimulatorProcess:
    """`rigctl sim --listen 127.0.0.1:0` as a child that cannot outlive this process.

    The child runs `exit_with_parent` on the read end of a pipe whose write end only
    this process holds (`--parent-fd`, passed with pass_fds): it ends on SIGTERM from
    the kernel when this process dies (PR_SET_PDEATHSIG), or on the pipe's EOF, however
    this process ends (a crash, SIGKILL, os._exit). Its own session: the terminal's
    Ctrl-C is the controller's to handle (nulls first); the simulator is stopped after.
    Its stdout is a pipe read here: the first line gives the port, the last one its
    summary. Create it, register `stop` for the way out, then `start`: a crash between
    the two still stops it. Start it from the thread that lives as long as the run (the
    kernel's parent-death signal follows the thread that forked).
    """

    def __init__(self, command: Sequence[str]) -> None:
        self.command = list(command)
        self.process: subprocess.Popen[bytes] | None = None  # once started
        self.banner = ""  # its first line
        self.channel = ""
        """The bus channel to it, once ready (`rig.cli.bus_open`): its can_frame
        records (`canframe://ADDRESS`) when it serves them, else its socketcand."""
        self._lifeline: int | None = None  # the pipe's write end
        self._output = b""
        self._terminated = False

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def spawn(self) -> None:
        """Starts the process; `wait_ready` then waits for it to listen. (In between,
        this process may do its own start-up while the simulator does its own.)"""
        import os
        import subprocess

        read_end, self._lifeline = os.pipe()  # both not inherited: only read_end is passed
        try:
            self.process = subprocess.Popen(
                [*self.command, "--parent-fd", str(read_end)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                bufsize=0,  # read with os.read after select: no buffer of Python's between
                pass_fds=(read_end,),
                start_new_session=True,
            )
        finally:
            os.close(read_end)

    def wait_ready(
        self,
        timeout_s: float = SIMULATOR_START_TIMEOUT_S,
        on_line: Callable[[str], None] | None = None,
    ) -> int:
        """Waits for its `listening on` line, handing every line before it (what the
        simulator says while it starts, e.g. that it compiles) to `on_line`; the port it
        serves socketcand on (`channel`: the one to connect to). Raises
        SimulatorStartError (it is then stopped)."""
        import re

        deadline = time.monotonic() + timeout_s
        said = ""
        while True:
            line = self._read_line(deadline)
            found = re.search(r"listening on \S+:(\d+) ", line)
            if found is not None or not line.strip():
                break
            said = line.strip()
            if on_line is not None:
                on_line(line.rstrip())
        self.banner = line.strip()
        if found is not None:
            records = re.search(r"can_frame records on (\S+?)[;)]", line)
            self.channel = (
                f"canframe://{records.group(1)}"
                if records is not None
                else f"socketcand://127.0.0.1:{found.group(1)}/can0"
            )
        if found is None:
            self.stop(1.0)
            last = f"its last line {said!r}" if said else "nothing"
            assert self.process is not None  # (spawned before)
            raise SimulatorStartError(
                f"it printed {last} and did not listen (exit status {self.process.poll()})"
            )
        return int(found.group(1))

    def start(
        self,
        timeout_s: float = SIMULATOR_START_TIMEOUT_S,
        on_line: Callable[[str], None] | None = None,
    ) -> int:
        """`spawn`, then `wait_ready`: the port it listens on."""
        self.spawn()
        return self.wait_ready(timeout_s, on_line)

    def terminate(self) -> None:
        """SIGTERM, once: it stops serving within a period and prints its summary."""
        import signal

        if self.process is not None and not self._terminated and self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGTERM)
        self._terminated = True

    def kill(self) -> None:
        if self.process is not None:
            with contextlib.suppress(ProcessLookupError):
                self.process.kill()

    def stop(self, timeout_s: float) -> str | None:
        """SIGTERM (if not sent yet), its output until it exits or `timeout_s` passes
        (then SIGKILL), the pipe closed; its last line (None if it said nothing more)."""
        import os
        import subprocess

        deadline = time.monotonic() + timeout_s
        rest = ""
        if self.process is not None:
            self.terminate()
            rest = self._read_rest(deadline)
            try:
                self.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.process.wait(1.0)  # SIGKILL cannot be refused: a matter of ms
            if self.process.stdout is not None:
                self.process.stdout.close()
        if self._lifeline is not None:
            with contextlib.suppress(OSError):
                os.close(self._lifeline)
            self._lifeline = None
        final = [line for line in rest.splitlines() if line.strip()]
        return final[-1] if final else None

    def _read_line(self, deadline: float) -> str:
        while b"\n" not in self._output and self._read_some(deadline):
            pass
        line, _, self._output = self._output.partition(b"\n")
        return line.decode(errors="replace")

    def _read_rest(self, deadline: float) -> str:
        while self._read_some(deadline):
            pass
        rest, self._output = self._output, b""
        return rest.decode(errors="replace")

    def _read_some(self, deadline: float) -> bool:
        """Reads what its stdout has, waiting until `deadline`; False at EOF or then."""
        import os
        import select

        stdout = self.process.stdout if self.process is not None else None
        if stdout is None or stdout.closed:
            return False
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([stdout], [], [], remaining)[0]:
            return False
        chunk = os.read(stdout.fileno(), 1 << 16)
        self._output += chunk
        return bool(chunk)


def exit_with_parent(parent_fd: int) -> None:
    """The child's side of SimulatorProcess: SIGTERM to this process when its parent dies.

    Two ways, each closing the other's gap: the kernel's parent-death signal
    (PR_SET_PDEATHSIG, no thread, delivered even while this process compiles) is set
    only once this process runs Python code, so a parent that died before is missed by
    it; the pipe then is at EOF already, which a thread blocked in read() sees (it
    holds no GIL while blocked, so it costs the serving loop nothing until it wakes).
    The pipe also covers a kernel without prctl.
    """
    import ctypes
    import os
    import signal
    import threading

    with contextlib.suppress(OSError, AttributeError, TypeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    def watch() -> None:
        while True:
            try:
                if not os.read(parent_fd, 256):
                    break
            except OSError:
                break
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-lifeline", daemon=True).start()
