"""The frames the plant's nodes send, straight from their values: the angle samples, the
chamber pressures, the valve nodes' and the power unit's status.

`ENCODERS[message](counter, fields) -> bytes` is ``bytes(protocol.encode(Message(...),
check_range=False).data)``, bit for bit, with no dataclass and no `can.Message` made:
the same rounding (``round((value - offset) / scale)``, as encode's scaler does it),
the same slots, the CRC with `rig.protocol.raw`'s tables (two bytes a step,
`CRC_WORD_STEPS`). `RECORDS[message](counter, fields) -> bytes` is the same frame as
its whole `struct can_frame` record (``RECORD.pack(frame_id, len(data), data)``), in one
pack where the host's byte order allows (what the simulator sends when no fault is to
touch the bytes). Anything off the fast path (a raw value the field cannot carry, a
NaN, a value that is not a number) goes to `protocol.encode` itself, which raises the
ValueError it always raised. `fields` are the message's fields in the order of its
dataclass, less the alive counter (the node's stream sets it as the frame leaves:
`Simulator`'s outbox holds the fields until then).

Derived from the DBC layouts at import (a layout that moved its slots is refused here,
not mis-encoded); tests/test_simulator_fast.py holds every encoder to `protocol.encode`
over random values, in range and out of it.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from functools import partial
from typing import Any, TypeAlias

from plant_sim.scenario import PlantMessage
from rig import protocol
from rig.protocol import (
    LAYOUTS,
    RECORD,
    HpuStatus,
    MessageLayout,
    TransducerSample,
    ValvePressure,
    ValveStatus,
)
from rig.protocol.raw import ANGLE_READ, CRC_TABLE, CRC_WORD_STEPS, CRC_XOR_OUT, PRESSURE_READ

FieldsEncoder: TypeAlias = Callable[[int, tuple[Any, ...]], bytes]
"""(alive counter, the message's other fields) -> the frame's data (or its record)."""

# the CRC's word steps over the bytes after the CRC: an 8-byte frame has 7 (a first odd
# byte alone, then 3 words: the angle samples' reader), a 7-byte one 6 (3 words: the
# pressures'); each reader's start state is the one its count of bytes needs
_WORDS_BY_LENGTH = {
    8: (ANGLE_READ.crc_words, ANGLE_READ.crc_start, 4),
    7: (PRESSURE_READ.crc_words, PRESSURE_READ.crc_start, 3),
}
# RECORD is native order; a record packed in one go with the DBC's little-endian slots
# is the same bytes only where native is little-endian (elsewhere: data, then RECORD)
_LITTLE_ENDIAN = struct.pack("=I", 1) == struct.pack("<I", 1) and RECORD.format in ("=IB3x8s",)
_PACK_RECORD = RECORD.pack


def _checked(layout: MessageLayout, slots: Mapping[str, int], nibble: str) -> None:
    """Refuse a DBC whose layout is not the one the encoders below pack."""
    sig = layout.signals
    got = {name: sig[name].slot for name in slots}
    if got != dict(slots) or sig["counter"].slot != 1 or sig[nibble].slot != 1:
        raise ValueError(f"plant_sim.frames: {layout.name}'s slots moved: {got}")
    fields = len(layout.struct.unpack(bytes(layout.length)))
    if layout.length not in _WORDS_BY_LENGTH or fields != 2 + len(slots):
        raise ValueError(f"plant_sim.frames: {layout.name}: unexpected length or struct")


def _record_pack(layout: MessageLayout) -> Callable[..., bytes] | None:
    """(frame id, length, crc, slot values...) -> the whole record, or None (the host's
    byte order is not the DBC's)."""
    if not _LITTLE_ENDIAN or not layout.struct.format.startswith("<"):
        return None
    packer = struct.Struct("<IB3x" + layout.struct.format[1:] + "x" * (8 - layout.length))
    if packer.size != RECORD.size:
        raise ValueError(f"plant_sim.frames: {layout.name}: a record of {packer.size} bytes")
    return packer.pack


def _scale(layout: MessageLayout, name: str) -> tuple[float, float, int, int]:
    s = layout.signals[name]
    return s.scale, s.offset, s.raw_min, s.raw_max


def _crc(layout: MessageLayout) -> Callable[[bytes, int], int]:
    """(the data packed with 0 in the CRC's byte, counter) -> the CRC byte."""
    words, start, count = _WORDS_BY_LENGTH[layout.length]
    steps, table, xor_out = CRC_WORD_STEPS, CRC_TABLE, CRC_XOR_OUT
    ids = layout.data_ids
    assert ids is not None
    if count == 4:

        def crc(body: bytes, counter: int) -> int:
            w0, w1, w2, w3 = words(body)
            c = steps[steps[steps[steps[start << 8 ^ w0] << 8 ^ w1] << 8 ^ w2] << 8 ^ w3]
            return table[c ^ ids[counter]] ^ xor_out

    else:

        def crc(body: bytes, counter: int) -> int:
            w0, w1, w2 = words(body)
            c = steps[steps[steps[start << 8 ^ w0] << 8 ^ w1] << 8 ^ w2]
            return table[c ^ ids[counter]] ^ xor_out

    return crc


def _as_record(layout: MessageLayout, data: FieldsEncoder) -> FieldsEncoder:
    """The record encoder of a data encoder: its data packed as a RECORD."""
    frame_id = layout.frame_id

    def record(counter: int, fields: tuple[Any, ...]) -> bytes:
        out = data(counter, fields)
        return _PACK_RECORD(frame_id, len(out), out)

    return record


def _transducer(message: PlantMessage) -> tuple[FieldsEncoder, FieldsEncoder]:
    lay = LAYOUTS[message.value]
    _checked(lay, {"angle": 2, "sync_counter": 3}, "status")
    pack, crc, whole = lay.struct.pack, _crc(lay), _record_pack(lay)
    frame_id, length = lay.frame_id, lay.length
    shift = lay.signals["status"].shift
    scale, offset, lo, hi = _scale(lay, "angle")

    def transducer_data(counter: int, fields: tuple[Any, ...]) -> bytes:
        axis, angle, status, sync = fields
        try:
            raw = round((angle - offset) / scale)
        except (TypeError, ValueError, OverflowError):
            raw = None
        if raw is None or not lo <= raw <= hi or type(sync) is not int or not 0 <= sync <= 255:
            message = TransducerSample(axis, angle, status, counter, sync)
            return bytes(protocol.encode(message, check_range=False).data)  # or raises
        byte1 = counter | status._value_ << shift
        body = pack(0, byte1, raw, sync)
        return bytes((crc(body, counter),)) + body[1:]

    if whole is None:
        return transducer_data, _as_record(lay, transducer_data)

    def transducer_record(counter: int, fields: tuple[Any, ...]) -> bytes:
        _, angle, status, sync = fields
        try:
            raw = round((angle - offset) / scale)
        except (TypeError, ValueError, OverflowError):
            raw = None
        if raw is None or not lo <= raw <= hi or type(sync) is not int or not 0 <= sync <= 255:
            data = transducer_data(counter, fields)
            return _PACK_RECORD(frame_id, len(data), data)
        byte1 = counter | status._value_ << shift
        return whole(frame_id, length, crc(pack(0, byte1, raw, sync), counter), byte1, raw, sync)

    return transducer_data, transducer_record


def _pressure(message: PlantMessage) -> tuple[FieldsEncoder, FieldsEncoder]:
    lay = LAYOUTS[message.value]
    _checked(lay, {"pressure_a": 2, "pressure_b": 3, "sync_counter": 4}, "status")
    pack, crc, whole = lay.struct.pack, _crc(lay), _record_pack(lay)
    frame_id, length = lay.frame_id, lay.length
    shift = lay.signals["status"].shift
    a_scale, a_offset, a_lo, a_hi = _scale(lay, "pressure_a")
    b_scale, b_offset, b_lo, b_hi = _scale(lay, "pressure_b")

    def pressure_raws(a: Any, b: Any, sync: Any) -> tuple[int, int] | None:
        try:
            raw_a = round((a - a_offset) / a_scale)
            raw_b = round((b - b_offset) / b_scale)
        except (TypeError, ValueError, OverflowError):
            return None
        if (
            a_lo <= raw_a <= a_hi
            and b_lo <= raw_b <= b_hi
            and type(sync) is int
            and 0 <= sync <= 255
        ):
            return raw_a, raw_b
        return None

    def pressure_data(counter: int, fields: tuple[Any, ...]) -> bytes:
        valve, status, a, b, sync = fields
        raws = pressure_raws(a, b, sync)
        if raws is None:
            message = ValvePressure(valve, status, a, b, counter, sync)
            return bytes(protocol.encode(message, check_range=False).data)
        byte1 = counter | status._value_ << shift
        body = pack(0, byte1, raws[0], raws[1], sync)
        return bytes((crc(body, counter),)) + body[1:]

    if whole is None:
        return pressure_data, _as_record(lay, pressure_data)

    def pressure_record(counter: int, fields: tuple[Any, ...]) -> bytes:
        _, status, a, b, sync = fields
        raws = pressure_raws(a, b, sync)
        if raws is None:
            data = pressure_data(counter, fields)
            return _PACK_RECORD(frame_id, len(data), data)
        raw_a, raw_b = raws
        byte1 = counter | status._value_ << shift
        check = crc(pack(0, byte1, raw_a, raw_b, sync), counter)
        return whole(frame_id, length, check, byte1, raw_a, raw_b, sync)

    return pressure_data, pressure_record


def _status(
    message: PlantMessage,
    signals: tuple[str, str, str],
    build: Callable[..., protocol.Decoded],
    state_at: int,
) -> tuple[FieldsEncoder, FieldsEncoder]:
    """A periodic status frame's encoders (the valve nodes' and the power unit's): a state
    nibble beside the counter and three scaled values in slots 2-4. `fields` holds the
    state at `state_at` and the three values right after it; `build(*fields, counter)`
    is the message, for the reference encoder when a value does not fit."""
    lay = LAYOUTS[message.value]
    _checked(lay, {name: slot for slot, name in enumerate(signals, start=2)}, "state")
    pack, crc = lay.struct.pack, _crc(lay)
    shift = lay.signals["state"].shift
    (
        (x_scale, x_offset, x_lo, x_hi),
        (y_scale, y_offset, y_lo, y_hi),
        (z_scale, z_offset, z_lo, z_hi),
    ) = (_scale(lay, name) for name in signals)

    def status_data(counter: int, fields: tuple[Any, ...]) -> bytes:
        state = fields[state_at]
        x, y, z = fields[state_at + 1 : state_at + 4]
        try:
            raw_x = round((x - x_offset) / x_scale)
            raw_y = round((y - y_offset) / y_scale)
            raw_z = round((z - z_offset) / z_scale)
            fits = x_lo <= raw_x <= x_hi and y_lo <= raw_y <= y_hi and z_lo <= raw_z <= z_hi
        except (TypeError, ValueError, OverflowError):
            fits = False
        if not fits:
            return bytes(protocol.encode(build(*fields, counter), check_range=False).data)
        byte1 = counter | state._value_ << shift
        body = pack(0, byte1, raw_x, raw_y, raw_z)
        return bytes((crc(body, counter),)) + body[1:]

    return status_data, _as_record(lay, status_data)


VALVE_STATUS_SIGNALS = ("spool_position", "pressure_a", "pressure_b")
"""The valve nodes' status frames' three scaled signals, in their slots' order."""
HPU_STATUS_SIGNALS = ("supply_pressure", "return_pressure", "oil_temperature")
"""The power unit's status frame's three scaled signals, in their slots' order."""
_valve_status = partial(_status, signals=VALVE_STATUS_SIGNALS, build=ValveStatus, state_at=1)
_hpu_status = partial(_status, signals=HPU_STATUS_SIGNALS, build=HpuStatus, state_at=0)

_BOTH = {
    PlantMessage.TRANSDUCER_ALPHA: _transducer(PlantMessage.TRANSDUCER_ALPHA),
    PlantMessage.TRANSDUCER_BETA: _transducer(PlantMessage.TRANSDUCER_BETA),
    PlantMessage.VALVE_PRESSURE_1: _pressure(PlantMessage.VALVE_PRESSURE_1),
    PlantMessage.VALVE_PRESSURE_2: _pressure(PlantMessage.VALVE_PRESSURE_2),
    PlantMessage.VALVE_STATUS_1: _valve_status(PlantMessage.VALVE_STATUS_1),
    PlantMessage.VALVE_STATUS_2: _valve_status(PlantMessage.VALVE_STATUS_2),
    PlantMessage.HPU_STATUS: _hpu_status(PlantMessage.HPU_STATUS),
}
if set(_BOTH) != set(PlantMessage):
    raise ValueError("plant_sim.frames: a message the plant sends has no encoder")

ENCODERS: Mapping[PlantMessage, FieldsEncoder] = {m: pair[0] for m, pair in _BOTH.items()}
"""Each message the plant sends -> its data's encoder."""
RECORDS: Mapping[PlantMessage, FieldsEncoder] = {m: pair[1] for m, pair in _BOTH.items()}
"""Each message the plant sends -> the encoder of its whole `RECORD`."""
