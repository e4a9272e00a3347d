"""The recovery of a recording cut short: what the file holds, written again as a
complete MCAP file with its summary (`recover_recording`)."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.recording.reader import RecordingError, _is_state_channel, _open_mcap, _RecordWalk
from rig.recording.schemas import CHUNK_SIZE, RECOVERY_METADATA_NAME
from rig.recording.seq import SeqCounter, SeqReport
from rig.recording.writer import _library, _state_seq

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
