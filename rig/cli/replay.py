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

The replay itself is rig.cli.replayer's (`replay`, `ReplayResult`, re-exported here);
this module is the command: its options, its exit status (`EXIT_STATUS` below, which
its --help prints) and how it prints a result.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rig.cli.replayer import (
    FaultEvent,
    ReplayResult,
    fill_missing_keys,
    journal_config,
    replay,
)
from rig.cli.usage import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, ExitStatus, add_command

__all__ = [
    "EXIT_STATUS",
    "FaultEvent",
    "ReplayResult",
    "cmd_replay",
    "fill_missing_keys",
    "journal_config",
    "register",
    "replay",
]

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
