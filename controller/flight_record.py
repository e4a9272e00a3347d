"""The flight record a dump writes: its columns (the telemetry's state sample's), the
CSV and its JSON sidecar, written a chunk of rows at a time by a `DumpJob`, and read back
(`read_flight_csv`). `controller.recorder.FlightRecorder` keeps the rows and starts the
jobs.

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
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import math
import os
import re
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.telemetry import STATE_FIELDS, FieldKind

__all__ = [
    "COLUMNS",
    "CSV_COLUMNS",
    "FLOAT_FORMAT",
    "FORMAT_VERSION",
    "NOT_RECORDED",
    "ROW_DTYPE",
    "ROW_STRUCT",
    "_OTHER_SEGMENT",
    "DumpJob",
    "DumpOutcome",
    "Snapshot",
    "failure_text",
    "read_flight_csv",
    "sanitize_reason",
]

logger = logging.getLogger(__name__)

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
NOT_RECORDED = ("v",)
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
        if spec.name in NOT_RECORDED:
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
COLUMNS = _buffer_columns()
# the rows are written out by position (DumpJob._write_rows): these four first
assert [name for name, _, _, _ in COLUMNS[:4]] == ["seq", "t", "mode_code", "segment_code"]

ROW_DTYPE = np.dtype([(name, dt) for name, dt, _, _ in COLUMNS])  # packed, no padding
_STRUCT_CODES = {"<i8": "q", "<f8": "d", "i1": "b", "<i2": "h", "<i4": "i"}
ROW_STRUCT = struct.Struct("<" + "".join(_STRUCT_CODES[dt] for _, dt, _, _ in COLUMNS))
assert ROW_STRUCT.size == ROW_DTYPE.itemsize

#: CSV column order: the buffer's, with the mode and segment names beside their codes
CSV_COLUMNS: tuple[str, ...] = (
    "seq",
    "t",
    "mode",
    "mode_code",
    "segment",
    *(name for name, _, _, _ in COLUMNS[4:]),
)
# a CSV line: seq, t (exactly), mode, mode_code, segment, then the buffer's numbers
_NUMBER_FORMATS = tuple("%d" if np.dtype(d).kind == "i" else FLOAT_FORMAT for _, d, *_ in COLUMNS)
_ROW_FORMAT = ",".join(["%d", "%r", "%s", "%d", "%s", *_NUMBER_FORMATS[4:]]) + "\n"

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


@dataclass(frozen=True)
class Snapshot:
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
        snapshot: Snapshot,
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
        cols = [chunk[name].tolist() for name, _, _, _ in COLUMNS]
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


def _sidecar(meta: dict[str, Any], path: Path, snap: Snapshot) -> dict[str, Any]:
    units = {name: unit for name, _, unit, _ in COLUMNS}
    meanings = {name: meaning for name, _, _, meaning in COLUMNS}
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


def read_flight_csv(path: Path | str) -> np.ndarray:
    """A dump read back as a numpy structured array (text columns as str)."""
    return np.genfromtxt(
        path, delimiter=",", names=True, dtype=None, encoding="utf-8", ndmin=1, deletechars=""
    )
