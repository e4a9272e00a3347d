"""The recording's writer: what arrives on Zenoh, as it arrives, into an MCAP file whose
chunks reach the operating system within MAX_CHUNK_AGE_S (`RecordingWriter`)."""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from rig import telemetry
from rig.recording.schemas import (
    ALIVE_SCHEMA_NAME,
    CHUNK_SIZE,
    MAX_CHUNK_AGE_S,
    MESSAGE_ENCODING,
    METADATA_NAME,
    OTHER_SCHEMA_NAME,
    SCHEMA_ENCODING,
    SEQUENCE_MODULUS,
    STATE_SCHEMA_NAME,
    STATUS_SCHEMA_NAME,
    alive_schema,
    other_schema,
    state_schema,
    status_schema,
)
from rig.recording.seq import SeqCounter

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
        rig_id: str,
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
        cls, path: str | Path, rig_id: str, *, overwrite: bool = False,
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
