"""`rigctl plot FILE --out DIR`: PNG figures of a recording (`rigctl record`).

Reads the recording with `rig.recording.read_recording` and writes, for each
controller run in it, seven figures named after the file (`run.mcap` ->
`run-angles.png`, ...):

    angles     alpha and beta: measured, estimated and reference, deg
    tracking   tracking error q_est - q_ref per axis, mrad (RMS and max while moving)
    forces     demanded actuator forces, N
    spools     spool commands, fraction of full opening in [-1, 1]
    strokes    actuator lengths against the stroke limits and the safety margin, mm
               (from --config: rig.model's stroke_min_m / stroke_max_m, [safety])
    timing     histograms of late_us and compute_us, log count ("not measured" when
               the recording has none, e.g. lockstep)
    modes      the mode as coloured bands over t, the program segments, fault onsets
               with their kind (from the state's faults and the status messages)

The time axis is the controller's `t` (s). FAULT and ESTOP spans are shaded on the
time plots. A recording that spans a controller restart (seq or t going back) has
more than one run: each run gets its own set, `run-run1-angles.png`, ... (their t
axes overlap, so one figure would draw them over each other).

The figures are rig.cli.plot_figures' (matplotlib through `matplotlib.figure.Figure`
with the Agg canvas, no pyplot, as `rig.paper_figures`: no display needed, no global
state); this module is the command.

Exit status: 0 figures written; 2 a file that is missing, not MCAP or without state
samples, a bad option or configuration, or an output folder that cannot be written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.plot_figures import (
    DEFAULT_DPI,
    FIGURE_NAMES,
    FIGURE_SIZES,
    fault_onsets,
    iter_figures,
    write_figures,
)
from rig.cli.usage import EXIT_OK, EXIT_USAGE, ExitStatus, Number, add_command
from rig.config import DEFAULT_CONFIG_PATH

__all__ = [
    "EXIT_STATUS",
    "FIGURE_NAMES",
    "FIGURE_SIZES",
    "cmd_plot",
    "fault_onsets",
    "iter_figures",
    "register",
    "write_figures",
]

if TYPE_CHECKING:
    from rig.recording import Recording

EXIT_STATUS = ExitStatus(
    (
        (EXIT_OK, "figures written (their paths printed)"),
        (
            EXIT_USAGE,
            "nothing written: FILE missing, not MCAP or without state samples; a bad option"
            " or configuration; DIR cannot be created or written",
        ),
    )
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add `plot` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "plot",
        help="PNG figures of a recording (rigctl record): angles, errors, forces, timing",
        description=(
            "Write PNG figures of a recording made by rigctl record: angles against the"
            " reference (deg), tracking error (mrad), forces (N), spools, actuator lengths"
            " against the stroke limits (mm), a timing histogram (us) and a timeline of"
            " modes and faults, against the controller time t (s). A recording that spans"
            " a controller restart gets one set of figures per run. Runs offline: needs"
            " the recording and the rig's configuration, no controller."
        ),
        exits=EXIT_STATUS,
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="the recording (.mcap)")
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="folder for the PNGs (created)"
    )
    parser.add_argument(
        "--dpi",
        type=Number("a whole number", at_least=20, at_most=600, whole=True),
        default=DEFAULT_DPI,
        metavar="N",
        help="pixels per inch (default: %(default)s: 1000 px wide figures)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help="rig configuration for the stroke limits and the period (default: %(default)s)",
    )
    parser.set_defaults(handler=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from rig.config import ConfigError, load_config
    from rig.recording import RecordingError, read_recording

    try:
        recording = read_recording(args.file)
    except RecordingError as exc:
        print(f"rigctl: plot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if recording.state_topic is None or len(recording.state) == 0:
        print(f"rigctl: plot: {_no_state(recording)}", file=sys.stderr)
        return EXIT_USAGE
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"rigctl: plot: invalid configuration {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"rigctl: plot: cannot create {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    if recording.truncated:
        print(
            f"rigctl: plot: note: {args.file} ends early (the recorder was stopped"
            " without closing it); plotting what it holds",
            file=sys.stderr,
        )
    runs = recording.state.runs()
    if len(runs) > 1:
        print(
            f"{args.file}: {len(runs)} controller runs (seq or t went back: a restart);"
            " one set of figures per run"
        )
    try:
        paths = write_figures(recording, config, args.out, dpi=args.dpi)
    except OSError as exc:
        print(f"rigctl: plot: cannot write into {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    for path in paths:
        print(path)
    if not paths:
        reason = "nothing to plot (no run with 2 samples)"
        print(f"rigctl: plot: {args.file}: {reason}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def _no_state(recording: Recording) -> str:
    channels = ", ".join(f"{c.topic} ({c.messages})" for c in recording.channels) or "none"
    if recording.truncated and not recording.channels:
        return f"{recording.path}: an MCAP file with no readable records (cut short or damaged)"
    if recording.state_topic is None:
        return (
            f"{recording.path}: no state channel (a topic rig/<id>/state with schema"
            f" rig.State); its channels: {channels}"
        )
    return f"{recording.path}: no state samples on {recording.state_topic}; channels: {channels}"
