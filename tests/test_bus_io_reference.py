"""controller.bus_io's read, held to the reference it replaced: the same inbox and the
same counters as a read that decodes each frame with `rig.protocol.decode` (typed
messages, dispatched by type), over random cycles of frames: valid samples, repeated
and skipped counters, late and stale samples, bad statuses, status and HPU frames,
foreign commands, corrupted frames, unknown ids, error frames and random bytes.

Each example is a run of cycles; each cycle is one read over a python-can virtual bus
(no clock: the frames are queued before the read), with the SYNC the samples answer
set by hand as `send_commands` sets it."""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import replace

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import bus_io
from controller.bus_io import BusIO, Inbox
from rig import protocol
from rig.protocol import (
    Axis,
    CounterCheck,
    FrameFault,
    FrameFaultKind,
    HpuStatus,
    TransducerSample,
    TransducerStatus,
    ValvePressure,
    ValveStatus,
)
from rig.protocol.raw import RECORD
from tests.test_protocol import frame_kwargs, hpu_statuses, protected, valve_statuses


class ReferenceBusIO(BusIO):
    """The read as it was before rig.protocol.fast: python-can's `recv` until the bus is
    empty and `protocol.decode` per frame, dispatched by the typed message. Its own
    `read`, not BusIO's: only the counters' bookkeeping (`_counter_ok`, the
    CounterMonitor) and the bus load's meter are shared, so a divergence of the
    one-pass read (BusIO._take) from the definition shows here. `accepted` counts the
    frames it decoded (checked, so that the reference cannot go unused again)."""

    accepted = 0

    def read(self) -> Inbox:
        inbox = self.inbox
        inbox.clear()
        inbox.late_age_periods = self._sync_gap_periods
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            inbox.frames += 1
            self.bus_load.add(frame)
            self._accept(frame, inbox)
        return inbox

    def _accept(self, frame: can.Message, inbox: Inbox) -> None:
        self.accepted += 1
        decoded = protocol.decode(frame)
        if isinstance(decoded, FrameFault):
            kind = decoded.kind
            self.frame_faults[kind.value] += 1
            if kind is FrameFaultKind.ERROR_FRAME:
                self.bus_errors += 1
            elif kind is not FrameFaultKind.UNKNOWN_ID:
                self.e2e_errors += 1
            return
        if isinstance(decoded, TransducerSample):
            axis = decoded.axis
            if self._ref_take(axis.name, decoded, axis, inbox.samples, inbox.late):
                self.late_samples += 1
        elif isinstance(decoded, ValvePressure):
            valve = decoded.valve
            stream = f"VALVE_PRESSURE_{valve}"
            if self._ref_take(stream, decoded, valve, inbox.pressures, inbox.late_pressures):
                self.late_pressures += 1
        elif isinstance(decoded, ValveStatus):
            if self._counter_ok(f"VALVE_STATUS_{decoded.valve}", decoded.counter):
                inbox.valve_status[decoded.valve] = decoded
        elif isinstance(decoded, HpuStatus):
            if self._counter_ok("HPU_STATUS", decoded.counter):
                inbox.hpu = decoded
        else:
            self.foreign_frames += 1
            inbox.foreign_frame = frame.arbitration_id

    def _ref_take(self, stream, sample, key, fresh, late) -> bool:
        if not self._counter_ok(stream, sample.counter):
            return False
        if sample.status is not TransducerStatus.OK:
            self.rejected[f"{stream}: status {sample.status.name}"] += 1
            return False
        expected_sync = self.last_sync_counter
        if expected_sync is not None and sample.sync_counter != expected_sync:
            previous = (expected_sync - 1) % protocol.SYNC_COUNTER_MODULUS
            if sample.sync_counter == previous and key not in fresh:
                late[key] = sample
                return True
            self.rejected[f"{stream}: stale sample (answers an older SYNC)"] += 1
            return False
        fresh[key] = sample
        late.pop(key, None)
        return False


STREAMS = [a.name for a in Axis] + [
    f"{kind}_{v}" for kind in ("VALVE_PRESSURE", "VALVE_STATUS") for v in (1, 2)
]
STREAMS.append("HPU_STATUS")


def _state(io: BusIO, inbox: Inbox) -> tuple:
    return (
        dict(inbox.samples),
        dict(inbox.late),
        dict(inbox.pressures),
        dict(inbox.late_pressures),
        dict(inbox.valve_status),
        inbox.hpu,
        inbox.frames,
        inbox.link_error,
        inbox.foreign_frame,
        inbox.late_age_periods,
        dict(io.frame_faults),
        dict(io.rejected),
        dict(io.lost_frames),
        io.e2e_errors,
        io.bus_errors,
        io.foreign_frames,
        io.late_samples,
        io.late_pressures,
        io.bus_load.frames,
        {s: (io.counters.last(s), io.counters.counts(s), io.counters.skipped(s)) for s in STREAMS},
    )


def _near_sync(sync: int) -> st.SearchStrategy[int]:
    """A sync counter that answers this cycle's SYNC, the one before, or an older one."""
    return st.sampled_from([sync, (sync - 1) % 256, (sync - 2) % 256, (sync + 7) % 256])


@st.composite
def cycle_frames(draw, sync: int) -> list[can.Message]:
    """One cycle's traffic: mostly valid frames with nearby counters, some garbage."""
    frames = []
    for _ in range(draw(st.integers(0, 8))):
        choice = draw(st.integers(0, 9))
        if choice <= 5:  # a valid protected frame, its sync counter near this cycle's
            m = draw(protected)
            if hasattr(m, "sync_counter") and not isinstance(m, protocol.ValveCommand):
                m = replace(m, sync_counter=draw(_near_sync(sync)))
            m = replace(m, counter=draw(st.integers(0, 3)))  # repeats and skips come up
            frames.append(protocol.encode(m))
        elif choice == 6:  # a valid frame corrupted: one bit flipped
            frame = protocol.encode(draw(protected))
            data = bytearray(frame.data)
            bit = draw(st.integers(0, 8 * len(data) - 1))
            data[bit // 8] ^= 1 << (bit % 8)
            frames.append(
                can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, data=data)
            )
        elif choice == 7:  # anything python-can makes: error, remote, FD, extended, unknown
            frames.append(can.Message(**draw(frame_kwargs)))
        elif choice == 8:  # random bytes under one of the rig's ids
            lay = draw(st.sampled_from(sorted(protocol.LAYOUTS.values(), key=lambda x: x.name)))
            payload = draw(st.binary(max_size=8))
            frames.append(
                can.Message(arbitration_id=lay.frame_id, is_extended_id=False, data=payload)
            )
        else:  # a frame with a good CRC over random bytes: enum and range checks
            lay = draw(
                st.sampled_from(
                    sorted(
                        (x for x in protocol.LAYOUTS.values() if x.data_ids), key=lambda x: x.name
                    )
                )
            )
            payload = draw(st.binary(min_size=lay.length, max_size=lay.length))
            frames.append(
                can.Message(
                    arbitration_id=lay.frame_id,
                    is_extended_id=False,
                    data=protocol.apply_crc(lay.frame_id, payload),
                )
            )
    return frames


class RecordsBus(can.BusABC):
    """A virtual bus read as rig.canframe's is: `drain_raw`, every waiting frame as one
    `struct can_frame` record (`BusIO.read`'s path for rig.canframe)."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel)
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self._bus.recv(timeout), True

    def drain_raw(self):
        records = []
        while (frame := self._bus.recv(0.0)) is not None:
            can_id, data = protocol.as_record(frame)
            records.append(RECORD.pack(can_id, len(data), data))
        return b"".join(records)

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


def _carried_by_records(frame: can.Message) -> bool:
    """What a can_frame record carries as it is: a classic frame, its data its length."""
    return not frame.is_fd and frame.dlc == len(frame.data) and not frame.is_remote_frame


@settings(deadline=None, max_examples=150)
@given(
    data=st.data(),
    first_sync=st.integers(0, 255),
    cycles=st.integers(1, 6),
    records=st.booleans(),
)
def test_the_read_keeps_and_counts_what_the_reference_read_does(data, first_sync, cycles, records):
    """Frame by frame (python-can's recv) or by records (rig.canframe's drain_raw):
    the same inbox and counts as the reference's."""
    channel = f"busio-ref-{uuid.uuid4().hex}"
    with (
        RecordsBus(channel) if records else can.Bus(interface="virtual", channel=channel) as ours,
        can.Bus(interface="virtual", channel=f"{channel}-ref") as theirs,
        can.Bus(interface="virtual", channel=channel) as node,
        can.Bus(interface="virtual", channel=f"{channel}-ref") as ref_node,
    ):
        fast, reference = BusIO(ours), ReferenceBusIO(theirs)
        sent = 0
        for k in range(cycles):
            sync = (first_sync + k) % 256
            for frame in data.draw(cycle_frames(sync), label=f"cycle {k}"):
                if records and not _carried_by_records(frame):
                    continue
                node.send(frame)
                ref_node.send(frame)
                sent += 1
            # no SYNC answered yet in the first cycle, as at start-up
            expected = None if k == 0 else sync
            fast.last_sync_counter = reference.last_sync_counter = expected
            assert _state(fast, fast.read()) == _state(reference, reference.read())
            assert fast.take_e2e_errors() == reference.take_e2e_errors()
            assert fast.take_bus_errors() == reference.take_bus_errors()
        assert reference.accepted == sent  # the reference decoded every frame itself


def test_the_reference_comparison_sees_every_outcome():
    """The strategy above reaches what it must compare: a repeated counter is rejected
    and counted as an E2E error, a skipped one counts lost frames, alike in both."""
    channel = f"busio-ref-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel) as ours,
        can.Bus(interface="virtual", channel=channel) as node,
    ):
        io = BusIO(ours)
        io.last_sync_counter = 5
        for counter in (1, 1, 4):
            node.send(
                protocol.encode(TransducerSample(Axis.ALPHA, 0.1, TransducerStatus.OK, counter, 5))
            )
        io.read()
        assert io.rejected["ALPHA: repeated counter"] == 1 and io.e2e_errors == 1
        assert io.lost_frames["ALPHA"] == 2
        assert io.counters.counts("ALPHA")[CounterCheck.REPEATED] == 1


# --- the usual cycle's read (BusIO._take's first step, `controller.bus_io._USUAL`)


@contextlib.contextmanager
def _usual_step(on: bool, taken: list[int]):
    """The read with its usual-cycle step (each time it is taken counted in `taken`),
    or without it (`_USUAL` None: the one pass alone)."""
    own = bus_io._USUAL
    assert own is not None  # (a little-endian host: the step is there to test)

    def counted(records):
        taken[0] += 1
        return own[1](records)

    bus_io._USUAL = (own[0], counted) if on else None
    try:
        yield
    finally:
        bus_io._USUAL = own


def _usual_cycle(
    draw, k: int, sync: int, counters: list[int], changes: bool = True
) -> list[can.Message]:
    """One cycle's traffic as the nodes send it: alpha, beta, valve 1's and 2's pressures
    answering this SYNC, each stream's counter one on; now and then one thing changed
    (a repeated or skipped counter, another SYNC, a status not OK, a bit flipped, an
    order swapped, a frame left out, status or other frames after them); `changes`
    False: never."""

    def sample(i: int):
        counters[i] = (counters[i] + 1) % 16
        if i < 2:
            angle = draw(st.floats(-0.5, 0.5))
            return TransducerSample(Axis(i), angle, TransducerStatus.OK, counters[i], sync)
        pa, pb = draw(st.floats(1e5, 2e7)), draw(st.floats(1e5, 2e7))
        return ValvePressure(i - 1, TransducerStatus.OK, pa, pb, counters[i], sync)

    messages = [sample(i) for i in range(4)]
    change = draw(st.integers(0, 14), label=f"change {k}") if changes else 0  # 0, 11+: none
    i = draw(st.integers(0, 3))
    m = messages[i]
    if change == 1:
        messages[i] = replace(m, counter=(m.counter - 1) % 16)  # repeated
    elif change == 2:
        counters[i] = (counters[i] + 2) % 16
        messages[i] = replace(m, counter=counters[i])  # two lost
    elif change == 3:
        messages[i] = replace(m, sync_counter=draw(_near_sync((sync - 1) % 256)))
    elif change == 4:
        messages[i] = replace(m, status=draw(st.sampled_from(list(TransducerStatus)[1:])))
    elif change == 5:
        messages[i], messages[(i + 1) % 4] = messages[(i + 1) % 4], messages[i]
    elif change == 6:
        del messages[i]
    frames = [protocol.encode(m) for m in messages]
    if change == 7:  # one bit flipped
        data = bytearray(frames[i].data)
        bit = draw(st.integers(0, 8 * len(data) - 1))
        data[bit // 8] ^= 1 << (bit % 8)
        frames[i] = can.Message(
            arbitration_id=frames[i].arbitration_id, is_extended_id=False, data=data
        )
    elif change in (8, 9):  # the status frames after the samples (every tenth cycle)
        frames.append(protocol.encode(draw(st.one_of(valve_statuses, hpu_statuses))))
    elif change == 10:  # anything after them
        frames += draw(cycle_frames(sync))
    return frames


def _kept(io: BusIO) -> list[tuple]:
    """The frames its bus load keeps to measure, as (key, id, data) (the frame-by-frame
    read keeps python-can's frames, stamped and named by their bus)."""
    return [
        (e[0], e[1], bytes(e[2])) if len(e) == 3 else (e[0], e[1].arbitration_id, bytes(e[1].data))
        for e in io.bus_load._pending
    ]


def _read_alike(
    draw, first_sync: int, cycles: int, records: bool, taken: list[int], changes: bool = True
) -> None:
    """Usual cycles read three ways: with the usual step, by the one pass alone, by the
    reference; the same inbox and counts each cycle, and the same bus load counted and
    kept to measure by the first two."""
    channel = f"busio-usual-{uuid.uuid4().hex}"

    def bus(name: str) -> can.BusABC:
        if records:
            return RecordsBus(f"{channel}-{name}")
        return can.Bus(interface="virtual", channel=f"{channel}-{name}")

    with (
        bus("usual") as usual_bus,
        bus("pass") as pass_bus,
        can.Bus(interface="virtual", channel=f"{channel}-ref") as theirs,
        can.Bus(interface="virtual", channel=f"{channel}-usual") as node_1,
        can.Bus(interface="virtual", channel=f"{channel}-pass") as node_2,
        can.Bus(interface="virtual", channel=f"{channel}-ref") as node_3,
    ):
        usual, one_pass, reference = BusIO(usual_bus), BusIO(pass_bus), ReferenceBusIO(theirs)
        counters = [draw(st.integers(0, 15)) for _ in range(4)]
        for k in range(cycles):
            sync = (first_sync + k) % 256
            for frame in _usual_cycle(draw, k, sync, counters, changes):
                if records and not _carried_by_records(frame):
                    continue
                for node in (node_1, node_2, node_3):
                    node.send(frame)
            expected = None if k == 0 else sync
            for io in (usual, one_pass, reference):
                io.last_sync_counter = expected
            with _usual_step(False, taken):
                passed = _state(one_pass, one_pass.read())
            with _usual_step(True, taken):
                got = _state(usual, usual.read())
            assert got == passed == _state(reference, reference.read())
            assert usual.take_e2e_errors() == reference.take_e2e_errors()
            assert usual.take_bus_errors() == reference.take_bus_errors()
            assert usual.bus_load._counts == one_pass.bus_load._counts
            assert _kept(usual) == _kept(one_pass)


@settings(deadline=None, max_examples=150)
@given(
    data=st.data(),
    first_sync=st.integers(0, 255),
    cycles=st.integers(1, 12),
    records=st.booleans(),
)
def test_the_usual_cycles_read_is_the_one_pass_and_the_reference(data, first_sync, cycles, records):
    """The usual traffic, now and then changed: the read with its usual-cycle step keeps
    and counts what the one pass alone does, and what the reference does."""
    _read_alike(data.draw, first_sync, cycles, records, [0])


@settings(deadline=None, max_examples=30)
@given(
    data=st.data(),
    first_sync=st.integers(0, 255),
    cycles=st.integers(2, 12),
    records=st.booleans(),
)
def test_the_usual_step_is_taken_on_every_usual_cycle(data, first_sync, cycles, records):
    """Unchanged usual cycles (each stream's counter one on, all answering the SYNC
    expected): every read after the first (which expects no SYNC) takes the usual step,
    and reads as the one pass and the reference do."""
    taken = [0]
    _read_alike(data.draw, first_sync, cycles, records, taken, changes=False)
    assert taken[0] == cycles - 1
