"""Decoding: a frame into its message or a `FrameFault` saying what was wrong (`decode`,
which never raises), one decoder per frame id built from its DBC layout."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import Enum
from typing import Any, TypeAlias

import can

from rig.protocol.dbc import (
    _CRC_INIT,
    _CRC_TABLE,
    _CRC_XOR_OUT,
    _NAME_BY_ID,
    DBC_PATH,
    HPU_STATUS_ID,
    LAYOUTS,
    SYNC_ID,
    TRANSDUCER_IDS,
    VALVE_CMD_IDS,
    VALVE_PRESSURE_IDS,
    VALVE_STATUS_IDS,
    MessageLayout,
)
from rig.protocol.messages import (
    Axis,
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
