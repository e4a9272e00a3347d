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
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, TypeAlias

import can
import cantools
import crccheck

from rig import shipped

DBC_PATH: Path = shipped.DBC

COUNTER_MODULUS = 16
"""Alive counters of the protected frames are 4 bits: 0..15, wrapping."""
SYNC_COUNTER_MODULUS = 256
"""The SYNC counter (and the `sync_counter` echoed by samples and commands) is 8 bits."""


# --- enums: values are the raw values on the wire, names those of the DBC's VAL_ tables


class Axis(Enum):
    """Joint axis; the value is the index in `[alpha, beta]` vectors."""

    ALPHA = 0
    BETA = 1


class TransducerStatus(Enum):
    OK = 0
    INITIALIZING = 1
    ERROR = 2


class ValveMode(Enum):
    NULL = 0
    """Hold the spool at null whatever the spool field says."""
    ACTIVE = 1


class ValveState(Enum):
    BOOT = 0
    READY = 1
    """At null, no command received yet."""
    ACTIVE = 2
    FAILSAFE = 3
    """Command timeout: the spool is at its fail-safe position."""
    FAULT = 4


class HpuState(Enum):
    OFF = 0
    RUNNING = 1
    FAULT = 2


class FrameFaultKind(Enum):
    UNKNOWN_ID = "unknown id"
    WRONG_LENGTH = "wrong length"
    BAD_CRC = "bad CRC"
    OUT_OF_RANGE = "out of range"
    BAD_ENUM = "bad enum value"
    REMOTE_FRAME = "remote frame"
    ERROR_FRAME = "error frame"
    FD_FRAME = "CAN FD frame"
    MALFORMED = "malformed frame object"
    """Not a frame python-can would produce (e.g. data that is not bytes)."""


class CounterCheck(Enum):
    OK = "ok"
    FIRST = "first"
    """No previous counter on this stream: nothing to compare with."""
    REPEATED = "repeated"
    SKIPPED = "skipped"


# --- messages


@dataclass(frozen=True, slots=True)
class Sync:
    counter: int
    """0..255, wrapping."""


@dataclass(frozen=True, slots=True)
class TransducerSample:
    axis: Axis
    angle_rad: float
    status: TransducerStatus
    counter: int
    """Alive counter, 0..15."""
    sync_counter: int
    """The SYNC counter this sample answers, 0..255."""


@dataclass(frozen=True, slots=True)
class ValvePressure:
    """A valve node's two chamber pressures, sampled on SYNC like a `TransducerSample`."""

    valve: int
    """1 or 2, the actuator's number."""
    status: TransducerStatus
    """Health of the node's pressure transducers; the pressures are valid only when OK."""
    pressure_a_pa: float
    """Chamber A (extends the actuator), absolute, 0.01 bar steps."""
    pressure_b_pa: float
    counter: int
    """Alive counter, 0..15."""
    sync_counter: int
    """The SYNC counter this sample answers, 0..255."""


@dataclass(frozen=True, slots=True)
class ValveCommand:
    valve: int
    """1 or 2, the actuator's number."""
    mode: ValveMode
    spool: float
    """Commanded spool position, fraction of full opening in [-1, 1]."""
    counter: int
    sync_counter: int
    """The SYNC counter of the cycle that computed this command."""


@dataclass(frozen=True, slots=True)
class ValveStatus:
    valve: int
    state: ValveState
    spool_position: float
    """Measured spool position, fraction of full opening."""
    pressure_a_pa: float
    pressure_b_pa: float
    counter: int


@dataclass(frozen=True, slots=True)
class HpuStatus:
    state: HpuState
    supply_pressure_pa: float
    return_pressure_pa: float
    oil_temperature_c: float
    counter: int


Decoded: TypeAlias = (
    Sync | TransducerSample | ValvePressure | ValveCommand | ValveStatus | HpuStatus
)
"""Any rig message: what `encode` takes and `decode` returns."""


@dataclass(frozen=True, slots=True)
class FrameFault:
    """Why a received frame was not accepted."""

    kind: FrameFaultKind
    arbitration_id: int
    """As received (-1 if the frame object had none)."""
    detail: str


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


# --- encoding


def _int_field(value: object, maximum: int, field: str) -> int:
    """`value` as an int in [0, maximum], or a ValueError naming the field."""
    try:
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        number = None
    if number is None or not 0 <= number <= maximum:
        raise ValueError(f"{field} = {value!r}: expected an integer in [0, {maximum}]")
    return number


def _enum_field(value: object, enum: type[Enum], field: str) -> int:
    if type(value) is not enum:
        names = ", ".join(e.name for e in enum)  # type: ignore[attr-defined]
        raise ValueError(f"{field} = {value!r}: expected a {enum.__name__} ({names})")
    return value.value  # type: ignore[attr-defined,no-any-return]


def _scaler(message: str, sig: SignalLayout, field: str) -> Callable[[float, bool], int]:
    """Physical value -> raw integer, rounding as cantools does, never clamping."""
    scale, offset = sig.scale, sig.offset
    raw_min, raw_max = sig.raw_min, sig.raw_max
    lo, hi = sig.allowed_min, sig.allowed_max
    unit = f" {sig.unit}" if sig.unit else ""
    lo_phys, hi_phys = sig.physical(lo), sig.physical(hi)

    def to_raw(value: float, check_range: bool) -> int:
        try:
            raw = round((value - offset) / scale)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{field} = {value!r}: not a finite number") from None
        if check_range:
            if not lo <= raw <= hi:
                raise ValueError(
                    f"{field} = {value!r}{unit}: outside {message}.{sig.name}'s range "
                    f"[{lo_phys:.9g}, {hi_phys:.9g}]{unit}"
                )
        elif not raw_min <= raw <= raw_max:
            raise ValueError(
                f"{field} = {value!r}{unit}: {message}.{sig.name} cannot carry it "
                f"(raw {raw} outside [{raw_min}, {raw_max}])"
            )
        return raw

    return to_raw


def _frame(frame_id: int, data: bytearray) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=len(data), data=data)


def _protected_packer(
    layout: MessageLayout, nibble: str
) -> Callable[[list[int], int, int], can.Message]:
    """Packs slot values plus counter and the high-nibble enum, then applies the CRC."""
    pack = layout.struct.pack
    frame_id = layout.frame_id
    ids = layout.data_ids
    assert ids is not None
    counter_slot = layout.signals["counter"].slot
    enum_sig = layout.signals[nibble]
    if enum_sig.slot != counter_slot:
        raise ValueError(f"{layout.name}.{nibble} must share byte 1 with the counter")
    enum_shift = enum_sig.shift
    length = layout.length
    # profile2_crc inlined, here and in the decoder: a call costs as much as the loop
    table, init, xor_out = _CRC_TABLE, _CRC_INIT, _CRC_XOR_OUT

    def finish(slots: list[int], counter: int, enum_raw: int) -> can.Message:
        slots[counter_slot] = counter | enum_raw << enum_shift
        data = bytearray(pack(*slots))
        c = init
        for b in data[1:]:
            c = table[c ^ b]
        data[0] = table[c ^ ids[counter]] ^ xor_out
        return can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=length, data=data)

    return finish


def _encode_sync(m: Sync, check_range: bool) -> can.Message:
    counter = m.counter
    if type(counter) is not int or not 0 <= counter <= 0xFF:
        counter = _int_field(counter, 0xFF, "Sync.counter")
    return _frame(SYNC_ID, bytearray((counter,)))


def _make_transducer_encoder() -> Callable[[TransducerSample, bool], can.Message]:
    layouts = {axis: LAYOUTS[f"TRANSDUCER_{axis.name}"] for axis in Axis}
    alpha = layouts[Axis.ALPHA]
    for lay in layouts.values():  # one code path for both: their layouts must agree
        if lay.struct.format != alpha.struct.format or lay.signals != alpha.signals:
            raise ValueError(f"{lay.name} and {alpha.name} differ in layout")
    finishers = {axis: _protected_packer(lay, "status") for axis, lay in layouts.items()}
    sig = alpha.signals
    n, angle_slot, sync_slot = alpha.slots, sig["angle"].slot, sig["sync_counter"].slot
    to_raw = _scaler("TRANSDUCER", sig["angle"], "TransducerSample.angle_rad")

    def encode_transducer(m: TransducerSample, check_range: bool) -> can.Message:
        finish = finishers.get(m.axis)
        if finish is None:
            _enum_field(m.axis, Axis, "TransducerSample.axis")
        status = m.status
        status = (
            status.value
            if type(status) is TransducerStatus
            else _enum_field(status, TransducerStatus, "TransducerSample.status")
        )
        counter, sync = m.counter, m.sync_counter
        if type(counter) is not int or not 0 <= counter <= 15:
            counter = _int_field(counter, 15, "TransducerSample.counter")
        if type(sync) is not int or not 0 <= sync <= 0xFF:
            sync = _int_field(sync, 0xFF, "TransducerSample.sync_counter")
        slots = [0] * n
        slots[angle_slot] = to_raw(m.angle_rad, check_range)
        slots[sync_slot] = sync
        return finish(slots, counter, status)  # type: ignore[misc]

    return encode_transducer


def _valve_layouts(prefix: str) -> dict[int, MessageLayout]:
    """Valve 1's and valve 2's layouts of message `prefix`_1/_2, which one code path
    encodes: the DBC must give them the same layout."""
    layouts = {v: LAYOUTS[f"{prefix}_{v}"] for v in (1, 2)}
    first, second = layouts[1], layouts[2]
    if second.struct.format != first.struct.format or second.signals != first.signals:
        raise ValueError(f"{prefix}_1 and {prefix}_2 differ in layout")
    return layouts


def _make_valve_pressure_encoder() -> Callable[[ValvePressure, bool], can.Message]:
    layouts = _valve_layouts("VALVE_PRESSURE")
    first = layouts[1]
    finishers = {v: _protected_packer(lay, "status") for v, lay in layouts.items()}
    sig = first.signals
    n, sync_slot = first.slots, sig["sync_counter"].slot
    a_slot, b_slot = sig["pressure_a"].slot, sig["pressure_b"].slot
    a_raw = _scaler("VALVE_PRESSURE", sig["pressure_a"], "ValvePressure.pressure_a_pa")
    b_raw = _scaler("VALVE_PRESSURE", sig["pressure_b"], "ValvePressure.pressure_b_pa")

    def encode_valve_pressure(m: ValvePressure, check_range: bool) -> can.Message:
        finish = finishers.get(m.valve)  # type: ignore[call-overload]
        if finish is None:
            raise ValueError(f"ValvePressure.valve = {m.valve!r}: expected 1 or 2")
        status = m.status
        status = (
            status.value
            if type(status) is TransducerStatus
            else _enum_field(status, TransducerStatus, "ValvePressure.status")
        )
        counter, sync = m.counter, m.sync_counter
        if type(counter) is not int or not 0 <= counter <= 15:
            counter = _int_field(counter, 15, "ValvePressure.counter")
        if type(sync) is not int or not 0 <= sync <= 0xFF:
            sync = _int_field(sync, 0xFF, "ValvePressure.sync_counter")
        slots = [0] * n
        slots[a_slot] = a_raw(m.pressure_a_pa, check_range)
        slots[b_slot] = b_raw(m.pressure_b_pa, check_range)
        slots[sync_slot] = sync
        return finish(slots, counter, status)

    return encode_valve_pressure


def _make_valve_command_encoder() -> Callable[[ValveCommand, bool], can.Message]:
    layouts = _valve_layouts("VALVE_CMD")
    first = layouts[1]
    finishers = {v: _protected_packer(lay, "mode") for v, lay in layouts.items()}
    sig = first.signals
    n, spool_slot, sync_slot = first.slots, sig["spool"].slot, sig["sync_counter"].slot
    to_raw = _scaler("VALVE_CMD", sig["spool"], "ValveCommand.spool")

    def encode_valve_command(m: ValveCommand, check_range: bool) -> can.Message:
        finish = finishers.get(m.valve)  # type: ignore[call-overload]
        if finish is None:
            raise ValueError(f"ValveCommand.valve = {m.valve!r}: expected 1 or 2")
        mode = m.mode
        mode = (
            mode.value
            if type(mode) is ValveMode
            else _enum_field(mode, ValveMode, "ValveCommand.mode")
        )
        counter, sync = m.counter, m.sync_counter
        if type(counter) is not int or not 0 <= counter <= 15:
            counter = _int_field(counter, 15, "ValveCommand.counter")
        if type(sync) is not int or not 0 <= sync <= 0xFF:
            sync = _int_field(sync, 0xFF, "ValveCommand.sync_counter")
        slots = [0] * n
        slots[spool_slot] = to_raw(m.spool, check_range)
        slots[sync_slot] = sync
        return finish(slots, counter, mode)

    return encode_valve_command


def _make_valve_status_encoder() -> Callable[[ValveStatus, bool], can.Message]:
    layouts = _valve_layouts("VALVE_STATUS")
    first = layouts[1]
    finishers = {v: _protected_packer(lay, "state") for v, lay in layouts.items()}
    sig = first.signals
    n = first.slots
    spool_slot, a_slot, b_slot = (
        sig[k].slot for k in ("spool_position", "pressure_a", "pressure_b")
    )
    spool_raw = _scaler("VALVE_STATUS", sig["spool_position"], "ValveStatus.spool_position")
    a_raw = _scaler("VALVE_STATUS", sig["pressure_a"], "ValveStatus.pressure_a_pa")
    b_raw = _scaler("VALVE_STATUS", sig["pressure_b"], "ValveStatus.pressure_b_pa")

    def encode_valve_status(m: ValveStatus, check_range: bool) -> can.Message:
        finish = finishers.get(m.valve)  # type: ignore[call-overload]
        if finish is None:
            raise ValueError(f"ValveStatus.valve = {m.valve!r}: expected 1 or 2")
        state = m.state
        state = (
            state.value
            if type(state) is ValveState
            else _enum_field(state, ValveState, "ValveStatus.state")
        )
        counter = m.counter
        if type(counter) is not int or not 0 <= counter <= 15:
            counter = _int_field(counter, 15, "ValveStatus.counter")
        slots = [0] * n
        slots[spool_slot] = spool_raw(m.spool_position, check_range)
        slots[a_slot] = a_raw(m.pressure_a_pa, check_range)
        slots[b_slot] = b_raw(m.pressure_b_pa, check_range)
        return finish(slots, counter, state)

    return encode_valve_status


def _make_hpu_encoder() -> Callable[[HpuStatus, bool], can.Message]:
    lay = LAYOUTS["HPU_STATUS"]
    finish = _protected_packer(lay, "state")
    sig = lay.signals
    n = lay.slots
    s_slot, r_slot, t_slot = (
        sig[k].slot for k in ("supply_pressure", "return_pressure", "oil_temperature")
    )
    s_raw = _scaler(lay.name, sig["supply_pressure"], "HpuStatus.supply_pressure_pa")
    r_raw = _scaler(lay.name, sig["return_pressure"], "HpuStatus.return_pressure_pa")
    t_raw = _scaler(lay.name, sig["oil_temperature"], "HpuStatus.oil_temperature_c")

    def encode_hpu(m: HpuStatus, check_range: bool) -> can.Message:
        state = m.state
        state = (
            state.value
            if type(state) is HpuState
            else _enum_field(state, HpuState, "HpuStatus.state")
        )
        counter = m.counter
        if type(counter) is not int or not 0 <= counter <= 15:
            counter = _int_field(counter, 15, "HpuStatus.counter")
        slots = [0] * n
        slots[s_slot] = s_raw(m.supply_pressure_pa, check_range)
        slots[r_slot] = r_raw(m.return_pressure_pa, check_range)
        slots[t_slot] = t_raw(m.oil_temperature_c, check_range)
        return finish(slots, counter, state)

    return encode_hpu


_ENCODERS: dict[type, Callable[[Any, bool], can.Message]] = {
    Sync: _encode_sync,
    TransducerSample: _make_transducer_encoder(),
    ValvePressure: _make_valve_pressure_encoder(),
    ValveCommand: _make_valve_command_encoder(),
    ValveStatus: _make_valve_status_encoder(),
    HpuStatus: _make_hpu_encoder(),
}


def encode(message: Decoded, *, check_range: bool = True) -> can.Message:
    """The CAN frame of a message, with counter and CRC in place.

    Physical values are rounded to the nearest raw step, as cantools does. Nothing is
    clamped: a value whose raw step lies outside the signal's DBC [min|max] (or, with
    ``check_range=False``, outside what the field can carry at all), a NaN, a counter
    out of its range or a wrong enum raises ValueError naming the field.
    ``check_range=False`` is for fault injection: it sends values the receiver will
    reject as OUT_OF_RANGE.
    """
    encoder = _ENCODERS.get(type(message))
    if encoder is None:
        raise ValueError(f"{message!r}: not a rig.protocol message")
    return encoder(message, check_range)


# --- decoding


def _fault(kind: FrameFaultKind, arbitration_id: int, detail: str) -> FrameFault:
    return FrameFault(kind, arbitration_id, detail)


def _choices_text(choices: Mapping[int, str] | None) -> str:
    return ", ".join(f"{k} {v}" for k, v in (choices or {}).items())


class _Check:
    """Per-message fault texts and checks shared by the decoders (not on the fast path)."""

    def __init__(self, layout: MessageLayout) -> None:
        self.layout = layout

    def length(self, data: bytes | bytearray, dlc: int) -> FrameFault:
        lay = self.layout
        if len(data) != dlc:
            detail = f"{lay.name}: dlc {dlc} but {len(data)} data bytes"
        else:
            detail = f"{lay.name}: {len(data)} data bytes, expected {lay.length}"
        return _fault(FrameFaultKind.WRONG_LENGTH, lay.frame_id, detail)

    def crc(self, got: int, expected: int) -> FrameFault:
        lay = self.layout
        detail = f"{lay.name}: CRC 0x{got:02x}, expected 0x{expected:02x}"
        return _fault(FrameFaultKind.BAD_CRC, lay.frame_id, detail)

    def enum(self, signal: str, raw: int) -> FrameFault:
        lay = self.layout
        sig = lay.signals[signal]
        detail = f"{lay.name}: {signal} {raw} is not one of {_choices_text(sig.choices)}"
        return _fault(FrameFaultKind.BAD_ENUM, lay.frame_id, detail)

    def range(self, signal: str, raw: int) -> FrameFault:
        lay = self.layout
        sig = lay.signals[signal]
        unit = f" {sig.unit}" if sig.unit else ""
        lo, hi = sig.physical(sig.allowed_min), sig.physical(sig.allowed_max)
        detail = (
            f"{lay.name}: {signal} {sig.physical(raw):.9g}{unit} outside "
            f"[{lo:.9g}, {hi:.9g}]{unit} (raw {raw})"
        )
        return _fault(FrameFaultKind.OUT_OF_RANGE, lay.frame_id, detail)


_Decoder: TypeAlias = Callable[[Any, int], Decoded | FrameFault]


def _by_raw(enum: type[Enum], layout: MessageLayout, signal: str) -> dict[int, Any]:
    choices = layout.signals[signal].choices or {}
    table = {e.value: e for e in enum}  # type: ignore[attr-defined]
    if {k: e.name for k, e in table.items()} != dict(choices):
        raise ValueError(f"{layout.name}.{signal}: VAL_ table {choices} != {enum.__name__}")
    return table


def _protected_decoder(
    layout: MessageLayout,
    nibble: str,
    enum: type[Enum],
    build: Callable[[tuple[int, ...], Any, int], Decoded | FrameFault],
) -> _Decoder:
    """Length, CRC and the byte-1 nibbles; `build` turns the rest into a message."""
    check = _Check(layout)
    unpack = layout.struct.unpack
    length = layout.length
    ids = layout.data_ids
    assert ids is not None
    counter_slot = layout.signals["counter"].slot
    enum_shift, enum_mask = layout.signals[nibble].shift, layout.signals[nibble].mask
    by_raw = _by_raw(enum, layout, nibble)
    table, init, xor_out = _CRC_TABLE, _CRC_INIT, _CRC_XOR_OUT

    def decode_protected(data: Any, dlc: int) -> Decoded | FrameFault:
        if dlc != length or len(data) != length:
            return check.length(data, dlc)
        c = init
        for b in data[1:]:
            c = table[c ^ b]
        slots = unpack(data)
        byte1 = slots[counter_slot]
        counter = byte1 & 0x0F
        crc = table[c ^ ids[counter]] ^ xor_out
        if crc != data[0]:
            return check.crc(data[0], crc)
        raw = byte1 >> enum_shift & enum_mask
        value = by_raw.get(raw)
        if value is None:
            return check.enum(nibble, raw)
        return build(slots, value, counter)

    return decode_protected


def _range_checker(layout: MessageLayout, signal: str) -> tuple[int, int, int, float, float]:
    sig = layout.signals[signal]
    return sig.slot, sig.allowed_min, sig.allowed_max, sig.scale, sig.offset


def _make_sync_decoder() -> _Decoder:
    lay = LAYOUTS["SYNC"]
    check = _Check(lay)
    slot = lay.signals["counter"].slot
    unpack = lay.struct.unpack

    def decode_sync(data: Any, dlc: int) -> Decoded | FrameFault:
        if dlc != 1 or len(data) != 1:
            return check.length(data, dlc)
        return Sync(unpack(data)[slot])

    return decode_sync


def _make_transducer_decoder(axis: Axis) -> _Decoder:
    lay = LAYOUTS[f"TRANSDUCER_{axis.name}"]
    check = _Check(lay)
    a_slot, a_lo, a_hi, a_scale, a_off = _range_checker(lay, "angle")
    sync_slot = lay.signals["sync_counter"].slot

    def build(slots: tuple[int, ...], status: Any, counter: int) -> Decoded | FrameFault:
        raw = slots[a_slot]
        if not a_lo <= raw <= a_hi:
            return check.range("angle", raw)
        return TransducerSample(axis, raw * a_scale + a_off, status, counter, slots[sync_slot])

    return _protected_decoder(lay, "status", TransducerStatus, build)


def _make_valve_pressure_decoder(valve: int) -> _Decoder:
    lay = LAYOUTS[f"VALVE_PRESSURE_{valve}"]
    check = _Check(lay)
    a_slot, a_lo, a_hi, a_scale, a_off = _range_checker(lay, "pressure_a")
    b_slot, b_lo, b_hi, b_scale, b_off = _range_checker(lay, "pressure_b")
    sync_slot = lay.signals["sync_counter"].slot

    def build(slots: tuple[int, ...], status: Any, counter: int) -> Decoded | FrameFault:
        a, b = slots[a_slot], slots[b_slot]
        if not a_lo <= a <= a_hi:
            return check.range("pressure_a", a)
        if not b_lo <= b <= b_hi:
            return check.range("pressure_b", b)
        return ValvePressure(
            valve,
            status,
            float(a * a_scale + a_off),
            float(b * b_scale + b_off),
            counter,
            slots[sync_slot],
        )

    return _protected_decoder(lay, "status", TransducerStatus, build)


def _make_valve_command_decoder(valve: int) -> _Decoder:
    lay = LAYOUTS[f"VALVE_CMD_{valve}"]
    check = _Check(lay)
    s_slot, s_lo, s_hi, s_scale, s_off = _range_checker(lay, "spool")
    sync_slot = lay.signals["sync_counter"].slot

    def build(slots: tuple[int, ...], mode: Any, counter: int) -> Decoded | FrameFault:
        raw = slots[s_slot]
        if not s_lo <= raw <= s_hi:
            return check.range("spool", raw)
        return ValveCommand(valve, mode, raw * s_scale + s_off, counter, slots[sync_slot])

    return _protected_decoder(lay, "mode", ValveMode, build)


def _make_valve_status_decoder(valve: int) -> _Decoder:
    lay = LAYOUTS[f"VALVE_STATUS_{valve}"]
    check = _Check(lay)
    x_slot, x_lo, x_hi, x_scale, x_off = _range_checker(lay, "spool_position")
    a_slot, a_lo, a_hi, a_scale, a_off = _range_checker(lay, "pressure_a")
    b_slot, b_lo, b_hi, b_scale, b_off = _range_checker(lay, "pressure_b")

    def build(slots: tuple[int, ...], state: Any, counter: int) -> Decoded | FrameFault:
        x, a, b = slots[x_slot], slots[a_slot], slots[b_slot]
        if not x_lo <= x <= x_hi:
            return check.range("spool_position", x)
        if not a_lo <= a <= a_hi:
            return check.range("pressure_a", a)
        if not b_lo <= b <= b_hi:
            return check.range("pressure_b", b)
        return ValveStatus(
            valve,
            state,
            x * x_scale + x_off,
            float(a * a_scale + a_off),
            float(b * b_scale + b_off),
            counter,
        )

    return _protected_decoder(lay, "state", ValveState, build)


def _make_hpu_decoder() -> _Decoder:
    lay = LAYOUTS["HPU_STATUS"]
    check = _Check(lay)
    s_slot, s_lo, s_hi, s_scale, s_off = _range_checker(lay, "supply_pressure")
    r_slot, r_lo, r_hi, r_scale, r_off = _range_checker(lay, "return_pressure")
    t_slot, t_lo, t_hi, t_scale, t_off = _range_checker(lay, "oil_temperature")

    def build(slots: tuple[int, ...], state: Any, counter: int) -> Decoded | FrameFault:
        s, r, t = slots[s_slot], slots[r_slot], slots[t_slot]
        if not s_lo <= s <= s_hi:
            return check.range("supply_pressure", s)
        if not r_lo <= r <= r_hi:
            return check.range("return_pressure", r)
        if not t_lo <= t <= t_hi:
            return check.range("oil_temperature", t)
        return HpuStatus(
            state,
            float(s * s_scale + s_off),
            float(r * r_scale + r_off),
            float(t * t_scale + t_off),
            counter,
        )

    return _protected_decoder(lay, "state", HpuState, build)


_DECODERS: dict[int, _Decoder] = {
    SYNC_ID: _make_sync_decoder(),
    **{TRANSDUCER_IDS[a]: _make_transducer_decoder(a) for a in Axis},
    **{VALVE_PRESSURE_IDS[v]: _make_valve_pressure_decoder(v) for v in (1, 2)},
    **{VALVE_CMD_IDS[v]: _make_valve_command_decoder(v) for v in (1, 2)},
    **{VALVE_STATUS_IDS[v]: _make_valve_status_decoder(v) for v in (1, 2)},
    HPU_STATUS_ID: _make_hpu_decoder(),
}
if set(_DECODERS) != set(_NAME_BY_ID):
    raise ValueError(f"{DBC_PATH} defines messages this module does not decode")


def decode(frame: can.Message) -> Decoded | FrameFault:
    """The message a received frame carries, or the fault that made it unacceptable.

    Stateless and total: it never raises, whatever the frame (any id, dlc, data, remote,
    error, extended or FD frames, even objects that are not frames). Counters are not
    checked here; see `check_counter` and `CounterMonitor`.
    """
    try:
        arbitration_id = frame.arbitration_id
        if frame.is_error_frame:
            return _fault(FrameFaultKind.ERROR_FRAME, arbitration_id, "error frame")
        if frame.is_extended_id:
            name = _NAME_BY_ID.get(arbitration_id)
            hint = f" (rig.dbc has {name} as 11-bit id)" if name else ""
            detail = (
                f"extended (29-bit) id 0x{arbitration_id:08x}: rig.dbc has 11-bit ids only{hint}"
            )
            return _fault(FrameFaultKind.UNKNOWN_ID, arbitration_id, detail)
        decoder = _DECODERS.get(arbitration_id)
        if decoder is None:
            detail = f"id 0x{arbitration_id:03x} is not in rig.dbc"
            return _fault(FrameFaultKind.UNKNOWN_ID, arbitration_id, detail)
        if frame.is_remote_frame:
            detail = f"{_NAME_BY_ID[arbitration_id]}: remote frame; the rig never requests frames"
            return _fault(FrameFaultKind.REMOTE_FRAME, arbitration_id, detail)
        if frame.is_fd:
            detail = f"{_NAME_BY_ID[arbitration_id]}: CAN FD frame; the rig uses classic CAN"
            return _fault(FrameFaultKind.FD_FRAME, arbitration_id, detail)
        return decoder(frame.data, frame.dlc)
    except Exception as exc:  # a malformed object must not take the loop down
        raw_id = getattr(frame, "arbitration_id", -1)
        arbitration_id = raw_id if type(raw_id) is int else -1
        detail = f"cannot read the frame: {type(exc).__name__}: {exc}"
        return _fault(FrameFaultKind.MALFORMED, arbitration_id, detail)


# --- alive counters


def next_counter(counter: int, modulus: int = COUNTER_MODULUS) -> int:
    """The counter value after `counter`: 15 -> 0 for the 4-bit alive counters."""
    return (counter + 1) % modulus


def check_counter(
    previous: int | None, current: int, modulus: int = COUNTER_MODULUS
) -> tuple[CounterCheck, int]:
    """Compare a received counter with the previous one on the same stream.

    Returns the outcome and the number of frames lost in between (non-zero only for
    SKIPPED). A counter that went backwards is indistinguishable from one that skipped
    modulus - 1 frames or fewer, and is reported as SKIPPED, as AUTOSAR does.
    """
    if previous is None:
        return CounterCheck.FIRST, 0
    delta = (current - previous) % modulus
    if delta == 1:
        return CounterCheck.OK, 0
    if delta == 0:
        return CounterCheck.REPEATED, 0
    return CounterCheck.SKIPPED, delta - 1


class CounterMonitor:
    """Last counter and outcome counts per stream (e.g. per arbitration id)."""

    def __init__(self, modulus: int = COUNTER_MODULUS) -> None:
        self.modulus = modulus
        self._last: dict[Hashable, int] = {}
        self._counts: dict[Hashable, dict[CounterCheck, int]] = {}
        self._skipped: dict[Hashable, int] = {}

    def check(self, stream: Hashable, counter: int) -> tuple[CounterCheck, int]:
        """`check_counter` against the stream's last counter, then remember `counter`."""
        result = check_counter(self._last.get(stream), counter, self.modulus)
        self._last[stream] = counter
        counts = self._counts.get(stream)
        if counts is None:
            counts = self._counts[stream] = dict.fromkeys(CounterCheck, 0)
            self._skipped[stream] = 0
        counts[result[0]] += 1
        self._skipped[stream] += result[1]
        return result

    def last(self, stream: Hashable) -> int | None:
        return self._last.get(stream)

    def counts(self, stream: Hashable) -> Mapping[CounterCheck, int]:
        """How often each outcome occurred on the stream (all zero if never seen)."""
        return dict(self._counts.get(stream) or dict.fromkeys(CounterCheck, 0))

    def skipped(self, stream: Hashable) -> int:
        """Frames lost on the stream, summed over all SKIPPED outcomes."""
        return self._skipped.get(stream, 0)

    def forget(self, stream: Hashable | None = None) -> None:
        """Drop the last counter (of one stream, or all), e.g. after a node reboots:
        the next frame is FIRST. Counts are kept."""
        if stream is None:
            self._last.clear()
        else:
            self._last.pop(stream, None)


# --- the link


def link_error_text(exc: BaseException) -> str:
    """How a failed read or send of the bus is named, in the BUS_LINK_LOST fault and in
    the replay journal: python-can's own message (its errors say what failed), else the
    exception's type and message. A replay raises `can.CanOperationError(text)`, whose
    text this gives back unchanged, so the replayed fault names the same cause."""
    text = str(exc).strip()
    if isinstance(exc, can.CanError) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


__all__ = [
    "COUNTER_MODULUS",
    "DATABASE",
    "DBC_PATH",
    "HPU_STATUS_ID",
    "LAYOUTS",
    "SYNC_COUNTER_MODULUS",
    "SYNC_ID",
    "TRANSDUCER_IDS",
    "VALVE_CMD_IDS",
    "VALVE_PRESSURE_IDS",
    "VALVE_STATUS_IDS",
    "Axis",
    "CounterCheck",
    "CounterMonitor",
    "Decoded",
    "FrameFault",
    "FrameFaultKind",
    "HpuState",
    "HpuStatus",
    "MessageLayout",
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
    "check_counter",
    "data_ids",
    "decode",
    "encode",
    "link_error_text",
    "message_name",
    "next_counter",
    "profile2_crc",
]
