"""rig.lockstep_bus: the in-process bus lockstep runs on, as python-can's virtual bus
with ``preserve_timestamps=True`` behaves (each frame to every other bus on the
channel, in order, with its sender's time stamp), over raw records."""

from __future__ import annotations

import can
import pytest

from rig import protocol
from rig.canframe import encode_record
from rig.lockstep_bus import INTERFACE, LockstepBus
from rig.protocol import RECORD, Sync, ValveCommand, ValveMode


def frame_key(frame: can.Message) -> tuple:
    """What a frame is, time stamp included: the fields two frames are compared by
    (tests/test_simulator_fast.py too)."""
    return (
        frame.arbitration_id,
        frame.is_extended_id,
        frame.is_error_frame,
        frame.is_remote_frame,
        frame.dlc,
        bytes(frame.data),
        frame.timestamp,
    )


def _all(bus: can.BusABC) -> list[can.Message]:
    frames = []
    while (frame := bus.recv(timeout=0.0)) is not None:
        frames.append(frame)
    return frames


def _frames() -> list[can.Message]:
    command = protocol.encode(ValveCommand(1, ValveMode.ACTIVE, 0.25, 3, 7))
    command.timestamp = 0.125
    return [
        protocol.encode(Sync(7)),
        command,
        can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02", timestamp=2.5),
        can.Message(is_error_frame=True, arbitration_id=0x008, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x202, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b""),
    ]


@pytest.mark.parametrize("interface", [INTERFACE, "virtual"])
def test_frames_cross_as_on_pythons_virtual_bus(interface: str) -> None:
    """The same frames, sent on either bus, arrive alike: ids, flags, data, stamps."""
    channel = f"test_lockstep_bus-{interface}"
    with (
        can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as a,
        can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as b,
        can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as c,
    ):
        for frame in _frames():
            a.send(frame)
        for bus in (b, c):
            got = _all(bus)
            assert [frame_key(f) for f in got] == [frame_key(f) for f in _frames()]
            assert all(f.channel == channel for f in got)
        assert a.recv(timeout=0.0) is None  # not its own frames


def test_the_bus_opens_by_its_interface_name_and_a_channel_is_its_own() -> None:
    with (
        can.Bus(interface=INTERFACE, channel="one") as one,
        can.Bus(interface=INTERFACE, channel="one") as also_one,
        can.Bus(interface=INTERFACE, channel="two") as two,
    ):
        assert isinstance(one, LockstepBus)
        one.send(protocol.encode(Sync(1)))
        assert also_one.pending == 1 and two.pending == 0 and one.pending == 0


def test_raw_records_both_ways_with_their_time_stamps() -> None:
    frames = _frames()
    records = b"".join(encode_record(f) for f in frames)
    stamps = [0.5 + i for i in range(len(frames))]
    with LockstepBus("raw") as plant, LockstepBus("raw") as controller:
        plant.send_raw(records, stamps)
        assert controller.drain_raw() == records
        assert controller.drain_raw() == b""
        plant.send_raw(records[:32], stamps[:2])
        plant.send_raw(records[32:48])  # no stamps: 0.0, as a Message made without one
        first = controller.recv(timeout=0.0)
        assert first is not None and first.timestamp == 0.5 and first.arbitration_id == 0x080
        rest = _all(controller)
        assert [f.timestamp for f in rest] == [1.5, 0.0]
        assert [frame_key(f)[:6] for f in rest] == [frame_key(f)[:6] for f in frames[1:3]]
        controller.send_raw(records[:16])
        assert plant.pending == 1 and controller.pending == 0


def test_own_frames_on_request_and_filters() -> None:
    with (
        LockstepBus("own", receive_own_messages=True) as bus,
        LockstepBus("own", can_filters=[{"can_id": 0x080, "can_mask": 0x7FF}]) as other,
    ):
        bus.send(protocol.encode(Sync(1)))
        bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00"))
        assert [f.arbitration_id for f in _all(bus)] == [0x080, 0x123]
        assert [f.arbitration_id for f in _all(other)] == [0x080]


def test_what_a_classic_record_cannot_carry_is_refused_and_nothing_goes() -> None:
    with LockstepBus("refused") as a, LockstepBus("refused") as b:
        with pytest.raises(ValueError, match="CAN FD"):
            a.send(can.Message(arbitration_id=0x100, is_fd=True, data=bytes(12)))
        with pytest.raises(ValueError, match="out of range"):
            a.send(can.Message(arbitration_id=0x800, is_extended_id=False, data=b""))
        with pytest.raises(ValueError, match="no whole records"):
            a.send_raw(bytes(20))
        with pytest.raises(ValueError, match="1 records, 2 time stamps"):
            a.send_raw(RECORD.pack(0x80, 1, b"\x01"), [0.0, 1.0])
        assert b.pending == 0


def test_a_bus_shut_down_leaves_its_channel_and_refuses_calls() -> None:
    a = LockstepBus("closing")
    b = LockstepBus("closing")
    a.shutdown()
    b.send(protocol.encode(Sync(2)))  # nobody else: nothing kept
    with pytest.raises(can.CanOperationError, match="shut down"):
        a.send(protocol.encode(Sync(1)))
    with pytest.raises(can.CanOperationError, match="shut down"):
        a.drain_raw()
    b.shutdown()
    with LockstepBus("closing") as c:
        assert c.pending == 0
