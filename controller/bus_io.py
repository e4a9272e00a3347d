"""The controller's two moments of I/O per cycle: read everything, write everything.

`BusIO.read` drains every pending frame, decodes it, checks E2E (CRC in decode, the
alive counter and the SYNC counter here) and keeps the latest valid sample of each
stream; what was wrong is counted by kind, never raised. `BusIO.write` sends the
cycle's frames, built beforehand by the pure `sync_frame` and `command_frames`. The bus
is any `can.BusABC`: hardware, socketcand, virtual; the controller never asks which.
A bus that also offers `drain()` (every waiting frame, in one call) and `send_many()`
(a cycle's frames in one write) is read and written with them: python-can has no batch
calls, and per frame they cost what a system call does. One that offers them as records
(`drain_records()` and `send_records()`: ``(can_id with flags, data)`` pairs, as
`rig.canframe`'s does, the `--sim` transport) is read and written with no `can.Message`
built at all: each frame read is one lookup by its can_id (its decoder and its route,
the stream's counter check bound), the SYNC a record from a table, the commands packed
straight into their bytes (`rig.protocol.fast`'s record encoders).

Decoding and encoding go through `rig.protocol.fast` (held to `protocol.decode` and
`protocol.encode` by its tests): a frame's fields as a tuple, routed by its id, and a
typed message built only for what the inbox keeps; no text is made for a frame unless
it is rejected (the reason's key in `rejected`).

Samples that answer SYNC, the angles (`Inbox.samples`) and the valve nodes' chamber
pressures (`Inbox.pressures`), are taken alike: counter not repeated, status OK, and
the SYNC they answer the one this cycle expects; one SYNC late they are kept apart
(`late`, `late_pressures`) for a stream with no fresh one, older they are dropped.

Every frame read or sent (not a failed send) is counted in `BusIO.bus_load`
(`rig.busload.BusLoadMeter`): the controller sees all the bus's traffic, its own
included, so its report is the bus's load.

What the bus itself says is sorted the same way for every backend:

- a read that raises (python-can's contract for a bus that failed: a dead or reset
  socketcand connection, a SocketCAN interface gone down) is a lost link: the read
  stops, `Inbox.link_error` names why (`rig.protocol.link_error_text`), and the frames
  still queued come with the next read;
- an error frame is a bus error: the bus's own error reports, and what a transport
  that cannot parse a line hands on instead of it (rig.socketcand: a form error); a
  failed send is one too, unless the cycle's read failed (the link is lost: the sends
  fail with it, and one fault names it);
- a SYNC or a valve command on the bus is another commander's (the controller never
  reads its own frames back: SocketCAN, socketcand and python-can's virtual bus do not
  echo them), named by `Inbox.foreign_frame`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import attrgetter

import can

from rig import protocol
from rig.busload import BusLoadMeter
from rig.protocol import (
    FIELD_DECODERS,
    Axis,
    CounterCheck,
    CounterMonitor,
    Fields,
    FrameFaultKind,
    HpuStatus,
    TransducerSample,
    TransducerStatus,
    ValveMode,
    ValvePressure,
    ValveStatus,
    decode_fields,
    decode_record_fields,
    encode_command_records,
    encode_commands,
    encode_sync,
    encode_sync_record,
)
from rig.protocol.messages import message_builder

# an Enum member's lookup on its class costs a Python-level call; the read's are made once
_REPEATED, _SKIPPED = CounterCheck.REPEATED, CounterCheck.SKIPPED
_SYNC_MODULUS = protocol.SYNC_COUNTER_MODULUS
_STATUS_OK = TransducerStatus.OK
_ERROR_FRAME, _UNKNOWN_ID = FrameFaultKind.ERROR_FRAME, FrameFaultKind.UNKNOWN_ID
# what a python-can bus raises when it failed (python-can's contract, and a closed socket)
_BUS_FAILURES = (can.CanError, OSError, ValueError)

Route = Callable[[Fields, "Inbox"], None]
"""What a valid frame of one id does: its fields (its dataclass's, in order) into the
inbox, its stream's counters checked."""
_SAMPLE_DICTS = attrgetter("samples", "late")
_PRESSURE_DICTS = attrgetter("pressures", "late_pressures")


@dataclass(slots=True)
class Inbox:
    """What one cycle's read brought."""

    samples: dict[Axis, TransducerSample] = field(default_factory=dict)  # valid, fresh
    late: dict[Axis, TransducerSample] = field(default_factory=dict)
    """Valid samples one SYNC late (the answer to the SYNC before last), for axes with
    no fresh sample: usable, one period older (the reader shifts them by rate * period)."""
    pressures: dict[int, ValvePressure] = field(default_factory=dict)
    """Valve 1/2 -> its chamber pressures answering this cycle's SYNC (valid: status OK)."""
    late_pressures: dict[int, ValvePressure] = field(default_factory=dict)
    """Valid pressures one SYNC late, for valves with no fresh sample (as `late`)."""
    valve_status: dict[int, ValveStatus] = field(default_factory=dict)
    hpu: HpuStatus | None = None
    frames: int = 0
    link_error: str | None = None
    """Why the read failed (it stopped there), or None."""
    foreign_frame: int | None = None
    """The id of a SYNC or valve command read this cycle (not ours: we never read our
    own), or None."""
    late_age_periods: int = 1
    """Periods between the SYNC a late sample answers and the one a fresh sample
    answers (one, plus the deadlines the loop skipped between those two SYNCs)."""

    def clear(self) -> None:
        self.samples.clear()
        self.late.clear()
        self.pressures.clear()
        self.late_pressures.clear()
        self.valve_status.clear()
        self.hpu = None
        self.frames = 0
        self.late_age_periods = 1
        self.link_error = None
        self.foreign_frame = None


class BusIO:
    """Reads and writes the rig's frames on a python-can bus, counting what was wrong."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.inbox = Inbox()
        self.counters = CounterMonitor()
        self.frame_faults: Counter[str] = Counter()  # by FrameFaultKind value
        self.rejected: Counter[str] = Counter()  # valid frames not used, by reason
        self.lost_frames: Counter[str] = Counter()  # by stream, from counter gaps
        self.send_errors = 0
        self.bus_errors = 0  # error frames read and failed sends, since the start
        self.link_errors = 0  # reads that failed (cycles with a lost link)
        self.foreign_frames = 0  # SYNCs and valve commands of another commander
        self._e2e_taken = 0  # what `take_e2e_errors` and `take_bus_errors` handed on
        self._bus_errors_taken = 0
        self.last_sync_counter: int | None = None  # the SYNC this cycle's samples answer
        # what the bus I/O sends carries its counters: the SYNC opens a cycle, the
        # valve commands name the SYNC of their cycle (rig.protocol's E2E scheme)
        self.sync_counter = 0
        self.command_counter = 0
        self._sync_gap_periods = 1  # periods between the last two SYNCs sent
        # frames that failed an end-to-end check (CRC, length, range, repeated counter),
        # the safety layer's E2E count; frames of ids we do not know are other nodes'
        # traffic, and stale samples are late, not corrupt: neither is an error here
        self.e2e_errors = 0
        self.late_samples = 0  # one SYNC late, used (Inbox.late)
        self.late_pressures = 0  # likewise, chamber pressures (Inbox.late_pressures)
        self.bus_load = BusLoadMeter()  # every frame read and sent
        self._records_bus: object = None  # the bus `_drain_records` and `_send_records` are of
        self._drain_records: Callable[[], list[tuple[int, bytes]]] | None = None
        self._send_records: Callable[[list[tuple[int, bytes]]], object] | None = None
        # frame id -> what a valid frame of it does, its stream's names and counter
        # check bound (made once, not an f-string or a lookup by name per frame): every
        # id `decode_fields` decodes
        self._routes: dict[int, Route] = {
            **{
                protocol.TRANSDUCER_IDS[axis]: self._sample_route(axis.name, TransducerSample, 2)
                for axis in Axis
            },
            **{
                protocol.VALVE_PRESSURE_IDS[v]: self._sample_route(
                    f"VALVE_PRESSURE_{v}", ValvePressure, 1
                )
                for v in (1, 2)
            },
            **{
                protocol.VALVE_STATUS_IDS[v]: self._status_route(f"VALVE_STATUS_{v}")
                for v in (1, 2)
            },
            protocol.HPU_STATUS_ID: self._status_route("HPU_STATUS"),
            protocol.SYNC_ID: self._foreign_route(protocol.SYNC_ID),
            **{
                protocol.VALVE_CMD_IDS[v]: self._foreign_route(protocol.VALVE_CMD_IDS[v])
                for v in (1, 2)
            },
        }
        # a record's can_id with no flag -> (its data's decoder, its route): the read's
        # one lookup per frame (rig.canframe's records)
        self._record_routes: dict[int, tuple[Callable[[bytes, int], object], Route]] = {
            frame_id: (FIELD_DECODERS[frame_id], route) for frame_id, route in self._routes.items()
        }

    def read(self) -> Inbox:
        """Drain the bus: this cycle's samples (answering the last SYNC sent), status
        frames and what was wrong; never raises."""
        inbox = self.inbox
        inbox.clear()
        # a late sample answers the SYNC before the last one sent: this much older
        inbox.late_age_periods = self._sync_gap_periods
        if self.bus is not self._records_bus:
            self._bind_records_calls()
        drain_records = self._drain_records
        if drain_records is not None:
            # a bus that hands over everything waiting as (can_id, data), in one call
            # (rig.canframe's): no can.Message built for a frame read
            try:
                records = drain_records()
            except _BUS_FAILURES as exc:
                self._link_lost(inbox, exc)
                return inbox
            inbox.frames = len(records)
            self.bus_load.add_records(records)
            routes = self._record_routes
            for can_id, data in records:
                entry = routes.get(can_id)
                if entry is None:  # a flag (an error frame ...), an id not the rig's
                    self._accept_record(can_id, data, inbox)
                    continue
                decoder, route = entry
                try:
                    fields = decoder(data, len(data))
                except Exception:  # data no decoder reads: as decode_record_fields
                    fields = decode_record_fields(can_id, data)
                if type(fields) is tuple:
                    route(fields, inbox)
                else:
                    self._count_fault(fields)  # type: ignore[arg-type]
            return inbox
        drain = getattr(self.bus, "drain", None)
        if drain is not None:
            # a bus that hands over everything waiting in one call (rig.canframe's,
            # and a logged one around it): one read, no per-frame recv
            try:
                frames = drain()
            except _BUS_FAILURES as exc:
                self._link_lost(inbox, exc)
                return inbox
            inbox.frames = len(frames)
            add, accept = self.bus_load.add, self._accept
            for frame in frames:
                add(frame)
                accept(frame, inbox)
            return inbox
        empty_reads = 0
        # python-can's recv, until the bus is empty twice running: python-can's
        # socketcand client answers None when a TCP read ended inside a frame, though
        # the rest of it (and more frames) may already be waiting.
        while empty_reads < 2:
            try:
                frame = self.bus.recv(timeout=0.0)
            except _BUS_FAILURES as exc:
                self._link_lost(inbox, exc)
                break
            if frame is None:
                empty_reads += 1
                continue
            empty_reads = 0
            inbox.frames += 1
            self.bus_load.add(frame)
            self._accept(frame, inbox)
        return inbox

    def _accept(self, frame: can.Message, inbox: Inbox) -> None:
        # the fields as plain values (rig.protocol.fast, held to protocol.decode): the
        # typed message is built only for what the inbox keeps
        fields = decode_fields(frame)
        if type(fields) is tuple:
            self._routes[frame.arbitration_id](fields, inbox)
            return
        self._count_fault(fields)  # type: ignore[arg-type]

    def _accept_record(self, can_id: int, data: bytes, inbox: Inbox) -> None:
        """`_accept` of a frame as SocketCAN's can_id and its data."""
        fields = decode_record_fields(can_id, data)
        if type(fields) is tuple:
            self._routes[can_id](fields, inbox)
            return
        self._count_fault(fields)  # type: ignore[arg-type]

    def _count_fault(self, kind: FrameFaultKind) -> None:
        self.frame_faults[kind.value] += 1
        if kind is _ERROR_FRAME:
            self.bus_errors += 1
        elif kind is not _UNKNOWN_ID:
            self.e2e_errors += 1

    # One route per message kind, by frame id (`_routes`); `fields` are those of the
    # message's dataclass, in order (the samples' counter and sync counter are the last
    # two).

    def _sample_route(
        self,
        stream: str,
        message: type[TransducerSample] | type[ValvePressure],
        status_index: int,
    ) -> Route:
        """A sample that answers SYNC (an angle, a valve's chamber pressures) into the
        inbox's fresh or late ones (or nowhere, counted why): counter not repeated,
        status OK, the SYNC it answers this cycle's (or, one SYNC late, kept apart for a
        key with no fresh sample)."""
        check = self.counters.checker(stream)
        rejected, lost_frames = self.rejected, self.lost_frames
        repeated = f"{stream}: repeated counter"
        stale = f"{stream}: stale sample (answers an older SYNC)"
        pressure = message is ValvePressure
        dicts = _PRESSURE_DICTS if pressure else _SAMPLE_DICTS
        build = message_builder(message)

        def take(fields: Fields, inbox: Inbox) -> None:
            outcome, lost = check(fields[-2])
            if outcome is _REPEATED:
                rejected[repeated] += 1
                self.e2e_errors += 1
                return
            if outcome is _SKIPPED:
                lost_frames[stream] += lost
            status = fields[status_index]
            if status is not _STATUS_OK:
                rejected[f"{stream}: status {status.name}"] += 1
                return
            fresh, late = dicts(inbox)
            key = fields[0]
            expected_sync = self.last_sync_counter
            sync_counter = fields[-1]
            if expected_sync is not None and sync_counter != expected_sync:
                # late, not corrupt: a timing matter, not an E2E error. One SYNC late
                # (the host was slow to deliver it) it is still a measurement, one
                # period older; older than that it is dropped
                if sync_counter == (expected_sync - 1) % _SYNC_MODULUS and key not in fresh:
                    late[key] = build(*fields)
                    if pressure:
                        self.late_pressures += 1
                    else:
                        self.late_samples += 1
                    return
                rejected[stale] += 1
                return
            fresh[key] = build(*fields)
            if late:
                late.pop(key, None)

        return take

    def _status_route(self, stream: str) -> Route:
        """A valve node's status or the HPU's: kept unless its counter repeated."""
        check = self.counters.checker(stream)
        rejected, lost_frames = self.rejected, self.lost_frames
        repeated = f"{stream}: repeated counter"
        hpu = stream == "HPU_STATUS"
        build = message_builder(HpuStatus if hpu else ValveStatus)

        def take(fields: Fields, inbox: Inbox) -> None:
            outcome, lost = check(fields[-1])
            if outcome is _REPEATED:
                rejected[repeated] += 1
                self.e2e_errors += 1
                return
            if outcome is _SKIPPED:
                lost_frames[stream] += lost
            if hpu:
                inbox.hpu = build(*fields)
            else:
                inbox.valve_status[fields[0]] = build(*fields)

        return take

    def _foreign_route(self, frame_id: int) -> Route:
        def foreign(fields: Fields, inbox: Inbox) -> None:
            # SYNC or a valve command: another master's, never ours to use
            self.foreign_frames += 1
            inbox.foreign_frame = frame_id

        return foreign

    def _counter_ok(self, stream: str, counter: int) -> bool:
        check, lost = self.counters.check(stream, counter)
        if check is _REPEATED:
            self.rejected[f"{stream}: repeated counter"] += 1
            self.e2e_errors += 1
            return False
        if check is _SKIPPED:
            self.lost_frames[stream] += lost
        return True

    def send_sync(self, periods: int = 1) -> None:
        """Open a cycle: the next SYNC, `periods` periods after the previous one (one,
        plus the deadlines the loop skipped before this cycle)."""
        self.sync_counter = counter = (self.sync_counter + 1) % _SYNC_MODULUS
        self._sync_gap_periods = periods
        if self.bus is not self._records_bus:
            self._bind_records_calls()
        send_records = self._send_records
        if send_records is not None:
            self._write_records(send_records, [encode_sync_record(counter)])
        else:
            self.write([encode_sync(counter)])

    def send_commands(self, mode: ValveMode, spools: tuple[float, float]) -> None:
        """Both valves' commands for the cycle opened by the last SYNC; the next read
        expects the samples that answer that SYNC."""
        self.command_counter = counter = protocol.next_counter(self.command_counter)
        self.last_sync_counter = sync = self.sync_counter
        if self.bus is not self._records_bus:
            self._bind_records_calls()
        send_records = self._send_records
        if send_records is not None:
            self._write_records(
                send_records, encode_command_records(mode, spools[0], spools[1], counter, sync)
            )
        else:
            self.write(encode_commands(mode, spools[0], spools[1], counter, sync))

    def _bind_records_calls(self) -> None:
        """The bus's record calls (rig.canframe's), looked up once per bus, not per
        cycle (a bound method made each time): again when `bus` is another one."""
        self._records_bus = bus = self.bus
        self._drain_records = getattr(bus, "drain_records", None)
        self._send_records = getattr(bus, "send_records", None)

    def _write_records(
        self, send_records: Callable[[list[tuple[int, bytes]]], object], records: list
    ) -> None:
        """`write` on a bus that takes frames as (can_id, data) records in one call
        (rig.canframe's): no `can.Message` built; all go or none (a lost link)."""
        try:
            send_records(records)
        except _BUS_FAILURES:
            self._sends_failed(len(records))
        else:
            self.bus_load.add_records(records)

    def write(self, frames: list[can.Message]) -> None:
        send_many = getattr(self.bus, "send_many", None)
        if send_many is not None and len(frames) > 1:
            # a bus that writes a cycle's frames in one call (rig.canframe's): all of
            # them go, or none (a lost link): counted per frame, as one by one
            try:
                send_many(frames)
            except _BUS_FAILURES:
                self._sends_failed(len(frames))
            else:
                add = self.bus_load.add
                for frame in frames:
                    add(frame)
            return
        for frame in frames:
            try:
                self.bus.send(frame, timeout=0.0)
            except _BUS_FAILURES:
                self._sends_failed(1)
            else:
                self.bus_load.add(frame)

    def _link_lost(self, inbox: Inbox, exc: BaseException) -> None:
        """A read raised: the bus failed (its server gone, the interface down), a lost
        link, named; what is still queued comes with the next read."""
        inbox.link_error = protocol.link_error_text(exc)
        self.link_errors += 1

    def _sends_failed(self, count: int) -> None:
        """`count` frames not sent: send errors, and bus errors unless this cycle's read
        found the link lost (the sends fail with it: one fault names it, once)."""
        self.send_errors += count
        if self.inbox.link_error is None:
            self.bus_errors += count

    def take_e2e_errors(self) -> int:
        """E2E errors since the last call (the safety layer's per-cycle input)."""
        n = self.e2e_errors - self._e2e_taken
        self._e2e_taken = self.e2e_errors
        return n

    def take_bus_errors(self) -> int:
        """Bus errors since the last call (error frames read, failed sends)."""
        n = self.bus_errors - self._bus_errors_taken
        self._bus_errors_taken = self.bus_errors
        return n


def sync_frame(sync_counter: int) -> can.Message:
    """The SYNC that opens a cycle: the transducers sample on it, and their frames are
    read at the start of the next cycle."""
    return encode_sync(sync_counter)


def command_frames(
    sync_counter: int,
    command_counter: int,
    mode: ValveMode,
    spool_1: float,
    spool_2: float,
) -> list[can.Message]:
    """Both valve commands of the cycle opened by SYNC `sync_counter`."""
    return encode_commands(mode, spool_1, spool_2, command_counter, sync_counter)
