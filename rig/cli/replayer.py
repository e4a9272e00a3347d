"""A CAN log replayed through a fresh controller, decision for decision (`replay`), and
compared with the run: the engine behind `rigctl replay` (rig.cli.replay, which says
what a replay does and prints its result).

The journal's events (rig.journal) are indexed by the cycle they belong to
(`_JournalIndex`); a `_Replayer` steps the controller through the log's cycles at their
deadlines, applies the journal's calls between the same cycles, and compares what it
sends with the log (`_compare`) and the faults it latches with the run's
(`_compare_faults`). What the log lost (`_holes`) bounds how far it goes.

It assembles the controller: its imports of controller/ sit inside functions, so that
`rigctl --help` does not pay for them (start-up time); the types are imported for the
checker only.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig import journal as ev

if TYPE_CHECKING:
    import can

    from controller.node import ControllerNode
    from controller.service import Controller
    from rig.canlog import CanLog, LoggedCycle, ReplayBus
    from rig.config import RigConfig
    from rig.recording import RecordingWriter

_SHOWN_DIFFERENCES = 5


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault as a run or a replay latched it: after which cycle, when, what."""

    cycle: int
    t_s: float
    text: str  # "KIND: cause"
    reaction: str


@dataclass(slots=True)
class ReplayResult:
    """What a replay did and how it compares with the run it replays."""

    log: str
    journal: str | None
    cycles: int = 0
    frames_in: int = 0
    frames_compared: int = 0
    commands: int = 0
    live_faults: list[FaultEvent] = field(default_factory=list)
    replay_faults: list[FaultEvent] = field(default_factory=list)
    differences: list[str] = field(default_factory=list)  # the first few, cycle first
    difference_count: int = 0
    first_divergence_cycle: int | None = None
    final_mode: str = ""
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    journal_cycles: int = 0  # the last cycle the journal speaks of
    beyond_log: list[str] = field(default_factory=list)  # the journal's events past the log
    lost_frames: int = 0
    """Frames the run's log lost (write errors journaled, or fewer frames in the log
    than the end line says were written)."""
    lost_after_cycle: int | None = None
    """The last whole cycle before the first hole (replayed up to there), or None
    when where the frames went is not known."""
    lost_error: str | None = None  # the first write error the journal names
    journal_lost: int = 0  # journal lines the run could not write (its end line says)

    @property
    def truncated(self) -> bool:
        """The log ends before the run did (the journal goes on): a cut file."""
        return bool(self.beyond_log)

    @property
    def whole(self) -> bool:
        """Nothing of the run is missing from the log and the journal."""
        return not self.truncated and self.lost_frames == 0 and self.journal_lost == 0

    @property
    def reproduced(self) -> bool:
        """Every cycle of the run replayed, and nothing differed."""
        return self.difference_count == 0 and self.whole

    def differ(self, cycle: int, text: str) -> None:
        self.difference_count += 1
        if self.first_divergence_cycle is None:
            self.first_divergence_cycle = cycle
        if len(self.differences) < _SHOWN_DIFFERENCES:
            self.differences.append(f"cycle {cycle}: {text}")


def replay(
    log_path: str | Path,
    journal: str | Path | None = None,
    config: RigConfig | None = None,
    on_fault: Callable[[FaultEvent], object] | None = None,
    recording: str | Path | None = None,
) -> ReplayResult:
    """Replay a CAN log through a fresh controller; compare with the log and journal.

    journal: the journal's path (default: beside the log, if it is there; without one
    there are no operator commands and the cycles' deadlines come from the SYNC frames'
    timestamps). config: a RigConfig to use instead of the journal's (a what-if).
    on_fault: called with each FaultEvent of the replay as it latches.
    recording: write the replayed cycles' state samples to this MCAP file (the format
    of `rigctl record`, for `rigctl plot` and Foxglove), stamped with the log's SYNC
    times. Raises rig.canlog.CanLogError (or rig.config.ConfigError) on unreadable input.
    """
    from rig import canlog

    journal_file = Path(journal) if journal is not None else canlog.journal_path(log_path)
    events: list[ev.Event] = []
    if journal is not None or journal_file.is_file():
        events = canlog.read_journal(journal_file)
    # cut in the order the controller read and sent the frames (the file's is time)
    log = canlog.read_can_log(log_path, canlog.read_order(events))
    result = ReplayResult(str(log_path), str(journal_file) if events else None)
    result.frames_in = log.frames
    header = events[0] if events and isinstance(events[0], ev.Header) else ev.Header("")
    if config is None:
        config = _run_config(header, journal_file, result)
    if not events:
        result.notes.append(
            "no journal: no operator commands, and the cycles' deadlines come from the"
            " SYNC frames' timestamps"
        )
    if log.cut is not None:
        result.notes.append(f"the log is cut short: {log.cut}; replayed up to there")
    index = _JournalIndex.of(events, len(log.cycles), result)
    replayed = _holes(result, log, events)
    replayer = _Replayer(config, index, result, on_fault, header, journaled=bool(events))
    writer = None
    try:
        if recording is not None:
            writer = replayer.writer = _open_recording(recording, header, config, log_path)
        replayer.run(log, replayed)
    except BaseException:
        replayer.bus.shutdown()
        if writer is not None:  # half a recording of a failed replay: not left behind
            with contextlib.suppress(Exception):
                writer.close()
            with contextlib.suppress(OSError):
                Path(recording).unlink()
        raise
    result.final_mode = replayer.controller.mode.value
    replayer.bus.shutdown()
    if writer is not None:
        writer.close()
        result.notes.append(f"the replayed cycles are in {recording} (rigctl plot {recording})")
    _compare_faults(result)
    return result


def _run_config(header: ev.Header, journal_file: Path, result: ReplayResult) -> RigConfig:
    """The run's configuration, from the journal's header, or the default one without
    a journal (said in a note)."""
    from rig.config import DEFAULT_CONFIG_PATH, load_config
    from rig.shipped import shown

    if "config" in header.fields:
        config, note = journal_config(header.fields["config"], f"{journal_file} (config)")
        if note is not None:
            result.notes.append(note)
        return config
    result.notes.append(f"no journal: the default configuration ({shown(DEFAULT_CONFIG_PATH)})")
    return load_config()


@dataclass(slots=True)
class _JournalIndex:
    """The journal's events by what the replay needs of them."""

    marks: dict[int, int] = field(default_factory=dict)  # cycle: its deadline's k
    calls: dict[int, list[ev.Call]] = field(default_factory=dict)  # after cycle n
    failing: set[int] = field(default_factory=set)  # sends that failed (counted before)
    recv_failures: dict[int, list[str]] = field(default_factory=dict)  # after n sends

    @classmethod
    def of(cls, events: list[ev.Event], last_cycle: int, result: ReplayResult) -> _JournalIndex:
        """The index of `events`; the run's faults, and what the journal says past the
        log's `last_cycle`, into `result`."""
        index = cls()
        if events and not any(isinstance(e, ev.End) for e in events):
            result.beyond_log.append(
                "the journal has no end line: the run did not close its log (it died?), so"
                " the log may end before the run did"
            )
        for event in events[1:]:
            index._add(event, last_cycle, result)
        return index

    def _add(self, event: ev.Event, last_cycle: int, result: ReplayResult) -> None:
        # the order is read_can_log's; retimed frames only changed times; the holes
        # (Lost) are _holes'
        where, what = 0, ""  # the cycle it belongs to (the bus's failures: none)
        match event:
            case ev.SendFailed():
                self.failing.add(event.send_failed)
            case ev.RecvFailed():
                self.recv_failures.setdefault(event.recv_failed, []).append(event.error)
            case ev.CycleMark():
                self.marks[event.cycle] = event.k
                where, what = event.cycle, "a missed deadline"
            case ev.Call():
                self.calls.setdefault(event.after, []).append(event)
                where, what = event.after, event.cmd
            case ev.FaultLatched():
                fault = FaultEvent(event.after, event.t, event.fault, event.reaction)
                result.live_faults.append(fault)
                where, what = event.after, event.fault
            case ev.End() | ev.Order() | ev.Retimed() | ev.Header():
                return
        result.journal_cycles = max(result.journal_cycles, where)
        if where > last_cycle and len(result.beyond_log) < _SHOWN_DIFFERENCES:
            result.beyond_log.append(f"cycle {where}: {what}")


def _open_recording(
    recording: str | Path, header: ev.Header, config: RigConfig, log_path: str | Path
) -> RecordingWriter:
    """The --mcap recording of the replayed cycles, new (never over a file); under the
    run's rig id (a journal written before it named the rig: the configuration's)."""
    from rig.canlog import CanLogError
    from rig.recording import RecordingWriter

    rig_id = str(header.get("rig_id") or config.zenoh.rig_id)
    try:
        return RecordingWriter.create(
            recording, rig_id, overwrite=False, metadata={"replay_of": str(log_path)}
        )
    except FileExistsError:
        raise CanLogError(
            f"--mcap {str(recording)!r}: the file exists; choose another name or remove it"
        ) from None
    except OSError as exc:
        raise CanLogError(f"--mcap {str(recording)!r}: {exc.strerror or exc}") from None


class _Replayer:
    """A fresh controller on a ReplayBus, stepped through a log's cycles."""

    def __init__(
        self,
        config: RigConfig,
        index: _JournalIndex,
        result: ReplayResult,
        on_fault: Callable[[FaultEvent], object] | None,
        header: ev.Header,
        journaled: bool,
    ) -> None:
        from controller.node import ControllerNode
        from controller.service import Controller
        from rig import canlog, telemetry

        self.index, self.result, self.on_fault = index, result, on_fault
        self.writer: RecordingWriter | None = None  # --mcap's, set by replay
        self.journaled = journaled
        self.rate_hz = config.controller.rate_hz
        self.period_s = 1.0 / self.rate_hz
        self.lockstep_time = header.get("t_of_k") == "k * period_s"
        # a journal written before it named the rig: the replay's configuration's
        rig_id = str(header.get("rig_id") or config.zenoh.rig_id)
        self.state_key = telemetry.keys(rig_id).state
        self.bus: ReplayBus = canlog.ReplayBus(frozenset(index.failing), index.recv_failures)
        self.controller: Controller = Controller(config, self.bus)
        self.raised_after: set[int] = set()  # cycles of the replay that raised (a bug)
        self.node: ControllerNode = ControllerNode(
            self.controller, log=lambda line: None, journal=self._journal
        )

    def run(self, log: CanLog, replayed: int) -> None:
        """The commands before the first cycle, then the first `replayed` cycles."""
        start = time.perf_counter()
        for event in self.index.calls.get(0, ()):  # commands before the first cycle
            self.apply(event, 0)
        _compare(self.result, 0, log.prelude, self.bus.take_sent())
        deadlines = _deadlines(log.cycles, self.index.marks, self.journaled, self.period_s)
        for cycle, k in zip(log.cycles[:replayed], deadlines[:replayed], strict=True):
            self.step(log, cycle, k)
        self.result.wall_s = time.perf_counter() - start

    def step(self, log: CanLog, cycle: LoggedCycle, k: int) -> None:
        """One logged cycle at deadline k: stepped, its commands applied, compared."""
        n, result = cycle.index, self.result
        t_s = k * self.period_s if self.lockstep_time else k / self.rate_hz
        self.bus.load(cycle.inputs)
        record = self.node.step(t_s, k)
        if self.writer is not None and record is not None:
            from rig import telemetry

            stamp_ns = round(cycle.sync_timestamp_s * 1e9)
            self.writer.write(self.state_key, telemetry.state_payload(record), stamp_ns)
        for event in self.index.calls.get(n, ()):
            self.apply(event, n)
        sent = self.bus.take_sent()
        logged = cycle.outputs
        if n == len(log.cycles) and (log.cut is not None or result.truncated):
            # the log was cut inside this cycle: what it kept must be what was sent
            sent = sent[: len(logged)]
        elif not self.journaled and n == len(log.cycles) and len(logged) > len(sent):
            # no journal to say so, but frames after the last cycle's own are the
            # run's shutdown nulls
            result.notes.append(
                f"{len(logged) - len(sent)} controller frames after the last cycle"
                " (the shutdown nulls) not replayed"
            )
            logged = logged[: len(sent)]
        _compare(result, n, logged, sent)
        result.cycles = n

    def apply(self, event: ev.Call, cycle: int) -> None:
        """The journal's call `event`, after `cycle`; its answer compared with the run's."""
        self.result.commands += 1
        calls = {
            "program": self._program,
            "start_checked": self._start_checked,
            "deactivate": self._deactivate,
            "internal_fault": self._internal_fault,
        }
        call = calls.get(event.cmd)
        refusal = call(event, cycle) if call is not None else self.node.apply(event.cmd, None)
        if refusal != event.refusal:
            self.result.differ(
                cycle,
                f"command {event.cmd}: the run answered {_answer(event.refusal)},"
                f" the replay {_answer(refusal)}",
            )

    def _journal(self, event: ev.Event) -> None:
        """The replay's own journal: its faults kept, its raising cycles noted."""
        if isinstance(event, ev.FaultLatched):
            self._fault(FaultEvent(event.after, event.t, event.fault, event.reaction))
        elif isinstance(event, ev.Call) and event.cmd == "internal_fault":
            self.raised_after.add(event.after)

    def _fault(self, fault: FaultEvent) -> None:
        self.result.replay_faults.append(fault)
        if self.on_fault is not None:
            self.on_fault(fault)

    def _program(self, event: ev.Call, cycle: int) -> str | None:
        return self.node.apply("program", _items(event))

    def _start_checked(self, event: ev.Call, cycle: int) -> str | None:
        from controller.trajectory import CheckedProgram

        try:
            start = tuple(tuple(float(x) for x in part) for part in event.details["start"])
        except (TypeError, ValueError):
            raise ValueError(
                f"journal start_checked after cycle {cycle}: bad start state"
                f" {event.details['start']!r}"
            ) from None
        # the checker's needs (the lowest supply each item stays feasible at) are not
        # journaled: derived again, the same pure check the run's checker made
        program = _items(event)
        planned = self.controller.trajectory.plan_program(program, start)
        if isinstance(planned, CheckedProgram):
            program = planned
        return self.node.start_checked(program, start)

    def _deactivate(self, event: ev.Call, cycle: int) -> None:
        self.node.deactivate()

    def _internal_fault(self, event: ev.Call, cycle: int) -> None:
        # the run's step raised; if the replay's did not (the exception came from
        # outside the controller: a publisher, a recorder), the run's reaction is
        # applied so that both go on from the same state
        if cycle in self.raised_after:
            return
        with contextlib.suppress(Exception):
            self.controller.deactivate()
        fault = self.controller.internal_fault(str(event.details.get("cause")))
        self._fault(FaultEvent(cycle, fault.t_s, str(fault), fault.reaction.value))


def _items(event: ev.Call) -> list[Any]:
    """The program of a journaled call, as the controller's items."""
    from rig import telemetry

    parsed = telemetry.parse_program(json.dumps(event.details["items"]).encode())
    if isinstance(parsed, telemetry.CommandError):
        raise ValueError(f"journal program not readable: {parsed}")
    return parsed


def fill_missing_keys(
    mapping: Mapping[str, Any], defaults: Mapping[str, Any], prefix: str = ""
) -> tuple[dict[str, Any], tuple[str, ...]]:
    """`mapping` with each key of `defaults` that it lacks taken from `defaults`,
    recursively into the tables both have; and the dotted names of the keys taken, in
    the order of `defaults`. Keys only in `mapping` stay (config_from_mapping calls
    them unknown); a value of another kind than its default is left for it to report.
    Neither argument is changed."""
    merged = dict(mapping)
    filled: list[str] = []
    for key, default in defaults.items():
        name = f"{prefix}{key}"
        if key not in mapping:
            merged[key] = copy.deepcopy(default)
            filled.append(name)
        elif isinstance(default, Mapping) and isinstance(mapping[key], Mapping):
            merged[key], inner = fill_missing_keys(mapping[key], default, f"{name}.")
            filled.extend(inner)
    return merged, tuple(filled)


def journal_config(mapping: Any, source: str) -> tuple[RigConfig, str | None]:
    """The RigConfig a journal's configuration describes, and a note when keys it
    lacks (a journal of an older version) were taken from the shipped configuration.
    Raises ConfigError for what is still wrong (an unknown key, a bad value)."""
    from rig.config import (
        DEFAULT_CONFIG_PATH,
        ConfigError,
        config_from_mapping,
        config_to_mapping,
        load_config,
    )
    from rig.shipped import shown

    if not isinstance(mapping, Mapping):
        return config_from_mapping(mapping, source), None  # it says what is wrong
    shipped_name = shown(DEFAULT_CONFIG_PATH)
    try:
        shipped = config_to_mapping(load_config())
    except ConfigError:
        # the journal's own configuration may be whole (every key is required: it says
        # when one is missing): then it does without
        unfilled = f"{source}; {shipped_name} is not readable, so nothing was filled in"
        return config_from_mapping(mapping, unfilled), None
    merged, filled = fill_missing_keys(mapping, shipped)
    config = config_from_mapping(merged, source)
    if not filled:
        return config, None
    count = f"{len(filled)} key{'' if len(filled) == 1 else 's'}"
    return config, (
        f"journal from an older version: {count} taken from {shipped_name}: {', '.join(filled)}"
    )


def _holes(result: ReplayResult, log: CanLog, events: list[ev.Event]) -> int:
    """What the log lost (the journal's Lost events, its End line's counts), into
    `result`; how many of the log's cycles can be replayed: up to the first hole."""
    cycles = len(log.cycles)
    holes = [e for e in events[1:] if isinstance(e, ev.Lost)]
    end = next((e for e in reversed(events) if isinstance(e, ev.End)), None)
    lost = sum(e.lost for e in holes)
    if end is not None:
        lost = max(lost, end.lost)
        result.journal_lost = end.journal_lost
        # fewer frames in the log than the run wrote (and flushed): gone since (a copy
        # cut short?); frames of a batch counted lost may be in the log all the same,
        # so more frames than written is no proof of anything
        missing = end.frames - log.frames
        if missing > 0:
            lost += missing
    if holes:
        first = min(holes, key=lambda e: e.after_frames)
        result.lost_error = first.error
        cycles = log.cycles_before(first.after_frames)
        result.lost_after_cycle = cycles
    elif lost and (log.cut is not None or result.truncated):
        result.lost_after_cycle = cycles  # gone from the end: the log's last cycle
    result.lost_frames = lost
    return cycles


def _deadlines(
    cycles: list[LoggedCycle], marks: dict[int, int], journaled: bool, period_s: float
) -> list[int]:
    """The deadline index k of each logged cycle: the journal's mark, or, for a cycle
    not marked, its predecessor's k + 1; without a journal, k advances by the gap
    between SYNC timestamps, in periods."""
    ks: list[int] = []
    k = -1
    previous_stamp = math.nan
    for cycle in cycles:
        n = cycle.index
        if n in marks:
            k = marks[n]
        elif not journaled and n > 1 and math.isfinite(previous_stamp):
            k += max(1, round((cycle.sync_timestamp_s - previous_stamp) / period_s))
        else:
            k += 1
        previous_stamp = cycle.sync_timestamp_s
        ks.append(k)
    return ks


def _answer(refusal: object) -> str:
    return "ok" if refusal is None else f"refused ({refusal})"


def _compare(
    result: ReplayResult, cycle: int, logged: list[can.Message], sent: list[can.Message]
) -> None:
    from rig.canlog import describe_frame, same_frame

    for i, (a, b) in enumerate(zip(logged, sent, strict=False)):
        result.frames_compared += 1
        if not same_frame(a, b):
            result.differ(
                cycle, f"frame {i + 1} sent: the log has {describe_frame(a)},"
                f" the replay sent {describe_frame(b)}"
            )  # fmt: skip
            return
    if len(logged) != len(sent):
        result.differ(
            cycle, f"the log has {len(logged)} controller frames, the replay sent {len(sent)}"
        )


def _compare_faults(result: ReplayResult) -> None:
    if result.journal is None:
        return
    live = [(f.cycle, f.text) for f in result.live_faults if f.cycle <= result.cycles]
    again = [(f.cycle, f.text) for f in result.replay_faults]
    if live != again:
        missing = [f for f in live if f not in again]
        extra = [f for f in again if f not in live]
        cycle = min(c for c, _ in missing + extra) if missing + extra else result.cycles
        parts = []
        if missing:
            parts.append("not repeated: " + "; ".join(f"{t} (cycle {c})" for c, t in missing))
        if extra:
            parts.append("new: " + "; ".join(f"{t} (cycle {c})" for c, t in extra))
        result.differ(cycle, "faults " + ", ".join(parts))
