"""CAN bus logs of a run and what replaying one needs: the bus wrapper that records,
the file writers (python-can's, by extension), the journal beside the log, and the
reader that cuts a log back into control cycles.

A run with `--can-log run.blf` writes two files:

- `run.blf`: the raw bus traffic, every frame the controller read (Rx) and sent (Tx),
  each with its own time (a received frame the bus's timestamp, a sent one the time
  of the send), in time order, written by python-can's own writer for the extension
  (`.blf` Vector binary, `.asc` Vector ASCII, `.log` can-utils candump), so CANalyzer,
  candump/canplayer, asammdf or python-can read it as well;
- `run.blf.journal.jsonl`: what the bus cannot show: the configuration the controller
  ran with, the deadline of every cycle that did not follow its predecessor (missed
  deadlines), every command applied between cycles (arm, target, program, e-stop, ...)
  with its outcome, and every fault that latched. One JSON object per line, written
  as the run goes, so a run that died still leaves a usable journal.

`rigctl replay run.blf` (rig/cli/replay.py) feeds the log through a fresh controller:
the frames each cycle read, at the cycle's own deadline, and the journal's commands
between the same cycles; the controller's decisions then repeat exactly, and its
frames are compared with the log's, bit for bit.

Reading a log back (cutting it into cycles, the journal, the replay's bus) is
rig/canlog_read.py's; this module re-exports its names, so `rig.canlog` is the one
import for both.

The writer runs in its own thread: the loop only appends (timestamp, frame,
direction) to a deque (no copy, no formatting); python-can's writers format and
compress in batches off the loop. The thread writes the frames in time order: each
drain (~0.1 s) it sorts what came (a stable sort: frames of one time in the order
they came), writes the frames stamped REORDER_WINDOW_S or more before the latest
stamp so far, and holds the rest for the next drain (which writes them whatever came
since: a bus gone quiet keeps nothing back), so a run that dies loses at most the
last ~0.15 s. A frame that comes later than that (more than the window behind a
frame already written: the loop stalled between a read and its sends, or two clocks
that disagree) or stamped more than the window ahead of the log's clock (a driver's
bad timestamp, which would hold up every frame after it) is written at the latest
time before it instead, so that the times in the file never go back; it is counted
(`retimed`) and journaled with its own time: `{"retimed": [[position, its own
timestamp], ...]}`.

Evidence kept, or its loss known: a frame stamped NaN or inf (a driver's bad
timestamp) is logged with the clock's time and counted (`restamped`), never dropped.
Each batch (one drain of the deque, ~0.1 s) is handed to python-can's writer and
flushed to the file; a batch whose write or flush failed (a full disk) counts as lost
as a whole (which of its frames reached the file cannot be known), and is journaled
as `{"lost": n, "after_frames": frames written before it, "error": why}` when the
journal can still be written. The loop learns of a failure when it happens
(`take_errors()`), and the journal's end line carries the counts (`"frames"` written,
`"lost"`), so that a replay never calls a log with a hole in it reproduced. A read
that failed (the link lost: the controller faults on it) is journaled as
`{"recv_failed": frames sent so far, "error": rig.protocol.link_error_text(exc)}`,
and `ReplayBus` fails the same read again.
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import json
import operator
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from rig import journal, protocol
from rig.canlog_read import (
    CONTROLLER_IDS,
    JOURNAL_SUFFIX,
    LOG_SUFFIXES,
    CanLog,
    CanLogError,
    LoggedCycle,
    ReplayBus,
    describe_frame,
    handed_order,
    journal_path,
    read_can_log,
    read_journal,
    read_order,
    same_frame,
)
from rig.config import redact_secrets
from rig.handoff import take_all
from rig.journal import Event

__all__ = [
    "CONTROLLER_IDS",
    "JOURNAL_SUFFIX",
    "LOG_SUFFIXES",
    "REORDER_WINDOW_S",
    "CanLog",
    "CanLogError",
    "CanLogWriter",
    "LoggedBus",
    "LoggedCycle",
    "ReplayBus",
    "check_log_path",
    "describe_frame",
    "handed_order",
    "journal_path",
    "read_can_log",
    "read_journal",
    "read_order",
    "same_frame",
]

_FLUSH_PERIOD_S = 0.1
REORDER_WINDOW_S = 0.05
"""How far a frame's timestamp may lag the latest one handed over before it and still
be written in time order: a received frame is handed over when the loop reads it,
after the frames the loop sent since it arrived (3.5 ms at most over a 3 s real-time
run on the shared 2-core host; a stall between a read and the sends is more)."""
# BLF compresses in containers: python-can's 128 KB would hold ~0.5 s of this bus's
# traffic in memory, lost if the process dies; 16 KB is ~60 ms (and each batch ends
# its container anyway: see CanLogWriter._flush_frames)
_BLF_CONTAINER_BYTES = 16 * 1024
_ERRORS_KEPT = 10
_INF = float("inf")
_STAMP = operator.itemgetter(0)


def check_log_path(path: str | Path) -> Path:
    """The path if a CAN log can be written there, else CanLogError naming why."""
    path = Path(path)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise CanLogError(
            f"--can-log {str(path)!r}: unknown log format {path.suffix or '(no extension)'!r};"
            f" expected one of {', '.join(LOG_SUFFIXES)} (python-can's writers)"
        )
    if not path.parent.is_dir():
        raise CanLogError(f"--can-log {str(path)!r}: no such directory {str(path.parent)!r}")
    for existing in (path, journal_path(path)):
        if existing.exists():
            raise CanLogError(
                f"--can-log {str(path)!r}: {str(existing)!r} exists (an earlier run's?);"
                " choose another name or remove it"
            )
    return path


# --- writing -----------------------------------------------------------------------


class CanLogWriter:
    """A CAN log and its journal, written by one thread in batches.

    `frame()` and `event()` are what the loop calls: each appends to a deque and
    returns. Nothing is lost at `close()`: the thread drains what is left, then
    python-can's writer and the journal are closed (flushed, BLF's last block
    compressed).

    The frames are written in time order, each with its own timestamp (see the module
    docstring: a frame within REORDER_WINDOW_S of the newest is held until the next
    drain; the journal's `order` events say where the file's order differs from the
    order they were handed over in).

    clock: the time (s) a frame stamped NaN or inf is logged with; the time base of
    the log (time.time on hardware and socketcand, simulated time in lockstep), which
    the frames' timestamps must share.

    Counts (written by the log's thread, read by anyone): `frames` written to the log
    (handed to python-can's writer and flushed to the file without an error), `lost`
    (in a batch whose write or flush failed), `restamped` (stamped NaN or inf: logged
    with `clock()`; counted by the caller's thread), `retimed` (logged at another time
    than their own to keep the file in time order: journaled with theirs),
    `journal_lost` (journal lines not written). `take_errors()` gives the loop each
    failure once, when it happens.
    """

    def __init__(
        self,
        path: str | Path,
        header: dict[str, Any],
        channel: str = "can0",
        *,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.path = check_log_path(path)
        self.journal = journal_path(self.path)
        self.channel = channel
        """Every frame is logged on this channel (python-can's BLF writer makes a
        number of a name's trailing digits; one bus, one channel)."""
        self.clock = clock
        options = {"max_container_size": _BLF_CONTAINER_BYTES} if self.path.suffix == ".blf" else {}
        try:
            self._writer = can.Logger(str(self.path), **options)
            self._journal = self.journal.open("w", encoding="utf-8")
        except OSError as exc:
            raise CanLogError(f"--can-log {str(self.path)!r}: {exc.strerror or exc}") from None
        self._queue: collections.deque[tuple] = collections.deque()
        self.frames = 0
        self.lost = 0
        self.restamped = 0  # counted by the loop's thread (in frame())
        self.retimed = 0
        # the time order, kept by the log's thread: frames held for the next drain
        # (stamp, place in the order handed over, frame, is_rx), in time order
        self._held: list[tuple[float, int, can.Message, bool]] = []
        self._handed = 0  # frames handed over so far
        self._newest = -_INF  # the latest stamp handed over
        self._last_written = -_INF  # the stamp of the last frame written
        self._next_turn = 0  # the first place in the handed-over order not written
        self._ahead: set[int] = set()  # places written before that one
        self.events = 0
        self.journal_lost = 0
        self.errors: list[str] = []  # the first few failures, as take_errors gave them
        self.error_count = 0  # batches and journal writes that failed
        self._new_errors: collections.deque[str] = collections.deque()
        self._failing: dict[str, str | None] = {"log": None, "journal": None}
        self._stop = threading.Event()
        self.event(journal.Header(self.path.name, _redacted(header)))
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)
        self._thread.start()

    def frame(self, timestamp_s: float, frame: can.Message, is_rx: bool) -> None:
        """Log one frame (the loop's call: an append, and a comparison)."""
        if not -_INF < timestamp_s < _INF:  # NaN or inf: python-can's writers refuse it
            timestamp_s = self.clock()
            self.restamped += 1
        self._queue.append((timestamp_s, frame, is_rx))

    def event(self, event: Event) -> None:
        """One journal line (`rig.journal`), encoded and written by the log's thread."""
        self._queue.append((None, event, None))

    def take_errors(self) -> list[str]:
        """The write failures since the last call, one line each, naming the file, what
        was lost and why. For the loop's thread: never blocks. A failure that goes on
        (every batch on a full disk) is given once, and again only after a write
        succeeded in between; `lost` counts on meanwhile."""
        return take_all(self._new_errors)

    def _run(self) -> None:
        while not self._stop.wait(_FLUSH_PERIOD_S):
            self._drain()
        self._drain(final=True)

    def _drain(self, final: bool = False) -> None:
        queue = self._queue
        lines = []
        handed = []
        turn = self._handed
        newest = self._newest
        now = self._now()
        while queue:
            timestamp, item, is_rx = queue.popleft()
            if timestamp is not None:
                if timestamp > now + REORDER_WINDOW_S:
                    now = self._now()  # again: the frame may be newer than the drain
                if timestamp > now + REORDER_WINDOW_S:
                    # a driver's bad timestamp: written where it came, at the newest
                    # time before it (the clock's if none), its own journaled
                    place = newest if newest > -_INF else now
                    handed.append((place, turn, item, is_rx, timestamp))
                else:
                    handed.append((timestamp, turn, item, is_rx, None))
                    newest = max(newest, timestamp)
                turn += 1
                continue
            try:
                lines.append(_line(journal.encode(item)))
            except (TypeError, ValueError) as exc:  # a caller's bug: said, not raised
                self.journal_lost += 1
                self._report("journal", f"{self.journal.name}: an event not written ({exc})")
        self._handed = turn
        self._newest = newest
        frames, retimed, order = self._in_time_order(handed, final)
        # the journal first: small, and a replay needs every line of it (this batch's
        # order too, should the run die before the frames are in the file); the frames
        # then, and what they lost, if anything, journaled at once
        if order:
            lines.append(_line(journal.encode(journal.Order(tuple(map(tuple, order))))))
        if retimed:
            lines.append(_line(journal.encode(journal.Retimed(tuple(map(tuple, retimed))))))
        self._write_journal(lines)
        if frames:
            lost = self._write_frames(frames)
            if lost is not None:
                self._write_journal([_line(journal.encode(lost))])

    def _now(self) -> float:
        """The log's clock; +inf if it raises (the caller's clock: the log's thread
        must go on whatever it does, and then no frame is ahead of it)."""
        try:
            return self.clock()
        except Exception:
            return _INF

    def _in_time_order(
        self, handed: list[tuple], final: bool
    ) -> tuple[list[tuple[float, can.Message, bool]], list[list[float]], list[list[int]]]:
        """This drain's batch of frames: those held since the last drain and those
        handed over now (`handed`: stamp, place handed over, frame, is_rx, own stamp
        if it was ahead of the clock) stamped REORDER_WINDOW_S or more before the
        newest (all when final), in time order, as (timestamp written, frame, is_rx);
        the [position, own timestamp] of each frame written at another time than its
        own; the [position, place handed over] of each frame written ahead of one
        handed over before it."""
        held = self._held
        handed.sort(key=_STAMP)  # stable: one stamp's frames in the order they came
        cut = len(handed) if final else bisect.bisect_right(
            handed, self._newest - REORDER_WINDOW_S, key=_STAMP
        )  # fmt: skip
        batch = held + handed[:cut]
        if held:
            batch.sort(key=_STAMP)  # the held ones came first: first among equal stamps
        self._held = handed[cut:]
        frames: list[tuple[float, can.Message, bool]] = []
        retimed: list[list[float]] = []
        order: list[list[int]] = []
        position = self.frames  # where the batch starts in the file
        last = self._last_written
        for stamp, turn, item, is_rx, own in batch:
            if turn == self._next_turn:
                self._next_turn = turn + 1
                while self._next_turn in self._ahead:
                    self._ahead.remove(self._next_turn)
                    self._next_turn += 1
            else:  # written ahead of a frame handed over before it
                self._ahead.add(turn)
                order.append([position, turn])
            if stamp < last:  # too late for the time order: the time of the one before
                own = stamp if own is None else own
                stamp = last
            if own is not None:
                retimed.append([position, own])
            last = stamp
            frames.append((stamp, item, is_rx))
            position += 1
        self._last_written = last
        self.retimed += len(retimed)
        return frames, retimed, order

    def _write_frames(self, frames: list[tuple]) -> dict[str, Any] | None:
        """One batch into the log and flushed to the file; the lost event if it failed."""
        writer = self._writer
        error: str | None = None  # the batch's first failure
        for timestamp, item, is_rx in frames:
            try:
                # a copy: the log's timestamp and direction, not the bus's objects
                writer.on_message_received(
                    can.Message(
                        timestamp=timestamp,
                        arbitration_id=item.arbitration_id,
                        is_extended_id=item.is_extended_id,
                        is_remote_frame=item.is_remote_frame,
                        is_error_frame=item.is_error_frame,
                        dlc=item.dlc,
                        data=item.data,
                        is_rx=is_rx,
                        channel=self.channel,
                    )
                )
            except Exception as exc:  # the thread must go on: the loop keeps appending
                error = error or _error_text(exc)
        # to the disk now: what a run that dies leaves is what replay gets
        try:
            self._flush_frames()
        except Exception as exc:
            error = error or _error_text(exc)
        if error is None:
            self.frames += len(frames)
            self._failing["log"] = None
            return None
        self.lost += len(frames)
        self.error_count += 1
        self._report(
            "log",
            f"CAN log {self.path.name}: write failed, {len(frames)} frames lost"
            f" ({self.lost} in all): {error}",
            error,
        )
        return journal.Lost(len(frames), self.frames, error)

    def _write_journal(self, lines: list[str]) -> None:
        if not lines:
            return
        try:
            self._journal.write("\n".join(lines) + "\n")
            self._journal.flush()
            self.events += len(lines)
            self._failing["journal"] = None
        except Exception as exc:
            self.journal_lost += len(lines)
            self.error_count += 1
            text = _error_text(exc)
            self._report(
                "journal",
                f"CAN log journal {self.journal.name}: write failed, {len(lines)} lines lost"
                f" ({self.journal_lost} in all): {text}",
                text,
            )

    def _flush_frames(self) -> None:
        """The batch out of python-can's writer and Python's buffers, into the file.

        BLF holds frames in its container until it is full; python-can has no public
        call that ends one early, so its own `_flush` does (a container per batch:
        then a batch that did not raise is in the file, and counted as written)."""
        writer = self._writer
        if isinstance(writer, can.BLFWriter):
            writer._flush()
        file = getattr(writer, "file", None)
        if file is not None:
            file.flush()

    def _report(self, what: str, line: str, error: str | None = None) -> None:
        """A failure to the loop once (`take_errors`), not again while it goes on."""
        key = error if error is not None else line
        if self._failing.get(what) == key:
            return
        self._failing[what] = key
        self._new_errors.append(line)
        if len(self.errors) < _ERRORS_KEPT:
            self.errors.append(line)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join()  # it drained everything on its way out
        # the last line says the log was closed: without it, the run died
        self.event(
            journal.End("closed", self.frames, self.lost, self.restamped, self.retimed,
                        self.journal_lost)
        )  # fmt: skip
        self._drain(final=True)
        with contextlib.suppress(Exception):
            self._writer.stop()
        with contextlib.suppress(Exception):
            self._journal.close()


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return f"{type(exc).__name__}: {exc.strerror}"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class LoggedBus(can.BusABC):
    """A `can.BusABC` that logs every frame read from and sent to the bus it wraps.

    Received frames keep the bus's timestamps; sent frames get `clock()` (s, the same
    time base: time.time on hardware and socketcand, simulated time in lockstep;
    default: the log's clock). A read that raises (the link lost) is journaled, then
    raised on: `{"recv_failed": frames sent so far, "error": link_error_text(exc)}`.
    """

    def __init__(
        self, bus: can.BusABC, log: CanLogWriter, clock: Callable[[], float] | None = None
    ) -> None:
        self._bus = bus
        self._log = log
        self._clock = clock if clock is not None else log.clock
        self._tx_count = 0  # frames the controller sent (or tried to), from 0
        super().__init__(channel=getattr(bus, "channel", None))
        self.channel_info = f"{bus.channel_info} (logged to {log.path.name})"
        # the wrapped bus's batch calls (controller.bus_io uses them where a bus has
        # them), logged frame by frame as recv and send are
        if callable(getattr(bus, "drain", None)):
            self.drain = self._drain
        if callable(getattr(bus, "send_many", None)):
            self.send_many = self._send_many

    def _drain(self) -> list[can.Message]:
        try:
            frames = self._bus.drain()
        except Exception as exc:
            self._read_failed(exc)
            raise
        for msg in frames:
            self._log_read(msg)
        return frames

    def _send_many(self, msgs: list[can.Message]) -> int:
        try:
            return self._bus.send_many(msgs)
        except BaseException as exc:
            # none of them went (the batch is all or nothing): each is journaled as a
            # failed send, as one by one, so that a replay fails the same sends
            for k in range(len(msgs)):
                self._log.event(journal.SendFailed(self._tx_count + k, type(exc).__name__))
            raise
        finally:
            now = self._clock()
            for msg in msgs:
                self._log.frame(now, msg, False)
            self._tx_count += len(msgs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._bus.send(msg, timeout)
        except BaseException as exc:
            # logged all the same, and the failure journaled: a replay then sends it
            # too (the controller's counters are all a failed send changes) and cuts
            # the cycles at the same SYNCs
            self._log.event(journal.SendFailed(self._tx_count, type(exc).__name__))
            raise
        finally:
            self._tx_count += 1
            self._log.frame(self._clock(), msg, False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            msg = self._bus.recv(timeout)
        except Exception as exc:
            self._read_failed(exc)
            raise
        if msg is not None:
            self._log_read(msg)
        return msg, True  # the wrapped bus applied its own filters

    def _read_failed(self, exc: BaseException) -> None:
        # the controller takes it for a lost link (BUS_LINK_LOST, this text its cause);
        # the replay raises it again after as many sends
        self._log.event(journal.RecvFailed(self._tx_count, protocol.link_error_text(exc)))

    def _log_read(self, msg: can.Message) -> None:
        self._log.frame(msg.timestamp or self._clock(), msg, True)

    def shutdown(self) -> None:
        try:
            self._bus.shutdown()
        finally:
            super().shutdown()


def _line(obj: dict[str, Any]) -> str:
    """A journal line's text (NaN or infinity refused: JSON has neither)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def _redacted(header: dict[str, Any]) -> dict[str, Any]:
    """The header without secrets: the journal is copied off the rig and passed on."""
    config = header.get("config")
    if not isinstance(config, dict):
        return header
    return {**header, "config": redact_secrets(config)}
