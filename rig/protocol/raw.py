"""The control cycle's frames as raw Linux `struct can_frame` records (`RECORD`, what
`rig.canframe`'s stream carries, 16 bytes each): what the bus I/O needs to read them in
one pass (`SampleRead`: the samples' layouts, `ANGLE_READ` and `PRESSURE_READ`, with the
CRC's tables) and to write its SYNC and both valve commands as one bytes object each
(`encode_sync_raw`, `encode_commands_raw`).

Derived from `rig.protocol.fast`'s decoders and encoders and held to `decode` and
`encode` as they are: tests/test_protocol_fast.py for the writers, and
tests/test_bus_io_reference.py for the read that uses `SampleRead`.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from rig.protocol.dbc import LAYOUTS
from rig.protocol.fast import (
    _CMD_1_ID,
    _CMD_2_ID,
    _INIT,
    _SYNC_RECORDS,
    _TABLE,
    _WORDS,
    _XOR_OUT,
    _command_raws,
    _crc_words,
    _frame_checks,
    _range,
    encode_command_records,
    encode_sync_record,
)
from rig.protocol.messages import TransducerStatus, ValveMode


@dataclass(frozen=True, slots=True)
class SampleRead:
    """What a reader decoding the samples that answer SYNC inline needs (the bus I/O's
    one pass over a read's records, which saves the decoder's call per frame): the
    transducers' or the valve pressures' layout (both ids of a kind share it, their data
    ids apart). The arithmetic to do with it is `FIELD_DECODERS`' own, step for step:
    length; CRC (`crc_words` of the data from `crc_start`, each word a step of
    `CRC_WORD_STEPS`, then the data id: ``CRC_TABLE[c ^ data_ids[counter]] ^
    CRC_XOR_OUT == data[0]``); status (`statuses`, None: BAD_ENUM); each raw value in
    its range; the physical value ``raw * scale + offset`` (``float(...)`` for the
    pressures). tests/test_bus_io_reference.py holds the reader to `decode`."""

    length: int
    crc_words: Callable[[Any], tuple[int, ...]]
    """The data's bytes after the CRC as big-endian words (a first odd byte alone)."""
    crc_start: int
    unpack: Callable[[Any], tuple[int, ...]]
    """The data's slots (`unpack_from`: the record's 8 data bytes may be longer)."""
    statuses: Mapping[int, TransducerStatus]
    value_min: int
    value_max: int
    scale: float
    offset: float
    data_ids: Mapping[int, tuple[int, ...]]
    """Frame id -> its data ids, by alive counter."""


def _sample_read(names: tuple[str, str], value: str) -> SampleRead:
    first = LAYOUTS[names[0]]
    for name in names:  # the reader shares one layout between the two ids
        lay = LAYOUTS[name]
        if lay.struct.format != first.struct.format or lay.signals != first.signals:
            raise ValueError(f"{name} and {names[0]} differ in layout")
    words, start = _crc_words(first)
    length, _, _, c_slot, e_shift, e_mask, by_raw = _frame_checks(first, "status", TransducerStatus)
    if (c_slot, e_shift, e_mask) != (1, 4, 0x0F):
        raise ValueError(f"{names[0]}: expected counter and status in byte 1's nibbles")
    _, lo, hi, scale, offset = _range(first, value)
    return SampleRead(
        length=length,
        crc_words=words.unpack_from,
        crc_start=start,
        unpack=first.struct.unpack_from,
        statuses=by_raw,
        value_min=lo,
        value_max=hi,
        scale=scale,
        offset=offset,
        data_ids={LAYOUTS[n].frame_id: LAYOUTS[n].data_ids for n in names},  # type: ignore[misc]
    )


ANGLE_READ = _sample_read(("TRANSDUCER_ALPHA", "TRANSDUCER_BETA"), "angle")
"""The angle samples' `SampleRead`: slots (crc, byte 1, angle, sync_counter)."""
PRESSURE_READ = _sample_read(("VALVE_PRESSURE_1", "VALVE_PRESSURE_2"), "pressure_a")
"""The chamber pressures' `SampleRead`: slots (crc, byte 1, pressure_a, pressure_b,
sync_counter); pressure_b's range and scale are pressure_a's (checked here)."""
if (
    LAYOUTS["VALVE_PRESSURE_1"].signals["pressure_b"].allowed_min != PRESSURE_READ.value_min
    or _range(LAYOUTS["VALVE_PRESSURE_1"], "pressure_b")[1:]
    != _range(LAYOUTS["VALVE_PRESSURE_1"], "pressure_a")[1:]
    or [LAYOUTS["TRANSDUCER_ALPHA"].signals[n].slot for n in ("angle", "sync_counter")] != [2, 3]
    or [LAYOUTS["VALVE_PRESSURE_1"].signals[n].slot for n in ("pressure_a", "pressure_b")] != [2, 3]
    or LAYOUTS["VALVE_PRESSURE_1"].signals["sync_counter"].slot != 4
):
    raise ValueError("rig.protocol.fast: the samples' slots moved; update SampleRead's readers")
CRC_TABLE, CRC_XOR_OUT, CRC_WORD_STEPS = _TABLE, _XOR_OUT, _WORDS
"""The CRC's byte steps, its final XOR, and its steps two bytes at a time (`_WORDS`)."""


# --- encoding as raw records: `struct can_frame`s, what a bus's `send_raw` writes

RECORD = struct.Struct("=IB3x8s")
"""One Linux `struct can_frame` (CAN_MTU, 16 bytes, native byte order): can_id with its
EFF/RTR/ERR flags, len, three bytes of padding, data[8] (`rig.canframe`'s stream)."""

_SYNC_RAW: tuple[bytes, ...] = tuple(RECORD.pack(i, len(d), d) for i, d in _SYNC_RECORDS)


def encode_sync_raw(counter: int) -> bytes:
    """`encode_sync_record(counter)` as one `RECORD`, raising what that raises."""
    if type(counter) is int and 0 <= counter <= 0xFF:
        return _SYNC_RAW[counter]
    can_id, data = encode_sync_record(counter)  # raises naming the field
    return RECORD.pack(can_id, len(data), data)


SYNC_RAW_RECORDS: tuple[bytes, ...] = _SYNC_RAW
"""Every SYNC as its `RECORD`, by counter: ``SYNC_RAW_RECORDS[c] == encode_sync_raw(c)``."""

_TWO_RECORDS = struct.Struct(RECORD.format + RECORD.format.lstrip("="))
# both commands' records with their data's slots packed in place: RECORD's native order
# is the DBC's little-endian one on a little-endian host (elsewhere: the general path)
_TWO_COMMANDS = (
    struct.Struct("<IB3xBBhBxxxIB3xBBhBxxx")
    if struct.pack("=I", 1) == struct.pack("<I", 1) and LAYOUTS["VALVE_CMD_1"].length == 8
    else None
)
_CMD_SHIFT = LAYOUTS["VALVE_CMD_1"].signals["mode"].shift
_CMD_IDS_1, _CMD_IDS_2 = LAYOUTS["VALVE_CMD_1"].data_ids, LAYOUTS["VALVE_CMD_2"].data_ids
_PAD_3 = [_TABLE[_TABLE[_TABLE[c]]] for c in range(256)]  # the CRC over 3 zero pad bytes


def encode_commands_raw(
    mode: ValveMode, spool_1: float, spool_2: float, counter: int, sync_counter: int
) -> bytes:
    """Both valve commands as two `RECORD`s in one bytes object: ``b"".join(
    RECORD.pack(i, len(d), d) for i, d in encode_command_records(...))``, raising what
    that raises. The fast path is `_command_packer`'s arithmetic for both valves in one
    function and one pack (the cycle's write)."""
    raws = (
        None
        if _TWO_COMMANDS is None
        else _command_raws(mode, spool_1, spool_2, counter, sync_counter)
    )
    if raws is not None:
        raw_1, raw_2 = raws
        table = _TABLE
        byte1 = counter | mode._value_ << _CMD_SHIFT
        c0 = table[_INIT ^ byte1]
        c = table[table[c0 ^ (raw_1 & 0xFF)] ^ (raw_1 >> 8 & 0xFF)]
        crc_1 = table[_PAD_3[table[c ^ sync_counter]] ^ _CMD_IDS_1[counter]] ^ _XOR_OUT
        c = table[table[c0 ^ (raw_2 & 0xFF)] ^ (raw_2 >> 8 & 0xFF)]
        crc_2 = table[_PAD_3[table[c ^ sync_counter]] ^ _CMD_IDS_2[counter]] ^ _XOR_OUT
        return _TWO_COMMANDS.pack(
            _CMD_1_ID, 8, crc_1, byte1, raw_1, sync_counter,
            _CMD_2_ID, 8, crc_2, byte1, raw_2, sync_counter,
        )  # fmt: skip
    records = encode_command_records(mode, spool_1, spool_2, counter, sync_counter)
    (id_1, data_1), (id_2, data_2) = records
    return _TWO_RECORDS.pack(id_1, len(data_1), data_1, id_2, len(data_2), data_2)
