"""`rigctl acceptance FILE (--lockstep | Zenoh options) --out DIR`: an acceptance
procedure's tests in order, each program checked before anything moves (a refusal fails
that test, naming the limit), run, analysed and judged against its limits; a status line
while they run, the failing tests first at the end, and the report
(`rig.acceptance.report`) in DIR.

The procedure's model, parse, analysis and report are `rig.acceptance`; the run of one
test's program up to its samples is `run_samples`, the one place that knows where a
test runs (`rigctl fr`'s and `rigctl step`'s runners, `rig.cli.characterise_run`).
Imports what it runs inside the handler: `rigctl --help` must not import the controller
or the simulator.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.client.common import (
    COMMAND_TIMEOUT_S,
    EXIT_NO_CONTROLLER,
    LIVE_TEST_TIMEOUT_HELP,
    CommandFailed,
    add_client_options,
)
from rig.cli.usage import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    ExitStatus,
    Number,
    add_command,
)
from rig.config import ConfigError, RigConfig

if TYPE_CHECKING:
    from rig.acceptance.analyse import Samples, TestResult
    from rig.acceptance.model import AcceptanceTest, Procedure
    from rig.console import LineWriter
    from rig.program import ProgramItem

ACCEPTANCE_EXITS = ExitStatus(
    (
        (EXIT_OK, "every test passed every limit; the report is in --out"),
        (
            EXIT_FAILURE,
            "a test failed: a limit not met (the report and the last lines name the test,"
            " the limit, the value and by how much), a program the rig refuses (the limit"
            " named), a run that faulted or could not be analysed; or the report could not"
            " be written",
        ),
        (
            EXIT_USAGE,
            "nothing moved: a malformed procedure file (every error with its key, value and"
            " what was expected), a procedure for another rig (rig_id), an invalid"
            " --config, a bad option, or live a state stream too sparse to measure from",
        ),
        (
            EXIT_NO_CONTROLLER,
            "live: no controller answered within --timeout (the tests before reported)",
        ),
        (EXIT_INTERRUPTED, "Ctrl-C: the tests done by then are reported (live: disarmed)"),
    )
)

WHERE_NOTES = """\
where it runs (one of):
  --lockstep        controller and plant simulator in this process, simulated time,
                    seeded noise (--config's plant, --seed): exactly reproducible
  (Zenoh options)   a running controller (rigctl run, simulator or hardware) at
                    --zenoh-connect: armed, sent each test's program, its state stream
                    recorded in DIR/test<i>_<name>.mcap (state_decimation must be 1),
                    disarmed after each and on Ctrl-C; each recording carries its
                    test's plan: rigctl fr, step, triangle or hold --from DIR/test<i>_
                    <name>.mcap analyses it again"""

SEED = Number("a seed", at_least=0, whole=True)


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "acceptance",
        help="run an acceptance procedure: its tests in order, each judged (exit 1 if any fails)",
        description=(
            "Run an acceptance procedure (TOML; an example for this rig is"
            " config/acceptance/tvc_rig.toml): its tests in order, frequency response,"
            " steps, slew rate, hysteresis and drift at hold, each with its pass limits."
            " Every program is checked as the controller checks it before anything moves"
            " (a refused one fails its test, naming the limit). --lockstep runs them in"
            " this process on simulated time with seeded noise (deterministic); the Zenoh"
            " options run them on a running controller. A status line while they run; at"
            " the end the failing tests first, each failing limit with its value and"
            " margin; in --out DIR the report (report.md, report.html, report.json) and"
            " its figures (PNG), naming the rig id, the configuration's checksum, the"
            " software version, the date and the mode."
        ),
        exits=ACCEPTANCE_EXITS,
        notes=WHERE_NOTES,
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="the procedure file (TOML)")
    parser.add_argument(
        "--lockstep", action="store_true",
        help="run in lockstep in this process (simulated time, seeded noise) on --config's plant",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=SEED, default=None, metavar="N",
        help="lockstep: the simulator's noise seed (default: --config's [plant] seed)",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR",
        help="the report's folder (made if missing)",
    )  # fmt: skip
    add_client_options(
        parser,
        COMMAND_TIMEOUT_S,
        timeout_help=LIVE_TEST_TIMEOUT_HELP,
        json_help="print report.json instead of the lines at the end",
    )
    parser.set_defaults(handler=cmd_acceptance)


# --- where a test runs -------------------------------------------------------------------

OnSegment = Callable[[str, float], None]


class RunFailed(Exception):
    """The run did not complete its program (a fault, a stop): the message says why."""


def run_samples(
    args: argparse.Namespace,
    config: RigConfig,
    test: AcceptanceTest,
    program: Sequence[ProgramItem],
    on_segment: OnSegment | None = None,
) -> Samples:
    """One test's program run where the options say, up to its state samples:
    `rigctl fr`'s and `rigctl step`'s runners (`rig.cli.characterise_run`): in lockstep
    (simulated time, seeded noise), or live on the controller at --zenoh-connect, armed,
    sent the program, its state stream recorded to DIR/test<i>_<name>.mcap, disarmed.
    RunFailed naming the fault if one latches, or if the program does not end in time;
    live, `CommandFailed` (no controller, a refused arm) ends the procedure."""
    from rig.acceptance.analyse import plan
    from rig.cli import characterise_run as run

    made = plan(test)
    try:
        if args.lockstep:
            return run.run_lockstep_test(config, made, program, None, on_segment)
        args.out.mkdir(parents=True, exist_ok=True)
        recording = args.out / f"test{test.index}_{test.name}.mcap"
        top = max(getattr(made, "frequencies_hz", ()) or (0.0,)) or None
        return run.run_live_test(args, config, made, program, recording, on_segment, top)
    except run.TestFailed as exc:
        raise RunFailed(str(exc)) from None


def program_refusal(config: RigConfig, program: Sequence[ProgramItem]) -> str | None:
    """Why the trajectory generator refuses the program, naming the limit (None: it
    accepts it), as a run checks it."""
    from rig.cli.characterise_run import refusal

    return refusal(config, program)


# --- the header --------------------------------------------------------------------------


def software_version() -> tuple[str, str | None]:
    """The package's version, and the git commit when rig runs from a checkout (with
    `+dirty` when its tree has uncommitted changes; None: not a checkout)."""
    from rig.cli import _version

    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return _version(), None
    return _version(), commit + ("+dirty" if dirty else "") if commit else None


CONFIG_HASHED = (
    "rig.config.config_hash of the configuration as run: SHA-256 of the canonical JSON of"
    " every section, secrets redacted, --seed applied"
)
CONFIG_HASHED_LIVE = (
    "rig.config.config_hash of --config as read here (SHA-256 of the canonical JSON of"
    " every section, secrets redacted): the controller's own is what it was started with"
)


def effective_config(config: RigConfig, seed: int | None) -> RigConfig:
    """The configuration as the run uses it: --seed, when given, as [plant] seed."""
    if seed is None:
        return config
    return dataclasses.replace(config, plant=dataclasses.replace(config.plant, seed=seed))


# --- the command -------------------------------------------------------------------------


def cmd_acceptance(args: argparse.Namespace) -> int:
    from rig.acceptance.parse import load_procedure
    from rig.cli.client import apply_client_defaults
    from rig.config import load_config

    try:
        procedure = load_procedure(args.file)
    except ConfigError as exc:
        print(f"rigctl: invalid acceptance procedure {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not args.lockstep and args.seed is not None:
        print("rigctl: acceptance: --seed is the lockstep simulator's (add --lockstep)",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    problem = apply_client_defaults(args)
    try:
        if problem is not None:
            raise ConfigError(str(args.config), [])
        loaded = load_config(args.config)
    except ConfigError as exc:
        print(f"rigctl: {problem or f'invalid configuration {exc}'}", file=sys.stderr)
        return EXIT_USAGE
    config = effective_config(loaded, args.seed if args.lockstep else None)
    rig_id = config.zenoh.rig_id if args.lockstep else args.rig_id
    source = "--config's [zenoh] rig_id" if args.lockstep else "--rig-id"
    if procedure.rig_id is not None and procedure.rig_id != rig_id:
        print(
            f"rigctl: {args.file}: rig_id = {procedure.rig_id!r}: this procedure is for that"
            f" rig, but {source} is {rig_id!r}; nothing moved",
            file=sys.stderr,
        )
        return EXIT_USAGE
    return _run(args, procedure, config, rig_id)


def _run(args: argparse.Namespace, procedure: Procedure, config: RigConfig, rig_id: str) -> int:
    from rig.acceptance.analyse import AnalysisError, Status, analyse, not_judged, program
    from rig.acceptance.figures import draw
    from rig.acceptance.report import (
        ReportHeader,
        document,
        failing_first,
        terminal_lines,
        write_report,
    )
    from rig.config import config_hash
    from rig.console import console_session

    started = time.monotonic()
    date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    tests = procedure.tests
    results: list[TestResult] = []
    interrupted = False
    code = None  # live: the exit status of what ended the procedure early
    with console_session() as out_writer:
        # --json: stdout is the document alone, everything else on stderr
        writer = _Stderr(out_writer) if args.json else out_writer
        mode = (
            f"lockstep, seed {config.plant.seed}" if args.lockstep
            else f"live, rig {rig_id} at {args.zenoh_connect}"
        )  # fmt: skip
        writer.line(f"acceptance {procedure.name!r}: {len(tests)} tests in {mode}")
        # every program checked before anything moves
        programs = {t.index: program(t) for t in tests}
        refused = {i: program_refusal(config, items) for i, items in programs.items()}
        try:
            for n, test in enumerate(tests):
                progress = _Progress(writer, n, len(tests), test)
                why = refused[test.index]
                if why is not None:
                    result = not_judged(test, Status.REFUSED, f"program refused: {why}")
                else:
                    writer.status(progress.line("checked, running"))
                    try:
                        samples = run_samples(
                            args, config, test, programs[test.index], progress.on_segment
                        )
                        result = analyse(test, samples)
                    # live: no controller, a refused arm, a sparse stream
                    except CommandFailed as exc:
                        result = not_judged(test, Status.ERROR, exc.message)
                        results.append(result)
                        progress.done(result)
                        code = exc.code
                        break
                    except RunFailed as exc:
                        result = not_judged(test, Status.ERROR, f"the run failed: {exc}")
                    except AnalysisError as exc:
                        result = not_judged(test, Status.ERROR, f"not analysed: {exc}")
                results.append(result)
                progress.done(result)
        except KeyboardInterrupt:
            interrupted = True
        out: Path = args.out
        try:
            out.mkdir(parents=True, exist_ok=True)
            for i, result in enumerate(results):
                test = tests[i]
                name = f"test{test.index}_{test.name}.png"
                if draw(out / name, test, result) is not None:
                    results[i] = dataclasses.replace(result, figures=(name,))
            version, commit = software_version()
            header = ReportHeader(
                procedure.name, procedure.description, str(args.file),
                hashlib.sha256(Path(args.file).read_bytes()).hexdigest(),
                rig_id, str(args.config), config_hash(config),
                CONFIG_HASHED if args.lockstep else CONFIG_HASHED_LIVE,
                version, commit, date, mode, time.monotonic() - started,
            )  # fmt: skip
            ordered = failing_first(results)
            for line in terminal_lines(ordered) if not args.json else ():
                writer.line(line)
            passed = sum(r.passed for r in results)
            writer.line(
                f"{'PASS' if passed == len(tests) else 'FAIL'}: {passed} of {len(tests)} tests"
                " pass" + (f", {len(tests) - len(results)} not run" if len(results) < len(tests)
                           else "")
            )  # fmt: skip
            paths = write_report(out, header, results)
        except OSError as exc:
            writer.log(f"rigctl: the report could not be written in {out}: {exc}")
            return EXIT_INTERRUPTED if interrupted else EXIT_FAILURE
        if args.json:
            out_writer.line(json.dumps(document(header, results), indent=1, allow_nan=False))
        else:
            writer.line("report: " + ", ".join(str(p) for p in paths))
    if interrupted:
        return EXIT_INTERRUPTED
    if code is not None:
        return code
    return EXIT_OK if passed == len(tests) else EXIT_FAILURE


class _Stderr:
    """A LineWriter's lines and status lines, all to stderr (`--json`'s stdout is the
    report's document alone)."""

    def __init__(self, writer: LineWriter) -> None:
        self.log = writer.log
        self.line = writer.log
        self.status = writer.log


class _Progress:
    """The status line of one test: its place, name and the segment it is in."""

    def __init__(
        self, writer: LineWriter | _Stderr, n: int, total: int, test: AcceptanceTest
    ) -> None:
        self.writer = writer
        self.head = f"acceptance: test {n + 1}/{total} {test.name} ({test.kind.value})"

    def line(self, what: str) -> str:
        return f"{self.head}: {what}"

    def on_segment(self, segment: str, t_s: float) -> None:
        if not segment.endswith(("_approach", "_stop")):  # the measured ones
            self.writer.status(self.line(f"{segment} at t {t_s:.1f} s"))

    def done(self, result: TestResult) -> None:
        if not result.passed:
            failed = result.failed_checks
            why = result.message if not failed else f"{failed[0].key}: {failed[0].describe()}"
            self.writer.line(f"{result.status.value}  {result.name}: {why}")
