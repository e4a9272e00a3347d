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

The package: `schemas` (the format's names and the channels' JSON Schemas), `seq` (the
state's sequence numbers), `writer` (`RecordingWriter`), `reader` (`read_recording`),
`recovery` (`recover_recording`). Every public name is re-exported here: `rig.recording`
is the import path.
"""

from __future__ import annotations

from rig.recording.reader import (
    AliveEvent,
    ChannelInfo,
    Message,
    Recording,
    RecordingError,
    StateSamples,
    read_recording,
)
from rig.recording.recovery import (
    Recovery,
    recover_recording,
)
from rig.recording.schemas import (
    ALIVE_SCHEMA_NAME,
    CHUNK_SIZE,
    MAX_CHUNK_AGE_S,
    MESSAGE_ENCODING,
    METADATA_NAME,
    MODES,
    OTHER_SCHEMA_NAME,
    PAIR_FIELDS,
    RECOVERY_METADATA_NAME,
    SCHEMA_DIALECT,
    SCHEMA_ENCODING,
    SEQUENCE_MODULUS,
    STATE_SCHEMA_NAME,
    STATUS_SCHEMA_NAME,
    alive_schema,
    other_schema,
    state_schema,
    status_schema,
)
from rig.recording.seq import (
    SeqCounter,
    SeqReport,
    SeqRun,
    count_seq,
)
from rig.recording.writer import (
    RecordingWriter,
)

__all__ = [
    "ALIVE_SCHEMA_NAME",
    "CHUNK_SIZE",
    "MAX_CHUNK_AGE_S",
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "MODES",
    "OTHER_SCHEMA_NAME",
    "PAIR_FIELDS",
    "RECOVERY_METADATA_NAME",
    "SCHEMA_DIALECT",
    "SCHEMA_ENCODING",
    "SEQUENCE_MODULUS",
    "STATE_SCHEMA_NAME",
    "STATUS_SCHEMA_NAME",
    "AliveEvent",
    "ChannelInfo",
    "Message",
    "Recording",
    "RecordingError",
    "RecordingWriter",
    "Recovery",
    "SeqCounter",
    "SeqReport",
    "SeqRun",
    "StateSamples",
    "alive_schema",
    "count_seq",
    "other_schema",
    "read_recording",
    "recover_recording",
    "state_schema",
    "status_schema",
]
