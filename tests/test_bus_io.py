"""controller.bus_io: which samples a cycle's read keeps (angles and chamber pressures),
over a python-can virtual bus, and the bus load it counts."""

from __future__ import annotations

import uuid

import can
import pytest

from controller.bus_io import BusIO
from rig import protocol
from rig.busload import data_frame_bits
from rig.protocol import Axis, TransducerSample, TransducerStatus, ValvePressure


@pytest.fixture
def buses():
    channel = f"busio-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel) as ours,
        can.Bus(interface="virtual", channel=channel) as node,
    ):
        yield BusIO(ours), node


def sample(axis: Axis, angle: float, counter: int, sync: int) -> can.Message:
    return protocol.encode(TransducerSample(axis, angle, TransducerStatus.OK, counter, sync))


def test_a_sample_one_sync_late_is_kept_apart_older_ones_are_dropped(buses):
    io, node = buses
    io.last_sync_counter = 10
    node.send(sample(Axis.ALPHA, 0.01, 1, 9))  # one SYNC late: usable, one period older
    node.send(sample(Axis.BETA, 0.02, 1, 8))  # two late: dropped
    inbox = io.read()
    assert Axis.ALPHA not in inbox.samples and inbox.late[Axis.ALPHA].angle_rad == pytest.approx(
        0.01, abs=1e-4
    )
    assert Axis.BETA not in inbox.samples and Axis.BETA not in inbox.late
    assert io.late_samples == 1
    assert io.rejected["BETA: stale sample (answers an older SYNC)"] == 1
    assert io.e2e_errors == 0  # late is a timing matter, not corruption


def test_a_fresh_sample_wins_over_a_late_one(buses):
    io, node = buses
    io.last_sync_counter = 0  # the previous SYNC wraps to 255
    node.send(sample(Axis.ALPHA, 0.01, 1, 255))
    node.send(sample(Axis.ALPHA, 0.02, 2, 0))
    inbox = io.read()
    assert inbox.samples[Axis.ALPHA].sync_counter == 0 and Axis.ALPHA not in inbox.late
    # and once fresh, a late one read after it in the same cycle is not kept
    node.send(sample(Axis.BETA, 0.03, 1, 0))
    node.send(sample(Axis.BETA, 0.04, 2, 255))
    inbox = io.read()
    assert inbox.samples[Axis.BETA].angle_rad == pytest.approx(0.03, abs=1e-4)
    assert Axis.BETA not in inbox.late


def pressure(
    valve: int, counter: int, sync: int, status: TransducerStatus = TransducerStatus.OK
) -> can.Message:
    return protocol.encode(ValvePressure(valve, status, 3.6e6 + valve, 3.4e6, counter, sync))


def test_chamber_pressures_are_taken_as_the_angle_samples_are(buses):
    """Fresh (this cycle's SYNC) into `pressures`; one SYNC late apart, in
    `late_pressures`, only for a valve with no fresh one; older, or not OK, nowhere."""
    io, node = buses
    io.last_sync_counter = 20
    node.send(pressure(1, 1, 20))
    node.send(pressure(2, 1, 19))  # one late
    inbox = io.read()
    assert inbox.pressures[1].pressure_a_pa == pytest.approx(3.6e6, abs=500)
    assert inbox.pressures[1].sync_counter == 20 and 1 not in inbox.late_pressures
    assert 2 not in inbox.pressures and inbox.late_pressures[2].sync_counter == 19
    assert io.late_pressures == 1 and io.late_samples == 0
    # next cycle: a late one after the fresh one is not kept, two late ones are dropped
    io.last_sync_counter = 21
    node.send(pressure(2, 2, 21))
    node.send(pressure(2, 3, 20))
    node.send(pressure(1, 2, 19))
    inbox = io.read()
    assert inbox.pressures[2].sync_counter == 21 and not inbox.late_pressures
    assert 1 not in inbox.pressures
    assert io.rejected["VALVE_PRESSURE_1: stale sample (answers an older SYNC)"] == 1
    assert io.e2e_errors == 0  # late is a timing matter
    # a sensor in ERROR gives no sample; a repeated counter is an E2E error
    io.last_sync_counter = 22
    node.send(pressure(1, 3, 22, TransducerStatus.ERROR))
    node.send(pressure(2, 3, 22))  # valve 2's counter was 3 already
    inbox = io.read()
    assert inbox.pressures == {} and inbox.late_pressures == {}
    assert io.rejected["VALVE_PRESSURE_1: status ERROR"] == 1
    assert io.rejected["VALVE_PRESSURE_2: repeated counter"] == 1
    assert io.take_e2e_errors() == 1
    # the angle streams are apart: their late count and samples are untouched
    assert io.late_samples == 0 and inbox.samples == {}


def test_a_pressure_frame_with_a_bad_crc_or_length_is_an_e2e_error(buses):
    io, node = buses
    io.last_sync_counter = 5
    bad = pressure(1, 1, 5)
    bad.data[0] ^= 0x01
    node.send(bad)
    padded = pressure(2, 1, 5)
    node.send(can.Message(arbitration_id=padded.arbitration_id, is_extended_id=False,
                          data=bytes(padded.data) + b"\x00"))  # fmt: skip
    inbox = io.read()
    assert inbox.pressures == {}
    assert io.frame_faults == {"bad CRC": 1, "wrong length": 1}
    assert io.take_e2e_errors() == 2


def test_every_frame_read_or_sent_is_counted_for_the_bus_load(buses):
    io, node = buses
    io.last_sync_counter = 3
    received = [sample(Axis.ALPHA, 0.01, 1, 3), pressure(1, 1, 3), pressure(2, 1, 3)]
    for frame in received:
        node.send(frame)
    io.read()
    sent = [protocol.encode(protocol.Sync(4))] * 3
    io.write(sent)
    load = io.bus_load.report(1e-3, 1e6, protocol.message_name)
    by_name = {m.name: m for m in load.messages}
    assert {n: m.frames for n, m in by_name.items()} == {
        "SYNC": 3,
        "TRANSDUCER_ALPHA": 1,
        "VALVE_PRESSURE_1": 1,
        "VALVE_PRESSURE_2": 1,
    }
    assert load.frames_per_ms == pytest.approx(6.0)
    for frame in received:
        m = by_name[protocol.message_name(frame.arbitration_id)]
        assert m.bits_each == data_frame_bits(frame.arbitration_id, bytes(frame.data))
    sync_bits = data_frame_bits(protocol.SYNC_ID, b"\x04")
    assert by_name["SYNC"].share == pytest.approx(3 * sync_bits / 1e3)


class _BrokenBus(can.BusABC):
    """A bus whose socket died (socketcand daemon gone): send and recv raise OSError."""

    def __init__(self) -> None:
        super().__init__(channel="broken")

    def send(self, msg, timeout=None):
        raise BrokenPipeError(32, "Broken pipe")

    def _recv_internal(self, timeout):
        raise ConnectionResetError(104, "Connection reset by peer")


def test_a_dead_socket_is_a_lost_link_named_never_raised():
    """A read that raises is a lost link, named with the error (the safety layer's
    BUS_LINK_LOST cause); a send that raises is a bus error. Neither raises here."""
    bus = _BrokenBus()
    io = BusIO(bus)
    inbox = io.read()
    assert inbox.frames == 0 and io.link_errors == 1
    assert inbox.link_error == "ConnectionResetError: [Errno 104] Connection reset by peer"
    assert io.frame_faults == {}
    # the link is lost this cycle: its failed sends are the lost link's, not bus errors
    io.write([sample(Axis.ALPHA, 0.0, 0, 0)])
    assert io.send_errors == 1 and io.take_bus_errors() == 0
    assert io.bus_load.frames == 0  # a frame that never left takes no bus time
    assert io.read().link_error is not None and io.link_errors == 2
    bus.shutdown()


def test_a_failed_send_on_a_live_link_is_a_bus_error():
    class _SendsFail(_BrokenBus):
        def _recv_internal(self, timeout):
            return None, False

    bus = _SendsFail()
    io = BusIO(bus)
    assert io.read().link_error is None
    io.write([sample(Axis.ALPHA, 0.0, 0, 0), sample(Axis.BETA, 0.0, 0, 0)])
    assert io.send_errors == 2 and io.take_bus_errors() == 2 and io.take_bus_errors() == 0
    bus.shutdown()


class _ScriptedBus(can.BusABC):
    """A bus that hands out given frames, then nothing."""

    def __init__(self, frames: list[can.Message]) -> None:
        super().__init__(channel="scripted")
        self.frames = list(frames)

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return (self.frames.pop(0) if self.frames else None), False


def test_error_frames_are_bus_errors_and_our_ids_from_another_node_are_foreign():
    """An error frame (a CAN error, or a socketcand line the transport could not parse)
    counts as a bus error, not an E2E error; a SYNC or valve command on the bus is
    another commander's, named by its id; the good frame after them is used."""
    from rig.protocol import ValveCommand, ValveMode, encode

    form_error = can.Message(
        is_error_frame=True, arbitration_id=0x008, is_extended_id=True,
        data=bytes([0, 0, 0x02, 0, 0, 0, 0, 0]),
    )  # fmt: skip
    foreign = encode(ValveCommand(2, ValveMode.ACTIVE, 0.5, 3, 7))
    bus = _ScriptedBus([form_error, form_error, foreign, sample(Axis.ALPHA, 0.01, 0, 0)])
    io = BusIO(bus)
    inbox = io.read()
    assert io.bus_errors == 2 and io.e2e_errors == 0 and io.take_bus_errors() == 2
    assert inbox.foreign_frame == 0x202 and io.foreign_frames == 1
    assert inbox.samples[Axis.ALPHA].angle_rad == pytest.approx(0.01, abs=1e-4)
    assert io.read().foreign_frame is None  # said for the cycle it came in
    bus.shutdown()


def test_the_bus_io_keeps_the_counters_of_what_it_sends(buses):
    """The SYNC counter wraps at 256, each pair of valve commands carries the next
    command counter and the SYNC of its cycle, and the next read expects that SYNC;
    a late sample's age is the gap between the last two SYNCs sent."""
    io, node = buses
    io.sync_counter = protocol.SYNC_COUNTER_MODULUS - 1
    io.send_sync()
    sync = protocol.decode(node.recv(timeout=1.0))
    assert sync.counter == 0 and io.sync_counter == 0
    io.send_commands(protocol.ValveMode.ACTIVE, (0.25, -0.5))
    commands = [protocol.decode(node.recv(timeout=1.0)) for _ in range(2)]
    assert [(c.valve, c.sync_counter) for c in commands] == [(1, 0), (2, 0)]
    assert commands[0].counter == commands[1].counter == io.command_counter == 1
    assert commands[0].spool == pytest.approx(0.25, abs=1e-4)
    assert io.last_sync_counter == 0
    io.send_sync(periods=4)  # three deadlines skipped before this cycle
    node.recv(timeout=1.0)
    assert io.read().late_age_periods == 4
    io.send_sync()
    node.recv(timeout=1.0)
    assert io.read().late_age_periods == 1


class _BatchBus(can.BusABC):
    """A virtual bus that also offers the batch calls (as rig.canframe's bus does):
    `drain` every waiting frame, `send_many` all frames or none (`fail` set: none)."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel)
        self.fail = False
        self.batches: list[int] = []
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self._bus.recv(timeout), True

    def drain(self):
        frames = []
        while (frame := self._bus.recv(0.0)) is not None:
            frames.append(frame)
        return frames

    def send_many(self, msgs):
        if self.fail:
            raise can.CanOperationError("link lost: test")
        self.batches.append(len(msgs))
        for msg in msgs:
            self._bus.send(msg)
        return len(msgs)

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


def test_a_bus_with_batch_calls_is_drained_and_written_with_them():
    """One cycle: the same inbox from `drain` as one frame at a time would give; the
    valve commands in one `send_many` (the SYNC alone, one frame); a failed batch
    counted per frame, as sends one by one are."""
    channel = f"busio-{uuid.uuid4().hex}"
    with _BatchBus(channel) as ours, can.Bus(interface="virtual", channel=channel) as node:
        io = BusIO(ours)
        io.last_sync_counter = 10
        node.send(sample(Axis.ALPHA, 0.01, 1, 10))
        node.send(sample(Axis.BETA, 0.02, 1, 9))
        inbox = io.read()
        assert inbox.frames == 2 and inbox.samples[Axis.ALPHA].angle_rad == pytest.approx(0.01)
        assert Axis.BETA in inbox.late and io.late_samples == 1
        io.send_sync()
        io.send_commands(protocol.ValveMode.ACTIVE, (0.1, 0.2))
        assert ours.batches == [2]
        assert [protocol.decode(node.recv(1.0)).__class__.__name__ for _ in range(3)] == [
            "Sync", "ValveCommand", "ValveCommand",
        ]  # fmt: skip
        ours.fail = True
        io.send_commands(protocol.ValveMode.NULL, (0.0, 0.0))
        assert (io.send_errors, io.bus_errors) == (2, 2)


@pytest.mark.parametrize("others, commands", [(0, 0), (1, 0), (2, 0), (1, 1)])
def test_the_sends_count_for_the_bus_load_as_add_plain_does_as_the_sampling_slows(others, commands):
    """The SYNC and both commands sent as records are counted inline (their data sliced
    only for a frame kept to measure): the same counts, the same frames kept and the
    same stride as `BusLoadMeter.add_plain` of each record as sent, across the sampling
    slowing down (every frame kept at first: it halves after 4096), whichever of the
    three frames it slows down on (frames of another id counted first: `others`), and
    valve 2's command after it one to keep at the old stride only (`commands` of it
    counted first: (1, 1) slows down on valve 1's with an odd count of valve 2's)."""
    from rig.busload import BusLoadMeter
    from rig.lockstep_bus import INTERFACE

    channel = f"busio-load-{uuid.uuid4().hex}"
    with (
        can.Bus(interface=INTERFACE, channel=channel) as bus,
        can.Bus(interface=INTERFACE, channel=channel) as node,
    ):
        io = BusIO(bus)
        io.bus_load = BusLoadMeter(sample_every=1)
        reference = BusLoadMeter(sample_every=1)
        for meter in (io.bus_load, reference):
            for _ in range(others):
                meter.add_plain(0x7FF, b"")
            for _ in range(commands):
                meter.add_plain(protocol.VALVE_CMD_IDS[2], bytes(8))
        for k in range(6000):
            io.send_sync()
            io.send_commands(protocol.ValveMode.ACTIVE, (0.001 * (k % 7), -0.25))
            records = node.drain_raw()
            assert len(records) == 48
            for i in range(0, 48, 16):
                can_id, length, data = protocol.RECORD.unpack_from(records, i)
                reference.add_plain(can_id, data[:length])
        assert io.bus_load._counts == reference._counts
        assert io.bus_load._pending == reference._pending
        assert io.bus_load._stride == reference._stride >= 4  # it slowed down, twice
