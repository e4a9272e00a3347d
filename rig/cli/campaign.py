"""`rigctl campaign FILE`: a test campaign's cases in lockstep, each judged against its
pass criteria, here or on a Dask cluster; a progress line while they run, the failing
cases first at the end, and the report (`rig.campaign.report`) in `--out DIR`.

The file's model is `rig.campaign.model`, a case's figures `rig.campaign.figures`; the
jobs and where they run, `rig.cli.campaign_run`. Imports what it runs inside the
handler: `rigctl --help` must not import the controller or the simulator.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.common import CONFIG_HELP, add_config, with_config
from rig.cli.usage import (
    COUNT,
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    ExitStatus,
    add_command,
)
from rig.config import ConfigError, RigConfig

if TYPE_CHECKING:
    from rig.campaign.figures import CaseResult
    from rig.campaign.model import Campaign
    from rig.cli.campaign_run import CaseJob, Engine
    from rig.console import LineWriter

CAMPAIGN_EXITS = ExitStatus(
    (
        (EXIT_OK, "every case passed (or --list printed the case ids)"),
        (
            EXIT_FAILURE,
            "a case failed its criteria or could not run: the failing cases are named first,"
            " each with the command that runs it alone; or the report could not be written",
        ),
        (
            EXIT_USAGE,
            "bad usage, nothing run: a malformed campaign file or a scenario or program file"
            " it names (every error with its key, its value and what was expected), an"
            " unknown --case, a --scheduler that does not answer (or Dask not installed)",
        ),
        (EXIT_INTERRUPTED, "Ctrl-C: the cases done by then are reported"),
    )
)

DEFAULT_OUT = "campaign-{stem}"
"""--out's default, in the current directory: the campaign file's name."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "campaign",
        help="run a test campaign: a matrix of lockstep cases, each judged (exit 1 if any fails)",
        description=(
            "Run a test campaign (TOML; the regression campaigns are in config/campaigns/):"
            " every case of its matrix of scenarios, plants, programs and seeds in lockstep"
            " (simulated time, seeded noise: deterministic), each until its duration or its"
            " first fault and judged against its pass criteria (a fault expected or none,"
            " tracking bounds per segment, hold settling). The cases run in worker processes"
            " up to the CPU count (--workers), or on a Dask cluster (--scheduler). A progress"
            " line while they run (done, failed, running, time left); at the end the failing"
            " cases first, and in --out DIR the table per case (cases.csv, cases.json) and a"
            " summary (summary.md), each failing case with the command that runs it alone."
        ),
        exits=CAMPAIGN_EXITS,
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="the campaign file (TOML)")
    add_config(parser, f"{CONFIG_HELP}: the controller, and the plant the cases start from")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"the report's folder (default: {DEFAULT_OUT.format(stem='NAME')}/ in the current"
        " directory, NAME the campaign file's)",
    )
    parser.add_argument(
        "--case",
        action="append",
        metavar="ID",
        help="run this case only (repeatable); its id as --list or the report prints it",
    )
    parser.add_argument(
        "--list", action="store_true", help="print the campaign's case ids, run nothing"
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=COUNT,
        default=None,
        metavar="N",
        help="local worker processes (default: one per CPU; 1: the cases run in this process)",
    )
    where.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run the cases on the workers of this Dask scheduler (the extra `rig[cluster]`;"
        " each worker needs rig installed, the same version)",
    )
    parser.set_defaults(handler=with_config(cmd_campaign))


@dataclass
class Progress:
    """The status line: done, failed, running, time left (from the rate so far)."""

    total: int
    slots: int
    out: LineWriter
    started: float = field(default_factory=time.monotonic)
    done: int = 0
    failed: int = 0

    def line(self) -> str:
        running = min(self.slots, self.total - self.done)
        text = f"campaign: {self.done}/{self.total} done, {self.failed} failed, {running} running"
        if self.done:
            left = (time.monotonic() - self.started) / self.done * (self.total - self.done)
            return f"{text}, time left ~{left:.0f} s"
        return f"{text}, time left: after the first case"

    def finished(self, result: CaseResult) -> None:
        self.done += 1
        if not result.passed:
            self.failed += 1
            self.out.line(f"FAIL  {result.case}: {result.why}")
        self.out.status(self.line())


def cmd_campaign(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.campaign.model import expand
    from rig.cli.campaign_run import Engine, Where, cpu_count, jobs_of, load, plant_sets

    try:
        campaign = load(args.file, config)
        cases = expand(campaign, plant_sets(config))
    except ConfigError as exc:
        print(f"rigctl: invalid campaign {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.case:
        known = {case.id for case in cases}
        unknown = [name for name in args.case if name not in known]
        if unknown:
            print(
                f"rigctl: no case {', '.join(map(repr, unknown))} in {args.file}"
                f" (rigctl campaign {args.file} --list prints its {len(cases)} ids)",
                file=sys.stderr,
            )
            return EXIT_USAGE
        cases = [case for case in cases if case.id in set(args.case)]
    if args.list:
        for case in cases:
            print(case.id)
        return EXIT_OK
    try:
        jobs = jobs_of(campaign, cases, config, args.config)
    except ConfigError as exc:
        print(f"rigctl: invalid campaign {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.scheduler is not None:
        engine = Engine(Where.DASK, scheduler=args.scheduler)
    else:
        workers = min(args.workers or cpu_count(), len(jobs))
        engine = Engine(Where.HERE if workers <= 1 else Where.PROCESSES, workers)
    out = args.out if args.out is not None else Path(DEFAULT_OUT.format(stem=args.file.stem))
    return _run(campaign, jobs, engine, out, config)


def _run(
    campaign: Campaign, jobs: list[CaseJob], engine: Engine, out: Path, config: RigConfig
) -> int:
    from rig.campaign.report import ReportHeader, failing_first, terminal_lines, write_report
    from rig.cli.campaign_run import EngineError
    from rig.config import config_hash
    from rig.console import console_session

    with console_session() as writer:
        try:
            engine.start()
        except EngineError as exc:
            writer.log(f"rigctl: {exc}")
            return EXIT_USAGE
        writer.line(
            f"campaign {campaign.name!r}: {len(jobs)} case{'' if len(jobs) == 1 else 's'}"
            f" in lockstep {engine.label}"
        )
        progress = Progress(len(jobs), engine.workers, writer)
        results: list[CaseResult | None] = [None] * len(jobs)
        started = time.monotonic()

        def on_result(i: int, result: CaseResult) -> None:
            results[i] = result
            progress.finished(result)

        interrupted = False
        writer.status(progress.line())
        try:
            engine.run(jobs, on_result)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            engine.close()
        done = [r for r in results if r is not None]
        header = ReportHeader(
            campaign.name, campaign.description, str(campaign.source), config_hash(config),
            engine.label, time.monotonic() - started, len(jobs),
        )  # fmt: skip
        ordered = failing_first(done)
        for line in terminal_lines(ordered):
            writer.line(line)
        passed = sum(r.passed for r in done)
        writer.line(
            f"{passed} of {len(jobs)} cases pass"
            + (f", {len(done) - passed} fail" if len(done) > passed else "")
            + (f", {len(jobs) - len(done)} not run (interrupted)" if interrupted else "")
        )
        try:
            paths = write_report(out, header, done)
        except OSError as exc:
            writer.log(f"rigctl: the report could not be written in {out}: {exc}")
            return EXIT_INTERRUPTED if interrupted else EXIT_FAILURE
        writer.line("report: " + ", ".join(str(p) for p in paths))
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if passed == len(jobs) else EXIT_FAILURE
