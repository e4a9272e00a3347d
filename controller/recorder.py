"""The flight recorder: the last N control cycles, written to a file when a fault latches.

`FlightRecorder.record()` runs in the cycle. It writes one row of a ring buffer that
was preallocated at construction (one packed numpy structured array, one row per
cycle) with a single precompiled `struct.pack_into` call: no per-call allocation
that outlives the call, no text, no clock, and no exception escapes (a malformed
record becomes a row of NaNs). Mode and segment are stored as small integer codes;
their names tables grow only when a new mode or segment name is seen for the first
time (all members of the mode's enum are registered at its first sight, so mode
codes follow the enum's order and are stable between runs).

`dump(reason, t_s)` writes the buffer's rows in chronological order as a CSV and its
JSON sidecar (controller/flight_record.py says what they hold); the names of that module
that others use are re-exported here.

Off the critical path: `dump_async(reason, t_s)` copies the buffer into a spare
preallocated buffer (a memcpy of 0.84 MB for 5000 rows, ~0.1-0.2 ms cold), reserves
the name and queues the job for a writer thread started with the recorder (starting
a thread at the fault would cost the loop a GIL hand-off); it returns the final path
at once, ~0.5 ms in all on the shared dev machine. The trade-off: formatting is
Python code that holds the GIL, ~9 us a row (44 ms for 5000 rows written at once).
The writer formats `chunk_rows` rows (default 25, ~0.2 ms), writes them, then sleeps
`pause_s` (default 0.5 ms) with the GIL released, so the loop thread waits at most
about one chunk when it wants the GIL (less under the configured 100 us switch
interval), and the writer takes at most ~30 % of the interpreter while it runs
(5000 rows: complete after ~0.18 s). A loop that wants no other thread at all calls
`start_dump(reason, t_s)` and then `job.step(rows)` once per cycle in its slack
until it returns True (~8 us a row: 25 rows a cycle, 200 cycles for 5000 rows).
`dump()` is the same job run to the end at once, for tools and shutdown. The writer
is a daemon thread; an `atexit` hook (and `close()`) lets queued dumps finish first.
Call `record`, `dump_async` and `start_dump` from the loop's thread.

Every dump ends in a `DumpOutcome` (its path, reason, and None or the error's text):
a path returned by `dump_async` is only where the file will be, so a summary or a
status names a record as written only once its outcome says so. `take_outcomes()`
gives the loop, without blocking, the dumps that finished since its last call (the
writer thread appends to a deque; the loop pops); `outcomes()` gives all of them
(after `close()`: every dump). A failure (a read-only or full disk) is logged and
becomes an outcome; it never raises into the caller.
"""

from __future__ import annotations

import atexit
import collections
import datetime as _dt
import enum
import logging
import math
import os
import queue
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.flight_record import (
    COLUMNS,
    CSV_COLUMNS,
    FORMAT_VERSION,
    NOT_RECORDED,
    ROW_DTYPE,
    ROW_STRUCT,
    DumpJob,
    DumpOutcome,
    Snapshot,
    failure_text,
    read_flight_csv,
    sanitize_reason,
)
from rig.handoff import take_all
from rig.telemetry import STATE_FIELDS, FieldKind, mode_name

__all__ = [
    "CSV_COLUMNS",
    "FORMAT_VERSION",
    "DumpJob",
    "DumpOutcome",
    "FlightRecorder",
    "failure_text",
    "read_flight_csv",
    "sanitize_reason",
]

logger = logging.getLogger(__name__)

_NAN = math.nan

_NOTHING_YET = object()  # the last mode and segment before the first record
_MAX_SEGMENTS = 1024  # distinct segment names kept; later ones are coded -1 ("other")


def _as_float(x: Any) -> float:
    try:
        return float(x) if x is not None else _NAN
    except (TypeError, ValueError):
        return _NAN


def _as_int(x: Any) -> int:
    try:
        return int(x)
    except (TypeError, ValueError, OverflowError):
        return -1


class FlightRecorder:
    """A ring buffer of the last `capacity_cycles` cycles, dumped to CSV on a fault.

    Call `record(cycle_record, lateness_us, compute_us)` once per cycle (cheap, no
    allocation); on a latched fault, `path = dump_async(reason, t_s)` (where the record
    will be), and `take_outcomes()` in a later cycle says whether it was written. See
    the module docstring for the costs and trade-offs.
    """

    def __init__(
        self,
        capacity_cycles: int,
        *,
        directory: Path | str,
        config_hash: str | None = None,
        version: str | None = None,
        chunk_rows: int = 25,
        pause_s: float = 5e-4,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if capacity_cycles < 1:
            raise ValueError(f"capacity_cycles must be >= 1, got {capacity_cycles}")
        self.capacity = int(capacity_cycles)
        self.directory = Path(directory)
        self.config_hash = config_hash
        self.version = version if version is not None else _package_version()
        self.chunk_rows = max(1, int(chunk_rows))
        self.pause_s = max(0.0, float(pause_s))
        self._wall_clock = wall_clock
        self._buf = _touched(np.zeros(self.capacity, dtype=ROW_DTYPE))
        self._view = memoryview(self._buf).cast("B")
        self._itemsize = ROW_DTYPE.itemsize
        self._pack_into = ROW_STRUCT.pack_into
        self._head = 0  # next row to write
        self._offset = 0  # its first byte in _view
        # the last record's mode and segment, and their codes (record())
        self._mode: Any = _NOTHING_YET
        self._mode_code = -1
        self._segment: Any = _NOTHING_YET
        self._segment_code = -1
        self._count = 0  # rows filled, <= capacity
        self._last_faults: tuple[str, ...] = ()
        self._mode_codes: dict[Any, int] = {}
        self._mode_names: list[str] = []
        self._segment_codes: dict[str, int] = {}
        self._segment_names: list[str] = []
        self._spares: list[np.ndarray] = [_touched(np.zeros(self.capacity, dtype=ROW_DTYPE))]
        self._lock = threading.Lock()  # guards names reserved and threads (not record())
        self._reserved: set[Path] = set()
        self._jobs: list[DumpJob] = []
        self._queued: list[DumpJob] = []  # handed to the writer thread
        # finished dumps: appended by the thread that finished them, popped by the loop
        # (deque append and popleft are atomic: neither side waits for the other)
        self._new_outcomes: collections.deque[DumpOutcome] = collections.deque()
        self._outcomes: list[DumpOutcome] = []  # every one, in the order they finished
        # the background writer is started here, not at the first fault: starting a
        # thread costs the caller a GIL hand-off (0.2 to a few ms on a loaded machine)
        self._queue: queue.SimpleQueue[DumpJob | None] = queue.SimpleQueue()
        self._writer = threading.Thread(
            target=self._write_queued, name="flight-recorder-writer", daemon=True
        )
        self._writer.start()
        self._closed = False
        atexit.register(_join_at_exit, weakref.ref(self))

    # --- the cycle ------------------------------------------------------------

    def record(self, rec: Any, lateness_us: float = _NAN, compute_us: float = _NAN) -> None:
        """Append one cycle (a `controller.service.CycleRecord`); overwrites the oldest."""
        # the mode and segment of the cycle before, most often the same objects: an
        # identity test, where a dict lookup hashes an Enum in Python
        mode = rec.mode
        if mode is self._mode:
            mode_code = self._mode_code
        else:
            mode_code = self._mode_codes.get(mode)
            if mode_code is None:
                mode_code = self._register_mode(mode)
            self._mode, self._mode_code = mode, mode_code
        segment = rec.segment
        if segment is self._segment:
            segment_code = self._segment_code
        else:
            segment_code = self._segment_codes.get(segment)
            if segment_code is None:
                segment_code = self._register_segment(segment)
            self._segment, self._segment_code = segment, segment_code
        faults = rec.faults
        try:
            alpha_meas, beta_meas = rec.q_meas
            q_est0, q_est1 = rec.q_est
            qd_est0, qd_est1 = rec.qd_est
            q_ref0, q_ref1 = rec.q_ref
            qd_ref0, qd_ref1 = rec.qd_ref
            force0, force1 = rec.force_n
            spool0, spool1 = rec.spool
            d0, d1 = rec.d_m
            self._pack_into(
                self._view,
                self._offset,
                rec.seq,
                rec.t_s,
                mode_code,
                segment_code,
                _NAN if alpha_meas is None else alpha_meas,
                _NAN if beta_meas is None else beta_meas,
                q_est0,
                q_est1,
                qd_est0,
                qd_est1,
                q_ref0,
                q_ref1,
                qd_ref0,
                qd_ref1,
                force0,
                force1,
                spool0,
                spool1,
                d0,
                d1,
                len(faults),
                lateness_us,
                compute_us,
            )
        except Exception:
            self._record_slow(rec, mode_code, segment_code, lateness_us, compute_us)
        i = self._head + 1
        if i == self.capacity:
            i = 0
        self._head = i
        self._offset = i * self._itemsize
        if self._count < self.capacity:
            self._count += 1
        self._last_faults = faults

    def _record_slow(
        self, rec: Any, mode_code: int, segment_code: int, lateness_us: Any, compute_us: Any
    ) -> None:
        """A record with a missing or odd field: what converts is kept, the rest is NaN."""

        def pair(name: str) -> tuple[float, float]:
            value = getattr(rec, name, None)
            try:
                return _as_float(value[0]), _as_float(value[1])
            except (TypeError, IndexError, KeyError):
                return _NAN, _NAN

        try:
            faults = rec.faults
            n_faults = len(faults)
        except Exception:
            n_faults = -1
        given = {
            "mode": mode_code,
            "segment": segment_code,
            "faults": n_faults,
            "late_us": _as_float(lateness_us),
            "compute_us": _as_float(compute_us),
        }
        values: list[Any] = []
        for spec in STATE_FIELDS:  # the buffer's order (flight_record.COLUMNS)
            if spec.name in NOT_RECORDED:
                continue
            if spec.name in given:
                values.append(given[spec.name])
            elif spec.kind is FieldKind.PAIR:
                values.extend(pair(spec.attribute))
            elif spec.kind is FieldKind.INTEGER:
                values.append(_as_int(getattr(rec, spec.attribute, -1)))
            else:
                values.append(_as_float(getattr(rec, spec.attribute, None)))
        try:
            self._pack_into(self._view, self._head * self._itemsize, *values)
        except Exception:  # an int out of range: keep the slot, marked as unreadable
            self._buf[self._head] = np.zeros(1, dtype=ROW_DTYPE)[0]
            self._buf["seq"][self._head] = -1

    def _register_mode(self, mode: Any) -> int:
        members = list(type(mode)) if isinstance(mode, enum.Enum) else [mode]
        if mode not in members:
            members.append(mode)
        for member in members:
            if member not in self._mode_codes and len(self._mode_names) < 127:
                self._mode_codes[member] = len(self._mode_names)
                self._mode_names.append(mode_name(member))
        return self._mode_codes.get(mode, -1)

    def _register_segment(self, segment: Any) -> int:
        if not isinstance(segment, str):
            return -1
        if len(self._segment_names) >= _MAX_SEGMENTS:
            return -1
        code = len(self._segment_names)
        self._segment_codes[segment] = code
        self._segment_names.append(segment)
        return code

    # --- reading --------------------------------------------------------------

    def __len__(self) -> int:
        return self._count

    @property
    def mode_names(self) -> tuple[str, ...]:
        """Mode name per `mode_code`."""
        return tuple(self._mode_names)

    @property
    def segment_names(self) -> tuple[str, ...]:
        """Segment name per `segment_code` (-1: other, past the table's limit)."""
        return tuple(self._segment_names)

    def snapshot(self) -> dict[str, np.ndarray]:
        """The recorded cycles, oldest first: a copy per column (the buffer's names)."""
        rows = np.empty_like(self._buf)
        np.copyto(rows.view(np.uint8), self._buf.view(np.uint8))
        snap = self._take(rows)
        ordered = np.concatenate([snap.rows[a:b] for a, b in snap.ordered_slices()])
        return {name: ordered[name].copy() for name, _, _, _ in COLUMNS}

    # --- dumping --------------------------------------------------------------

    def start_dump(self, reason: str, t_s: float) -> DumpJob:
        """Copy the buffer now and return a job that writes it, `job.step(rows)` a time.

        Cheap for the caller (a memcpy, a name, a few small objects; no file access):
        the loop may call `job.step(rows)` once per cycle in its slack until it returns
        True, with no thread at all. Allocates nothing large while a spare buffer is free
        (one is preallocated).
        """
        rows = self._spares.pop() if self._spares else np.empty(self.capacity, dtype=ROW_DTYPE)
        # as bytes: a plain memcpy (~25 us for 5000 rows in cache, ~0.2 ms cold);
        # a structured-dtype copy is about 20 times slower
        np.copyto(rows.view(np.uint8), self._buf.view(np.uint8))
        snap = self._take(rows)
        wall_s = self._wall_clock()
        path = self._reserve_path(reason, snap.last_seq(), wall_s)
        meta = {
            "reason": reason,
            "t_s": t_s,
            "wall_s": wall_s,
            "capacity_cycles": self.capacity,
            "config_hash": self.config_hash,
            "software_version": self.version,
        }
        job = DumpJob(path, snap, meta, self._give_back, self._add_outcome)
        with self._lock:
            self._jobs.append(job)
        return job

    def dump(self, reason: str, t_s: float) -> Path:
        """Write the last cycles now, in this thread; returns the CSV's path (whether it
        was written: `jobs[-1].outcome`, or `take_outcomes()`)."""
        job = self.start_dump(reason, t_s)
        job.run(chunk_rows=1000)
        return job.path

    def dump_async(self, reason: str, t_s: float) -> Path:
        """Copy the buffer and hand it to the background writer; returns at once the
        path the record will have. It is written when its outcome says so
        (`take_outcomes`, `outcomes`); never raises (a failure is an outcome)."""
        try:
            job = self.start_dump(reason, t_s)
        except Exception as exc:  # not expected (no file access); never into the cycle
            path = self.directory / f"flight-{sanitize_reason(reason)}.csv"
            self._add_outcome(DumpOutcome(path, str(reason), failure_text(exc, self.directory)))
            return path
        if self._closed:
            job.run(chunk_rows=1000)  # no writer any more: write it here
        else:
            with self._lock:
                self._queued = [j for j in self._queued if not j.done]
                self._queued.append(job)
            self._queue.put(job)
        return job.path

    def take_outcomes(self) -> list[DumpOutcome]:
        """The dumps that finished (written or failed) since the last call, in the order
        they finished. For the loop's thread: never blocks (an empty list, at once,
        when none finished)."""
        return take_all(self._new_outcomes)

    def outcomes(self) -> list[DumpOutcome]:
        """Every dump that finished, in the order they finished (after `close()`: all
        of them, unless its timeout expired first). Any thread."""
        return list(self._outcomes)

    def _add_outcome(self, outcome: DumpOutcome) -> None:
        self._outcomes.append(outcome)
        self._new_outcomes.append(outcome)

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the background dumps (`dump_async`); True when all are done. Jobs
        from `start_dump` are the caller's to step and are not waited for."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            queued = list(self._queued)
        for job in queued:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not job.wait(remaining):
                return False
        return True

    def close(self, timeout: float | None = None) -> bool:
        """Finish the queued dumps and stop the writer thread; True when all are done."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
        self._writer.join(timeout)
        return self.join(0.0 if timeout is not None else None)

    @property
    def jobs(self) -> tuple[DumpJob, ...]:
        """Every dump started, in order (its `path`, `done`, `error`)."""
        with self._lock:
            return tuple(self._jobs)

    # --- internals ------------------------------------------------------------

    def _take(self, rows: np.ndarray) -> Snapshot:
        return Snapshot(
            rows=rows,
            head=self._head,
            count=self._count,
            mode_names=tuple(self._mode_names),
            segment_names=tuple(self._segment_names),
            faults=tuple(self._last_faults),
        )

    def _give_back(self, rows: np.ndarray) -> None:
        if len(self._spares) < 2:
            self._spares.append(rows)

    def _write_queued(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                job.run(self.chunk_rows, self.pause_s)
            except BaseException as exc:  # never let the writer die with jobs queued
                job._fail(exc)

    def _reserve_path(self, reason: str, last_seq: int, wall_s: float) -> Path:
        stamp = _dt.datetime.fromtimestamp(wall_s, _dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        stem = f"flight-{stamp}-seq{last_seq:06d}-{sanitize_reason(reason)}"
        with self._lock:
            n = 0
            while True:
                name = stem if n == 0 else f"{stem}-{n}"
                path = self.directory / f"{name}.csv"
                # os.path.lexists never raises (Path.exists does, on an unreadable
                # directory): the write says what is wrong, as an outcome
                if path not in self._reserved and not os.path.lexists(path):
                    self._reserved.add(path)
                    return path
                n += 1


def _join_at_exit(ref: weakref.ReferenceType[FlightRecorder]) -> None:
    """At interpreter exit, let queued dumps finish (the writer is a daemon thread)."""
    recorder = ref()
    if recorder is not None:
        recorder.close(timeout=10.0)


def _touched(rows: np.ndarray) -> np.ndarray:
    """`rows` with every page written once, so that no page fault waits in the cycle."""
    rows.view(np.uint8).fill(0)
    return rows


def _package_version() -> str | None:
    try:
        from importlib.metadata import version

        return version("rig")
    except Exception:
        return None
