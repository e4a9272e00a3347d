"""The flight recorder: the last N control cycles, written to a file when a fault latches.

`FlightRecorder.record()` runs in the cycle. It writes one row of a ring buffer that
was preallocated at construction (one packed numpy structured array, one row per
cycle) with a single precompiled `struct.pack_into` call: no per-call allocation
that outlives the call, no text, no clock, and no exception escapes (a malformed
record becomes a row of NaNs). Mode and segment are stored as small integer codes;
their names tables grow only when a new mode or segment name is seen for the first
time (all members of the mode's enum are registered at its first sight, so mode
codes follow the enum's order and are stable between runs).

`dump(reason, t_s)` writes the buffer's rows in chronological order to
`<directory>/flight-<UTC>-seq<last seq>-<reason>.csv` (plain CSV, one header line of
column names, `nan` for a missing measurement) and a JSON sidecar with the same stem
(reason, fault time `t`, config hash, software version, mode and segment names, the
latched faults, the columns with units and meanings). The columns are the telemetry's
state sample's (`rig.telemetry.STATE_FIELDS`): `seq`, `t`, `mode` (its value, as the
sample says it: `init` ... `estop`), `segment`, the pairs flattened (`q_meas_alpha`,
`q_meas_beta`, ..., `force_1`, `force_2`, `spool_1`, `spool_2`, `d_1`, `d_2`),
`late_us`, `compute_us`; and the record's own `mode_code` and `n_faults` (the number of
latched faults, which the sample lists). The CSV is written under a
`.part` name and renamed when complete, so a file named `*.csv` is always whole.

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
import contextlib
import datetime as _dt
import enum
import json
import logging
import math
import os
import queue
import re
import struct
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.handoff import take_all
from rig.telemetry import STATE_FIELDS, FieldKind, mode_name

logger = logging.getLogger(__name__)

_NAN = math.nan

FORMAT_VERSION = 2
"""2: the columns and mode names of the telemetry's state sample (t, q_meas_alpha, ...,
late_us; modes by value, init ... estop); 1 had its own (t_s, alpha_meas_rad, ...,
lateness_us; INIT ... ESTOP)."""

#: the CSV's float format, but for t (written exactly, as repr): 12 significant
#: digits (relative 5e-13, far below any sensor's resolution) cost half of repr's time
FLOAT_FORMAT = "%.12g"

# The columns are the state sample's (rig.telemetry.STATE_FIELDS: its names, pairs
# flattened as q_meas_alpha, force_1, ...), in its order; what a row of numbers holds
# otherwise is the record's own: the schema version is the sidecar's format_version,
# the mode and segment texts are codes into the sidecar's names, the faults a count.
_NOT_RECORDED = ("v",)
_OWN_COLUMNS = {
    "mode": ("mode_code", "i1", "controller mode, code into mode_names"),
    "segment": ("segment_code", "<i2", "trajectory segment, code into segment_names (-1: other)"),
    "faults": ("n_faults", "<i4", "number of latched faults"),
}
_DTYPES = {FieldKind.INTEGER: "<i8", FieldKind.NUMBER: "<f8", FieldKind.PAIR: "<f8"}


def _buffer_columns() -> tuple[tuple[str, str, str, str], ...]:
    """(name, numpy dtype, unit, meaning) of each number a row holds, in order."""
    columns = []
    for spec in STATE_FIELDS:
        if spec.name in _NOT_RECORDED:
            continue
        if spec.name in _OWN_COLUMNS:
            name, dtype, meaning = _OWN_COLUMNS[spec.name]
            columns.append((name, dtype, "", meaning))
            continue
        nan = f" (nan {spec.null})" if spec.null is not None else ""
        for column, element in zip(spec.columns, spec.elements or ("",), strict=True):
            meaning = f"{spec.meaning}, {element}" if element else spec.meaning
            columns.append((column, _DTYPES[spec.kind], spec.unit, meaning + nan))
    return tuple(columns)


# (name, numpy dtype, unit, meaning): the buffer's layout and the CSV's numeric columns
_COLUMNS = _buffer_columns()
# the rows are written out by position (DumpJob._write_rows): these four first
assert [name for name, _, _, _ in _COLUMNS[:4]] == ["seq", "t", "mode_code", "segment_code"]

_DTYPE = np.dtype([(name, dt) for name, dt, _, _ in _COLUMNS])  # packed, no padding
_STRUCT_CODES = {"<i8": "q", "<f8": "d", "i1": "b", "<i2": "h", "<i4": "i"}
_STRUCT = struct.Struct("<" + "".join(_STRUCT_CODES[dt] for _, dt, _, _ in _COLUMNS))
assert _STRUCT.size == _DTYPE.itemsize

#: CSV column order: the buffer's, with the mode and segment names beside their codes
CSV_COLUMNS: tuple[str, ...] = (
    "seq",
    "t",
    "mode",
    "mode_code",
    "segment",
    *(name for name, _, _, _ in _COLUMNS[4:]),
)
# a CSV line: seq, t (exactly), mode, mode_code, segment, then the buffer's numbers
_NUMBER_FORMATS = tuple("%d" if np.dtype(d).kind == "i" else FLOAT_FORMAT for _, d, *_ in _COLUMNS)
_ROW_FORMAT = ",".join(["%d", "%r", "%s", "%d", "%s", *_NUMBER_FORMATS[4:]]) + "\n"

_MAX_SEGMENTS = 1024  # distinct segment names kept; later ones are coded -1 ("other")
_OTHER_SEGMENT = "(other)"


def sanitize_reason(reason: str, max_len: int = 60) -> str:
    """A fault reason as a file-name part: lower case, [a-z0-9_] only, never empty."""
    text = re.sub(r"[^a-z0-9]+", "_", reason.lower()).strip("_")[:max_len].rstrip("_")
    return text or "fault"


def _csv_text(value: str) -> str:
    """One CSV text field, quoted when it must be (RFC 4180)."""
    if any(c in value for c in ',"\r\n') or value != value.strip():
        return '"' + value.replace('"', '""') + '"'
    return value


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


@dataclass(frozen=True)
class _Snapshot:
    rows: np.ndarray  # the buffer (or a copy): rows [head:count] then [0:head] in order
    head: int
    count: int
    mode_names: tuple[str, ...]
    segment_names: tuple[str, ...]
    faults: tuple[str, ...]

    def ordered_slices(self) -> list[tuple[int, int]]:
        """Row ranges of the buffer in chronological order."""
        cap = len(self.rows)
        if self.count < cap:
            return [(0, self.count)]
        return [(self.head, cap), (0, self.head)]

    def last_seq(self) -> int:
        if self.count == 0:
            return 0
        return int(self.rows["seq"][(self.head - 1) % len(self.rows)])


@dataclass(frozen=True, slots=True)
class DumpOutcome:
    """How one dump ended: `error` None when the CSV (and its sidecar) at `path` are
    complete, else why not (the text names the directory or file that failed)."""

    path: Path
    reason: str
    error: str | None = None

    @property
    def written(self) -> bool:
        return self.error is None


def failure_text(exc: BaseException, directory: Path) -> str:
    """A dump's failure as one line that names where it failed: "<directory>: <why>"
    for a file-system error (with the file's name when it was one inside it)."""
    if isinstance(exc, OSError):
        why = exc.strerror or str(exc) or type(exc).__name__
        name = Path(os.fsdecode(exc.filename)) if exc.filename is not None else None
        if name is not None and name.parent == directory:
            return f"{directory}: {why} (writing {name.name})"
        if name is not None and name != directory:
            return f"{directory}: {why} ({name})"
        return f"{directory}: {why}"
    return f"{directory}: {type(exc).__name__}: {exc}"


class DumpJob:
    """One dump being written: `step(max_rows)` writes the next rows; True when done.

    Made by `FlightRecorder.start_dump`; `path` is the final CSV's path, which exists
    (complete) once `done` is True and `error` is None. Errors are logged and kept in
    `error`, never raised from `step`; `outcome` is set when the job is done, and
    handed to `on_done` (the recorder's outcome queue) in the thread that finished it.
    """

    def __init__(
        self,
        path: Path,
        snapshot: _Snapshot,
        meta: dict[str, Any],
        release: Callable[[np.ndarray], None] | None,
        on_done: Callable[[DumpOutcome], None] | None = None,
    ) -> None:
        self.path = path
        self.outcome: DumpOutcome | None = None
        self._on_done = on_done
        self.sidecar_path = path.with_suffix(".json")
        self.done = False
        self.error: BaseException | None = None
        self.rows_written = 0
        self._finished = threading.Event()
        self._snap = snapshot
        self._meta = meta  # built cheaply by the caller; the sidecar is made in _open
        self._release = release
        self._part = path.with_name(path.name + ".part")
        self._file: Any = None
        self._pending = snapshot.ordered_slices()
        self._mode_text: list[str] = []
        self._segment_text: list[str] = []
        self._fmt = _ROW_FORMAT

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the job is done (written or failed); True if it is."""
        return self._finished.wait(timeout)

    def step(self, max_rows: int = 250) -> bool:
        """Write up to `max_rows` more rows (opening, closing and renaming as needed)."""
        if self.done:
            return True
        try:
            if self._file is None:
                self._open()
            budget = max(1, int(max_rows))
            while budget > 0 and self._pending:
                start, stop = self._pending[0]
                end = min(stop, start + budget)
                self._write_rows(start, end)
                budget -= end - start
                if end == stop:
                    self._pending.pop(0)
                else:
                    self._pending[0] = (end, stop)
            if not self._pending:
                self._finish()
        except Exception as exc:  # a full disk must not take the controller down
            self._fail(exc)
        return self.done

    def run(self, chunk_rows: int = 250, pause_s: float = 0.0) -> Path:
        """Write it all, `chunk_rows` at a time; with `pause_s` > 0, sleep that long
        (GIL released) before each chunk, as the background writer does."""
        if pause_s > 0.0:
            time.sleep(pause_s)
        while not self.step(chunk_rows):
            if pause_s > 0.0:
                time.sleep(pause_s)
        return self.path

    # --- internals ------------------------------------------------------------

    def _open(self) -> None:
        self._mode_text = [_csv_text(n) for n in self._snap.mode_names]
        seg_text = [_csv_text(n) for n in self._snap.segment_names]
        self._segment_text = [*seg_text, _OTHER_SEGMENT]  # index -1 -> "(other)"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        sidecar = _sidecar(self._meta, self.path, self._snap)
        self.sidecar_path.write_text(json.dumps(sidecar, indent=2) + "\n", "utf-8")
        self._file = open(self._part, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._file.write(",".join(CSV_COLUMNS) + "\n")

    def _write_rows(self, start: int, stop: int) -> None:
        chunk = self._snap.rows[start:stop]
        cols = [chunk[name].tolist() for name, _, _, _ in _COLUMNS]
        mode_text, seg_text, fmt = self._mode_text, self._segment_text, self._fmt
        n_modes = len(mode_text)
        lines = []
        for row in zip(*cols, strict=True):
            mode_code = row[2]
            mode = mode_text[mode_code] if 0 <= mode_code < n_modes else str(mode_code)
            lines.append(fmt % (row[0], row[1], mode, mode_code, seg_text[row[3]], *row[4:]))
        self._file.write("".join(lines))
        self.rows_written += stop - start

    def _finish(self) -> None:
        self._file.close()
        self._file = None
        os.replace(self._part, self.path)
        self.done = True
        self._give_back()
        self._end(None)

    def _fail(self, exc: BaseException) -> None:
        if self.done:
            return
        self.error = exc
        self.done = True
        text = failure_text(exc, self.path.parent)
        logger.error("flight recorder: %s not written: %s", self.path.name, text)
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
        self._give_back()
        self._end(text)

    def _end(self, error: str | None) -> None:
        self.outcome = DumpOutcome(self.path, str(self._meta.get("reason", "")), error)
        if self._on_done is not None:
            with contextlib.suppress(Exception):  # never into the caller's cycle
                self._on_done(self.outcome)
        self._finished.set()

    def _give_back(self) -> None:
        if self._release is not None:
            self._release(self._snap.rows)
            self._release = None


class FlightRecorder:
    """A ring buffer of the last `capacity_cycles` cycles, dumped to CSV on a fault.

    Call `record(cycle_record, lateness_us, compute_us)` once per cycle (cheap, no
    allocation); on a latched fault, `path = dump_async(reason, t_s)` (where the record
    will be), and `take_outcomes()` in a later cycle says whether it was written. See
    the module docstring for the costs and trade-offs.
    """

    def __init__(
        self,
        capacity_cycles: int = 5000,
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
        self._buf = _touched(np.zeros(self.capacity, dtype=_DTYPE))
        self._view = memoryview(self._buf).cast("B")
        self._itemsize = _DTYPE.itemsize
        self._pack_into = _STRUCT.pack_into
        self._head = 0  # next row to write
        self._count = 0  # rows filled, <= capacity
        self._last_faults: tuple[str, ...] = ()
        self._mode_codes: dict[Any, int] = {}
        self._mode_names: list[str] = []
        self._segment_codes: dict[str, int] = {}
        self._segment_names: list[str] = []
        self._spares: list[np.ndarray] = [_touched(np.zeros(self.capacity, dtype=_DTYPE))]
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
        mode = rec.mode
        mode_code = self._mode_codes.get(mode)
        if mode_code is None:
            mode_code = self._register_mode(mode)
        segment = rec.segment
        segment_code = self._segment_codes.get(segment)
        if segment_code is None:
            segment_code = self._register_segment(segment)
        q_meas = rec.q_meas
        alpha_meas = q_meas[0]
        beta_meas = q_meas[1]
        q_est = rec.q_est
        qd_est = rec.qd_est
        q_ref = rec.q_ref
        qd_ref = rec.qd_ref
        force = rec.force_n
        spool = rec.spool
        d = rec.d_m
        faults = rec.faults
        i = self._head
        try:
            self._pack_into(
                self._view,
                i * self._itemsize,
                rec.seq,
                rec.t_s,
                mode_code,
                segment_code,
                _NAN if alpha_meas is None else alpha_meas,
                _NAN if beta_meas is None else beta_meas,
                q_est[0],
                q_est[1],
                qd_est[0],
                qd_est[1],
                q_ref[0],
                q_ref[1],
                qd_ref[0],
                qd_ref[1],
                force[0],
                force[1],
                spool[0],
                spool[1],
                d[0],
                d[1],
                len(faults),
                lateness_us,
                compute_us,
            )
        except Exception:
            self._record_slow(rec, mode_code, segment_code, lateness_us, compute_us)
        i += 1
        self._head = 0 if i == self.capacity else i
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
        for spec in STATE_FIELDS:  # the buffer's order (_buffer_columns)
            if spec.name in _NOT_RECORDED:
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
            self._buf[self._head] = np.zeros(1, dtype=_DTYPE)[0]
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
        return {name: ordered[name].copy() for name, _, _, _ in _COLUMNS}

    # --- dumping --------------------------------------------------------------

    def start_dump(self, reason: str, t_s: float) -> DumpJob:
        """Copy the buffer now and return a job that writes it, `job.step(rows)` a time.

        Cheap for the caller (a memcpy, a name, a few small objects; no file access):
        the loop may call `job.step(rows)` once per cycle in its slack until it returns
        True, with no thread at all. Allocates nothing large while a spare buffer is free
        (one is preallocated).
        """
        rows = self._spares.pop() if self._spares else np.empty(self.capacity, dtype=_DTYPE)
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

    def _take(self, rows: np.ndarray) -> _Snapshot:
        return _Snapshot(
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


def _sidecar(meta: dict[str, Any], path: Path, snap: _Snapshot) -> dict[str, Any]:
    units = {name: unit for name, _, unit, _ in _COLUMNS}
    meanings = {name: meaning for name, _, _, meaning in _COLUMNS}
    units.update(mode="", segment="")
    meanings.update(mode="controller mode name", segment="trajectory segment name")
    t_s = meta["t_s"]
    t_value = float(t_s) if isinstance(t_s, int | float) and math.isfinite(t_s) else None
    return {
        "format": "rig flight recorder",
        "format_version": FORMAT_VERSION,
        "csv": path.name,
        "reason": str(meta["reason"]),
        "t": t_value,
        "wall_time_utc": _dt.datetime.fromtimestamp(meta["wall_s"], _dt.UTC).isoformat(),
        "last_seq": snap.last_seq(),
        "rows": snap.count,
        "capacity_cycles": meta["capacity_cycles"],
        "config_hash": meta["config_hash"],
        "software_version": meta["software_version"],
        "faults": list(snap.faults),
        "mode_names": dict(enumerate(snap.mode_names)),
        "segment_names": {**dict(enumerate(snap.segment_names)), -1: _OTHER_SEGMENT},
        "columns": [
            {"name": name, "unit": units[name], "meaning": meanings[name]} for name in CSV_COLUMNS
        ],
    }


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


def read_flight_csv(path: Path | str) -> np.ndarray:
    """A dump read back as a numpy structured array (text columns as str)."""
    return np.genfromtxt(
        path, delimiter=",", names=True, dtype=None, encoding="utf-8", ndmin=1, deletechars=""
    )
