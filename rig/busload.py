"""How much of a CAN bus the rig's frames take: the budget, and a meter.

A frame's length on the wire (classic and CAN FD, stuffing included) is
`rig.frame_bits`'; the meter counts error and overload frames, and CAN FD frames, apart,
without bits (they are not data frames of this bus).

`budget` and `budget_table` give the rig's schedule (rates from the configuration,
lengths from the DBC) on classic CAN and on CAN FD, `cycle_path` one control cycle's
frames against its period: `python -m rig.busload` prints the README's tables.

`BusLoadMeter.add` is made for a control cycle: a dict increment per frame (~0.2 us),
and every `sample_every`-th frame of each id, the first included, kept to be measured
(its exact length, ~10 us, taken when the load is reported, never in the cycle); a
stream's mean length is then the mean of its samples. Its `report` gives the load at a
bitrate over a duration: frames per ms, bits each, and the share of the bus per
message and in total, as measured and with no and with worst-case stuffing.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import can

from rig.config import DEFAULT_CONFIG_PATH, ConfigError, RigConfig, SamplingMode, load_config
from rig.frame_bits import (
    FD_DATA_LENGTHS,
    INTERMISSION_BITS,
    FdFrameBits,
    crc15,
    data_frame_bits,
    fd_data_frame_bits,
    fd_nominal_frame_bits,
    fd_worst_case_frame_bits,
    frame_bits,
    nominal_frame_bits,
    stuff_bits,
    stuffed,
    unstuffed_bits,
    worst_case_frame_bits,
)
from rig.protocol import LAYOUTS
from rig.protocol.fast import CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG
from rig.protocol.raw import RECORD

_EXTENDED_KEY = 1 << 29  # above any 29-bit id
_OTHER_KEY = 1 << 30  # error frames and CAN FD frames: counted, not measured
_EFF_MASK, _SFF_MASK = 0x1FFFFFFF, 0x7FF
_NOT_PLAIN_SFF = 0xFFFFFFFF & ~_SFF_MASK  # a flag, or an id bit above 11
_ITER_RECORDS = RECORD.iter_unpack
_PENDING_STEP = 4096  # frames kept to be measured before the sampling halves its rate


# --- the rig's budget ----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BudgetRow:
    """One message of the rig's schedule, at its worst case."""

    name: str
    arbitration_id: int
    dlc: int
    frames_per_s: float
    classic_bits: int
    """Worst-case stuffing, intermission included."""
    fd_bits: FdFrameBits
    """The same payload as a CAN FD frame with BRS, worst-case dynamic stuffing."""

    def classic_share(self, bitrate_bit_s: float) -> float:
        return self.frames_per_s * self.classic_bits / bitrate_bit_s

    def fd_share(self, arbitration_bit_s: float, data_bit_s: float) -> float:
        return self.frames_per_s * self.fd_bits.duration_s(arbitration_bit_s, data_bit_s)


def rig_schedule(config: RigConfig) -> tuple[tuple[str, float], ...]:
    """Every message of the rig and how many a second, from the configuration: SYNC and
    the valve commands once a cycle; the angles and chamber pressures once a sample (on
    SYNC, or at the free-running rate); the heartbeats at their periods."""
    cycle_hz = config.controller.rate_hz
    t = config.transducers
    sample_hz = cycle_hz if t.sampling is SamplingMode.SYNC else t.free_running_rate_hz
    valve_hz, hpu_hz = 1.0 / config.valve_nodes.status_period_s, 1.0 / config.hpu.status_period_s
    return (
        ("SYNC", cycle_hz),
        ("TRANSDUCER_ALPHA", sample_hz),
        ("TRANSDUCER_BETA", sample_hz),
        ("VALVE_PRESSURE_1", sample_hz),
        ("VALVE_PRESSURE_2", sample_hz),
        ("VALVE_CMD_1", cycle_hz),
        ("VALVE_CMD_2", cycle_hz),
        ("VALVE_STATUS_1", valve_hz),
        ("VALVE_STATUS_2", valve_hz),
        ("HPU_STATUS", hpu_hz),
    )


def budget(config: RigConfig) -> tuple[BudgetRow, ...]:
    """The rig's schedule with each frame's worst-case length (DLC from the DBC)."""
    rows = []
    for name, per_s in rig_schedule(config):
        layout = LAYOUTS[name]
        rows.append(
            BudgetRow(
                name,
                layout.frame_id,
                layout.length,
                per_s,
                worst_case_frame_bits(layout.length),
                fd_worst_case_frame_bits(layout.length),
            )
        )
    return tuple(rows)


def schedule_note(config: RigConfig) -> str | None:
    """What `rigctl check-config` says when the rig's schedule does not fit its bus:
    more than the bitrate at worst-case stuffing (None: it fits). A configuration the
    simulator runs (it has no bandwidth) but a real bus could not carry."""
    rows = budget(config)
    bitrate = config.bus.bitrate_bit_s
    worst = sum(r.classic_share(bitrate) for r in rows)
    if worst <= 1.0:
        return None
    unstuffed = sum(r.frames_per_s * nominal_frame_bits(r.dlc) for r in rows) / bitrate
    return (
        f"controller.rate_hz = {config.controller.rate_hz:g}: the rig's frames need"
        f" {100 * unstuffed:.0f}-{100 * worst:.0f} % of bus.bitrate_bit_s ="
        f" {bitrate_text(bitrate)} (no to worst-case stuffing): more than a real bus"
        " carries; the simulator has no such limit"
    )


def cycle_path(
    rows: Sequence[BudgetRow],
    period_s: float,
    bitrate_bit_s: float,
    fd_data_bit_s: Sequence[float] = (2e6, 5e6),
) -> str:
    """One control cycle on the bus at worst: SYNC and the samples it calls for (angles,
    chamber pressures) come before the law can run, the valve commands after it, in the
    same period; a heartbeat is of lower priority and waits for a free bus."""
    before = [r for r in rows if r.name == "SYNC" or r.name.startswith(_SAMPLED)]
    after = [r for r in rows if r.name.startswith("VALVE_CMD_")]

    def times(duration: Callable[[BudgetRow], float]) -> str:
        b, a = sum(map(duration, before)), sum(map(duration, after))
        return (
            f"{1e6 * b:.0f} us before the law, {1e6 * a:.0f} us after it:"
            f" {100 * (a + b) / period_s:.0f} % of the {1e6 * period_s:.0f} us period"
        )

    lines = [
        f"one cycle at worst, classic {bitrate_text(bitrate_bit_s)}: "
        + times(lambda r: r.classic_bits / bitrate_bit_s)
    ]
    for d in fd_data_bit_s:
        lines.append(
            f"one cycle at worst, CAN FD {bitrate_text(bitrate_bit_s)} / {bitrate_text(d)}: "
            + times(lambda r, d=d: r.fd_bits.duration_s(bitrate_bit_s, d))
        )
    return "\n".join(lines)


_SAMPLED = ("TRANSDUCER_", "VALVE_PRESSURE_")


def budget_table(
    rows: Sequence[BudgetRow],
    bitrate_bit_s: float,
    fd_data_bit_s: Sequence[float] = (2e6, 5e6),
) -> str:
    """The budget as two Markdown tables: classic CAN at `bitrate_bit_s`, then CAN FD with
    that arbitration rate and each data rate of `fd_data_bit_s`."""
    rate = bitrate_text(bitrate_bit_s)
    lines = [
        f"| frame | id | DLC | bits, worst-case stuffing | per ms | share of {rate} |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r.name} | 0x{r.arbitration_id:03x} | {r.dlc} | {r.classic_bits} |"
            f" {r.frames_per_s / 1e3:.3g} | {100 * r.classic_share(bitrate_bit_s):.1f} % |"
        )
    per_ms = sum(r.frames_per_s for r in rows) / 1e3
    total = sum(r.classic_share(bitrate_bit_s) for r in rows)
    lines.append(f"| all | | | | {per_ms:.3g} | {100 * total:.1f} % |")
    lines.append("")
    shares = " | ".join(f"share at {rate} / {bitrate_text(d)}" for d in fd_data_bit_s)
    lines += [
        f"| frame (CAN FD, BRS) | DLC | bits at arbitration / data rate, worst case | per ms"
        f" | {shares} |",
        "| --- | --- | --- | --- |" + " --- |" * len(fd_data_bit_s),
    ]
    for r in rows:
        cells = " | ".join(f"{100 * r.fd_share(bitrate_bit_s, d):.1f} %" for d in fd_data_bit_s)
        lines.append(
            f"| {r.name} | {r.dlc} | {r.fd_bits.arbitration_bits} / {r.fd_bits.data_bits} |"
            f" {r.frames_per_s / 1e3:.3g} | {cells} |"
        )
    cells = " | ".join(
        f"{100 * sum(r.fd_share(bitrate_bit_s, d) for r in rows):.1f} %" for d in fd_data_bit_s
    )
    lines.append(f"| all | | | {per_ms:.3g} | {cells} |")
    return "\n".join(lines)


# --- the meter ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message's part of the bus over a report's duration."""

    name: str
    arbitration_id: int
    extended: bool
    frames: int
    frames_per_ms: float
    bits_each: float
    """Mean length on the wire, stuffing as measured on the sampled frames."""
    nominal_bits_each: float
    """Without stuff bits."""
    worst_bits_each: float
    """With the most stuff bits its length allows."""
    share: float
    """Of the bus's capacity, stuffing as measured (0.05 is 5 %)."""


@dataclass(frozen=True, slots=True)
class BusLoad:
    """The bus over `duration_s` at `bitrate_bit_s`: per message, and in total."""

    bitrate_bit_s: float
    duration_s: float
    messages: tuple[MessageLoad, ...]
    """By arbitration id (11-bit ids first)."""
    other_frames: int
    """Error frames and CAN FD frames: counted, not measured."""

    @property
    def frames(self) -> int:
        return sum(m.frames for m in self.messages)

    @property
    def frames_per_ms(self) -> float:
        return sum(m.frames_per_ms for m in self.messages)

    def _share(self, bits: float) -> float:
        capacity = self.duration_s * self.bitrate_bit_s
        return bits / capacity if capacity > 0 else 0.0

    @property
    def share(self) -> float:
        """Of the bus's capacity, stuffing as measured."""
        return self._share(sum(m.frames * m.bits_each for m in self.messages))

    @property
    def share_nominal(self) -> float:
        """As if no frame had a stuff bit: the least these frames could take."""
        return self._share(sum(m.frames * m.nominal_bits_each for m in self.messages))

    @property
    def share_worst(self) -> float:
        """As if every frame had its most stuff bits: the budget to plan with."""
        return self._share(sum(m.frames * m.worst_bits_each for m in self.messages))

    def summary_line(self) -> str:
        """`bus: 7.3 frames/ms, 71 % of 1 Mbit/s (stuffing as measured; 64-81 % with
        none and with worst-case stuffing)`."""
        line = (
            f"bus: {self.frames_per_ms:.1f} frames/ms, {100 * self.share:.0f} % of"
            f" {bitrate_text(self.bitrate_bit_s)} (stuffing as measured;"
            f" {100 * self.share_nominal:.0f}-{100 * self.share_worst:.0f} % with none and"
            " with worst-case stuffing)"
        )
        if self.other_frames:
            line += f"; {self.other_frames} error or CAN FD frames not counted in it"
        return line

    def breakdown(self) -> str:
        """The load per message as a Markdown table (README's)."""
        rows = [
            "| message | id | frames/ms | bits each (none / measured / worst stuffing)"
            " | share of the bus |",
            "| --- | --- | --- | --- | --- |",
        ]
        for m in self.messages:
            ident = f"0x{m.arbitration_id:08x}" if m.extended else f"0x{m.arbitration_id:03x}"
            rows.append(
                f"| {m.name} | {ident} | {m.frames_per_ms:.3f} | {m.nominal_bits_each:.0f} /"
                f" {m.bits_each:.1f} / {m.worst_bits_each:.0f} | {100 * m.share:.1f} % |"
            )
        rows.append(
            f"| all | | {self.frames_per_ms:.3f} | | {100 * self.share:.1f} %"
            f" ({100 * self.share_nominal:.1f}-{100 * self.share_worst:.1f} %) |"
        )
        return "\n".join(rows)


def bitrate_text(bit_s: float) -> str:
    """1e6 -> '1 Mbit/s', 5e5 -> '500 kbit/s'."""
    for scale, unit in ((1e6, "Mbit/s"), (1e3, "kbit/s")):
        if bit_s >= scale:
            return f"{bit_s / scale:.4g} {unit}"
    return f"{bit_s:.4g} bit/s"


class BusLoadMeter:
    """Counts the frames of a bus, by id; measures every `sample_every`-th of each.

    Feed it every frame sent and received (`add`); `report` turns the counts into a
    `BusLoad`. Not thread-safe (one loop feeds it).
    """

    __slots__ = ("_counts", "_pending", "_pending_limit", "_samples", "_stride", "sample_every")

    def __init__(self, sample_every: int = 64) -> None:
        if sample_every < 1:
            raise ValueError(f"sample_every = {sample_every}: expected an integer >= 1")
        self.sample_every = sample_every
        self._counts: dict[int, int] = {}
        # key -> [frames sampled, sum of exact, nominal and worst-case lengths]
        self._samples: dict[int, list[float]] = {}
        # the frames sampled and not measured yet, (key, frame) or (key, can_id, data):
        # measured by `report` (~10 us each: never in a cycle). Past _PENDING_STEP more,
        # the sampling halves its rate (`_stride` doubles), so that a run of hours keeps
        # a few thousand of them, not one every 64 frames
        self._pending: list[tuple] = []
        self._pending_limit = _PENDING_STEP
        self._stride = sample_every

    def add(self, frame: can.Message) -> None:
        """One frame on the bus (the cycle's cost: a dict increment, mostly)."""
        key = frame.arbitration_id
        if frame.is_extended_id:
            key |= _EXTENDED_KEY
        if frame.is_error_frame or frame.is_fd:
            key = _OTHER_KEY
        if self._count(key):
            self._sample(key, frame)

    def add_record(self, can_id: int, data: bytes) -> None:
        """`add` of a classic frame given as SocketCAN's can_id (flags included) and its
        data: the same count; a `can.Message` is built only for the frames sampled."""
        if can_id & CAN_ERR_FLAG:
            key = _OTHER_KEY
        elif can_id & CAN_EFF_FLAG:
            key = (can_id & _EFF_MASK) | _EXTENDED_KEY
        else:
            key = can_id & _SFF_MASK
        if self._count(key):
            self._sample_record(key, can_id, data)

    def add_records(self, records: Iterable[tuple[int, bytes]]) -> None:
        """`add_record` of each record, in one call: a frame with an 11-bit id and no
        flag (the rig's every frame) is one dict increment here, the rest go through
        `add_record`."""
        counts, every = self._counts, self._stride
        for can_id, data in records:
            if can_id & _NOT_PLAIN_SFF:
                self.add_record(can_id, data)
                continue
            n = counts.get(can_id, 0)
            counts[can_id] = n + 1
            if not n % every:
                self._sample_record(can_id, can_id, data)

    def add_raw(self, records: bytes) -> None:
        """`add_record` of each `struct can_frame` record of `records` (16 bytes each,
        `rig.protocol.raw.RECORD`: what a bus's `drain_raw` gives and `send_raw`
        takes), in one call: as `add_records`, one dict increment per rig frame."""
        counts, every = self._counts, self._stride
        for can_id, length, data in _ITER_RECORDS(records):
            if can_id & _NOT_PLAIN_SFF or length > 8:
                self.add_record(can_id, data[:length])
                continue
            n = counts.get(can_id, 0)
            counts[can_id] = n + 1
            if not n % every:
                self._sample_record(can_id, can_id, data[:length])

    def plain_counting(self) -> tuple[dict[int, int], int]:
        """The counts by key and the sampling stride, for a reader that counts the rig's
        frames inline (the bus I/O's read, a call per frame saved), as `add_records`
        does: a frame with an 11-bit id and no flag is its own key, its count raised by
        one, and when the count it had is a multiple of the stride the frame is kept to
        be measured (`sample_plain`). Asked again for each batch (the stride grows)."""
        return self._counts, self._stride

    def add_plain(self, can_id: int, data: bytes) -> None:
        """`add_record` of a frame with an 11-bit id and no flag (the rig's own SYNC and
        commands, as the bus I/O sends them): one dict increment."""
        counts = self._counts
        n = counts.get(can_id, 0)
        counts[can_id] = n + 1
        if not n % self._stride:
            self._sample_record(can_id, can_id, data)

    def sample_plain(self, can_id: int, data: bytes) -> None:
        """Keep one frame of an 11-bit id and no flag to be measured (`plain_counting`)."""
        self._sample_record(can_id, can_id, data)

    def _sample_record(self, key: int, can_id: int, data: bytes) -> None:
        self._pending.append((key, can_id, data))
        if len(self._pending) >= self._pending_limit:
            self._slow_down()

    def _count(self, key: int) -> bool:
        """Count one frame of `key`; whether it is one to sample (its length measured)."""
        counts = self._counts
        n = counts.get(key, 0)
        counts[key] = n + 1
        return n % self._stride == 0 and key != _OTHER_KEY

    def _sample(self, key: int, frame: can.Message) -> None:
        self._pending.append((key, frame))
        if len(self._pending) >= self._pending_limit:
            self._slow_down()

    def _slow_down(self) -> None:
        self._stride *= 2
        self._pending_limit = len(self._pending) + _PENDING_STEP

    def _measure(self) -> None:
        """Measure the frames kept (`_pending`) into `_samples`."""
        pending, self._pending = self._pending, []
        self._pending_limit = _PENDING_STEP
        for entry in pending:
            if len(entry) == 3:
                key, can_id, data = entry
                frame = can.Message(
                    arbitration_id=key & _EFF_MASK,
                    is_extended_id=bool(can_id & CAN_EFF_FLAG),
                    is_remote_frame=bool(can_id & CAN_RTR_FLAG),
                    dlc=len(data),
                    data=None if can_id & CAN_RTR_FLAG else data,
                )
            else:
                key, frame = entry
            exact = frame_bits(frame)
            if exact is None:  # not a frame a classic bus could carry: not measured
                continue
            remote, extended = frame.is_remote_frame, frame.is_extended_id
            sums = self._samples.setdefault(key, [0, 0.0, 0.0, 0.0])
            sums[0] += 1
            sums[1] += exact
            sums[2] += nominal_frame_bits(frame.dlc, extended=extended, remote=remote)
            sums[3] += worst_case_frame_bits(frame.dlc, extended=extended, remote=remote)

    @property
    def frames(self) -> int:
        """Every frame added, error and CAN FD frames included."""
        return sum(self._counts.values())

    def report(
        self,
        duration_s: float,
        bitrate_bit_s: float,
        name_of: Callable[[int], str | None] = lambda _: None,
    ) -> BusLoad:
        """The load of the frames added over `duration_s` (s) at `bitrate_bit_s`.

        name_of: a message's name from its id (e.g. `rig.protocol.message_name`; an
        extended id is never looked up), else its id in hex.
        """
        self._measure()
        per_ms = 1e-3 / duration_s if duration_s > 0 else 0.0
        capacity = duration_s * bitrate_bit_s
        messages = []
        other = self._counts.get(_OTHER_KEY, 0)
        for key in sorted(self._counts):
            if key == _OTHER_KEY:
                continue
            frames = self._counts[key]
            sums = self._samples.get(key)
            if sums is None:  # never a measurable frame (malformed ones)
                other += frames
                continue
            extended = bool(key & _EXTENDED_KEY)
            ident = key & (_EXTENDED_KEY - 1)
            n = sums[0]
            exact, nominal, worst = sums[1] / n, sums[2] / n, sums[3] / n
            name = None if extended else name_of(ident)
            messages.append(
                MessageLoad(
                    name=name or (f"0x{ident:08x}" if extended else f"0x{ident:03x}"),
                    arbitration_id=ident,
                    extended=extended,
                    frames=frames,
                    frames_per_ms=frames * per_ms,
                    bits_each=exact,
                    nominal_bits_each=nominal,
                    worst_bits_each=worst,
                    share=frames * exact / capacity if capacity > 0 else 0.0,
                )
            )
        return BusLoad(bitrate_bit_s, duration_s, tuple(messages), other)


__all__ = [
    "FD_DATA_LENGTHS",
    "INTERMISSION_BITS",
    "BudgetRow",
    "BusLoad",
    "BusLoadMeter",
    "FdFrameBits",
    "MessageLoad",
    "bitrate_text",
    "budget",
    "budget_table",
    "crc15",
    "cycle_path",
    "data_frame_bits",
    "fd_data_frame_bits",
    "fd_nominal_frame_bits",
    "fd_worst_case_frame_bits",
    "frame_bits",
    "main",
    "nominal_frame_bits",
    "rig_schedule",
    "stuff_bits",
    "stuffed",
    "unstuffed_bits",
    "worst_case_frame_bits",
]


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m rig.busload [--config PATH]`: the rig's bus budget (README's tables)."""
    parser = argparse.ArgumentParser(
        prog="python -m rig.busload", description="The rig's CAN bus budget, worst case."
    )
    parser.add_argument("--config", default=str(DEFAULT_CONFIG_PATH), help="rig.toml")
    parser.add_argument(
        "--fd-data-rate",
        type=float,
        action="append",
        metavar="BIT_S",
        help="a CAN FD data-phase bit rate (repeatable; default 2e6 and 5e6)",
    )
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return 2
    rates = tuple(args.fd_data_rate or (2e6, 5e6))
    rows = budget(config)
    print(budget_table(rows, config.bus.bitrate_bit_s, rates))
    print()
    print(cycle_path(rows, 1.0 / config.controller.rate_hz, config.bus.bitrate_bit_s, rates))
    return 0


if __name__ == "__main__":
    sys.exit(main())
