"""What `rigctl fr`, `step`, `triangle` and `hold` share: where the test runs
(`add_where`: --lockstep, --from FILE, or the client's Zenoh options to a running
controller), the progress while it runs (`TestProgress`, rich on a terminal, a line per
measurement otherwise), the run itself up to its samples (`run_samples`), refusing a
program before anything moves, and the end: the results analysed, written and printed
(`report_results`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.cli.client.common import (
    COMMAND_TIMEOUT_S,
    EXIT_NO_CONTROLLER,
    LIVE_TEST_TIMEOUT_HELP,
    CommandFailed,
    add_client_options,
)
from rig.cli.usage import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, ExitStatus

if TYPE_CHECKING:
    from rig.characterise import Plan, Samples
    from rig.config import RigConfig
    from rig.program import ProgramItem

RECORDING = "run.mcap"
"""The run's recording in --out (lockstep and live), what --from reads back."""

TEST_EXITS = ExitStatus(
    (
        (EXIT_OK, "the test ran and its results are in --out"),
        (
            EXIT_FAILURE,
            "the test did not complete (a fault latched, the controller stopped or refused"
            " to arm, or the program did not end in time), its samples could not be"
            " analysed, or the results could not be written; or --config is invalid",
        ),
        (
            EXIT_USAGE,
            "nothing moved: a bad option, a program the rig refuses (the limit named), a"
            " state stream too sparse to measure from, or a --from file that cannot be read",
        ),
        (EXIT_NO_CONTROLLER, "live: no controller answered within --timeout"),
        (
            EXIT_INTERRUPTED,
            "Ctrl-C: live, the controller was disarmed; no results written (DIR/run.mcap"
            " holds what was recorded)",
        ),
    )
)

WHERE_NOTES = """\
where it runs (one of):
  --lockstep        controller and plant simulator in this process, simulated time,
                    seeded noise (--config's plant): exactly reproducible
  (Zenoh options)   a running controller (rigctl run, simulator or hardware) at
                    --zenoh-connect: armed, sent the program, its state stream recorded
                    (state_decimation must be 1), disarmed at the end and on Ctrl-C
  --from FILE       a recording (run.mcap of an earlier run, or rigctl record's: then
                    the test's options say what it holds)
lockstep and live runs write DIR/run.mcap, which --from reads back to the same figures.
--config: the rig's configuration: lockstep's controller and plant, the check of the
program before anything moves, and live the [zenoh] defaults (rig id, endpoint)."""


def add_where(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--lockstep", action="store_true",
        help="run in lockstep in this process (simulated time) on --config's plant",
    )  # fmt: skip
    where.add_argument(
        "--from", dest="from_file", type=Path, default=None, metavar="FILE",
        help="analyse this recording (MCAP) instead of running anything",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR",
        help="the results' folder (made if missing)",
    )  # fmt: skip
    add_client_options(
        parser,
        COMMAND_TIMEOUT_S,
        timeout_help=LIVE_TEST_TIMEOUT_HELP,
        json_help="print the results' JSON instead of the table",
    )


class TestProgress:
    """Progress over the measured segments: a rich bar on a terminal (stderr), else a
    line as each measurement ends."""

    def __init__(self, labels: Sequence[str], phase: str | tuple[str, ...]) -> None:
        self.labels = list(labels)
        self.phases = (phase,) if isinstance(phase, str) else phase
        self.done = 0
        self.inside = False
        self.item: int | None = None
        self.bar: Any = None
        self.task: Any = None
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self.bar = Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("t {task.fields[t]:.1f} s"),
                console=Console(stderr=True), transient=True,
            )  # fmt: skip
            self.task = self.bar.add_task(self._label(), total=len(self.labels), t=0.0)

    def _label(self) -> str:
        if self.done < len(self.labels):
            return f"measuring {self.labels[self.done]}"
        return "ending"

    def __enter__(self) -> TestProgress:
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()

    def on_segment(self, segment: str, t_s: float) -> None:
        from rig.characterise.samples import item_of, phase_of

        inside = phase_of(segment) in self.phases
        left = self.inside and (not inside or item_of(segment) != self.item)
        if left:
            label = self.labels[self.done] if self.done < len(self.labels) else "?"
            self.done += 1
            if self.bar is None:
                print(
                    f"  {self.done}/{len(self.labels)} measured: {label} (t {t_s:.2f} s)",
                    file=sys.stderr,
                    flush=True,
                )
        self.inside = inside
        self.item = item_of(segment)
        if self.bar is not None:
            self.bar.update(self.task, completed=self.done, description=self._label(), t=t_s)


def load_config_for(args: argparse.Namespace) -> RigConfig:
    from rig.cli.client import apply_client_defaults
    from rig.config import ConfigError, load_config

    problem = apply_client_defaults(args)
    if problem is not None:
        raise CommandFailed(EXIT_FAILURE, problem)
    try:
        return load_config(args.config)
    except ConfigError as exc:
        raise CommandFailed(EXIT_FAILURE, f"invalid configuration {exc}") from None


def run_samples(
    args: argparse.Namespace,
    plan: Plan,
    program: Sequence[ProgramItem],
    progress: TestProgress,
    max_frequency_hz: float | None = None,
) -> Samples:
    """The plan run where the options say (not --from): the program checked first (a
    refusal is exit 2 naming the limit, before anything moves), then run; its samples."""
    from rig.cli import characterise_run as run

    config = load_config_for(args)
    refused = run.refusal(config, program)
    if refused is not None:
        raise CommandFailed(
            EXIT_USAGE, f"{args.command}: program refused, nothing moved: {refused}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    recording = args.out / RECORDING
    with progress:
        try:
            if args.lockstep:
                return run.run_lockstep_test(config, plan, program, recording, progress.on_segment)
            return run.run_live_test(
                args, config, plan, program, recording, progress.on_segment, max_frequency_hz
            )
        except run.TestFailed as exc:
            raise CommandFailed(
                EXIT_FAILURE, f"{args.command}: the test did not complete: {exc}"
            ) from None


def plan_and_samples(
    args: argparse.Namespace,
    kind: type,
    options: Sequence[str],
    plan_of: Callable[[argparse.Namespace], Plan],
    progress_of: Callable[[Any], TestProgress],
    max_frequency_hz: Callable[[Any], float | None] = lambda plan: None,
) -> tuple[Any, Samples]:
    """The test and its samples, the way every test command gets them: with --from, the
    recording's (`characterise_run.recorded_plan`: its plan, a `kind`, or the
    `options`'); else the plan the options give (`plan_of`), run where they say
    (`run_samples`, showing `progress_of(plan)`)."""
    if args.from_file is not None:
        from rig.cli.characterise_run import recorded_plan

        return recorded_plan(args, kind, options, plan_of)
    plan = plan_of(args)
    return plan, run_samples(args, plan, plan.program(), progress_of(plan), max_frequency_hz(plan))


def guarded(handler: Any) -> Any:
    """The handler with `CommandFailed` and Zenoh's errors as one line and an exit status
    (`rig.cli.client.guard_failures`), its client defaults left to the handler (--lockstep
    and --from need no controller)."""
    import functools

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except CommandFailed as exc:
            print(f"rigctl: {exc.message}", file=sys.stderr)
            return exc.code
        except KeyboardInterrupt:
            print(f"rigctl: {args.command}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except Exception as exc:
            if type(exc).__module__.startswith("zenoh"):
                print(f"rigctl: {args.command}: zenoh error: {exc}", file=sys.stderr)
                return EXIT_NO_CONTROLLER
            raise

    return run


def write_outputs(out: Path, write: Any) -> list[Path]:
    """write() -> the paths written; an OSError as exit 1 naming the file."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        return write()
    except OSError as exc:
        where = f" {exc.filename}" if exc.filename else ""
        raise CommandFailed(
            EXIT_FAILURE, f"the results could not be written{where}: {exc.strerror or exc}"
        ) from None


def report_results(
    args: argparse.Namespace,
    analyse: Callable[[], Any],
    write: Callable[[Any], list[Path]],
    json_name: str,
    summary: Callable[[Any], list[str]],
) -> int:
    """The end every test command shares: its samples analysed (`analyse()`: an
    AnalysisError or ValueError is exit 1, named), the results written to --out
    (`write(result)`: the paths; the run's recording, when it made one, is listed after
    them), then printed: the JSON file `json_name` with --json, else the summary's
    lines and the paths written."""
    from rig.characterise import AnalysisError

    try:
        result = analyse()
    except (AnalysisError, ValueError) as exc:
        raise CommandFailed(
            EXIT_FAILURE, f"{args.command}: the samples could not be analysed: {exc}"
        ) from None
    paths = write_outputs(args.out, lambda: write(result))
    if (args.out / RECORDING).exists():
        paths.append(args.out / RECORDING)
    if args.json:
        print((args.out / json_name).read_text(), end="")
    else:
        for line in summary(result):
            print(line)
        print("wrote: " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def mrad(text: str) -> float:
    """An argparse type: milliradians, a finite number."""
    import math

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a number of mrad, got {text!r}")
    return value
