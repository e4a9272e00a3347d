"""The control cycle's codec: `decode` and `encode` for the frames a cycle reads and
writes, without the objects the cycle does not use.

`decode_fields(frame)` is `decode(frame)` as plain values: a message's fields in the
order of its dataclass, so that ``MESSAGE_TYPES[frame.arbitration_id](*fields) ==
decode(frame)``, or, for a frame `decode` refuses, the `FrameFaultKind` of the
`FrameFault` it gives. The kind is all the bus I/O counts; the words saying what was
wrong are `decode`'s alone (call it when a fault is to be shown). The caller builds the
typed message only for what it keeps (a valid sample, not one rejected for its counter
or status), which on the controller's read is most of the cost saved: a frozen
dataclass costs about 1 us, its tuple 0.1 us.

`encode_sync` and `encode_commands` are `encode(Sync(...))` and both valves'
`encode(ValveCommand(...))`, bit for bit (same ids, flags, dlc and bytes); anything off
their fast path (a value out of range, a NaN, a counter that is not an int in range)
goes to `encode`, which raises the ValueError it always did.

`decode` and `encode` stay the definition: this module is held to them, over every
message kind, valid and corrupted, by tests/test_protocol_fast.py. It is derived from
the same DBC layouts and CRC table (`rig.protocol.dbc`) and repeats their arithmetic
operation for operation, so that the floats are the same bits.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from enum import Enum
from typing import Any, TypeAlias

import can

from rig.protocol.dbc import (
    _CRC_INIT,
    _CRC_TABLE,
    _CRC_XOR_OUT,
    HPU_STATUS_ID,
    LAYOUTS,
    SYNC_ID,
    TRANSDUCER_IDS,
    VALVE_CMD_IDS,
    VALVE_PRESSURE_IDS,
    VALVE_STATUS_IDS,
    MessageLayout,
)
from rig.protocol.decode import decode
from rig.protocol.encode import encode
from rig.protocol.messages import (
    Axis,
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

Fields: TypeAlias = tuple[Any, ...]
"""A message's fields, in its dataclass's order."""
FieldDecoder: TypeAlias = Callable[[Any, int], "Fields | FrameFaultKind"]

_WRONG_LENGTH = FrameFaultKind.WRONG_LENGTH
_BAD_CRC = FrameFaultKind.BAD_CRC
_BAD_ENUM = FrameFaultKind.BAD_ENUM
_OUT_OF_RANGE = FrameFaultKind.OUT_OF_RANGE

# --- decoding


def _by_raw(enum: type[Enum]) -> dict[int, Any]:
    # decode's own table is checked against the DBC's VAL_ tables at import; this one
    # is the same enum's, and the tests hold the two decoders equal on every raw value
    return {e.value: e for e in enum}  # type: ignore[attr-defined]


def _range(layout: MessageLayout, signal: str) -> tuple[int, int, int, float, float]:
    sig = layout.signals[signal]
    return sig.slot, sig.allowed_min, sig.allowed_max, sig.scale, sig.offset


def _frame_checks(layout: MessageLayout, nibble: str, enum: type[Enum]) -> tuple[Any, ...]:
    """What every protected decoder needs: length, unpack, data ids, byte 1's layout."""
    ids = layout.data_ids
    assert ids is not None
    counter_slot = layout.signals["counter"].slot
    sig = layout.signals[nibble]
    if sig.slot != counter_slot:
        raise ValueError(f"{layout.name}.{nibble} must share byte 1 with the counter")
    return (
        layout.length,
        layout.struct.unpack,
        ids,
        counter_slot,
        sig.shift,
        sig.mask,
        _by_raw(enum),
    )


# One function per message kind, each written out: a shared helper would cost a call per
# frame, about what the whole check costs. Each does what decode's decoder does, in its
# order (length, CRC, enum, ranges in the DBC's order), with a kind for each fault.

_TABLE, _INIT, _XOR_OUT = _CRC_TABLE, _CRC_INIT, _CRC_XOR_OUT

# The CRC two bytes at a step: from state c, the bytes of the big-endian word w lead to
# _WORDS[c << 8 ^ w] (= _TABLE[_TABLE[c ^ (w >> 8)] ^ (w & 0xFF)], the byte steps'
# table, tabulated once). An odd count of bytes starts with its first byte alone as a
# word with a zero high byte, from the state whose step on a zero byte is the CRC's
# initial one (the table is a permutation of 0..255: checked here).
_WORDS = [_TABLE[_TABLE[x >> 8] ^ (x & 0xFF)] for x in range(65536)]
if sorted(_TABLE) != list(range(256)):
    raise ValueError("rig.protocol.fast: the CRC table is no permutation")
_BEFORE_INIT = _TABLE.index(_INIT)


def _crc_words(layout: MessageLayout) -> tuple[struct.Struct, int]:
    """A protected message's bytes after the CRC as words (`_WORDS`' steps), and the
    state to start them from."""
    count = layout.length - 1
    odd = count % 2
    return struct.Struct(">x" + "B" * odd + "H" * (count // 2)), _BEFORE_INIT if odd else _INIT


def _sync_decoder() -> FieldDecoder:
    unpack = LAYOUTS["SYNC"].struct.unpack
    slot = LAYOUTS["SYNC"].signals["counter"].slot

    def sync_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != 1 or len(data) != 1:
            return _WRONG_LENGTH
        return (unpack(data)[slot],)

    return sync_fields


def _transducer_decoder(axis: Axis) -> FieldDecoder:
    lay = LAYOUTS[f"TRANSDUCER_{axis.name}"]
    length, unpack, ids, c_slot, e_shift, e_mask, by_raw = _frame_checks(
        lay, "status", TransducerStatus
    )
    a_slot, a_lo, a_hi, a_scale, a_off = _range(lay, "angle")
    sync_slot = lay.signals["sync_counter"].slot
    table, xor_out, crc_words = _TABLE, _XOR_OUT, _WORDS
    words_struct, start = _crc_words(lay)
    words = words_struct.unpack

    def transducer_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != length or len(data) != length:
            return _WRONG_LENGTH
        c = start
        for w in words(data):
            c = crc_words[c << 8 ^ w]
        slots = unpack(data)
        byte1 = slots[c_slot]
        counter = byte1 & 0x0F
        if table[c ^ ids[counter]] ^ xor_out != data[0]:
            return _BAD_CRC
        status = by_raw.get(byte1 >> e_shift & e_mask)
        if status is None:
            return _BAD_ENUM
        raw = slots[a_slot]
        if not a_lo <= raw <= a_hi:
            return _OUT_OF_RANGE
        return (axis, raw * a_scale + a_off, status, counter, slots[sync_slot])

    return transducer_fields


def _valve_pressure_decoder(valve: int) -> FieldDecoder:
    lay = LAYOUTS[f"VALVE_PRESSURE_{valve}"]
    length, unpack, ids, c_slot, e_shift, e_mask, by_raw = _frame_checks(
        lay, "status", TransducerStatus
    )
    a_slot, a_lo, a_hi, a_scale, a_off = _range(lay, "pressure_a")
    b_slot, b_lo, b_hi, b_scale, b_off = _range(lay, "pressure_b")
    sync_slot = lay.signals["sync_counter"].slot
    table, xor_out, crc_words = _TABLE, _XOR_OUT, _WORDS
    words_struct, start = _crc_words(lay)
    words = words_struct.unpack

    def valve_pressure_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != length or len(data) != length:
            return _WRONG_LENGTH
        c = start
        for w in words(data):
            c = crc_words[c << 8 ^ w]
        slots = unpack(data)
        byte1 = slots[c_slot]
        counter = byte1 & 0x0F
        if table[c ^ ids[counter]] ^ xor_out != data[0]:
            return _BAD_CRC
        status = by_raw.get(byte1 >> e_shift & e_mask)
        if status is None:
            return _BAD_ENUM
        a, b = slots[a_slot], slots[b_slot]
        if not a_lo <= a <= a_hi or not b_lo <= b <= b_hi:
            return _OUT_OF_RANGE
        return (
            valve,
            status,
            float(a * a_scale + a_off),
            float(b * b_scale + b_off),
            counter,
            slots[sync_slot],
        )

    return valve_pressure_fields


def _valve_command_decoder(valve: int) -> FieldDecoder:
    lay = LAYOUTS[f"VALVE_CMD_{valve}"]
    length, unpack, ids, c_slot, e_shift, e_mask, by_raw = _frame_checks(lay, "mode", ValveMode)
    s_slot, s_lo, s_hi, s_scale, s_off = _range(lay, "spool")
    sync_slot = lay.signals["sync_counter"].slot
    table, xor_out, crc_words = _TABLE, _XOR_OUT, _WORDS
    words_struct, start = _crc_words(lay)
    words = words_struct.unpack

    def valve_command_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != length or len(data) != length:
            return _WRONG_LENGTH
        c = start
        for w in words(data):
            c = crc_words[c << 8 ^ w]
        slots = unpack(data)
        byte1 = slots[c_slot]
        counter = byte1 & 0x0F
        if table[c ^ ids[counter]] ^ xor_out != data[0]:
            return _BAD_CRC
        mode = by_raw.get(byte1 >> e_shift & e_mask)
        if mode is None:
            return _BAD_ENUM
        raw = slots[s_slot]
        if not s_lo <= raw <= s_hi:
            return _OUT_OF_RANGE
        return (valve, mode, raw * s_scale + s_off, counter, slots[sync_slot])

    return valve_command_fields


def _valve_status_decoder(valve: int) -> FieldDecoder:
    lay = LAYOUTS[f"VALVE_STATUS_{valve}"]
    length, unpack, ids, c_slot, e_shift, e_mask, by_raw = _frame_checks(lay, "state", ValveState)
    x_slot, x_lo, x_hi, x_scale, x_off = _range(lay, "spool_position")
    a_slot, a_lo, a_hi, a_scale, a_off = _range(lay, "pressure_a")
    b_slot, b_lo, b_hi, b_scale, b_off = _range(lay, "pressure_b")
    table, xor_out, crc_words = _TABLE, _XOR_OUT, _WORDS
    words_struct, start = _crc_words(lay)
    words = words_struct.unpack

    def valve_status_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != length or len(data) != length:
            return _WRONG_LENGTH
        c = start
        for w in words(data):
            c = crc_words[c << 8 ^ w]
        slots = unpack(data)
        byte1 = slots[c_slot]
        counter = byte1 & 0x0F
        if table[c ^ ids[counter]] ^ xor_out != data[0]:
            return _BAD_CRC
        state = by_raw.get(byte1 >> e_shift & e_mask)
        if state is None:
            return _BAD_ENUM
        x, a, b = slots[x_slot], slots[a_slot], slots[b_slot]
        if not x_lo <= x <= x_hi or not a_lo <= a <= a_hi or not b_lo <= b <= b_hi:
            return _OUT_OF_RANGE
        return (
            valve,
            state,
            x * x_scale + x_off,
            float(a * a_scale + a_off),
            float(b * b_scale + b_off),
            counter,
        )

    return valve_status_fields


def _hpu_decoder() -> FieldDecoder:
    lay = LAYOUTS["HPU_STATUS"]
    length, unpack, ids, c_slot, e_shift, e_mask, by_raw = _frame_checks(lay, "state", HpuState)
    s_slot, s_lo, s_hi, s_scale, s_off = _range(lay, "supply_pressure")
    r_slot, r_lo, r_hi, r_scale, r_off = _range(lay, "return_pressure")
    t_slot, t_lo, t_hi, t_scale, t_off = _range(lay, "oil_temperature")
    table, xor_out, crc_words = _TABLE, _XOR_OUT, _WORDS
    words_struct, start = _crc_words(lay)
    words = words_struct.unpack

    def hpu_fields(data: Any, dlc: int) -> Fields | FrameFaultKind:
        if dlc != length or len(data) != length:
            return _WRONG_LENGTH
        c = start
        for w in words(data):
            c = crc_words[c << 8 ^ w]
        slots = unpack(data)
        byte1 = slots[c_slot]
        counter = byte1 & 0x0F
        if table[c ^ ids[counter]] ^ xor_out != data[0]:
            return _BAD_CRC
        state = by_raw.get(byte1 >> e_shift & e_mask)
        if state is None:
            return _BAD_ENUM
        s, r, t = slots[s_slot], slots[r_slot], slots[t_slot]
        if not s_lo <= s <= s_hi or not r_lo <= r <= r_hi or not t_lo <= t <= t_hi:
            return _OUT_OF_RANGE
        return (
            state,
            float(s * s_scale + s_off),
            float(r * r_scale + r_off),
            float(t * t_scale + t_off),
            counter,
        )

    return hpu_fields


FIELD_DECODERS: Mapping[int, FieldDecoder] = {
    SYNC_ID: _sync_decoder(),
    **{TRANSDUCER_IDS[a]: _transducer_decoder(a) for a in Axis},
    **{VALVE_PRESSURE_IDS[v]: _valve_pressure_decoder(v) for v in (1, 2)},
    **{VALVE_CMD_IDS[v]: _valve_command_decoder(v) for v in (1, 2)},
    **{VALVE_STATUS_IDS[v]: _valve_status_decoder(v) for v in (1, 2)},
    HPU_STATUS_ID: _hpu_decoder(),
}
"""Frame id -> its data's decoder (data, dlc) -> fields or a fault kind."""


MESSAGE_TYPES: Mapping[int, type] = {
    SYNC_ID: Sync,
    **{TRANSDUCER_IDS[a]: TransducerSample for a in Axis},
    **{VALVE_PRESSURE_IDS[v]: ValvePressure for v in (1, 2)},
    **{VALVE_CMD_IDS[v]: ValveCommand for v in (1, 2)},
    **{VALVE_STATUS_IDS[v]: ValveStatus for v in (1, 2)},
    HPU_STATUS_ID: HpuStatus,
}
"""Frame id -> the dataclass its fields build."""


if set(FIELD_DECODERS) != set(LAYOUTS[n].frame_id for n in LAYOUTS):
    raise ValueError("rig.dbc defines messages rig.protocol.fast does not decode")

_DECODERS = FIELD_DECODERS
_UNKNOWN_ID = FrameFaultKind.UNKNOWN_ID
_ERROR_FRAME = FrameFaultKind.ERROR_FRAME
_REMOTE_FRAME = FrameFaultKind.REMOTE_FRAME
_FD_FRAME = FrameFaultKind.FD_FRAME

# SocketCAN's can_id, as `struct can_frame` carries it (linux/can.h): the id and its flags
CAN_EFF_FLAG = 0x80000000  # an extended (29-bit) id
CAN_RTR_FLAG = 0x40000000  # a remote frame
CAN_ERR_FLAG = 0x20000000  # an error frame
_ID_FLAGS = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG


def decode_record_fields(can_id: int, data: bytes) -> Fields | FrameFaultKind:
    """`decode_fields` of a classic frame given as SocketCAN's can_id (the id with its
    flags) and its data (the frame's length is the data's): no `can.Message` built.

    Never raises; the checks come in decode's order (error frame, extended id, unknown
    id, remote frame), then the data's decoder (length, CRC, counters' ranges ...).
    """
    try:
        if can_id & _ID_FLAGS:
            if can_id & CAN_ERR_FLAG:
                return _ERROR_FRAME
            if can_id & CAN_EFF_FLAG:
                return _UNKNOWN_ID
            return _REMOTE_FRAME if (can_id & ~CAN_RTR_FLAG) in _DECODERS else _UNKNOWN_ID
        decoder = _DECODERS.get(can_id)
        if decoder is None:
            return _UNKNOWN_ID
        return decoder(data, len(data))
    except Exception:
        return decode_fields(
            can.Message(arbitration_id=can_id & 0x7FF, data=data, is_extended_id=False)
        )


def decode_fields(frame: can.Message) -> Fields | FrameFaultKind:
    """`decode(frame)` as the message's fields (a tuple), or the kind of its fault.

    Never raises. The frame-level checks come in decode's order; an object python-can
    would not produce (an id that is not an int, data a decoder cannot read) is given to
    `decode` itself, so that what it makes of it is the answer here too.
    """
    try:
        arbitration_id = frame.arbitration_id
        if type(arbitration_id) is not int:
            return decode(frame).kind  # type: ignore[union-attr]
        if frame.is_error_frame:
            return _ERROR_FRAME
        if frame.is_extended_id:
            return _UNKNOWN_ID
        decoder = _DECODERS.get(arbitration_id)
        if decoder is None:
            return _UNKNOWN_ID
        if frame.is_remote_frame:
            return _REMOTE_FRAME
        if frame.is_fd:
            return _FD_FRAME
        return decoder(frame.data, frame.dlc)
    except Exception:
        result = decode(frame)
        return getattr(result, "kind", FrameFaultKind.MALFORMED)


# --- encoding


def encode_sync(counter: int) -> can.Message:
    """`encode(Sync(counter))`."""
    if type(counter) is not int or not 0 <= counter <= 0xFF:
        return encode(Sync(counter))  # raises naming the field
    return can.Message(
        arbitration_id=SYNC_ID, is_extended_id=False, dlc=1, data=bytearray((counter,))
    )


def _command_packer(valve: int) -> Callable[[int, int, int, int], bytes]:
    """(counter, mode raw, spool raw, sync) -> the valve's command data, CRC in place."""
    lay = LAYOUTS[f"VALVE_CMD_{valve}"]
    pack = lay.struct.pack
    ids = lay.data_ids
    assert ids is not None
    sig = lay.signals
    # the packer below packs the slots in this order: a DBC that moved them is refused
    # at import (the tests compare the bytes with encode's for the rest)
    if [sig[n].slot for n in ("crc", "counter", "mode", "spool", "sync_counter")] != [
        0,
        1,
        1,
        2,
        3,
    ]:
        raise ValueError(f"{lay.name}: expected slots crc, counter|mode, spool, sync_counter")
    if lay.struct.format != "<BBhBxxx":
        raise ValueError(f"{lay.name}: expected the struct <BBhBxxx, got {lay.struct.format}")
    shift = sig["mode"].shift
    table, init, xor_out = _TABLE, _INIT, _XOR_OUT
    # the CRC's state after the three pad bytes (zeros), from the state before them:
    # the same table steps, taken once here
    pad = [table[table[table[c]]] for c in range(256)]

    def command_data(counter: int, mode_raw: int, spool_raw: int, sync: int) -> bytes:
        byte1 = counter | mode_raw << shift
        c = table[init ^ byte1]
        c = table[c ^ (spool_raw & 0xFF)]
        c = table[c ^ (spool_raw >> 8 & 0xFF)]
        c = pad[table[c ^ sync]]
        return pack(table[c ^ ids[counter]] ^ xor_out, byte1, spool_raw, sync)

    return command_data


_COMMAND_1, _COMMAND_2 = _command_packer(1), _command_packer(2)
_SPOOL = LAYOUTS["VALVE_CMD_1"].signals["spool"]
if LAYOUTS["VALVE_CMD_2"].signals["spool"] != _SPOOL:
    raise ValueError("VALVE_CMD_1 and VALVE_CMD_2 differ in layout")
_SPOOL_SCALE, _SPOOL_OFFSET = _SPOOL.scale, _SPOOL.offset
_SPOOL_LO, _SPOOL_HI = _SPOOL.allowed_min, _SPOOL.allowed_max


_CMD_1_ID, _CMD_2_ID = LAYOUTS["VALVE_CMD_1"].frame_id, LAYOUTS["VALVE_CMD_2"].frame_id
_CMD_LENGTH = LAYOUTS["VALVE_CMD_1"].length


def _command_raws(
    mode: ValveMode, spool_1: float, spool_2: float, counter: int, sync_counter: int
) -> tuple[int, int] | None:
    """Both commands' raw spool values when the fast path may encode them, or None for
    what `encode` must judge (the one guard of `_command_data` and raw.py's writer)."""
    if (
        type(mode) is ValveMode
        and type(counter) is int
        and 0 <= counter <= 15
        and type(sync_counter) is int
        and 0 <= sync_counter <= 0xFF
        and type(spool_1) is float  # anything else (an int, a numpy float) to encode
        and type(spool_2) is float
        and abs(spool_1) < 2.0  # False for a NaN: encode names it; inf cannot round
        and abs(spool_2) < 2.0
    ):
        # encode's rounding, as its scaler does it: round((value - offset) / scale)
        raw_1 = round((spool_1 - _SPOOL_OFFSET) / _SPOOL_SCALE)
        raw_2 = round((spool_2 - _SPOOL_OFFSET) / _SPOOL_SCALE)
        if _SPOOL_LO <= raw_1 <= _SPOOL_HI and _SPOOL_LO <= raw_2 <= _SPOOL_HI:
            return raw_1, raw_2
    return None


def _command_data(
    mode: ValveMode, spool_1: float, spool_2: float, counter: int, sync_counter: int
) -> tuple[bytes, bytes] | None:
    """Both commands' data on the fast path, or None for what `encode` must judge."""
    raws = _command_raws(mode, spool_1, spool_2, counter, sync_counter)
    if raws is None:
        return None
    m = mode._value_  # (`value` is a property: a Python-level call)
    return _COMMAND_1(counter, m, raws[0], sync_counter), _COMMAND_2(
        counter, m, raws[1], sync_counter
    )


def encode_commands(
    mode: ValveMode, spool_1: float, spool_2: float, counter: int, sync_counter: int
) -> list[can.Message]:
    """Both valves' commands: `[encode(ValveCommand(v, mode, spool_v, counter,
    sync_counter)) for v in (1, 2)]`, raising what that raises."""
    data = _command_data(mode, spool_1, spool_2, counter, sync_counter)
    if data is not None:
        return [
            can.Message(arbitration_id=_CMD_1_ID, is_extended_id=False, dlc=_CMD_LENGTH,
                        data=bytearray(data[0])),
            can.Message(arbitration_id=_CMD_2_ID, is_extended_id=False, dlc=_CMD_LENGTH,
                        data=bytearray(data[1])),
        ]  # fmt: skip
    return [
        encode(ValveCommand(1, mode, spool_1, counter, sync_counter)),
        encode(ValveCommand(2, mode, spool_2, counter, sync_counter)),
    ]


# --- encoding as records: (SocketCAN's can_id, data), what a bus's `send_records` takes


Record: TypeAlias = tuple[int, bytes]
"""A classic frame as SocketCAN's can_id (the id with its EFF/RTR/ERR flags) and its
data (the frame's length is the data's): what `decode_record_fields` reads."""


def as_record(frame: can.Message) -> Record:
    """A classic frame python-can made, as a `Record`."""
    can_id = frame.arbitration_id
    if frame.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if frame.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if frame.is_error_frame:
        can_id |= CAN_ERR_FLAG
    return can_id, bytes(frame.data)


# every SYNC there is (256 counters): a table, made once
_SYNC_RECORDS: tuple[Record, ...] = tuple(as_record(encode(Sync(c))) for c in range(256))


def encode_sync_record(counter: int) -> Record:
    """`as_record(encode_sync(counter))`, raising what that raises."""
    if type(counter) is int and 0 <= counter <= 0xFF:
        return _SYNC_RECORDS[counter]
    return as_record(encode(Sync(counter)))  # raises naming the field


def encode_command_records(
    mode: ValveMode, spool_1: float, spool_2: float, counter: int, sync_counter: int
) -> list[Record]:
    """`[as_record(f) for f in encode_commands(...)]`, raising what that raises; no
    `can.Message` built."""
    data = _command_data(mode, spool_1, spool_2, counter, sync_counter)
    if data is not None:
        return [(_CMD_1_ID, data[0]), (_CMD_2_ID, data[1])]
    return [as_record(f) for f in encode_commands(mode, spool_1, spool_2, counter, sync_counter)]
