"""The rig's CAN protocol: `config/rig.dbc`, end-to-end protection, encode and decode.

Plant simulator and controller both speak through this module, so the frames on the
bus are defined once. Classic CAN, 11-bit ids, little-endian signals:

| id    | message                        | sender      | protection        |
| ----- | ------------------------------ | ----------- | ----------------- |
| 0x080 | SYNC                           | controller  | none (as CANopen) |
| 0x181 | TRANSDUCER_ALPHA               | transducer  | CRC + counter     |
| 0x182 | TRANSDUCER_BETA                | transducer  | CRC + counter     |
| 0x183 | VALVE_PRESSURE_1, 0x184 _2     | valve nodes | CRC + counter     |
| 0x201 | VALVE_CMD_1, 0x202 VALVE_CMD_2 | controller  | CRC + counter     |
| 0x281 | VALVE_STATUS_1, 0x282 _2       | valve nodes | CRC + counter     |
| 0x290 | HPU_STATUS                     | HPU         | CRC + counter     |

The pressure frames answer SYNC as the transducers do, with 7 bytes (no reserved byte):
two of them every cycle are the bus's biggest addition (`rig.busload`).

End-to-end protection follows AUTOSAR E2E profile 2, as cantools implements it
(`cantools.autosar.end_to_end.compute_profile2_crc` with an int data id): byte 0 is
CRC-8/AUTOSAR over the frame's other bytes followed by one data id byte; the low nibble
of byte 1 is a 4-bit alive counter. Profile 2 picks the data id from a 16-entry list by
the counter. Our list for a message is ``E2EDataIdBase + counter`` with the base a
multiple of 16 kept in the DBC (attribute ``E2EDataIdBase``: 0x10 TRANSDUCER_ALPHA,
0x20 _BETA, 0x30 VALVE_CMD_1, ... 0x70 HPU_STATUS, 0x80 and 0x90 VALVE_PRESSURE_1/2),
so that the 9 x 16 data ids are all different: a frame replayed under another
message's id (the two transducers share one layout, so do the valves') fails its CRC,
and another team's controller finds the whole protocol in the DBC.

The codec is the hot path of the plant simulator (thousands of frames per simulated
second at 50x real time), so everything that can be is derived from the DBC once at
import: the `struct` format of every message, each signal's slot, shift, scale and
allowed raw range, and a CRC table built with crccheck (cantools' own CRC, which works
bit by bit at about 10 us a frame). Tests prove the fast path equal to cantools'
`Message.encode/decode` and `apply_profile2_crc`.

`decode` never raises: anything wrong with a frame comes back as a `FrameFault` that
says what was wrong. Counter supervision is separate (`check_counter`,
`CounterMonitor`), since decoding is stateless.

The package: `messages` (the enums and messages), `dbc` (the layouts, ids and CRC
derived from the DBC), `encode`, `decode`, `counters`, `link`, and `fast`: the control
cycle's codec (`decode_fields`, a frame's fields as a plain tuple or its fault's kind;
`encode_sync`, `encode_commands`), which skips the objects a cycle does not use and is
held to `decode` and `encode` by tests. Every name is re-exported here: `rig.protocol`
is the import path.
"""

from __future__ import annotations

from rig.protocol.counters import (
    CounterMonitor,
    check_counter,
    next_counter,
)
from rig.protocol.dbc import (
    DATABASE,
    DBC_PATH,
    HPU_STATUS_ID,
    LAYOUTS,
    SYNC_ID,
    TRANSDUCER_IDS,
    VALVE_CMD_IDS,
    VALVE_PRESSURE_IDS,
    VALVE_STATUS_IDS,
    MessageLayout,
    SignalLayout,
    apply_crc,
    data_ids,
    message_name,
    profile2_crc,
)
from rig.protocol.decode import (
    decode,
)
from rig.protocol.encode import (
    encode,
)
from rig.protocol.fast import (
    FIELD_DECODERS,
    MESSAGE_TYPES,
    Fields,
    Record,
    as_record,
    decode_fields,
    decode_record_fields,
    encode_command_records,
    encode_commands,
    encode_sync,
    encode_sync_record,
)
from rig.protocol.link import (
    link_error_text,
)
from rig.protocol.messages import (
    COUNTER_MODULUS,
    SYNC_COUNTER_MODULUS,
    Axis,
    CounterCheck,
    Decoded,
    FrameFault,
    FrameFaultKind,
    HpuState,
    HpuStatus,
    Sync,
    TransducerSample,
    TransducerStatus,
    ValveCommand,
    ValveMode,
    ValvePressure,
    ValveState,
    ValveStatus,
)
from rig.protocol.raw import (
    RECORD,
    SYNC_RAW_RECORDS,
    encode_commands_raw,
    encode_sync_raw,
)

__all__ = [
    "COUNTER_MODULUS",
    "DATABASE",
    "DBC_PATH",
    "FIELD_DECODERS",
    "HPU_STATUS_ID",
    "LAYOUTS",
    "MESSAGE_TYPES",
    "RECORD",
    "SYNC_COUNTER_MODULUS",
    "SYNC_ID",
    "SYNC_RAW_RECORDS",
    "TRANSDUCER_IDS",
    "VALVE_CMD_IDS",
    "VALVE_PRESSURE_IDS",
    "VALVE_STATUS_IDS",
    "Axis",
    "CounterCheck",
    "CounterMonitor",
    "Decoded",
    "Fields",
    "FrameFault",
    "FrameFaultKind",
    "HpuState",
    "HpuStatus",
    "MessageLayout",
    "Record",
    "SignalLayout",
    "Sync",
    "TransducerSample",
    "TransducerStatus",
    "ValveCommand",
    "ValveMode",
    "ValvePressure",
    "ValveState",
    "ValveStatus",
    "apply_crc",
    "as_record",
    "check_counter",
    "data_ids",
    "decode",
    "decode_fields",
    "decode_record_fields",
    "encode",
    "encode_command_records",
    "encode_commands",
    "encode_commands_raw",
    "encode_sync",
    "encode_sync_raw",
    "encode_sync_record",
    "link_error_text",
    "message_name",
    "next_counter",
    "profile2_crc",
]
