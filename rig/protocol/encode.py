"""Encoding: a decoded message into its protected frame (`encode`), one packer per
message built from its DBC layout."""

from __future__ import annotations

import operator
from collections.abc import Callable
from enum import Enum
from typing import Any

import can

from rig.protocol.dbc import (
    _CRC_INIT,
    _CRC_TABLE,
    _CRC_XOR_OUT,
    LAYOUTS,
    SYNC_ID,
    MessageLayout,
    SignalLayout,
)
from rig.protocol.messages import (
    Axis,
    Decoded,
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
