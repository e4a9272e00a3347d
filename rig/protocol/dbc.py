"""What is derived from `config/rig.dbc` once, at import: each message's layout (struct
format, each signal's slot, shift, scale, allowed raw range), the frame ids, and the
E2E profile 2 CRC (table-driven, with the data ids the DBC keeps)."""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import crccheck

from rig import shipped
from rig.protocol.messages import COUNTER_MODULUS, Axis

DBC_PATH: Path = shipped.DBC


# --- layouts derived from the DBC


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where a signal sits in its message's struct tuple, and how to scale it."""

    name: str
    slot: int
    """Index in the tuple of `MessageLayout.struct`."""
    shift: int
    """Bit offset inside the slot; signals shorter than a byte share one slot."""
    mask: int
    scale: float
    offset: float
    raw_min: int
    """Smallest raw value the field can carry."""
    raw_max: int
    allowed_min: int
    """Smallest raw value inside the DBC's [min|max]; below it a decode is OUT_OF_RANGE."""
    allowed_max: int
    unit: str
    choices: Mapping[int, str] | None

    def physical(self, raw: int) -> float:
        """Scaled value exactly as cantools computes it."""
        return raw * self.scale + self.offset


@dataclass(frozen=True, slots=True)
class MessageLayout:
    name: str
    frame_id: int
    length: int
    struct: struct.Struct
    slots: int
    signals: Mapping[str, SignalLayout]
    data_ids: tuple[int, ...] | None
    """The profile-2 data id list (index = counter); None for unprotected messages."""


_STRUCT_CODES = {8: "B", 16: "H", 32: "I", 64: "Q"}


def _raw_to_allowed(conversion_scale: float, offset: float, physical: float) -> int:
    # The encoder's rounding, so that encode(min) and encode(max) decode as in range.
    return round((physical - offset) / conversion_scale)


def _layout(message: cantools.database.Message) -> MessageLayout:
    """The fast codec's view of one DBC message; refuses layouts it cannot do."""
    name = message.name
    if message.is_extended_frame or message.is_fd or message.length > 8:
        raise ValueError(f"{name}: the rig uses classic CAN frames with 11-bit ids")
    by_byte: dict[int, list[Any]] = {}
    for sig in message.signals:
        if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
            raise ValueError(f"{name}.{sig.name}: only little-endian integer signals")
        first, last = sig.start // 8, (sig.start + sig.length - 1) // 8
        whole = sig.start % 8 == 0 and sig.length in _STRUCT_CODES
        if not whole and first != last:
            raise ValueError(f"{name}.{sig.name}: neither whole bytes nor inside one byte")
        by_byte.setdefault(first, []).append(sig)
    fmt = "<"
    signals: dict[str, SignalLayout] = {}
    slot = 0
    byte = 0
    while byte < message.length:
        sigs = by_byte.get(byte, [])
        if not sigs:
            fmt += "x"  # reserved: sent as 0, skipped on decode
            byte += 1
            continue
        if len(sigs) == 1 and sigs[0].start % 8 == 0 and sigs[0].length in _STRUCT_CODES:
            sig = sigs[0]
            code = _STRUCT_CODES[sig.length]
            fmt += code.lower() if sig.is_signed else code
            width = sig.length // 8
        else:
            if any(s.is_signed or s.length >= 8 for s in sigs):
                raise ValueError(f"{name}: byte {byte} mixes signals the codec cannot split")
            fmt += "B"
            width = 1
        for sig in sigs:
            bits = sig.length
            raw_min = -(1 << (bits - 1)) if sig.is_signed else 0
            raw_max = (1 << (bits - 1)) - 1 if sig.is_signed else (1 << bits) - 1
            scale, offset = sig.scale, sig.offset
            lo = raw_min if sig.minimum is None else _raw_to_allowed(scale, offset, sig.minimum)
            hi = raw_max if sig.maximum is None else _raw_to_allowed(scale, offset, sig.maximum)
            signals[sig.name] = SignalLayout(
                name=sig.name,
                slot=slot,
                shift=sig.start - 8 * byte,
                mask=(1 << bits) - 1,
                scale=scale,
                offset=offset,
                raw_min=raw_min,
                raw_max=raw_max,
                allowed_min=max(lo, raw_min),
                allowed_max=min(hi, raw_max),
                unit=sig.unit or "",
                choices={k: str(v) for k, v in sig.choices.items()} if sig.choices else None,
            )
        slot += 1
        byte += width
    data_ids = None
    if "crc" in signals:
        crc, counter = signals["crc"], signals.get("counter")
        if crc.slot != 0 or crc.mask != 0xFF or counter is None:
            raise ValueError(f"{name}: E2E profile 2 wants crc in byte 0 and a counter")
        if counter.slot != 1 or counter.shift != 0 or counter.mask != 0xF:
            raise ValueError(f"{name}: E2E profile 2 wants the counter in byte 1, bits 0-3")
        attribute = message.dbc.attributes.get("E2EDataIdBase") if message.dbc else None
        if attribute is None:
            raise ValueError(f"{name}: protected message without an E2EDataIdBase attribute")
        base = int(attribute.value)
        data_ids = tuple(base + c for c in range(COUNTER_MODULUS))
        if base % COUNTER_MODULUS or data_ids[-1] > 0xFF:
            raise ValueError(f"{name}: E2EDataIdBase {base} must be a multiple of 16 < 256")
    return MessageLayout(
        name=name,
        frame_id=message.frame_id,
        length=message.length,
        struct=struct.Struct(fmt),
        slots=slot,
        signals=signals,
        data_ids=data_ids,
    )


DATABASE: cantools.database.can.Database = cantools.database.load_file(DBC_PATH)
"""rig.dbc, loaded once; use it for tooling, not in the cycle."""
LAYOUTS: Mapping[str, MessageLayout] = {m.name: _layout(m) for m in DATABASE.messages}

_all_ids = [i for lay in LAYOUTS.values() for i in lay.data_ids or ()]
if len(set(_all_ids)) != len(_all_ids):
    raise ValueError(f"{DBC_PATH}: two protected messages share a data id")

SYNC_ID: int = LAYOUTS["SYNC"].frame_id
TRANSDUCER_IDS: Mapping[Axis, int] = {
    Axis.ALPHA: LAYOUTS["TRANSDUCER_ALPHA"].frame_id,
    Axis.BETA: LAYOUTS["TRANSDUCER_BETA"].frame_id,
}
VALVE_PRESSURE_IDS: Mapping[int, int] = {v: LAYOUTS[f"VALVE_PRESSURE_{v}"].frame_id for v in (1, 2)}
VALVE_CMD_IDS: Mapping[int, int] = {v: LAYOUTS[f"VALVE_CMD_{v}"].frame_id for v in (1, 2)}
VALVE_STATUS_IDS: Mapping[int, int] = {v: LAYOUTS[f"VALVE_STATUS_{v}"].frame_id for v in (1, 2)}
HPU_STATUS_ID: int = LAYOUTS["HPU_STATUS"].frame_id
_NAME_BY_ID = {lay.frame_id: name for name, lay in LAYOUTS.items()}


def message_name(arbitration_id: int) -> str | None:
    """The DBC name of a frame id, or None if rig.dbc does not define it."""
    return _NAME_BY_ID.get(arbitration_id)


# --- CRC


def _crc_table() -> tuple[tuple[int, ...], int, int]:
    # Built from crccheck's CRC-8/AUTOSAR (the one cantools uses) rather than typed in:
    # entry i is the register after shifting in byte i from a zero register.
    crc = crccheck.crc.Crc8Autosar
    if crc.reflect_input() or crc.reflect_output():
        raise ValueError("CRC-8/AUTOSAR is not reflected")
    xor_out = crc.xor_output()
    table = tuple(crc.calc(bytes((i,)), initvalue=0) ^ xor_out for i in range(256))
    return table, crc.initvalue(), xor_out


_CRC_TABLE, _CRC_INIT, _CRC_XOR_OUT = _crc_table()


def profile2_crc(data: bytes | bytearray, data_id: int) -> int:
    """CRC-8/AUTOSAR over data[1:] and data_id: `compute_profile2_crc(data, data_id)`."""
    table = _CRC_TABLE
    c = _CRC_INIT
    for b in data[1:]:
        c = table[c ^ b]
    return table[c ^ data_id] ^ _CRC_XOR_OUT


def data_ids(arbitration_id: int) -> tuple[int, ...] | None:
    """The profile-2 data id list of a message (index = counter), None if unprotected."""
    name = _NAME_BY_ID.get(arbitration_id)
    return None if name is None else LAYOUTS[name].data_ids


def apply_crc(arbitration_id: int, data: bytes | bytearray) -> bytearray:
    """`data` with byte 0 set to the CRC its id and counter call for.

    For fault injection and tests (frames with bad values but a good CRC); `encode`
    already protects what it builds.
    """
    ids = data_ids(arbitration_id)
    if ids is None:
        raise ValueError(f"id 0x{arbitration_id:03x} carries no CRC")
    if len(data) < 2:
        raise ValueError(f"{len(data)} data bytes: a protected frame has at least 2")
    out = bytearray(data)
    out[0] = profile2_crc(out, ids[out[1] & 0x0F])
    return out
