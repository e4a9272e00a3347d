"""The MCAP format of a recording (`rigctl record`), and its reader (`rigctl plot`, tests).

A recording is an MCAP file (https://mcap.dev, the `mcap` package) of what arrived on
Zenoh under `rig/<id>/`, written as it arrived; Foxglove opens it as it is. No CLI here:
`rig.cli.record` feeds a `RecordingWriter`, `rig.cli.plot` reads with `read_recording`.

Channels, one per key expression received (topic = the key), message encoding `json`,
schema encoding `jsonschema` (JSON Schema draft 2020-12, units in the descriptions)::

    rig/<id>/state    rig.State    one control cycle (`rig.telemetry.state_payload`)
    rig/<id>/status   rig.Status   mode, faults, timing, counts (`status_payload`)
    rig/<id>/alive    rig.Alive    {"alive": true|false}: the controller's liveliness
                                   token appeared / was withdrawn
    rig/<id>/...      rig.Message  anything else under the prefix: any JSON object

Messages: `log_time` = the recorder's receive time (ns since the epoch,
`time.time_ns()`); `publish_time` = when the controller published the sample: the
Zenoh timestamp its session puts on every sample it sends (`timestamping` is on in
the controller's session: `rig.zenoh_session.session_config`), the time of its
clock at the put, ns since the epoch; a sample without one (an older controller) gets
its receive time. On one host publish_time <= log_time; across hosts their difference
is the latency plus the offset of the two clocks. The controller's own cycle clock is
the state's `t`. `sequence` = the state's `seq` mod 2^32 on the state channel, a
running count (from 1) on the others. Payloads are written byte for byte as received.
A metadata record `rig` holds the rig id, the endpoint, the start time and the
software versions. Chunks are zstd.

Every message is valid against its channel's schema (JSON Schema draft 2020-12), and
Foxglove reads the schemas too. Its jsonschema reader (mcap-support `parseJsonSchema`)
reads an object's "properties", each with one "type" (it refuses a field typed
`["number", "null"]`, and then shows nothing of the channel), and an array's element
type from "items". JSON has no NaN, so a number that is not finite, not measured, or
has no valid sample is sent as null; the schemas say which: a pair's elements are
typed (number or null) in "prefixItems" ("items", which then applies to no element,
says "number" for Foxglove), and a scalar that may be null is under
"patternProperties" by its exact name, where Foxglove does not look. The state's
schema is derived from the sample's definition, `rig.telemetry.STATE_FIELDS`.

Sequence numbers: `SeqCounter` / `count_seq` count the seqs missing between samples of
one controller run (gaps) and tell a restart (seq going back, to 1 or near it) apart
from a gap: a restart starts a new run.

A recorder that is killed (SIGKILL, a power cut) leaves a file without its summary
and footer, which mcap's own reader refuses. What it keeps: every chunk written,
since each chunk goes to the operating system as soon as it is complete; a chunk is
ended at CHUNK_SIZE (64 KB, ~0.2 s of 1 kHz state) or when its first message is
MAX_CHUNK_AGE_S old, whichever comes first (`RecordingWriter.flush_if_due`); so a
kill loses at most the open chunk. `read_recording` reads such a file up to the cut,
and `recover_recording` (`rigctl record --recover`) writes what it holds as a complete
MCAP file: the same schemas, channels, messages and metadata, with its summary.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, BinaryIO

import numpy as np

from rig import telemetry

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
STATE_SCHEMA_NAME = "rig.State"
STATUS_SCHEMA_NAME = "rig.Status"
ALIVE_SCHEMA_NAME = "rig.Alive"
OTHER_SCHEMA_NAME = "rig.Message"
METADATA_NAME = "rig"
MODES = telemetry.MODES
# what a killed recorder can lose: the open chunk. 64 KB is ~0.2 s of 1 kHz state
# (~340 bytes a sample); zstd compresses it as well as 256 KB chunks (ratio ~4)
CHUNK_SIZE = 64 * 1024
MAX_CHUNK_AGE_S = 1.0  # a chunk that fills slowly (status, liveliness) ends at this age
RECOVERY_METADATA_NAME = "rig.recovery"
SEQUENCE_MODULUS = 2**32  # MCAP's sequence field is a uint32

PAIR_FIELDS = telemetry.PAIR_FIELDS
"""State fields that are pairs: [alpha, beta] or per actuator [1, 2]."""

_NULL_NOTE = "; null when not finite"
_NULLABLE_COMMENT = (
    "Fields that may be null are under patternProperties (each its exact name): there"
    " JSON Schema validates them as a type or null, and Foxglove's reader, which reads"
    " properties only and refuses a field with a list of types, passes them over."
)


# --- schemas ------------------------------------------------------------------------


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _integer(description: str) -> dict[str, Any]:
    return {"type": "integer", "description": description}


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    """`schema` (of one type) that also takes null: `_object` puts it where Foxglove's
    reader does not look (see _NULLABLE_COMMENT)."""
    return {**schema, "type": [schema["type"], "null"]}


def _pair(description: str, nullable: bool = True) -> dict[str, Any]:
    """Two numbers. Their types are in prefixItems (a number, or null too when
    nullable): what JSON Schema validates them by. "items" applies to elements past
    those two, of which there are none (maxItems); it is there for Foxglove's reader,
    which takes an array's element type from it and knows no prefixItems."""
    element = {"type": ["number", "null"]} if nullable else {"type": "number"}
    return {
        "type": "array",
        "prefixItems": [element, element],
        "items": {"type": "number"},
        "minItems": 2,
        "maxItems": 2,
        "description": description,
    }


def _strings(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "string"}, "description": description}


def _object(
    title: str,
    description: str,
    properties: Mapping[str, Any],
    required: Iterable[str] = (),
    *,
    root: bool = False,
) -> dict[str, Any]:
    """An object's schema; a property of more than one type (`_nullable`) goes to
    patternProperties, under its exact name (see _NULLABLE_COMMENT)."""
    schema: dict[str, Any] = {}
    if root:
        schema["$schema"] = SCHEMA_DIALECT
        schema["$id"] = f"urn:rig:schema:{title}:v{telemetry.SCHEMA_VERSION}"
    typed = {name: sub for name, sub in properties.items() if isinstance(sub["type"], str)}
    nullable = {name: sub for name, sub in properties.items() if name not in typed}
    schema.update(
        title=title,
        description=description,
        type="object",
        properties=typed,
        # extended, never renamed (docs/design.md): a newer controller's extra fields are fine
        additionalProperties=True,
    )
    if nullable:
        schema["$comment"] = _NULLABLE_COMMENT
        schema["patternProperties"] = {
            f"^{re.escape(name)}$": sub for name, sub in nullable.items()
        }
    required = list(required)
    if required:
        schema["required"] = required
    return schema


_JSON_TYPES = {
    telemetry.FieldKind.INTEGER: "integer",
    telemetry.FieldKind.NUMBER: "number",
    telemetry.FieldKind.STRING: "string",
}


def _state_field_schema(spec: telemetry.StateField) -> dict[str, Any]:
    nullable = spec.null is not None
    if spec.kind is telemetry.FieldKind.PAIR:
        return _pair(spec.description, nullable)
    if spec.kind is telemetry.FieldKind.STRINGS:
        schema = _strings(spec.description)
    else:
        schema = {"type": _JSON_TYPES[spec.kind], "description": spec.description}
    return _nullable(schema) if nullable else schema


def state_schema() -> dict[str, Any]:
    """JSON Schema of a state sample, from its definition (`rig.telemetry.STATE_FIELDS`:
    what `state_payload` writes), units in the descriptions."""
    return _object(
        STATE_SCHEMA_NAME,
        "One control cycle of the TVC rig's controller, SI units; pairs are [alpha, beta]"
        " or per actuator [1, 2]. JSON has no NaN: each field's description says when it"
        " is null.",
        {spec.name: _state_field_schema(spec) for spec in telemetry.STATE_FIELDS},
        (spec.name for spec in telemetry.STATE_FIELDS if spec.required),
        root=True,
    )


def status_schema() -> dict[str, Any]:
    """JSON Schema of a status message (`rig.telemetry.status_payload`)."""
    timing = _object(
        "timing",
        "loop timing statistics since the start (empty in lockstep)",
        {
            "cycles": _integer("cycles run"),
            "missed": _integer("deadlines missed"),
            "longest_miss_run": _integer("most deadlines missed in a row"),
            # null before the first cycle, or when not finite
            **{
                name: _nullable(_number(text + _NULL_NOTE))
                for name, text in (
                    ("lateness_p50_us", "median wake-up lateness, us"),
                    ("lateness_p99_us", "99th percentile wake-up lateness, us"),
                    ("compute_p50_us", "median cycle compute time, us"),
                    ("compute_p99_us", "99th percentile cycle compute time, us"),
                    ("compute_max_us", "longest cycle compute time, us"),
                )
            },
        },
    )
    counters = _object(
        "counters",
        "estimator and bus counts since the start",
        {
            name: _integer(text)
            for name, text in (
                ("fused", "transducer samples fused by the estimator"),
                ("outliers_rejected", "samples rejected as outliers"),
                ("predict_only_cycles", "cycles with no sample fused (prediction only)"),
                ("reacquired", "times the estimate was reacquired"),
                ("bad_frames", "CAN frames that failed to decode"),
                ("frames_rejected", "CAN frames rejected by the E2E checks"),
                ("frames_lost", "CAN frames lost (alive counter jumps)"),
                ("late_samples_used", "samples used one SYNC late"),
                ("e2e_errors", "E2E errors (CRC, length, range, repeated counter)"),
                ("bus_errors", "bus errors (error frames, malformed lines, failed sends)"),
                ("link_errors", "reads of the bus that failed (cycles with the link lost)"),
                ("foreign_frames", "SYNCs and valve commands another node sent"),
            )
        },
    )
    bus = _object(
        "bus",
        "the CAN link as the last cycle found it",
        {
            "link": {"type": "string", "description": "up, or lost"},
            "link_error": _nullable(
                {"type": "string", "description": "the failed read's error; null while up"}
            ),
        },
    )
    failed = _object(
        "flight record not written",
        "a flight record the recorder could not write",
        {
            "path": {"type": "string", "description": "where it was to be written"},
            "error": {"type": "string", "description": "why it was not"},
        },
    )
    evidence = _object(
        "evidence",
        "what went wrong with the run's evidence, when it did",
        {
            "flight_records_failed": {
                "type": "array",
                "items": failed,
                "description": "the last 5 flight records that could not be written",
            },
            "can_log": _object(
                "can_log",
                "the CAN log (rigctl run --can-log)",
                {
                    "path": {"type": "string", "description": "the log's file"},
                    "frames": _integer("frames written"),
                    "lost": _integer("frames lost to write errors"),
                    "errors": _integer("write errors said so far"),
                    "first_error": _nullable(
                        {"type": "string", "description": "the first; null when none"}
                    ),
                },
            ),
        },
    )
    return _object(
        STATUS_SCHEMA_NAME,
        "The TVC rig controller's status: on change of mode, faults or stop, after every"
        " command, and every status period. JSON has no NaN: the figures that may not be"
        " finite (the timing's) are null then, and the texts that may be absent null too.",
        {
            "v": _integer(f"schema version ({telemetry.SCHEMA_VERSION})"),
            "mode": {"type": "string", "description": "mode: " + ", ".join(MODES)},
            "faults": _strings('the latched faults, "KIND: cause" each'),
            "timing": timing,
            "rig_id": {"type": "string", "description": "the rig id (key chunk of rig/<id>/)"},
            "seq": _integer("seq of the last cycle"),
            "t": _number("controller time of the last cycle, s"),
            "stopping": {"type": "boolean", "description": "a jerk-limited stop is running"},
            "faults_since_start": _strings("the last 20 faults latched since the start"),
            "counters": counters,
            "flight_records": _strings("paths of the last 5 flight records written"),
            "bus": bus,
            "evidence": evidence,
        },
        ("v", "mode", "faults", "timing"),
        root=True,
    )


def alive_schema() -> dict[str, Any]:
    """JSON Schema of a liveliness event (written by the recorder, not sent by the rig)."""
    return _object(
        ALIVE_SCHEMA_NAME,
        "The controller's liveliness token rig/<id>/alive, as the recorder saw it: true"
        " when it appeared (or was there when recording started), false when withdrawn"
        " (the controller stopped, or the connection to it was lost).",
        {"alive": {"type": "boolean", "description": "the token is held"}},
        ("alive",),
        root=True,
    )


def other_schema() -> dict[str, Any]:
    """A permissive schema for any other JSON object under rig/<id>/."""
    return _object(
        OTHER_SCHEMA_NAME,
        "A JSON object published under rig/<id>/ that this recorder has no schema for.",
        {},
        root=True,
    )


# --- sequence numbers ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SeqRun:
    """The samples of one controller run (between restarts). missing: seqs not received
    between first and last, in `gaps` separate holes."""

    first: int
    last: int
    samples: int
    missing: int
    gaps: int


@dataclass(frozen=True, slots=True)
class SeqReport:
    """What the seqs of a recording's state samples say. runs: one per controller run
    seen, in order (more than one: the controller restarted); duplicates: samples with
    the seq of the one before."""

    samples: int = 0
    runs: tuple[SeqRun, ...] = ()
    duplicates: int = 0

    @property
    def first(self) -> int | None:
        return self.runs[0].first if self.runs else None

    @property
    def last(self) -> int | None:
        return self.runs[-1].last if self.runs else None

    @property
    def missing(self) -> int:
        return sum(r.missing for r in self.runs)

    @property
    def gaps(self) -> int:
        return sum(r.gaps for r in self.runs)

    @property
    def restarts(self) -> int:
        return max(len(self.runs) - 1, 0)


class SeqCounter:
    """Counts gaps in a stream of state seqs, one seq at a time (`add`), cheaply.

    A seq one above the last is the normal case; higher leaves a gap of the seqs in
    between; equal is a duplicate; lower is a controller restart (its seq starts again
    from 1; the first samples of the new run may have been lost while Zenoh
    reconnected, so any step back counts as a restart, never as a gap). The first seq of
    a run may be anything: a recording starts wherever the controller was.
    """

    __slots__ = ("_duplicates", "_first", "_gaps", "_last", "_missing", "_runs", "_samples")

    def __init__(self) -> None:
        self._runs: list[SeqRun] = []
        self._first: int | None = None
        self._last = 0
        self._samples = 0
        self._missing = 0
        self._gaps = 0
        self._duplicates = 0

    def add(self, seq: int) -> None:
        last = self._last
        if self._first is not None and seq == last + 1:
            self._last = seq
            self._samples += 1
            return
        if self._first is None:
            self._start(seq)
        elif seq > last:
            self._missing += seq - last - 1
            self._gaps += 1
            self._last = seq
            self._samples += 1
        elif seq == last:
            self._duplicates += 1
        else:
            self._close_run()
            self._start(seq)

    def _start(self, seq: int) -> None:
        self._first = self._last = seq
        self._samples = 1
        self._missing = self._gaps = 0

    def _close_run(self) -> None:
        if self._first is not None:
            self._runs.append(
                SeqRun(self._first, self._last, self._samples, self._missing, self._gaps)
            )

    @property
    def missing(self) -> int:
        return sum(r.missing for r in self._runs) + self._missing

    @property
    def gaps(self) -> int:
        return sum(r.gaps for r in self._runs) + self._gaps

    @property
    def restarts(self) -> int:
        return len(self._runs)

    def report(self) -> SeqReport:
        runs = list(self._runs)
        if self._first is not None:
            runs.append(SeqRun(self._first, self._last, self._samples, self._missing, self._gaps))
        return SeqReport(sum(r.samples for r in runs), tuple(runs), self._duplicates)


def count_seq(seqs: Iterable[int]) -> SeqReport:
    """Gaps, restarts and duplicates in a sequence of state seqs (see `SeqCounter`)."""
    counter = SeqCounter()
    for seq in seqs:
        counter.add(int(seq))
    return counter.report()


# --- the writer ---------------------------------------------------------------------

_SEQ_RE = re.compile(rb'"seq":\s*(\d+)')


class RecordingWriter:
    """Writes one recording (see the module doc) to a binary stream.

    `write(key, payload, receive_ns, publish_ns)` for every Zenoh sample (publish_ns:
    its Zenoh timestamp, or None: then its receive time), `write_alive(alive,
    receive_ns)` for every liveliness event, `flush_if_due(now_ns)` now and then while
    nothing arrives, `close()` at the end (writes the summary; the stream is closed too
    when the writer opened it). Payloads that are not JSON objects are not written
    (Foxglove would fail on each), only counted in `skipped`. Each chunk is flushed to
    the stream's file when it is complete (`flushed` counts the messages that are in
    the file, and survive a kill). A failing stream raises its OSError from the call
    that wrote. Not thread-safe: one thread writes.
    """

    def __init__(
        self,
        stream: IO[bytes],
        rig_id: str = telemetry.DEFAULT_RIG_ID,
        *,
        metadata: Mapping[str, str] | None = None,
        chunk_size: int = CHUNK_SIZE,
        max_chunk_age_s: float = MAX_CHUNK_AGE_S,
        owns_stream: bool = False,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.keys = telemetry.keys(rig_id)
        self._stream = stream
        self._owns_stream = owns_stream
        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=_library())
        info = {"rig_id": rig_id, "schema_version": str(telemetry.SCHEMA_VERSION)}
        info.update(_versions())
        info.update(metadata or {})
        self._writer.add_metadata(METADATA_NAME, info)
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}  # (topic, schema name) -> id
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        self.skipped: dict[str, int] = {}
        """Messages not written per topic: the payload was not a JSON object."""
        self.seq = SeqCounter()
        self.closed = False
        self.flushed = 0
        """Messages in the file: in chunks written out and flushed to the stream's file
        (the open chunk's are not: a killed recorder loses them)."""
        self._open_chunk = 0  # messages in the chunk being filled
        self._chunk_opened_ns = 0  # receive time of its first message
        self._max_chunk_age_ns = int(max_chunk_age_s * 1e9)
        stream.flush()  # the header and metadata: a file killed at once is still MCAP
        self._position = stream.tell()

    @classmethod
    def create(
        cls, path: str | Path, rig_id: str = telemetry.DEFAULT_RIG_ID, *, overwrite: bool = False,
        metadata: Mapping[str, str] | None = None,
    ) -> RecordingWriter:  # fmt: skip
        """A writer on a new file at path; raises FileExistsError (unless overwrite) or
        OSError (e.g. a missing directory) before anything is written."""
        stream = open(path, "wb" if overwrite else "xb")  # noqa: SIM115 (closed by close())
        try:
            return cls(stream, rig_id, metadata=metadata, owns_stream=True)
        except BaseException:
            stream.close()
            raise

    def write(
        self, key: str, payload: bytes, receive_ns: int, publish_ns: int | None = None
    ) -> bool:
        """One sample received on key (a Zenoh key expression) at receive_ns, published
        at publish_ns (its Zenoh timestamp; None: not known, its receive time); False
        if not written."""
        keys = self.keys
        if key == keys.state:
            seq = _state_seq(payload)
            if seq is None:
                self._skip(key)
                return False
            self.seq.add(seq)
            channel = self._channel(key, STATE_SCHEMA_NAME, state_schema)
            sequence = seq % SEQUENCE_MODULUS
        else:
            if not _is_json_object(payload):
                self._skip(key)
                return False
            if key == keys.status:
                channel = self._channel(key, STATUS_SCHEMA_NAME, status_schema)
            else:
                channel = self._channel(key, OTHER_SCHEMA_NAME, other_schema)
            sequence = (self.counts.get(key, 0) + 1) % SEQUENCE_MODULUS
        self._add(channel, receive_ns, payload, sequence, publish_ns)
        self.counts[key] = self.counts.get(key, 0) + 1
        return True

    def write_alive(self, alive: bool, receive_ns: int) -> None:
        """The controller's liveliness token appeared (True) or was withdrawn (False)."""
        key = self.keys.alive
        channel = self._channel(key, ALIVE_SCHEMA_NAME, alive_schema)
        count = self.counts.get(key, 0) + 1
        data = b'{"alive":true}' if alive else b'{"alive":false}'
        self._add(channel, receive_ns, data, count % SEQUENCE_MODULUS)
        self.counts[key] = count

    def flush_if_due(self, now_ns: int) -> bool:
        """End the open chunk and flush it to the file if its first message is
        `max_chunk_age_s` old at now_ns (ns since the epoch, the receive times' clock);
        True if it did. Cheap when not due: call it whenever nothing arrives."""
        if not self._open_chunk or now_ns - self._chunk_opened_ns < self._max_chunk_age_ns:
            return False
        self._writer.flush()  # mcap's: ends the chunk, writes and flushes it
        self._written_out()
        return True

    def close(self) -> None:
        """Write the summary (indexes, statistics) and end the file; idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._stream.flush()
            self.flushed += self._open_chunk
            self._open_chunk = 0
        finally:
            if self._owns_stream:
                self._stream.close()

    def abandon(self) -> None:
        """End without the summary, after a write failed (writing it would fail too):
        the file keeps the chunks written (`flushed` messages), for `recover_recording`;
        the stream is closed when the writer opened it. Idempotent, never raises."""
        if self.closed:
            return
        self.closed = True
        if self._owns_stream:
            with contextlib.suppress(Exception):
                self._stream.close()

    def _add(
        self, channel: int, receive_ns: int, data: bytes, sequence: int,
        publish_ns: int | None = None,
    ) -> None:  # fmt: skip
        self._chunk_done()  # registering a channel may have ended the chunk
        self._writer.add_message(
            channel,
            log_time=receive_ns,
            data=data,
            publish_time=receive_ns if publish_ns is None else publish_ns,
            sequence=sequence,
        )
        if not self._open_chunk:
            self._chunk_opened_ns = receive_ns
        self._open_chunk += 1
        if not self._chunk_done() and receive_ns - self._chunk_opened_ns >= self._max_chunk_age_ns:
            self.flush_if_due(receive_ns)

    def _chunk_done(self) -> bool:
        """Whether mcap wrote a full chunk to the stream (its position moved); then it
        goes to the file now, not when Python's buffer fills."""
        if self._stream.tell() == self._position:
            return False
        self._stream.flush()
        self._written_out()
        return True

    def _written_out(self) -> None:
        self.flushed += self._open_chunk
        self._open_chunk = 0
        self._position = self._stream.tell()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _skip(self, key: str) -> None:
        self.skipped[key] = self.skipped.get(key, 0) + 1

    def _channel(self, topic: str, schema_name: str, make_schema: Any) -> int:
        channel = self._channels.get((topic, schema_name))
        if channel is None:
            schema_id = self._schema_ids.get(schema_name)
            if schema_id is None:
                data = json.dumps(make_schema(), indent=1).encode()
                schema_id = self._writer.register_schema(schema_name, SCHEMA_ENCODING, data)
                self._schema_ids[schema_name] = schema_id
            channel = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
            self._channels[(topic, schema_name)] = channel
        return channel


def _state_seq(payload: bytes) -> int | None:
    """The seq of a state payload: found near the start (where state_payload puts it)
    without parsing the rest; otherwise by parsing; None if it is not a state object."""
    found = _SEQ_RE.search(payload, 0, 48)
    if found is not None and payload[:1] == b"{":
        return int(found.group(1))
    try:
        body = json.loads(payload)
    except ValueError:
        return None
    seq = body.get("seq") if isinstance(body, dict) else None
    return seq if type(seq) is int and seq >= 0 else None


def _is_json_object(payload: bytes) -> bool:
    try:
        return isinstance(json.loads(payload), dict)
    except ValueError:
        return False


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for package in ("rig", "mcap", "eclipse-zenoh"):
        with contextlib.suppress(PackageNotFoundError):
            out[f"{package}_version"] = version(package)
    return out


def _library() -> str:
    versions = _versions()
    return f"rig {versions.get('rig_version', '?')} (mcap-python {versions.get('mcap_version')})"


# --- the reader ---------------------------------------------------------------------


class RecordingError(ValueError):
    """A file that cannot be read as a recording; the message names the file and why."""


@dataclass(frozen=True, slots=True, eq=False)
class StateSamples:
    """A recording's state samples as arrays, in the order received (n samples).

    log_ns: receive times (ns since the epoch); seq, t (s); pairs (n, 2) for each of
    PAIR_FIELDS; late_us, compute_us (n,). A null number is NaN.
    """

    log_ns: np.ndarray
    seq: np.ndarray
    t: np.ndarray
    mode: tuple[str, ...]
    segment: tuple[str, ...]
    q_meas: np.ndarray
    q_est: np.ndarray
    qd_est: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    force: np.ndarray
    spool: np.ndarray
    d: np.ndarray
    faults: tuple[tuple[str, ...], ...]
    late_us: np.ndarray
    compute_us: np.ndarray

    def __len__(self) -> int:
        return len(self.seq)

    def part(self, start: int, stop: int) -> StateSamples:
        """Samples [start, stop) (e.g. one run)."""
        s = slice(start, stop)
        return StateSamples(**{name: getattr(self, name)[s] for name in _STATE_FIELDS})

    def runs(self) -> list[tuple[int, int]]:
        """[start, stop) index ranges of the controller runs: a new run starts where seq
        or t goes back (a restart)."""
        if len(self) == 0:
            return []
        back = (np.diff(self.seq) <= 0) | (np.diff(self.t) < 0)
        starts = [0, *(np.flatnonzero(back) + 1).tolist()]
        return list(zip(starts, [*starts[1:], len(self)], strict=True))


_STATE_FIELDS = tuple(StateSamples.__dataclass_fields__)


@dataclass(frozen=True, slots=True)
class Message:
    """A message of a recording: its topic, receive time (ns), MCAP sequence and body."""

    topic: str
    log_ns: int
    sequence: int
    body: Any


@dataclass(frozen=True, slots=True)
class AliveEvent:
    log_ns: int
    alive: bool


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """A channel of the file: its topic, encodings, schema (parsed JSON, or None) and
    how many messages it holds."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: Any
    messages: int


@dataclass(frozen=True, slots=True, eq=False)
class Recording:
    """A recording read back (`read_recording`).

    state_topic: the state channel's topic (None if there is none; then `state` is
    empty); status: the status messages; alive: the liveliness events; other: messages
    of any other topic; counts: messages per topic; seq: the state seqs' gaps and
    restarts; metadata: the file's metadata records; undecodable: messages whose payload
    was not JSON (not in the lists); truncated: the file ended before its summary (a
    recorder that was killed): what could be read is here.
    """

    path: Path
    rig_id: str | None
    state_topic: str | None
    state: StateSamples
    status: tuple[Message, ...]
    alive: tuple[AliveEvent, ...]
    other: tuple[Message, ...]
    channels: tuple[ChannelInfo, ...]
    counts: Mapping[str, int]
    seq: SeqReport
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    undecodable: int = 0
    truncated: bool = False
    profile: str = ""
    library: str = ""


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_recording(path: str | Path) -> Recording:
    """Read a recording; raises RecordingError naming the file for a missing or
    unreadable file, or one that is not MCAP. A file with no state channel is read (its
    `state` is empty; the caller decides whether that is an error)."""
    path = Path(path)
    with _open_mcap(path) as stream:
        return _read(path, stream)


def _open_mcap(path: Path) -> BinaryIO:
    """The file opened for reading, at its start; RecordingError naming the file when it
    is missing, unreadable or does not start as MCAP does."""
    try:
        stream = open(path, "rb")  # noqa: SIM115 (the caller closes it)
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a directory, not a recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    head = stream.read(len(_MCAP_MAGIC))
    if head != _MCAP_MAGIC:
        stream.close()
        what = "an empty file" if not head else "it does not start with the MCAP magic"
        raise RecordingError(f"{path}: not an MCAP file ({what})")
    stream.seek(0)
    return stream


def _read(path: Path, stream: IO[bytes]) -> Recording:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    collector = _Collector()
    reader: Any = make_reader(stream)
    try:
        header = reader.get_header()
        collector.header = (header.profile, header.library)
        summary = reader.get_summary()
    except (McapError, EOFError, ValueError, OSError, struct.error):
        summary = None
    if summary is None:
        # no summary: a recorder that was killed; read the records in order up to the cut
        stream.seek(0)
        walk = _RecordWalk(stream)
        walk.run(collector.add_record)
        return collector.recording(path, truncated=True)
    truncated = False
    try:
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            collector.add(schema, channel, message)
        for record in reader.iter_metadata():
            collector.metadata[record.name] = dict(record.metadata)
    except Exception:  # McapError, zstd/lz4 errors on a damaged chunk, ...: data damage
        truncated = True  # what was read before the damage is kept
    return collector.recording(path, truncated)


class _RecordWalk:
    """The records of an MCAP stream in file order (chunks opened, CRCs checked), up to
    its footer or to the first record that cannot be read: the cut of a file whose
    writer was killed, or damage. Afterwards: `complete` (the footer was reached),
    `cut` (why it stopped early, or None), `kept_bytes` (the end of the last whole
    record read), `schemas` and `channels` seen, by id."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream = stream
        self.complete = False
        self.cut: str | None = None
        self.kept_bytes = 0
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}

    def run(self, visit: Any) -> None:
        """visit(record, schema, channel) for each record; schema and channel are a
        message's (None for other records, or a message of a channel not seen)."""
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        reader = StreamReader(self.stream, validate_crcs=True)
        try:
            for record in reader.records:
                schema = channel = None
                if isinstance(record, Schema):
                    self.schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    self.channels.setdefault(record.id, record)
                elif isinstance(record, Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is not None:
                        schema = self.schemas.get(channel.schema_id)
                visit(record, schema, channel)
                self.kept_bytes = self.stream.tell()
                if isinstance(record, Footer):
                    self.complete = True
        except (EndOfFile, struct.error):  # reading past the end: the cut
            size = self.stream.seek(0, 2)
            if size == self.kept_bytes:
                self.cut = "no summary: the file ends after a whole record"
            else:
                self.cut = f"the file ends inside a record ({size - self.kept_bytes} bytes of it)"
        except Exception as exc:  # McapError, zstd, a CRC that does not match: damage
            self.cut = f"unreadable from there: {type(exc).__name__}" + (
                f": {exc}" if str(exc) else ""
            )


class _Collector:
    """Gathers a file's messages, channel by channel, into a Recording."""

    def __init__(self) -> None:
        self.header: tuple[str, str] = ("", "")
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: dict[int, tuple[Any, Any]] = {}
        self.counts: dict[int, int] = {}
        self.state_channel: int | None = None
        self.state_rows: list[tuple[int, Any]] = []
        self.status: list[Message] = []
        self.alive: list[AliveEvent] = []
        self.other: list[Message] = []
        self.undecodable = 0

    def add_record(self, record: Any, schema: Any, channel: Any) -> None:
        """One record of a file read in order (_RecordWalk): messages and metadata."""
        from mcap.records import Header, Message, Metadata

        if isinstance(record, Message) and channel is not None:
            self.add(schema, channel, record)
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Header):
            self.header = (record.profile, record.library)

    def add(self, schema: Any, channel: Any, message: Any) -> None:
        cid = channel.id
        if cid not in self.channels:
            self.channels[cid] = (schema, channel)
            if self.state_channel is None and _is_state_channel(schema, channel):
                self.state_channel = cid
        self.counts[cid] = self.counts.get(cid, 0) + 1
        try:
            body = json.loads(message.data)
        except ValueError:
            self.undecodable += 1
            return
        name = schema.name if schema is not None else ""
        if cid == self.state_channel:
            if isinstance(body, dict):
                self.state_rows.append((message.log_time, body))
            else:
                self.undecodable += 1
        elif name == STATUS_SCHEMA_NAME or channel.topic.endswith("/status"):
            self.status.append(Message(channel.topic, message.log_time, message.sequence, body))
        elif name == ALIVE_SCHEMA_NAME and isinstance(body, dict):
            self.alive.append(AliveEvent(message.log_time, bool(body.get("alive"))))
        else:
            self.other.append(Message(channel.topic, message.log_time, message.sequence, body))

    def recording(self, path: Path, truncated: bool) -> Recording:
        infos = []
        counts: dict[str, int] = {}
        for cid, (schema, channel) in self.channels.items():
            parsed = None
            if schema is not None and schema.encoding == SCHEMA_ENCODING:
                try:
                    parsed = json.loads(schema.data)
                except ValueError:
                    parsed = None
            n = self.counts.get(cid, 0)
            infos.append(
                ChannelInfo(
                    channel.topic,
                    channel.message_encoding,
                    schema.name if schema is not None else "",
                    schema.encoding if schema is not None else "",
                    parsed,
                    n,
                )
            )
            counts[channel.topic] = counts.get(channel.topic, 0) + n
        state_topic = None
        if self.state_channel is not None:
            state_topic = self.channels[self.state_channel][1].topic
        state = _state_arrays(self.state_rows)
        rig_id = self.metadata.get(METADATA_NAME, {}).get("rig_id")
        if rig_id is None and state_topic is not None:
            parts = state_topic.split("/")
            rig_id = parts[1] if len(parts) == 3 else None
        return Recording(
            path=path,
            rig_id=rig_id,
            state_topic=state_topic,
            state=state,
            status=tuple(self.status),
            alive=tuple(self.alive),
            other=tuple(self.other),
            channels=tuple(infos),
            counts=counts,
            seq=count_seq(state.seq.tolist()),
            metadata=self.metadata,
            undecodable=self.undecodable,
            truncated=truncated,
            profile=self.header[0],
            library=self.header[1],
        )


# --- recovery -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Recovery:
    """What `recover_recording` read and wrote.

    complete: the source had its footer (nothing was cut; copied as it is); cut: why
    reading stopped early (None when complete); kept_bytes of source_bytes: where the
    last whole record ended; messages: per topic; state_samples: messages on the state
    channel; seq: their seqs' report."""

    source: Path
    out: Path
    complete: bool
    cut: str | None
    source_bytes: int
    kept_bytes: int
    schemas: int
    channels: int
    metadata: int
    messages: Mapping[str, int]
    state_topic: str | None
    state_samples: int
    seq: SeqReport
    out_bytes: int = 0


def recover_recording(source: str | Path, out: str | Path, *, overwrite: bool = False) -> Recovery:
    """Write what a recording whose writer died holds (read up to the cut, as
    `read_recording` reads it) as a complete MCAP file at `out`: the same schemas,
    channels (ids, topics, encodings, metadata), messages (log and publish times,
    sequence, bytes) and metadata records, plus a metadata record "rig.recovery" that
    says where it came from, with its summary and footer.

    Raises RecordingError (the source cannot be read, or is not MCAP, or `out` is the
    source), FileExistsError (`out` exists, without overwrite), OSError (`out` cannot
    be written; a half-written `out` is removed).
    """
    import datetime

    from mcap.writer import CompressionType, Writer

    source, out = Path(source), Path(out)
    try:
        same = out.exists() and out.samefile(source)
    except OSError:
        same = False
    if same or out.resolve() == source.resolve():
        raise RecordingError(f"{out}: the file to recover itself; write the recovery elsewhere")
    with _open_mcap(source) as stream:
        stream.seek(0, 2)
        source_bytes = stream.tell()
        stream.seek(0)
        target = open(out, "wb" if overwrite else "xb")  # noqa: SIM115 (closed below)
        try:
            writer = Writer(target, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            walk = _RecordWalk(stream)
            copier = _Copier(writer)
            walk.run(copier.add)
            if not copier.started:  # cut inside the header: an empty recording
                copier.start("", "")
            writer.add_metadata(
                RECOVERY_METADATA_NAME,
                {
                    "recovered_from": str(source),
                    "cut": walk.cut or "none: the file was complete",
                    "kept_bytes": str(walk.kept_bytes),
                    "source_bytes": str(source_bytes),
                    "recovered_utc": datetime.datetime.now(datetime.UTC).isoformat(
                        timespec="seconds"
                    ),
                    "recovered_by": _library(),
                },
            )
            writer.finish()
            target.flush()
            out_bytes = target.tell()
        except BaseException:
            target.close()
            with contextlib.suppress(OSError):
                out.unlink()
            raise
        target.close()
    seq = copier.state_seq.report()
    return Recovery(
        source=source,
        out=out,
        complete=walk.complete,
        cut=walk.cut,
        source_bytes=source_bytes,
        kept_bytes=walk.kept_bytes,
        schemas=len(copier.schema_ids),
        channels=len(copier.channel_ids),
        metadata=copier.metadata,
        messages=dict(copier.counts),
        state_topic=copier.state_topic,
        state_samples=seq.samples,
        seq=seq,
        out_bytes=out_bytes,
    )


class _Copier:
    """Writes the records of a file read in order (_RecordWalk) with another Writer."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.started = False
        self.schema_ids: dict[int, int] = {}  # the source's id -> the copy's
        self.channel_ids: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.metadata = 0
        self.state_topic: str | None = None
        self.state_seq = SeqCounter()

    def start(self, profile: str, library: str) -> None:
        self.started = True
        recovered = f"recovered by {_library()}"
        self.writer.start(
            profile=profile, library=f"{library} ({recovered})" if library else recovered
        )

    def add(self, record: Any, schema: Any, channel: Any) -> None:
        from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

        if isinstance(record, Header):
            self.start(record.profile, record.library)
            return
        if not self.started:
            self.start("", "")
        if isinstance(record, Schema):
            self._schema(record)
        elif isinstance(record, Channel):
            self._channel(record)
        elif isinstance(record, Message):
            if channel is not None:  # else a message of a channel the file never defined
                self._message(record, schema, channel)
        elif isinstance(record, Metadata):
            if record.name != RECOVERY_METADATA_NAME:  # a recovery of a recovery: one
                self.writer.add_metadata(record.name, dict(record.metadata))
                self.metadata += 1
        elif isinstance(record, Attachment):
            self.writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )

    # schemas and channels registered in the order the file defines them: the copy's
    # ids are then the source's (mcap numbers them from 1 as they are registered)

    def _schema(self, schema: Any) -> int:
        copy_id = self.schema_ids.get(schema.id)
        if copy_id is None:
            copy_id = self.writer.register_schema(schema.name, schema.encoding, schema.data)
            self.schema_ids[schema.id] = copy_id
        return copy_id

    def _channel(self, channel: Any, schema: Any = None) -> int:
        copy_id = self.channel_ids.get(channel.id)
        if copy_id is None:
            schema_id = self.schema_ids.get(channel.schema_id, 0)
            if not schema_id and schema is not None:
                schema_id = self._schema(schema)
            copy_id = self.writer.register_channel(
                channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
            )
            self.channel_ids[channel.id] = copy_id
        return copy_id

    def _message(self, message: Any, schema: Any, channel: Any) -> None:
        self.writer.add_message(
            self._channel(channel, schema),
            log_time=message.log_time,
            data=message.data,
            publish_time=message.publish_time,
            sequence=message.sequence,
        )
        topic = channel.topic
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if self.state_topic is None and _is_state_channel(schema, channel):
            self.state_topic = topic
        if topic == self.state_topic:
            seq = _state_seq(message.data)
            if seq is not None:
                self.state_seq.add(seq)


def _is_state_channel(schema: Any, channel: Any) -> bool:
    if schema is not None and schema.name == STATE_SCHEMA_NAME:
        return True
    parts = channel.topic.split("/")
    return len(parts) == 3 and parts[0] == telemetry.KEY_ROOT and parts[2] == "state"


def _num(value: Any) -> float:
    if value is None or isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)


def _numbers(values: list[Any]) -> np.ndarray:
    """A column of numbers, None (null) and anything else not a number as NaN."""
    try:
        # numpy turns None into NaN with dtype float; strings or lists of the wrong
        # length make it raise or give the wrong shape: then one by one
        column = np.array(values, dtype=float)
        if column.shape == (len(values),):
            return column
    except (TypeError, ValueError):
        pass
    return np.array([_num(v) for v in values], dtype=float).reshape(len(values))


def _pairs(values: list[Any]) -> np.ndarray:
    """A column of [a, b] pairs as (n, 2), null and malformed elements as NaN."""
    n = len(values)
    try:
        column = np.array(values, dtype=float)
        if column.shape == (n, 2):
            return column
    except (TypeError, ValueError):
        pass
    out = np.full((n, 2), np.nan)
    for i, v in enumerate(values):
        if isinstance(v, list | tuple) and len(v) == 2:
            out[i] = (_num(v[0]), _num(v[1]))
    return out.reshape(n, 2)


def _state_arrays(rows: list[tuple[int, Any]]) -> StateSamples:
    n = len(rows)
    bodies = [body for _, body in rows]
    seq = np.array(
        [s if type(s := b.get("seq")) is int else -1 for b in bodies], dtype=np.int64
    ).reshape(n)
    faults = []
    for b in bodies:
        f = b.get("faults")
        faults.append(tuple(str(x) for x in f) if isinstance(f, list) else ())
    return StateSamples(
        log_ns=np.array([log_time for log_time, _ in rows], dtype=np.int64).reshape(n),
        seq=seq,
        t=_numbers([b.get("t") for b in bodies]),
        mode=tuple(str(b.get("mode", "")) for b in bodies),
        segment=tuple(str(b.get("segment", "")) for b in bodies),
        faults=tuple(faults),
        late_us=_numbers([b.get("late_us") for b in bodies]),
        compute_us=_numbers([b.get("compute_us") for b in bodies]),
        **{name: _pairs([b.get(name) for b in bodies]) for name in PAIR_FIELDS},
    )
