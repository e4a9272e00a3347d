"""The recording's reader: an MCAP file, whole or cut short by a kill, into the
messages of each channel and the state samples as arrays (`read_recording`)."""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, BinaryIO

import numpy as np

from rig import telemetry
from rig.recording.schemas import (
    ALIVE_SCHEMA_NAME,
    METADATA_NAME,
    PAIR_FIELDS,
    SCHEMA_ENCODING,
    STATE_SCHEMA_NAME,
    STATUS_SCHEMA_NAME,
)
from rig.recording.seq import SeqReport, count_seq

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
