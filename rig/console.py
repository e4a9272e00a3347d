r"""A command's output, line by line, that never makes the caller wait for a reader.

One module at this size: the output and its one rule (never wait for a reader or for a
lock another thread holds), which `LineWriter`, the text streams on it and the log
handler that writes through it keep together; apart, each would restate it.

`rigctl run` prints from its loop's own thread (the status line, fault lines, log
records), so a reader that stops reading must cost it lines, never a deadline; and a
run's output redirected to a file must hold every line, intact and in order. How a
line is written depends on what the stream is connected to (`Sink`, found once with
fstat):

| sink | written through | reader not reading | status line |
| --- | --- | --- | --- |
| `FILE` (a regular file) | the original fd, after Python's buffer | (none to wait for) | "...\n" |
| `PIPE` (pipe, FIFO, device) | a non-blocking description of its own | dropped, counted | "...\n" |
| `SOCKET` (e.g. journald) | send(MSG_DONTWAIT) on a dup of the fd | dropped, counted | "...\n" |
| `TERMINAL` | a non-blocking description of its own | dropped (Ctrl-S) | "\r..." redrawn |
| `CLOSED` (no such fd) | nothing | dropped, counted | - |

- `LineWriter`: the two streams (stdout, stderr) written that way. After drops, the
  next line that gets through is preceded by "(N lines dropped: output blocked)".
- `LogHandler`: a `logging.Handler` that formats a record on the caller's thread and
  writes it through a LineWriter, at most a few records a second per call site; the
  suppressed ones are counted and said with the next one that passes
  ("(314 more like this)").
- `console_session()`: for a whole command: sys.stdout and sys.stderr, the root
  logger's handlers and `logging.lastResort` all go through one LineWriter, so that
  nothing the command (or a library) prints can block; restored at the end.
- `admit()`: the rate limit, a token bucket per call site (a pure function).

Locks: a LineWriter's lock keeps its counters and a line's bytes together, and it is held
across the write itself, which for a `FILE` is a blocking os.write (a stalled disk holds
it there); a log handler's lock is held around emit, and so around that write too. So
no thread ever waits for either (`LogHandler.handle` takes its lock by the writer's
rule, where logging.Handler.handle would wait): one that finds a lock taken (a library
logging from its thread, the teardown) drops its line and counts it
(`LineWriter.contended`; the next line that gets through says "(N lines dropped:
another thread was writing)"), except within `patience` (after the loop), where it
waits up to the deadline. A stalled disk still holds up the thread whose write it is.

No thread: a second Python thread would share the loop's GIL, and one descheduled while
holding it stalls the loop for a scheduler time slice (README, "The controller").
"""

from __future__ import annotations

import contextlib
import enum
import io
import logging
import os
import select
import socket
import stat
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TextIO

from rig.ratelimit import Bucket, take_token

PIPE_BUF = select.PIPE_BUF if hasattr(select, "PIPE_BUF") else 4096
"""A pipe takes a write of at most this many bytes whole or not at all."""


class Sink(enum.Enum):
    """What a stream is connected to (module docstring, the table)."""

    FILE = "file"
    PIPE = "pipe"
    SOCKET = "socket"
    TERMINAL = "terminal"
    CLOSED = "closed"


class Stream(enum.Enum):
    """The two streams a LineWriter writes."""

    OUT = "stdout"
    ERR = "stderr"


def sink_of(fd: int) -> Sink:
    """What `fd` is connected to."""
    try:
        mode = os.fstat(fd).st_mode
    except OSError:
        return Sink.CLOSED
    if stat.S_ISREG(mode):
        return Sink.FILE
    if stat.S_ISSOCK(mode):
        return Sink.SOCKET
    if os.isatty(fd):
        return Sink.TERMINAL
    return Sink.PIPE


def _lines(count: int) -> str:
    return f"{count} line{'' if count == 1 else 's'}"


def _dropped_note(blocked: int, contended: int) -> str:
    """What was dropped since the last line that got through ("" when nothing was)."""
    said = []
    if blocked:
        said.append(f"{_lines(blocked)} dropped: output blocked")
    if contended:
        said.append(f"{_lines(contended)} dropped: another thread was writing")
    return f"({'; '.join(said)})\n" if said else ""


def _take(lock: Any, deadline: float | None) -> bool:
    """`lock`, if it is free; within a patience deadline (time.monotonic), waiting for it
    until then. Never waits otherwise: its holder may be stuck in a write."""
    if deadline is not None:
        remaining = deadline - time.monotonic()
        if remaining > 0:
            return bool(lock.acquire(timeout=remaining))
    return bool(lock.acquire(blocking=False))


class _Output:
    """One stream's way out (module docstring, the table)."""

    def __init__(self, fd: int, python_streams: tuple[Any, ...] = ()) -> None:
        self.fd = fd
        self.sink = sink_of(fd)
        self.dropped = 0  # lines its reader did not take
        self.reported = 0  # drops already said
        # lines dropped because the writer's lock was taken, per thread: each thread
        # counts only under its own key, so the count needs no lock (dict item
        # assignment is atomic), and the holder of the lock reads the sum
        self.contended: dict[int, int] = {}
        self.contended_reported = 0
        self.cut = False  # the last write went out only in part: the next starts anew
        self._python_streams = python_streams
        self._own_fd: int | None = None
        self._socket: socket.socket | None = None
        self._poll_first = False  # no description of our own: poll, then write
        self.identity: tuple[int, int] | None = None
        if self.sink is Sink.CLOSED:
            return
        info = os.fstat(fd)
        self.identity = (info.st_dev, info.st_ino)
        if self.sink is Sink.SOCKET:
            try:
                self._socket = socket.socket(fileno=os.dup(fd))
            except OSError:
                self.sink = Sink.CLOSED
        elif self.sink in (Sink.PIPE, Sink.TERMINAL):
            # Its own open file description, opened anew through /proc: O_NONBLOCK on it
            # leaves the shell's terminal, and whoever else shares the pipe, as they were.
            try:
                self._own_fd = os.open(f"/proc/self/fd/{fd}", os.O_WRONLY | os.O_NONBLOCK)
            except OSError:
                self._poll_first = True  # no /proc (or not reopenable): see _write_some

    def count_contended(self) -> None:
        """One line dropped by this thread: the lock was taken (without the lock)."""
        thread = threading.get_ident()
        self.contended[thread] = self.contended.get(thread, 0) + 1

    @property
    def contended_total(self) -> int:
        return sum(self.contended.copy().values())  # (copy: one C call, atomic)

    def write(self, data: bytes, deadline: float | None) -> bool:
        """All of `data`, or False: the rest of it is not written (and `cut` is set when
        a part was). deadline: wait for the reader until then (time.monotonic), or None:
        never wait."""
        if self.sink is Sink.CLOSED:
            return False
        if self.sink is Sink.FILE:
            # A regular file never waits for a reader (the page cache takes the bytes), so
            # writing it costs the loop nothing; through the original fd, so that the
            # offset it shares with the shell's other fds (`> f 2>&1`) and with child
            # processes advances and nothing written later overwrites it. Python's own
            # buffered stream for this fd goes first, for the order.
            for stream in self._python_streams:
                with contextlib.suppress(Exception):
                    stream.flush()
        view = memoryview(data)
        while True:
            try:
                written = self._write_some(view)
            except BlockingIOError:
                written = 0
            except OSError:  # EPIPE (reader gone), ENOSPC, EBADF: lost, counted
                break
            view = view[written:]
            if not view:
                self.cut = False
                return True
            if self.sink is Sink.FILE and written > 0:
                continue  # a short write to a file: the rest at once (or its error)
            if deadline is None or not self._wait_writable(deadline):
                break
        if len(view) < len(data):
            self.cut = True  # (nothing of it written: as the last write left it)
        return False

    def write_now(self, data: bytes) -> None:
        """One attempt, no waiting, no counting: for a signal handler on its way out."""
        with contextlib.suppress(OSError):
            self._write_some(memoryview(data))

    def _write_some(self, view: memoryview) -> int:
        if self._socket is not None:
            return self._socket.send(view, socket.MSG_DONTWAIT)
        if self._own_fd is not None:
            return os.write(self._own_fd, view)
        if self._poll_first:
            # A blocking fd we may not change: a pipe that polls writable takes a write of
            # up to PIPE_BUF bytes without blocking (a terminal, as near as it gets)
            ready = select.poll()
            ready.register(self.fd, select.POLLOUT)
            if not ready.poll(0):
                raise BlockingIOError
            return os.write(self.fd, view[:PIPE_BUF])
        return os.write(self.fd, view)

    def _wait_writable(self, deadline: float) -> bool:
        fd = self._socket.fileno() if self._socket is not None else self._own_fd
        if fd is None:
            fd = self.fd
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        ready = select.poll()
        ready.register(fd, select.POLLOUT)
        return bool(ready.poll(max(1, round(remaining * 1e3))))

    def close(self) -> None:
        if self._own_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._own_fd)
            self._own_fd = None
        if self._socket is not None:
            with contextlib.suppress(OSError):
                self._socket.close()
            self._socket = None
        self.sink = Sink.CLOSED


class LineWriter:
    """stdout and stderr, written without ever waiting for a reader (module docstring).

    status(line): the run's status line: on a terminal redrawn in place ("\\r"), in a
    file or a pipe one line each time. line(text) to stdout and log(text) to stderr:
    on a terminal that shows an unfinished status line, they start a line of their own.
    Thread-safe: each line is one write, under a lock that keeps the counters right and
    is held across that write (for a `FILE`, a blocking os.write). No call waits for
    the lock: a line that finds it taken is dropped and counted (`contended`), unless
    `patience` says to wait (after the loop).
    """

    def __init__(self, out_fd: int = 1, err_fd: int = 2) -> None:
        self._lock = threading.RLock()
        out = _Output(out_fd, _python_streams_on(out_fd))
        err = _Output(err_fd, _python_streams_on(err_fd))
        if (
            err.sink is out.sink
            and out.sink in (Sink.PIPE, Sink.TERMINAL, Sink.SOCKET)
            and err.identity == out.identity
        ):
            err.close()
            err = out  # one pipe or terminal for both (`2>&1 | ...`): one way in, one count
        self._outputs = {Stream.OUT: out, Stream.ERR: err}
        self._status_open: tuple[int, int] | None = None  # the terminal showing one
        self._deadline: float | None = None

    @property
    def dropped(self) -> int:
        """Lines dropped so far (both streams), because their reader did not read."""
        out, err = self._outputs[Stream.OUT], self._outputs[Stream.ERR]
        return out.dropped + (err.dropped if err is not out else 0)

    @property
    def contended(self) -> int:
        """Lines dropped so far (both streams), because another thread held the writer's
        lock (or the log handler's) and this one would not wait for it."""
        out, err = self._outputs[Stream.OUT], self._outputs[Stream.ERR]
        return out.contended_total + (err.contended_total if err is not out else 0)

    def take(self, lock: Any) -> bool:
        """`lock` (a threading lock guarding writes to this writer: a log handler's) by
        this writer's rule: only if it is free, or within `patience` until its deadline.
        The caller releases it; on False, it drops its line and calls `count_contended`."""
        return _take(lock, self._deadline)

    def count_contended(self, stream: Stream) -> None:
        """One line for `stream` dropped because a lock was taken (see `take`)."""
        self._outputs[stream].count_contended()

    def sink(self, stream: Stream) -> Sink:
        return self._outputs[stream].sink

    def fileno(self, stream: Stream) -> int:
        return self._outputs[stream].fd

    def status(self, line: str) -> None:
        """The status line: redrawn in place on a terminal, else a line of its own."""
        self._write(Stream.OUT, line, status=True)

    def line(self, text: str) -> None:
        """One line (or several) to stdout."""
        self._write(Stream.OUT, text if text.endswith("\n") else text + "\n")

    def log(self, text: str) -> None:
        """One line (or several) to stderr."""
        self._write(Stream.ERR, text if text.endswith("\n") else text + "\n")

    def write(self, stream: Stream, text: str) -> None:
        """Text as it is (a caller's own line ends)."""
        self._write(stream, text)

    @contextlib.contextmanager
    def patience(self, seconds: float) -> Iterator[None]:
        """Within the block, writes wait up to `seconds` in all for a slow reader (when
        nothing waits on this process any more: a run's summary, after its loop). Within
        it, a write also waits (as long) for a lock another thread holds."""
        # (an attribute's assignment is atomic: no lock, which a stuck thread may hold)
        self._deadline = time.monotonic() + seconds
        try:
            yield
        finally:
            self._deadline = None

    def emergency(self, stream: Stream, text: str) -> None:
        """One try, no lock, nothing counted: from a signal handler that exits next (the
        interrupted thread may hold the lock)."""
        self._outputs[stream].write_now(("\n" + text + "\n").encode(errors="replace"))

    def text_stream(self, stream: Stream) -> TextIO:
        """A file object (for print, or as sys.stdout) that writes through this writer,
        a line at a time (a partial line at flush)."""
        return _TextStream(self, stream)

    def close(self) -> None:
        """Ends an unfinished status line, closes the descriptions of our own; nothing
        when another thread is writing (stuck, maybe): the process's exit closes them."""
        if not _take(self._lock, self._deadline):
            return
        try:
            if self._status_open is not None:
                for output in self._outputs.values():
                    if output.identity == self._status_open and output.sink is Sink.TERMINAL:
                        output.write(b"\n", None)
                        break
                self._status_open = None
            for output in set(self._outputs.values()):
                output.close()
        finally:
            self._lock.release()

    def _write(self, stream: Stream, text: str, status: bool = False) -> None:
        output = self._outputs[stream]
        if not _take(self._lock, self._deadline):
            output.count_contended()  # its holder may be stuck in a write: never wait
            return
        try:
            terminal = output.sink is Sink.TERMINAL
            on_status = terminal and self._status_open == output.identity
            contended = output.contended_total
            note = _dropped_note(
                output.dropped - output.reported, contended - output.contended_reported
            )
            if status:
                text = "\r" + text if terminal else text + "\n"
            # a line of its own: after a line cut short, and on a terminal below its
            # status line (which stays as it was), for anything but the status's redraw
            newline = output.cut or (on_status and (bool(note) or not status))
            data = ("\n" if newline else "") + note + text
            if output.write(data.encode(errors="replace"), self._deadline):
                output.reported = output.dropped
                output.contended_reported = contended
                if terminal:
                    self._status_open = output.identity if status else None
            else:
                output.dropped += 1
        finally:
            self._lock.release()


def _python_streams_on(fd: int) -> tuple[Any, ...]:
    """Python's own buffered streams that write to `fd` (sys.stdout, sys.stderr)."""
    found = []
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        if stream is None or isinstance(stream, _TextStream) or stream in found:
            continue
        with contextlib.suppress(Exception):
            if stream.fileno() == fd:
                found.append(stream)
    return tuple(found)


class _TextStream(io.TextIOBase):
    """A text file object over a LineWriter stream: whole lines go out as they come.

    A partial line waits per thread (print writes its text, then its "\n"): two threads'
    lines never mix, and no lock is needed (each thread touches only its own entry);
    flush writes the calling thread's."""

    def __init__(self, writer: LineWriter, stream: Stream) -> None:
        super().__init__()
        self._writer = writer
        self._stream = stream
        self._pending: dict[int, str] = {}  # thread ident -> its unfinished line

    @property
    def encoding(self) -> str:
        return "utf-8"

    @property
    def errors(self) -> str:
        return "replace"

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        thread = threading.get_ident()
        head, newline, rest = (self._pending.get(thread, "") + text).rpartition("\n")
        if rest:
            self._pending[thread] = rest
        else:
            self._pending.pop(thread, None)
        if newline:
            self._writer.write(self._stream, head + newline)
        return len(text)

    def flush(self) -> None:
        pending = self._pending.pop(threading.get_ident(), "")
        if pending:
            self._writer.write(self._stream, pending)

    def fileno(self) -> int:
        return self._writer.fileno(self._stream)

    def isatty(self) -> bool:
        return self._writer.sink(self._stream) is Sink.TERMINAL


# --- logging ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SiteLimit:
    """One call site's rate limit: its token bucket (`rig.ratelimit`), and the records
    suppressed since the last one let through."""

    bucket: Bucket
    suppressed: int = 0


def admit(
    limit: SiteLimit | None, now_s: float, rate_per_s: float, burst: int
) -> tuple[SiteLimit, int | None]:
    """A record at now_s against its call site's limit (None: its first record).

    Returns the new limit and, when the record passes, how many were suppressed since
    the last one that passed (to be said with it); None when this one is suppressed.

    | a token (refilled at rate_per_s, at most burst) | the record | suppressed |
    | --- | --- | --- |
    | there is one | passes, with the count of those suppressed | 0 |
    | there is none | suppressed | + 1 |
    """
    before = 0 if limit is None else limit.suppressed
    passes, bucket = take_token(None if limit is None else limit.bucket, now_s, rate_per_s, burst)
    if passes:
        return SiteLimit(bucket), before
    return SiteLimit(bucket, before + 1), None


LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"
MAX_CALL_SITES = 1024
"""Buckets kept; beyond, those with nothing to say are forgotten (they start full)."""


class LogHandler(logging.Handler):
    """Log records as lines on a LineWriter's stderr, at most a few a second per call site.

    The record is formatted on the calling thread (no queue, no thread) and written
    without blocking; dropped and counted by the writer when the reader is stuck. The
    rate limit (`admit`) is per call site (logger, file, line): the same message
    template, an f-string's too. rate_per_s and burst: a site may log `burst` records
    at once, then `rate_per_s` a second. `close()` says what is still suppressed.
    Never raises, and never calls `handleError` (which prints to stderr, blocking):
    a record that cannot be formatted is counted in `errors`. Never waits for its lock
    (`handle`): a record that finds another thread emitting is dropped and counted by
    the writer (`LineWriter.contended`).
    """

    def __init__(
        self,
        writer: LineWriter,
        level: int = logging.WARNING,
        *,
        rate_per_s: float = 2.0,
        burst: int = 5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(level)
        self.setFormatter(logging.Formatter(LOG_FORMAT))
        self.writer = writer
        self.rate_per_s = rate_per_s
        self.burst = burst
        self.clock = clock
        self.errors = 0
        self._buckets: dict[tuple[str, str, int], SiteLimit] = {}
        self._templates: dict[tuple[str, str, int], str] = {}

    def handle(self, record: logging.LogRecord) -> bool | logging.LogRecord:
        """logging.Handler.handle, but its lock taken by the writer's rule (`take`): the
        thread emitting may be stuck in a write, and the loop's thread must not wait."""
        passed = self.filter(record)
        if not passed:
            return passed
        if isinstance(passed, logging.LogRecord):  # (a filter may return a new record)
            record = passed
        if not self.writer.take(self.lock):
            self.writer.count_contended(Stream.ERR)
            return passed
        try:
            self.emit(record)
        finally:
            self.lock.release()
        return passed

    def emit(self, record: logging.LogRecord) -> None:
        try:
            site = (record.name, record.pathname, record.lineno)
            bucket, suppressed = admit(
                self._buckets.get(site), self.clock(), self.rate_per_s, self.burst
            )
            if len(self._buckets) >= MAX_CALL_SITES and site not in self._buckets:
                self._forget_quiet_sites()
            self._buckets[site] = bucket
            if suppressed is None:
                if site not in self._templates:
                    self._templates[site] = f"{record.levelname} {record.name}: {record.msg}"
                return
            text = self.format(record)
            if suppressed:
                text += f" ({suppressed} more like this)"
            self.writer.log(text)
        except Exception:
            self.errors += 1

    def close(self) -> None:
        """Says, once, each call site's records suppressed since its last one passed
        (unless another thread is emitting: then they are left unsaid)."""
        if self.writer.take(self.lock):
            try:
                with contextlib.suppress(Exception):
                    for site, bucket in self._buckets.items():
                        if bucket.suppressed:
                            template = self._templates.get(site, f"{site[0]}: (unknown)")
                            self.writer.log(f"({bucket.suppressed} more like this: {template})")
                    self._buckets.clear()
                    self._templates.clear()
            finally:
                self.lock.release()
        super().close()

    def _forget_quiet_sites(self) -> None:
        for site in [s for s, b in self._buckets.items() if not b.suppressed]:
            del self._buckets[site]
            self._templates.pop(site, None)


@contextlib.contextmanager
def console_session(level: int = logging.WARNING) -> Iterator[LineWriter]:
    """A command's whole output through one LineWriter, none of it blocking.

    Within the block: sys.stdout and sys.stderr write through it (print, warnings, a
    thread's traceback); the root logger's handlers are one `LogHandler` at `level`
    (every library's records pass through it) and so is `logging.lastResort` (used for
    loggers that reach no handler), so nothing writes to stderr blocking. All restored
    at the end, after the handler says what it suppressed.
    """
    writer = LineWriter()
    handler = LogHandler(writer, level)
    root = logging.getLogger()
    saved_stdout, saved_stderr = sys.stdout, sys.stderr
    saved_handlers, saved_last_resort = list(root.handlers), logging.lastResort
    sys.stdout = writer.text_stream(Stream.OUT)
    sys.stderr = writer.text_stream(Stream.ERR)
    root.handlers = [handler]
    logging.lastResort = handler
    try:
        yield writer
    finally:
        root.handlers = saved_handlers
        logging.lastResort = saved_last_resort
        handler.close()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        sys.stdout, sys.stderr = saved_stdout, saved_stderr
        writer.close()
