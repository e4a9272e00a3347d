"""The cycle's codec (`rig.protocol.fast`) held to `decode` and `encode`, the reference:
the same message (same field types, same float bits) or the same fault kind for every
frame, valid or corrupted, and the same command frames bit for bit. No cycle runs here:
each example is one frame or one cycle's three frames, on no clock."""

from __future__ import annotations

import math
import struct
from dataclasses import astuple, replace

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig import protocol as p
from rig.protocol import FrameFault, FrameFaultKind, Sync, ValveCommand, ValveMode, decode, encode
from rig.protocol.fast import (
    FIELD_DECODERS,
    MESSAGE_TYPES,
    decode_fields,
    encode_commands,
    encode_sync,
)
from rig.protocol.raw import RECORD
from tests.test_protocol import frame_kwargs, messages, protected

# the machines are shared: a slow example is not a failure
SETTINGS = settings(deadline=None, max_examples=300)

ALL_IDS = sorted(lay.frame_id for lay in p.LAYOUTS.values())


def _same(frame) -> FrameFaultKind | None:
    """Asserts decode_fields(frame) is decode(frame) in other clothes; the fault kind."""
    reference = decode(frame)
    fast = decode_fields(frame)
    if isinstance(reference, FrameFault):
        assert fast is reference.kind, (frame, reference, fast)
        return reference.kind
    assert type(fast) is tuple, (frame, reference, fast)
    assert MESSAGE_TYPES[frame.arbitration_id] is type(reference)
    expected = astuple(reference)
    # same values, same types (an int where decode gives a float would change a repr),
    # and the floats the same bits (== would let -0.0 pass for 0.0)
    assert [type(v) for v in fast] == [type(v) for v in expected]
    assert [struct.pack("<d", v) if type(v) is float else v for v in fast] == [
        struct.pack("<d", v) if type(v) is float else v for v in expected
    ]
    assert MESSAGE_TYPES[frame.arbitration_id](*fast) == reference
    return None


def _data_frame(ident: int, data: bytes | bytearray, **kw) -> can.Message:
    return can.Message(arbitration_id=ident, is_extended_id=False, data=data, **kw)


# --- decoding: valid frames, then every way a frame goes wrong


@SETTINGS
@given(m=messages)
def test_valid_frames_decode_to_the_same_message(m):
    assert _same(encode(m)) is None


@SETTINGS
@given(m=protected, data=st.data())
def test_corrupted_frames_give_the_same_fault(m, data):
    """A flipped bit (bad CRC), the CRC byte replaced, a byte cut or added (wrong length,
    with dlc true or lying), the frame moved under another id."""
    frame = encode(m)
    raw = bytes(frame.data)
    ident = frame.arbitration_id
    bit = data.draw(st.integers(0, 8 * len(raw) - 1))
    flipped = bytearray(raw)
    flipped[bit // 8] ^= 1 << (bit % 8)
    crc = data.draw(st.integers(0, 255).filter(lambda c: c != raw[0]))
    cases = [
        _data_frame(ident, flipped),
        _data_frame(ident, bytes([crc]) + raw[1:]),
        _data_frame(ident, raw[:-1]),
        _data_frame(ident, raw + b"\x00") if len(raw) < 8 else _data_frame(ident, raw[:-2]),
        can.Message(arbitration_id=ident, is_extended_id=False, dlc=len(raw) - 1, data=raw),
        _data_frame(data.draw(st.sampled_from(ALL_IDS)), raw),
    ]
    kinds = [_same(f) for f in cases]
    assert kinds[0] is FrameFaultKind.BAD_CRC and kinds[1] is FrameFaultKind.BAD_CRC
    assert kinds[2] is kinds[3] is kinds[4] is FrameFaultKind.WRONG_LENGTH


@SETTINGS
@given(
    name=st.sampled_from(sorted(n for n, lay in p.LAYOUTS.items() if lay.data_ids)),
    payload=st.binary(min_size=8, max_size=8),
)
def test_random_payloads_with_a_good_crc_give_the_same_result(name, payload):
    """The CRC made right over random bytes: the enum and range checks at random (out of
    range, bad enum and valid frames all come up)."""
    lay = p.LAYOUTS[name]
    _same(_data_frame(lay.frame_id, p.apply_crc(lay.frame_id, payload[: lay.length])))


@SETTINGS
@given(m=protected, data=st.data())
def test_out_of_range_values_give_the_same_fault(m, data):
    """Values the field carries but the DBC's [min|max] refuses, as fault injection sends
    them (encode with check_range=False)."""
    lay_name = {
        p.TransducerSample: "angle_rad",
        p.ValvePressure: "pressure_a_pa",
        p.ValveCommand: "spool",
        p.ValveStatus: "spool_position",
        p.HpuStatus: "supply_pressure_pa",
    }[type(m)]
    big = {"angle_rad": 3.0, "spool": 1.5, "spool_position": -1.5}.get(lay_name, 6e8)
    sign = data.draw(st.sampled_from([1.0, -1.0])) if lay_name != "supply_pressure_pa" else 1.0
    try:
        frame = encode(replace(m, **{lay_name: sign * big}), check_range=False)
    except ValueError:  # the field cannot carry it at all: nothing to send
        return
    assert _same(frame) is FrameFaultKind.OUT_OF_RANGE


def _edge_frames():
    """Every ranged signal of every protected message at its DBC limits and one raw step
    beyond them (where the field carries it), the other signals at zero, the CRC right."""
    for name, lay in sorted(p.LAYOUTS.items()):
        if not lay.data_ids:
            continue
        for sig in lay.signals.values():
            if sig.name in ("crc", "counter") or sig.choices:
                continue
            for raw in (sig.allowed_min - 1, sig.allowed_min, sig.allowed_max, sig.allowed_max + 1):
                if not sig.raw_min <= raw <= sig.raw_max:
                    continue
                slots = [0] * lay.slots
                slots[sig.slot] = raw
                data = p.apply_crc(lay.frame_id, lay.struct.pack(*slots))
                yield pytest.param(_data_frame(lay.frame_id, data), id=f"{name}.{sig.name}={raw}")


@pytest.mark.parametrize("frame", list(_edge_frames()))
def test_values_at_and_beyond_the_limits_give_the_same_result(frame):
    _same(frame)


@SETTINGS
@given(kwargs=frame_kwargs)
def test_any_frame_python_can_makes_gives_the_same_result(kwargs):
    """Random ids (the rig's, other 11-bit ones, 29-bit ones), flags (error, remote,
    extended, FD) and bytes."""
    _same(can.Message(**kwargs))


@SETTINGS
@given(ident=st.sampled_from(ALL_IDS), payload=st.binary(max_size=8))
def test_random_bytes_under_the_rigs_ids_give_the_same_result(ident, payload):
    _same(_data_frame(ident, payload))


def _list_data_frame() -> can.Message:
    frame = _data_frame(0x181, bytes(8))
    frame.data = [0] * 8  # a list, not bytes: python-can never does this
    return frame


def _float_id_frame() -> can.Message:
    frame = _data_frame(0x181, bytes(8))
    frame.arbitration_id = 385.0  # == 0x181, but not an int
    return frame


@pytest.mark.parametrize(
    "frame",
    [
        None,
        _list_data_frame(),
        _float_id_frame(),
        object(),
        "0x181#00",
        _data_frame(0x181, None),
        can.Message(arbitration_id=-5, is_extended_id=False, data=bytes(8)),
        can.Message(arbitration_id=2**40, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x181, is_extended_id=False, dlc=100, data=bytes(8)),
        can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(64), is_fd=True),
        can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x181, is_error_frame=True),
        can.Message(arbitration_id=0x181, is_extended_id=True, data=bytes(8)),
        _data_frame(0x7FF, bytes(8)),
    ],
)
def test_odd_objects_give_the_same_fault(frame):
    assert _same(frame) is not None


def test_every_fault_kind_is_covered_and_every_id_has_a_decoder():
    """The table covers the DBC; the cases above reach every kind the reference has."""
    assert set(FIELD_DECODERS) == set(MESSAGE_TYPES) == set(ALL_IDS)
    seen = {
        _same(f)
        for f in [
            _data_frame(0x7FF, bytes(8)),
            _data_frame(0x181, bytes(3)),
            _data_frame(0x181, bytes(8)),
            _data_frame(0x181, p.apply_crc(0x181, bytes([0, 0xF0, 0, 0, 0, 0, 0, 0]))),
            _data_frame(0x181, p.apply_crc(0x181, bytes([0, 0, 0, 0, 0, 0x80, 0, 0]))),
            can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True, dlc=8),
            can.Message(arbitration_id=0x181, is_error_frame=True),
            can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8), is_fd=True),
            _list_data_frame(),
            object(),
        ]
    }
    assert seen == set(FrameFaultKind)


# --- encoding: the cycle's frames, bit for bit


def _same_frame(fast: can.Message, reference: can.Message) -> None:
    for attr in (
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
        "dlc",
        "channel",
        "timestamp",
    ):
        assert getattr(fast, attr) == getattr(reference, attr), attr
    assert type(fast.data) is type(reference.data)
    assert fast.data == reference.data


@SETTINGS
@given(counter=st.integers(0, 255))
def test_sync_frame_equals_encode(counter):
    _same_frame(encode_sync(counter), encode(Sync(counter)))


spool_values = st.one_of(
    st.floats(-1.0, 1.0),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5 / 32767, -0.5 / 32767, 1.5 / 32767]),
    st.floats(-1.0, 1.0).map(lambda x: round(x * 32767) / 32767),  # on a step
    st.floats(-1.0, 0.9999).map(lambda x: (math.floor(x * 32767) + 0.5) / 32767),  # halfway
)


@SETTINGS
@given(
    mode=st.sampled_from(ValveMode),
    spool_1=spool_values,
    spool_2=spool_values,
    counter=st.integers(0, 15),
    sync=st.integers(0, 255),
)
def test_command_frames_equal_encode(mode, spool_1, spool_2, counter, sync):
    fast = encode_commands(mode, spool_1, spool_2, counter, sync)
    reference = [
        encode(ValveCommand(1, mode, spool_1, counter, sync)),
        encode(ValveCommand(2, mode, spool_2, counter, sync)),
    ]
    assert len(fast) == 2
    for f, r in zip(fast, reference, strict=True):
        _same_frame(f, r)


@pytest.mark.parametrize(
    "args",
    [
        (ValveMode.ACTIVE, math.nan, 0.0, 0, 0),
        (ValveMode.ACTIVE, 0.0, math.inf, 0, 0),
        (ValveMode.ACTIVE, 1.0001, 0.0, 0, 0),
        (ValveMode.ACTIVE, 0.0, -1.5, 0, 0),
        (ValveMode.ACTIVE, 0.0, 0.0, 16, 0),
        (ValveMode.ACTIVE, 0.0, 0.0, 0, 256),
        (ValveMode.ACTIVE, 0.0, 0.0, -1, 0),
        (1, 0.0, 0.0, 0, 0),
        (ValveMode.ACTIVE, "0.5", 0.0, 0, 0),
    ],
)
def test_commands_encode_refuses_raise_the_same(args):
    mode, s1, s2, counter, sync = args
    with pytest.raises(ValueError) as expected:
        encode(ValveCommand(1, mode, s1, counter, sync))
        encode(ValveCommand(2, mode, s2, counter, sync))
    with pytest.raises(ValueError) as got:
        encode_commands(mode, s1, s2, counter, sync)
    assert str(got.value) == str(expected.value)


@pytest.mark.parametrize("spool", [0, 1, -1, np.float64(0.25), np.float32(-0.5), True])
def test_commands_off_the_fast_path_equal_encode(spool):
    """Ints, numpy floats, a bool: encode takes them, so the fast encoder does (by encode)."""
    fast = encode_commands(ValveMode.ACTIVE, spool, 0.5, 3, 200)
    _same_frame(fast[0], encode(ValveCommand(1, ValveMode.ACTIVE, spool, 3, 200)))
    _same_frame(fast[1], encode(ValveCommand(2, ValveMode.ACTIVE, 0.5, 3, 200)))


@pytest.mark.parametrize("counter", [-1, 256, 1.0, None])
def test_sync_encode_refuses_raise_the_same(counter):
    with pytest.raises(ValueError) as expected:
        encode(Sync(counter))
    with pytest.raises(ValueError) as got:
        encode_sync(counter)
    assert str(got.value) == str(expected.value)


def _as_record(frame: can.Message) -> tuple[int, bytes]:
    """A classic frame as SocketCAN's can_frame carries it: (can_id with flags, data)."""
    from rig.canframe import FRAME, encode_record

    can_id, length, data = FRAME.unpack(encode_record(frame))
    return can_id, data[:length]


def _classic(kwargs) -> bool:
    return not kwargs.get("is_fd") and len(kwargs.get("data") or b"") <= 8


@SETTINGS
@given(kwargs=frame_kwargs)
def test_a_frame_as_a_can_frame_record_decodes_as_the_frame(kwargs):
    """Random classic frames (the rig's ids and others, 11 and 29 bit, error and remote
    frames, any bytes), and the rig's messages valid and corrupted: the record's
    fields (or fault) are the frame's, and the bus load counts them alike."""
    from rig.busload import BusLoadMeter
    from rig.protocol.fast import decode_record_fields

    frame = can.Message(**kwargs)
    if not _classic(kwargs) or frame.is_fd or frame.dlc != len(frame.data):
        return  # not a frame a can_frame carries as it is
    try:
        _as_record(frame)
    except ValueError:  # an id out of its range: not a frame on a bus
        return
    assert decode_record_fields(*_as_record(frame)) == decode_fields(frame)
    by_frame, by_record = BusLoadMeter(), BusLoadMeter()
    by_frame.add(frame)
    by_record.add_record(*_as_record(frame))
    assert by_frame._counts == by_record._counts and by_frame._samples == by_record._samples


@SETTINGS
@given(m=protected, data=st.data())
def test_a_corrupted_message_as_a_record_gives_the_same_fault(m, data):
    from rig.protocol.fast import decode_record_fields

    frame = encode(m)
    raw = bytearray(frame.data)
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= 1 << data.draw(st.integers(0, 7))
    bad = _data_frame(frame.arbitration_id, bytes(raw))
    assert decode_record_fields(*_as_record(bad)) == decode_fields(bad)
    assert decode_record_fields(*_as_record(frame)) == decode_fields(frame)


@SETTINGS
@given(kwargs=frame_kwargs)
def test_as_record_is_the_can_frame_record_and_a_batch_counts_as_one_by_one(kwargs):
    """`as_record` gives what a can_frame record of the frame carries; the bus load of
    a batch of records (`add_records`) is that of `add_record` one by one."""
    from rig.busload import BusLoadMeter

    frame = can.Message(**kwargs)
    if not _classic(kwargs) or frame.is_fd or frame.dlc != len(frame.data):
        return
    try:
        expected = _as_record(frame)
    except ValueError:
        return
    if not frame.is_remote_frame:  # (a remote frame's record: dlc zeros, no data)
        assert p.as_record(frame) == expected
    records = [expected, p.as_record(encode(Sync(3)))] * 70  # past one sample
    one_by_one, batch = BusLoadMeter(), BusLoadMeter()
    for record in records:
        one_by_one.add_record(*record)
    batch.add_records(records)
    one_by_one._measure()
    batch._measure()
    assert one_by_one._counts == batch._counts and one_by_one._samples == batch._samples


@SETTINGS
@given(counter=st.integers(0, 255))
def test_the_sync_record_is_the_sync_frames(counter):
    assert p.encode_sync_record(counter) == p.as_record(encode(Sync(counter)))
    assert type(p.encode_sync_record(counter)[1]) is bytes


@SETTINGS
@given(
    mode=st.sampled_from(ValveMode),
    spool_1=spool_values,
    spool_2=spool_values,
    counter=st.integers(0, 15),
    sync=st.integers(0, 255),
)
def test_command_records_are_the_command_frames(mode, spool_1, spool_2, counter, sync):
    records = p.encode_command_records(mode, spool_1, spool_2, counter, sync)
    assert records == [
        p.as_record(encode(ValveCommand(v, mode, s, counter, sync)))
        for v, s in ((1, spool_1), (2, spool_2))
    ]
    assert all(type(data) is bytes for _, data in records)


@pytest.mark.parametrize("spool", [0, -1, np.float64(0.25), True])
def test_command_records_off_the_fast_path_equal_encode(spool):
    assert p.encode_command_records(ValveMode.ACTIVE, spool, 0.5, 3, 200) == [
        p.as_record(encode(ValveCommand(1, ValveMode.ACTIVE, spool, 3, 200))),
        p.as_record(encode(ValveCommand(2, ValveMode.ACTIVE, 0.5, 3, 200))),
    ]


@SETTINGS
@given(
    mode=st.sampled_from(ValveMode),
    spool_1=spool_values,
    spool_2=spool_values,
    counter=st.integers(0, 15),
    sync=st.integers(0, 255),
)
def test_raw_records_are_the_records_packed(mode, spool_1, spool_2, counter, sync):
    """The SYNC's and both commands' `struct can_frame`s (what the bus I/O writes
    raw) are their records packed, bit for bit encode's frames."""
    assert (
        p.encode_sync_raw(sync)
        == p.SYNC_RAW_RECORDS[sync]
        == RECORD.pack(*(lambda i, d: (i, len(d), d))(*p.as_record(encode(Sync(sync)))))
    )
    raw = p.encode_commands_raw(mode, spool_1, spool_2, counter, sync)
    assert raw == b"".join(
        RECORD.pack(i, len(d), d)
        for i, d in (
            p.as_record(encode(ValveCommand(v, mode, s, counter, sync)))
            for v, s in ((1, spool_1), (2, spool_2))
        )
    )


@pytest.mark.parametrize("spool", [0, -1, np.float64(0.25), True])
def test_raw_commands_off_the_fast_path_equal_encode(spool):
    assert p.encode_commands_raw(ValveMode.ACTIVE, spool, 0.5, 3, 200) == b"".join(
        RECORD.pack(i, len(d), d)
        for i, d in p.encode_command_records(ValveMode.ACTIVE, spool, 0.5, 3, 200)
    )


def test_record_encoders_refuse_what_encode_refuses():
    with pytest.raises(ValueError, match="counter"):
        p.encode_sync_record(256)
    with pytest.raises(ValueError):
        p.encode_command_records(ValveMode.ACTIVE, math.nan, 0.0, 0, 0)
    with pytest.raises(ValueError, match="counter"):
        p.encode_sync_raw(256)
    with pytest.raises(ValueError):
        p.encode_commands_raw(ValveMode.ACTIVE, 0.0, math.nan, 0, 0)


@SETTINGS
@given(m=messages)
def test_a_message_builder_builds_what_its_class_does(m):
    """The builder the bus I/O keeps samples with: the same type, fields, equality and
    hash as the class's own constructor, still frozen."""
    import dataclasses

    from rig.protocol.messages import message_builder

    cls = type(m)
    build = message_builder(cls)
    fields = astuple(m)
    built = build(*fields)
    assert type(built) is cls and built == cls(*fields) == m and hash(built) == hash(m)
    assert astuple(built) == fields
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.counter = 0  # type: ignore[misc]


def test_the_message_builders_are_fast_ones_for_what_the_read_keeps():
    from rig.protocol.messages import message_builder

    for cls in (p.TransducerSample, p.ValvePressure, p.ValveStatus, p.HpuStatus):
        assert message_builder(cls) is not cls
    assert message_builder(Sync) is Sync  # one field: the class itself


def test_the_counter_checker_is_check_counter_over_every_pair():
    """`CounterMonitor`'s bound check, which writes check_counter's comparison out, gives
    its outcome for every previous and current counter, and its tallies count them."""
    for previous in [None, *range(16)]:
        for current in range(16):
            monitor = p.CounterMonitor()
            check = monitor.checker("s")
            if previous is not None:
                check(previous)
            expected = p.check_counter(previous, current)
            assert check(current) == expected
            assert monitor.check("s", (current + 1) % 16) == (p.CounterCheck.OK, 0)
            counts = monitor.counts("s")
            assert counts[expected[0]] >= 1 and monitor.skipped("s") == expected[1]
            assert monitor.last("s") == (current + 1) % 16
            monitor.forget("s")
            assert monitor.last("s") is None and check(3) == (p.CounterCheck.FIRST, 0)
