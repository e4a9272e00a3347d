"""`rigctl replay FILE`: a CAN log fed through the controller offline, decision for decision.

The log (`rigctl run --can-log FILE`, `rig.canlog`) is cut into the cycles the
controller ran: each cycle's inputs are handed to a fresh Controller at that cycle's
own deadline (the journal's, or the SYNC frames' timestamps), and the journal's
commands are applied between the same cycles as in the run. Everything the controller
decides is a function of those inputs, so the replay repeats the run: the same
faults at the same cycles, the same valve commands bit for bit, the same refusals.
What it sends is compared with the log, frame by frame; the first difference is
reported with the cycle it happened in.

Never "reproduced" over a hole: a journal that reports frames lost to write errors
(its `lost` events, its end line), or a log holding fewer frames than the end line
says were written, make the replay stop where the log stops being whole and say how
many frames were lost after which cycle. A read that failed in the run (the journal's
`recv_failed`) fails again after as many sends, so the link-lost fault repeats. A
journal of an older version, whose configuration lacks keys added since, gets them
from the shipped configuration (config/rig.toml), and a note names them.

Exit status: `EXIT_STATUS` below, which its --help prints.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig import journal as ev
from rig.cli.usage import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, ExitStatus, add_command

EXIT_DIVERGED = EXIT_FAILURE
EXIT_STATUS = ExitStatus(
    (
        (
            EXIT_OK,
            "reproduced; or, with --config, replayed under another configuration (the"
            " differences are then the point, and reported)",
        ),
        (
            EXIT_DIVERGED,
            "the replay diverged from the log (the first differences printed), or the log"
            " is not whole (cut, or frames lost)",
        ),
        (EXIT_USAGE, "a file that cannot be read (the log, its journal, --config), a bad option"),
    )
)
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
    config: Any = None,
    on_fault: Any = None,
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
    from controller.node import ControllerNode
    from controller.service import Controller
    from controller.trajectory import CheckedProgram, ConeSweep, Target
    from rig import canlog, telemetry
    from rig.config import DEFAULT_CONFIG_PATH, load_config
    from rig.shipped import shown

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
        if "config" in header.fields:
            config, note = journal_config(header.fields["config"], f"{journal_file} (config)")
            if note is not None:
                result.notes.append(note)
        else:
            config = load_config()
            default = shown(DEFAULT_CONFIG_PATH)
            result.notes.append(f"no journal: the default configuration ({default})")
    if not events:
        result.notes.append(
            "no journal: no operator commands, and the cycles' deadlines come from the"
            " SYNC frames' timestamps"
        )
    rate_hz = config.controller.rate_hz
    period_s = 1.0 / rate_hz
    lockstep_time = header.get("t_of_k") == "k * period_s"

    marks: dict[int, int] = {}
    calls: dict[int, list[ev.Call]] = {}
    failing: set[int] = set()
    recv_failures: dict[int, list[str]] = {}
    last_cycle = len(log.cycles)
    if log.cut is not None:
        result.notes.append(f"the log is cut short: {log.cut}; replayed up to there")
    if events and not any(isinstance(e, ev.End) for e in events):
        result.beyond_log.append(
            "the journal has no end line: the run did not close its log (it died?), so"
            " the log may end before the run did"
        )
    for event in events[1:]:
        if isinstance(event, ev.End | ev.Order | ev.Retimed | ev.Header):
            continue  # the order is read_can_log's; retimed frames only changed times
        where, what = 0, ""  # the cycle it belongs to (the bus's failures, losses: none)
        match event:
            case ev.CycleMark():
                where, what = event.cycle, "a missed deadline"
            case ev.Call():
                where, what = event.after, event.cmd
            case ev.FaultLatched():
                where, what = event.after, event.fault
        result.journal_cycles = max(result.journal_cycles, where)
        if where > last_cycle and len(result.beyond_log) < _SHOWN_DIFFERENCES:
            result.beyond_log.append(f"cycle {where}: {what}")
        match event:
            case ev.SendFailed():
                failing.add(event.send_failed)
            case ev.RecvFailed():
                recv_failures.setdefault(event.recv_failed, []).append(event.error)
            case ev.Lost():
                pass  # holes: _holes below
            case ev.CycleMark():
                marks[event.cycle] = event.k
            case ev.Call():
                calls.setdefault(event.after, []).append(event)
            case ev.FaultLatched():
                result.live_faults.append(
                    FaultEvent(event.after, event.t, event.fault, event.reaction)
                )

    replayed = _holes(result, log, events)
    bus = canlog.ReplayBus(frozenset(failing), recv_failures)
    controller = Controller(config, bus)
    raised_after: set[int] = set()  # cycles of the replay that raised (a bug)

    def journal_of_replay(event: ev.Event) -> None:
        if isinstance(event, ev.FaultLatched):
            fault = FaultEvent(event.after, event.t, event.fault, event.reaction)
            result.replay_faults.append(fault)
            if on_fault is not None:
                on_fault(fault)
        elif isinstance(event, ev.Call) and event.cmd == "internal_fault":
            raised_after.add(event.after)

    node = ControllerNode(controller, log=lambda line: None, journal=journal_of_replay)
    writer = None
    state_key = ""
    if recording is not None:
        from rig.recording import RecordingWriter

        rig_id = str(header.get("rig_id", telemetry.DEFAULT_RIG_ID))
        try:
            writer = RecordingWriter.create(
                recording, rig_id, overwrite=False, metadata={"replay_of": str(log_path)}
            )
        except FileExistsError:
            raise canlog.CanLogError(
                f"--mcap {str(recording)!r}: the file exists; choose another name or remove it"
            ) from None
        except OSError as exc:
            raise canlog.CanLogError(f"--mcap {str(recording)!r}: {exc.strerror or exc}") from None
        state_key = telemetry.keys(rig_id).state

    def items(event: ev.Call) -> list:
        parsed = telemetry.parse_program(
            json.dumps(event.details["items"]).encode(), make_target=Target, make_cone=ConeSweep
        )
        if isinstance(parsed, telemetry.CommandError):
            raise ValueError(f"journal program not readable: {parsed}")
        return parsed

    def apply(event: ev.Call, cycle: int) -> None:
        name = event.cmd
        result.commands += 1
        if name == "program":
            refusal = node.apply("program", items(event))
        elif name == "start_checked":
            try:
                start = tuple(tuple(float(x) for x in part) for part in event.details["start"])
            except (TypeError, ValueError):
                raise ValueError(
                    f"journal start_checked after cycle {cycle}: bad start state"
                    f" {event.details['start']!r}"
                ) from None
            # the checker's needs (the lowest supply each item stays feasible at) are
            # not journaled: derived again, the same pure check the run's checker made
            program = items(event)
            planned = controller.trajectory.plan_program(program, start)
            if isinstance(planned, CheckedProgram):
                program = planned
            refusal = node.start_checked(program, start)
        elif name == "deactivate":
            node.deactivate()
            refusal = None
        elif name == "internal_fault":
            # the run's step raised; if the replay's did not (the exception came from
            # outside the controller: a publisher, a recorder), the run's reaction is
            # applied so that both go on from the same state
            if cycle not in raised_after:
                with contextlib.suppress(Exception):
                    controller.deactivate()
                fault = controller.internal_fault(str(event.details.get("cause")))
                again = FaultEvent(cycle, fault.t_s, str(fault), fault.reaction.value)
                result.replay_faults.append(again)
                if on_fault is not None:
                    on_fault(again)
            refusal = None
        else:
            refusal = node.apply(name, None)
        if refusal != event.refusal:
            result.differ(
                cycle,
                f"command {name}: the run answered {_answer(event.refusal)},"
                f" the replay {_answer(refusal)}",
            )

    journaled = bool(events)

    def replay_cycle(cycle: Any, k: int) -> None:
        """One logged cycle at deadline k: stepped, its commands applied, compared."""
        n = cycle.index
        t_s = k * period_s if lockstep_time else k / rate_hz
        bus.load(cycle.inputs)
        record = node.step(t_s, k)
        if writer is not None and record is not None:
            stamp_ns = round(cycle.sync_timestamp_s * 1e9)
            writer.write(state_key, telemetry.state_payload(record), stamp_ns)
        for event in calls.get(n, ()):
            apply(event, n)
        sent = bus.take_sent()
        logged = cycle.outputs
        if n == len(log.cycles) and (log.cut is not None or result.truncated):
            # the log was cut inside this cycle: what it kept must be what was sent
            sent = sent[: len(logged)]
        elif not journaled and n == len(log.cycles) and len(logged) > len(sent):
            # no journal to say so, but frames after the last cycle's own are the
            # run's shutdown nulls
            result.notes.append(
                f"{len(logged) - len(sent)} controller frames after the last cycle"
                " (the shutdown nulls) not replayed"
            )
            logged = logged[: len(sent)]
        _compare(result, n, logged, sent)
        result.cycles = n

    start = time.perf_counter()
    try:
        for event in calls.get(0, ()):  # commands before the first cycle
            apply(event, 0)
        _compare(result, 0, log.prelude, bus.take_sent())
        deadlines = _deadlines(log.cycles, marks, journaled, period_s)
        for cycle, k in zip(log.cycles[:replayed], deadlines[:replayed], strict=True):
            replay_cycle(cycle, k)
    except BaseException:
        bus.shutdown()
        if writer is not None:  # half a recording of a failed replay: not left behind
            with contextlib.suppress(Exception):
                writer.close()
            with contextlib.suppress(OSError):
                Path(recording).unlink()
        raise
    result.wall_s = time.perf_counter() - start
    result.final_mode = controller.mode.value
    bus.shutdown()
    if writer is not None:
        writer.close()
        result.notes.append(f"the replayed cycles are in {recording} (rigctl plot {recording})")
    _compare_faults(result)
    return result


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


def journal_config(mapping: Any, source: str) -> tuple[Any, str | None]:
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


def _holes(result: ReplayResult, log: Any, events: list[ev.Event]) -> int:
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


def _deadlines(cycles: list, marks: dict[int, int], journaled: bool, period_s: float) -> list[int]:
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


def _compare(result: ReplayResult, cycle: int, logged: list, sent: list) -> None:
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


# --- the command ------------------------------------------------------------------


def register(sub: argparse._SubParsersAction) -> None:
    """Add `replay` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "replay",
        help="feed a CAN log (rigctl run --can-log) through the controller offline",
        description=(
            "Replay a CAN log recorded by `rigctl run --can-log FILE` (.blf, .asc, .log):"
            " each cycle's frames go to a fresh controller at the cycle's own deadline,"
            " with the journal's commands (FILE.journal.jsonl) between the same cycles."
            " Its decisions repeat the run's: the faults, at the same cycles, and the"
            " valve commands, compared with the log bit for bit. Runs offline: needs the"
            " log (and its journal), no bus and no controller."
        ),
        exits=EXIT_STATUS,
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="the CAN log")
    parser.add_argument(
        "--journal",
        type=Path,
        default=None,
        metavar="JOURNAL",
        help="the journal (default: FILE.journal.jsonl)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="replay under this configuration instead of the run's (a what-if: differences"
        " are reported, exit 0; default: the run's, from the journal)",
    )
    parser.add_argument(
        "--mcap",
        type=Path,
        default=None,
        metavar="OUT",
        help="also write the replayed cycles as a recording (rigctl record's MCAP format),"
        " for rigctl plot and Foxglove",
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.set_defaults(handler=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from rig.canlog import CanLogError
    from rig.config import ConfigError, load_config

    config = None
    if args.config is not None:
        try:
            config = load_config(args.config)
        except ConfigError as exc:
            print(f"rigctl: replay: invalid configuration {exc}", file=sys.stderr)
            return EXIT_USAGE

    def show(fault: FaultEvent) -> None:
        if not args.json:
            print(
                f"FAULT after cycle {fault.cycle} (t = {fault.t_s:.3f} s): {fault.text}"
                f" -> {fault.reaction}",
                flush=True,
            )

    try:
        result = replay(args.file, args.journal, config, on_fault=show, recording=args.mcap)
    except (CanLogError, ConfigError, ValueError, KeyError, TypeError) as exc:
        print(f"rigctl: replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print(json.dumps(_as_json(result), indent=2))
    else:
        _print(result, what_if=config is not None)
    if config is not None or result.reproduced:
        return EXIT_OK
    return EXIT_DIVERGED


def _print(result: ReplayResult, what_if: bool) -> None:
    for note in result.notes:
        print(f"note: {note}")
    journal = f" with {result.journal}" if result.journal else ""
    print(
        f"replayed {result.log}{journal}: {result.cycles} cycles, {result.frames_in} frames,"
        f" {result.commands} commands, in {result.wall_s:.2f} s; final mode {result.final_mode}"
    )
    if result.journal is not None:
        faults = result.live_faults
        live = ", ".join(f"{f.text.split(':')[0]} after cycle {f.cycle}" for f in faults)
        print(f"the run's faults: {live or 'none'}")
    if result.difference_count == 0 and not result.whole:
        for line in _gaps(result):
            print(line)
        return
    if result.journal is None and result.difference_count == 0:
        print(
            f"replayed without a journal: {result.frames_compared} controller frames identical"
            " to the log (no commands, faults not compared)"
        )
        return
    if result.reproduced:
        count = len(result.replay_faults)
        print(
            f"reproduced: {count} fault{'' if count == 1 else 's'} at the same cycles,"
            f" {result.frames_compared} controller frames identical to the log"
        )
        return
    verb = "under the other configuration" if what_if else "DIVERGED"
    print(
        f"{verb}: {result.difference_count} differences, the first in cycle"
        f" {result.first_divergence_cycle}:"
    )
    for line in result.differences:
        print(f"  {line}")
    if not result.whole:
        for line in _gaps(result):
            print(line)


def _gaps(result: ReplayResult) -> list[str]:
    """What is missing from the log and the journal, as lines (empty when whole)."""
    lines = []
    verdict = "reproduced" if result.difference_count == 0 else "replayed"
    frames = f"{result.lost_frames} frame{'' if result.lost_frames == 1 else 's'}"
    if result.lost_frames and result.lost_error is not None:
        lines.append(
            f"{verdict} up to cycle {result.lost_after_cycle}; the log lost {frames} after it"
            f" (write errors in the run: {result.lost_error}); not replayed beyond"
        )
    elif result.lost_frames and result.lost_after_cycle is not None:
        lines.append(
            f"{verdict} up to cycle {result.lost_after_cycle}, where the log ends; {frames}"
            " the run wrote are not in it (the journal's end line): a log cut short"
        )
    elif result.lost_frames:
        lines.append(
            f"the log holds {result.frames_in} frames, {frames} fewer than the run wrote"
            " (the journal's end line): where they went is not known, so not called"
            " reproduced"
        )
    if result.truncated:
        if not lines:
            lines.append(
                f"{verdict} up to cycle {result.cycles}, where the log ends; the journal goes"
                f" on to cycle {result.journal_cycles} (a cut log: the run died, or its file"
                " was not closed). Not replayed:"
            )
        else:
            lines.append(f"the journal goes on to cycle {result.journal_cycles}. Not replayed:")
        lines.extend(f"  {line}" for line in result.beyond_log)
    if result.journal_lost:
        lines.append(
            f"the journal lost {result.journal_lost} lines (write errors in the run):"
            " commands or faults may be missing from it, so not called reproduced"
        )
    return lines


def _as_json(result: ReplayResult) -> dict[str, Any]:
    def faults(items: list[FaultEvent]) -> list[dict[str, Any]]:
        return [
            {"cycle": f.cycle, "t": f.t_s, "fault": f.text, "reaction": f.reaction} for f in items
        ]

    return {
        "log": result.log,
        "journal": result.journal,
        "cycles": result.cycles,
        "frames": result.frames_in,
        "frames_compared": result.frames_compared,
        "commands": result.commands,
        "reproduced": result.reproduced,
        "truncated": result.truncated,
        "lost_frames": result.lost_frames,
        "lost_after_cycle": result.lost_after_cycle,
        "lost_error": result.lost_error,
        "journal_lost": result.journal_lost,
        "journal_cycles": result.journal_cycles,
        "beyond_log": result.beyond_log,
        "first_divergence_cycle": result.first_divergence_cycle,
        "differences": result.differences,
        "difference_count": result.difference_count,
        "run_faults": faults(result.live_faults),
        "replay_faults": faults(result.replay_faults),
        "final_mode": result.final_mode,
        "notes": result.notes,
    }
