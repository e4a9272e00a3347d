"""The controller's two moments of I/O per cycle: read everything, write everything.

`BusIO.read` drains every pending frame, decodes it, checks E2E (CRC in decode, the
alive counter and the SYNC counter here) and keeps the latest valid sample of each
stream; what was wrong is counted by kind, never raised. `BusIO.write` sends the
cycle's frames, built beforehand by the pure `sync_frame` and `command_frames`. The bus
is any `can.BusABC`: hardware, socketcand, virtual; the controller never asks which.
A bus that also offers `drain()` (every waiting frame, in one call) and `send_many()`
(a cycle's frames in one write) is read and written with them: python-can has no batch
calls, and per frame they cost what a system call does. One that offers them as raw
`struct can_frame` records (`drain_raw()` and `send_raw()`, `rig.protocol.raw.RECORD`,
as `rig.canframe`'s does, the `--sim` transport) is read and written with no
`can.Message` and no tuple per frame: the read is one pass over the records in one
function (`BusIO._take`: the angles and chamber pressures decoded inline, the alive
counters checked inline, the bus load counted inline), the SYNC a record from a table,
the commands packed straight into their two records (`encode_commands_raw`), each one
write. Frames from any other bus are packed into records and read by the same pass.
The pass starts with the usual cycle (`_USUAL`): when the first four records are the
four samples that answer this SYNC, in the nodes' order, each valid and its counter one
on, they are read from two unpacks of the 64 bytes and taken straight (checked first,
nothing changed until all four pass); anything else is the pass's, from the first
record.

One module at this size (~700 lines): the read is one function on purpose (a call per
frame costs what its checks do), written out for the usual cycle, beside the writes
whose counters the read checks against.

Decoding and encoding follow `rig.protocol.fast` (held to `protocol.decode` and
`protocol.encode` by its tests; the read's inline decoding to `protocol.decode` by
tests/test_bus_io_reference.py): a typed message is built only for what the inbox
keeps; no text is made for a frame unless it is rejected (the reason's key in
`rejected`).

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

import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from rig import protocol
from rig.busload import BusLoadMeter
from rig.protocol import (
    FIELD_DECODERS,
    Axis,
    CounterMonitor,
    FrameFaultKind,
    HpuStatus,
    TransducerSample,
    TransducerStatus,
    ValveMode,
    ValvePressure,
    ValveStatus,
    decode_fields,
    decode_record_fields,
    encode_commands,
    encode_sync,
)
from rig.protocol.dbc import LAYOUTS
from rig.protocol.messages import message_builder
from rig.protocol.raw import (
    ANGLE_READ,
    CRC_TABLE,
    CRC_WORD_STEPS,
    CRC_XOR_OUT,
    PRESSURE_READ,
    RECORD,
    SYNC_RAW_RECORDS,
    encode_commands_raw,
)

# an Enum member's lookup on its class costs a Python-level call: the read's, made once
_REPEATED, _SKIPPED = protocol.CounterCheck.REPEATED, protocol.CounterCheck.SKIPPED
_SYNC_MODULUS = protocol.SYNC_COUNTER_MODULUS
_STATUS_OK = TransducerStatus.OK
_ERROR_FRAME, _UNKNOWN_ID = FrameFaultKind.ERROR_FRAME, FrameFaultKind.UNKNOWN_ID
_WRONG_LENGTH, _BAD_CRC = FrameFaultKind.WRONG_LENGTH, FrameFaultKind.BAD_CRC
_BAD_ENUM, _OUT_OF_RANGE = FrameFaultKind.BAD_ENUM, FrameFaultKind.OUT_OF_RANGE
# what a python-can bus raises when it failed (python-can's contract, and a closed socket)
_BUS_FAILURES = (can.CanError, OSError, ValueError)

# what a frame id is to the read (`BusIO._plans`)
_ANGLE, _PRESSURE, _STATUS, _FOREIGN = 0, 1, 2, 3
_ITER_RECORDS = RECORD.iter_unpack
_ALPHA, _BETA = Axis.ALPHA, Axis.BETA
_SYNC_RECORDS, _SYNC_ID = SYNC_RAW_RECORDS, protocol.SYNC_ID
_CMD_1_ID, _CMD_2_ID = protocol.VALVE_CMD_IDS[1], protocol.VALVE_CMD_IDS[2]
if RECORD.size != 16 or len(encode_commands_raw(ValveMode.NULL, 0.0, 0.0, 0, 0)) != 32:
    raise ValueError("the bus I/O's sends count 16-byte records: two commands, 8 bytes each")
_PACK_RECORD = RECORD.pack
_BUILD_SAMPLE = message_builder(TransducerSample)
_BUILD_PRESSURE = message_builder(ValvePressure)
if len(ANGLE_READ.crc_words(bytes(8))) != 4 or len(PRESSURE_READ.crc_words(bytes(8))) != 3:
    raise ValueError("the read's CRC steps are written out for 4 and 3 words; update them")
# the samples' layouts as the read's locals take them (one unpack a read, not 18 lookups)
_ANGLES_AS, _PRESSURES_AS = (
    (r.crc_words, r.crc_start, r.unpack, r.statuses, r.value_min, r.value_max, r.scale,
     r.offset, r.length)
    for r in (ANGLE_READ, PRESSURE_READ)
)  # fmt: skip


def _usual_cycle_structs() -> tuple[Any, Any] | None:
    """A cycle's usual read, the four samples that answer SYNC first, in the order the
    nodes answer it (alpha, beta, then valve 1's and 2's pressures), read from one
    64-byte run of records at once (`BusIO._take`'s first step): the slots of all four
    (id, length and the layout's slots each) in one unpack, their CRC words in another.
    Derived from `RECORD` and the samples' layouts (`ANGLE_READ`, `PRESSURE_READ`);
    None, and every read the one pass, where they do not line up (a big-endian host: a
    record's header is native, the data's slots little-endian)."""
    angle = LAYOUTS["TRANSDUCER_ALPHA"]
    pressure = LAYOUTS["VALVE_PRESSURE_1"]
    slots, words = "<", ">"
    for lay, read in ((angle, ANGLE_READ), (angle, ANGLE_READ), (pressure, PRESSURE_READ),
                      (pressure, PRESSURE_READ)):  # fmt: skip
        data = lay.struct.format
        word = read.crc_words.__self__.format  # (">x" and the words after the CRC byte)
        if data[0] != "<" or not word.startswith(">x"):
            return None
        slots += "IB3x" + data[1:] + "x" * (8 - lay.length)
        words += "9x" + word[2:] + "x" * (8 - lay.length)
    fields, crc_words = struct.Struct(slots), struct.Struct(words)
    if (
        RECORD.format != "=IB3x8s"
        or struct.pack("=I", 1) != struct.pack("<I", 1)
        or fields.size != 4 * RECORD.size
        or crc_words.size != 4 * RECORD.size
    ):
        return None
    return fields.unpack_from, crc_words.unpack_from


_USUAL = _usual_cycle_structs()
_USUAL_IDS = (
    protocol.TRANSDUCER_IDS[Axis.ALPHA],
    protocol.TRANSDUCER_IDS[Axis.BETA],
    protocol.VALVE_PRESSURE_IDS[1],
    protocol.VALVE_PRESSURE_IDS[2],
)
_USUAL_DATA = tuple(
    (frame_id, 16 * i + 8, 16 * i + 8 + length)
    for i, (frame_id, length) in enumerate(
        zip(_USUAL_IDS, (ANGLE_READ.length,) * 2 + (PRESSURE_READ.length,) * 2, strict=True)
    )
)
"""Each usual record's id and where its data lies in the 64 bytes (for the bus load)."""
_STATUS_OK_RAW = _STATUS_OK.value
if ANGLE_READ.statuses.get(_STATUS_OK_RAW) is not _STATUS_OK or (
    PRESSURE_READ.statuses.get(_STATUS_OK_RAW) is not _STATUS_OK
):
    raise ValueError("the usual read takes status OK by its raw value")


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
        self._raw_bus: object = None  # the bus `_drain_raw` and `_send_raw` are of
        self._drain_raw: Callable[[], bytes] | None = None
        self._send_raw: Callable[[bytes], object] | None = None
        if self.counters.modulus != 16:
            raise ValueError("the read checks 4-bit alive counters inline")
        # frame id -> what the read does with a frame of it, everything bound once (no
        # f-string, no lookup by name per frame): (kind, its key in the inbox, its data
        # ids or its decoder, its stream's counter tally, the stream's name, the
        # repeated counter's and the stale sample's reasons, its message's builder)
        self._plans: dict[int, tuple[Any, ...]] = {}
        for axis in Axis:
            frame_id = protocol.TRANSDUCER_IDS[axis]
            self._plan(frame_id, _ANGLE, axis, ANGLE_READ.data_ids[frame_id], axis.name)
        for v in (1, 2):
            frame_id = protocol.VALVE_PRESSURE_IDS[v]
            ids = PRESSURE_READ.data_ids[frame_id]
            self._plan(frame_id, _PRESSURE, v, ids, f"VALVE_PRESSURE_{v}")
            frame_id = protocol.VALVE_STATUS_IDS[v]
            self._plan(frame_id, _STATUS, v, FIELD_DECODERS[frame_id], f"VALVE_STATUS_{v}")
        frame_id = protocol.HPU_STATUS_ID
        self._plan(frame_id, _STATUS, None, FIELD_DECODERS[frame_id], "HPU_STATUS")
        for frame_id in (protocol.SYNC_ID, *protocol.VALVE_CMD_IDS.values()):
            self._plans[frame_id] = (_FOREIGN, frame_id, FIELD_DECODERS[frame_id], *[None] * 5)
        # the usual read's four streams' counter tallies (`_take`), in _USUAL_IDS' order
        self._usual_tallies = tuple(self._plans[i][3] for i in _USUAL_IDS)

    def _plan(self, frame_id: int, kind: int, key: Any, ids_or_decoder: Any, stream: str) -> None:
        build = {
            _ANGLE: _BUILD_SAMPLE,
            _PRESSURE: _BUILD_PRESSURE,
            _STATUS: message_builder(ValveStatus if key is not None else HpuStatus),
        }[kind]
        self._plans[frame_id] = (
            kind,
            key,
            ids_or_decoder,
            self.counters.tally(stream),
            stream,
            f"{stream}: repeated counter",
            f"{stream}: stale sample (answers an older SYNC)",
            build,
        )

    def read(self) -> Inbox:
        """Drain the bus: this cycle's samples (answering the last SYNC sent), status
        frames and what was wrong; never raises."""
        inbox = self.inbox
        inbox.clear()
        # a late sample answers the SYNC before the last one sent: this much older
        inbox.late_age_periods = self._sync_gap_periods
        if self.bus is not self._raw_bus:
            self._bind_raw_calls()
        drain_raw = self._drain_raw
        if drain_raw is not None:
            # a bus that hands over everything waiting as `struct can_frame` records,
            # in one call (rig.canframe's): no can.Message, no tuple list built
            try:
                records = drain_raw()
            except _BUS_FAILURES as exc:
                self._link_lost(inbox, exc)
                return inbox
            inbox.frames = len(records) >> 4
            self._take(records, inbox, count=True)
            return inbox
        drain = getattr(self.bus, "drain", None)
        if drain is not None:
            # a bus that hands over everything waiting in one call (a logged one around
            # rig.canframe's): one read, no per-frame recv
            try:
                frames = drain()
            except _BUS_FAILURES as exc:
                self._link_lost(inbox, exc)
                return inbox
            self._take_frames(frames, inbox)
            return inbox
        frames = []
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
            frames.append(frame)
        self._take_frames(frames, inbox)
        return inbox

    def _take_frames(self, frames: list[can.Message], inbox: Inbox) -> None:
        """`_take` of python-can's frames: each classic one as its record; the others
        (error, remote, extended, CAN FD frames, a length not the data's), which no
        record of the rig's is, counted by what `decode_fields` makes of them."""
        inbox.frames = len(frames)
        add = self.bus_load.add
        records = []
        for frame in frames:
            add(frame)
            frame_id, data = frame.arbitration_id, frame.data
            if (
                type(frame_id) is int
                and 0 <= frame_id <= 0x7FF
                and not (
                    frame.is_extended_id
                    or frame.is_remote_frame
                    or frame.is_error_frame
                    or frame.is_fd
                )
                and data is not None
                and frame.dlc == len(data) <= 8
            ):
                records.append(_PACK_RECORD(frame_id, frame.dlc, bytes(data)))
                continue
            fields = decode_fields(frame)
            if type(fields) is tuple:  # (none is: the checks above are decode's)
                records.append(_PACK_RECORD(frame_id, len(data), bytes(data)))
            else:
                self._count_fault(fields)  # type: ignore[arg-type]
        self._take(b"".join(records), inbox)

    def _take(self, records: bytes, inbox: Inbox, count: bool = False) -> None:
        """Every `struct can_frame` record of `records` decoded, checked and kept or
        counted, in one pass and one function (a call per frame costs what its checks
        do): the angles and chamber pressures, nearly all of the traffic, decoded here
        as `rig.protocol.fast`'s decoders do (`rig.protocol.raw`'s `ANGLE_READ`,
        `PRESSURE_READ`); status
        frames and foreign ones by their decoder; the stream's alive counter checked on
        its tally as `CounterMonitor.checker` does; a typed message built only for what
        the inbox keeps; `count`: each frame counted for the bus load here too
        (`BusLoadMeter.plain_counting`). Held to the `protocol.decode`-based read it
        replaced by tests/test_bus_io_reference.py, and the usual cycle's first step
        to the pass without it and to that reference too."""
        plans = self._plans
        steps, table, xor_out = CRC_WORD_STEPS, CRC_TABLE, CRC_XOR_OUT
        a_words, a_start, a_unpack, a_status, a_lo, a_hi, a_scale, a_off, a_length = _ANGLES_AS
        p_words, p_start, p_unpack, p_status, p_lo, p_hi, p_scale, p_off, p_length = _PRESSURES_AS
        rejected, lost_frames = self.rejected, self.lost_frames
        expected = self.last_sync_counter
        before = -1 if expected is None else (expected - 1) % _SYNC_MODULUS
        load = self.bus_load
        counts, every = load.plain_counting()
        if _USUAL is not None and len(records) >= 64 and expected is not None:
            # the usual cycle: first the four samples that answer this SYNC, each valid,
            # fresh and its counter one on. All of that is checked first, with nothing
            # changed; then taken as the pass below takes them, to the same state. Any
            # other start (a check that fails, another id, a late sample) is read by the
            # pass below from the first record, as if this were not here.
            (
                i0, n0, crc0, b0, raw0, sync0, i1, n1, crc1, b1, raw1, sync1,
                i2, n2, crc2, b2, pa2, pb2, sync2, i3, n3, crc3, b3, pa3, pb3, sync3,
            ) = _USUAL[0](records)  # fmt: skip
            t0, t1, t2, t3 = self._usual_tallies
            if (
                (i0, i1, i2, i3) == _USUAL_IDS
                and n0 == a_length and n1 == a_length and n2 == p_length and n3 == p_length
                and sync0 == expected and sync1 == expected
                and sync2 == expected and sync3 == expected
                and b0 >> 4 == _STATUS_OK_RAW and b1 >> 4 == _STATUS_OK_RAW
                and b2 >> 4 == _STATUS_OK_RAW and b3 >> 4 == _STATUS_OK_RAW
                and a_lo <= raw0 <= a_hi and a_lo <= raw1 <= a_hi
                and p_lo <= pa2 <= p_hi and p_lo <= pb2 <= p_hi
                and p_lo <= pa3 <= p_hi and p_lo <= pb3 <= p_hi
                # (each counter one on from its stream's last: the tally's delta == 1)
                and t0[0] is not None and (b0 - t0[0]) % 16 == 1
                and t1[0] is not None and (b1 - t1[0]) % 16 == 1
                and t2[0] is not None and (b2 - t2[0]) % 16 == 1
                and t3[0] is not None and (b3 - t3[0]) % 16 == 1
            ):  # fmt: skip
                (w00, w01, w02, w03, w10, w11, w12, w13, w20, w21, w22, w30, w31, w32) = _USUAL[1](
                    records
                )
                c0, c1, c2, c3 = b0 & 0x0F, b1 & 0x0F, b2 & 0x0F, b3 & 0x0F
                ok = (
                    table[steps[steps[steps[steps[a_start << 8 ^ w00] << 8 ^ w01] << 8 ^ w02]
                                << 8 ^ w03] ^ plans[i0][2][c0]] ^ xor_out == crc0
                    and table[steps[steps[steps[steps[a_start << 8 ^ w10] << 8 ^ w11] << 8
                                          ^ w12] << 8 ^ w13] ^ plans[i1][2][c1]] ^ xor_out == crc1
                    and table[steps[steps[steps[p_start << 8 ^ w20] << 8 ^ w21] << 8 ^ w22]
                              ^ plans[i2][2][c2]] ^ xor_out == crc2
                    and table[steps[steps[steps[p_start << 8 ^ w30] << 8 ^ w31] << 8 ^ w32]
                              ^ plans[i3][2][c3]] ^ xor_out == crc3
                )  # fmt: skip
                if ok:
                    # counted for the bus load (each as the pass counts it, in order),
                    # then each stream's counter and sample: what the pass does frame by
                    # frame, as the two touch nothing of each other's
                    if count:
                        for can_id, start, stop in _USUAL_DATA:
                            n = counts.get(can_id, 0)
                            counts[can_id] = n + 1
                            if not n % every:
                                load.sample_plain(can_id, records[start:stop])
                    t0[0] = c0
                    t0[1] += 1
                    t1[0] = c1
                    t1[1] += 1
                    t2[0] = c2
                    t2[1] += 1
                    t3[0] = c3
                    t3[1] += 1
                    status = _STATUS_OK
                    fresh = inbox.samples
                    fresh[_ALPHA] = _BUILD_SAMPLE(
                        _ALPHA, raw0 * a_scale + a_off, status, c0, expected
                    )
                    fresh[_BETA] = _BUILD_SAMPLE(
                        _BETA, raw1 * a_scale + a_off, status, c1, expected
                    )
                    late = inbox.late
                    if late:
                        late.pop(_ALPHA, None)
                        late.pop(_BETA, None)
                    fresh = inbox.pressures
                    fresh[1] = _BUILD_PRESSURE(
                        1, status, float(pa2 * p_scale + p_off), float(pb2 * p_scale + p_off),
                        c2, expected,
                    )  # fmt: skip
                    fresh[2] = _BUILD_PRESSURE(
                        2, status, float(pa3 * p_scale + p_off), float(pb3 * p_scale + p_off),
                        c3, expected,
                    )  # fmt: skip
                    late = inbox.late_pressures
                    if late:
                        late.pop(1, None)
                        late.pop(2, None)
                    if len(records) == 64:
                        return
                    records = records[64:]  # (status frames, every tenth cycle)
        for can_id, dlc, data in _ITER_RECORDS(records):
            plan = plans.get(can_id)
            if plan is None:  # a flag (an error frame ...), an id not the rig's
                if count:
                    load.add_record(can_id, data[:dlc])
                self._count_fault(decode_record_fields(can_id, data[:dlc]))  # type: ignore[arg-type]
                continue
            if count:  # (the rig's ids: 11 bits, no flag)
                n = counts.get(can_id, 0)
                counts[can_id] = n + 1
                if not n % every:
                    load.sample_plain(can_id, data[:dlc])
            kind, key, ids, tally, stream, repeated, stale, build = plan
            if kind == _ANGLE:
                if dlc != a_length:
                    self._count_fault(_WRONG_LENGTH)
                    continue
                w0, w1, w2, w3 = a_words(data)
                c = steps[steps[steps[steps[a_start << 8 ^ w0] << 8 ^ w1] << 8 ^ w2] << 8 ^ w3]
                crc, byte1, raw, sync = a_unpack(data)
                counter = byte1 & 0x0F
                if table[c ^ ids[counter]] ^ xor_out != crc:
                    self._count_fault(_BAD_CRC)
                    continue
                status = a_status.get(byte1 >> 4)
                if status is None:
                    self._count_fault(_BAD_ENUM)
                    continue
                if not a_lo <= raw <= a_hi:
                    self._count_fault(_OUT_OF_RANGE)
                    continue
                fresh, late = inbox.samples, inbox.late
                fields: tuple[Any, ...] = (key, raw * a_scale + a_off, status, counter, sync)
            elif kind == _PRESSURE:
                if dlc != p_length:
                    self._count_fault(_WRONG_LENGTH)
                    continue
                w0, w1, w2 = p_words(data)
                c = steps[steps[steps[p_start << 8 ^ w0] << 8 ^ w1] << 8 ^ w2]
                crc, byte1, a, b, sync = p_unpack(data)
                counter = byte1 & 0x0F
                if table[c ^ ids[counter]] ^ xor_out != crc:
                    self._count_fault(_BAD_CRC)
                    continue
                status = p_status.get(byte1 >> 4)
                if status is None:
                    self._count_fault(_BAD_ENUM)
                    continue
                if not p_lo <= a <= p_hi or not p_lo <= b <= p_hi:
                    self._count_fault(_OUT_OF_RANGE)
                    continue
                fresh, late = inbox.pressures, inbox.late_pressures
                fields = (
                    key,
                    status,
                    float(a * p_scale + p_off),
                    float(b * p_scale + p_off),
                    counter,
                    sync,
                )
            else:  # status and foreign frames (a few a second): their decoders
                decoded = ids(data[:dlc], dlc)
                if type(decoded) is not tuple:
                    self._count_fault(decoded)
                    continue
                if kind == _FOREIGN:  # SYNC or a valve command: another master's
                    self.foreign_frames += 1
                    inbox.foreign_frame = key
                elif self._counter_ok(stream, decoded[-1]):
                    if key is None:
                        inbox.hpu = build(*decoded)
                    else:
                        inbox.valve_status[key] = build(*decoded)
                continue
            # the stream's alive counter, as CounterMonitor.checker compares it
            previous = tally[0]
            tally[0] = counter
            if previous is None:
                tally[2] += 1
            else:
                delta = (counter - previous) % 16
                if delta == 1:
                    tally[1] += 1
                elif delta:
                    tally[4] += 1
                    tally[5] += delta - 1
                    lost_frames[stream] += delta - 1
                else:
                    tally[3] += 1
                    rejected[repeated] += 1
                    self.e2e_errors += 1
                    continue
            if status is not _STATUS_OK:
                rejected[f"{stream}: status {status.name}"] += 1
            elif expected is None or sync == expected:
                fresh[key] = build(*fields)
                if late:
                    late.pop(key, None)
            elif sync == before and key not in fresh:
                # late, not corrupt: a timing matter, not an E2E error. One SYNC late
                # (the host was slow to deliver it) it is still a measurement, one
                # period older; older than that it is dropped
                late[key] = build(*fields)
                if kind == _ANGLE:
                    self.late_samples += 1
                else:
                    self.late_pressures += 1
            else:
                rejected[stale] += 1

    def _count_fault(self, kind: FrameFaultKind) -> None:
        self.frame_faults[kind.value] += 1
        if kind is _ERROR_FRAME:
            self.bus_errors += 1
        elif kind is not _UNKNOWN_ID:
            self.e2e_errors += 1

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
        if self.bus is not self._raw_bus:
            self._bind_raw_calls()
        send_raw = self._send_raw
        if send_raw is None:
            self.write([encode_sync(counter)])
            return
        record = _SYNC_RECORDS[counter]
        try:
            send_raw(record)
        except _BUS_FAILURES:
            self._sends_failed(1)
        else:
            # `BusLoadMeter.add_plain` inline: the frame's data sliced only when it is
            # kept to be measured (`plain_counting`)
            load = self.bus_load
            counts, every = load.plain_counting()
            n = counts.get(_SYNC_ID, 0)
            counts[_SYNC_ID] = n + 1
            if not n % every:
                load.sample_plain(_SYNC_ID, record[8:9])

    def send_commands(self, mode: ValveMode, spools: tuple[float, float]) -> None:
        """Both valves' commands for the cycle opened by the last SYNC; the next read
        expects the samples that answer that SYNC."""
        self.command_counter = counter = protocol.next_counter(self.command_counter)
        self.last_sync_counter = sync = self.sync_counter
        if self.bus is not self._raw_bus:
            self._bind_raw_calls()
        send_raw = self._send_raw
        if send_raw is None:
            self.write(encode_commands(mode, spools[0], spools[1], counter, sync))
            return
        records = encode_commands_raw(mode, spools[0], spools[1], counter, sync)
        try:
            send_raw(records)
        except _BUS_FAILURES:
            self._sends_failed(2)
        else:  # `BusLoadMeter.add_plain` of each, inline (as `send_sync`)
            load = self.bus_load
            counts, every = load.plain_counting()
            n = counts.get(_CMD_1_ID, 0)
            counts[_CMD_1_ID] = n + 1
            if not n % every:
                load.sample_plain(_CMD_1_ID, records[8:16])
                every = load.plain_counting()[1]  # (keeping it may have grown the stride)
            n = counts.get(_CMD_2_ID, 0)
            counts[_CMD_2_ID] = n + 1
            if not n % every:
                load.sample_plain(_CMD_2_ID, records[24:32])

    def _bind_raw_calls(self) -> None:
        """The bus's raw record calls (rig.canframe's), looked up once per bus, not per
        cycle (a bound method made each time): again when `bus` is another one."""
        self._raw_bus = bus = self.bus
        self._drain_raw = getattr(bus, "drain_raw", None)
        self._send_raw = getattr(bus, "send_raw", None)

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
