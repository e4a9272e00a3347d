"""`rigctl acceptance FILE --lockstep --out DIR`: an acceptance procedure's tests in
order, each program checked before anything moves (a refusal fails that test, naming
the limit), run, analysed and judged against its limits; a status line while they run,
the failing tests first at the end, and the report (`rig.acceptance.report`) in DIR.

The procedure's model, parse, analysis and report are `rig.acceptance`; the run of one
test's program up to its samples is `run_samples`, the one place that knows where a
test runs. Imports what it runs inside the handler: `rigctl --help` must not import
the controller or the simulator.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.common import CONFIG_HELP, add_config, load_or_report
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
            " --config, or a bad option",
        ),
        (EXIT_INTERRUPTED, "Ctrl-C: the tests done by then are reported"),
    )
)

SEED = Number("a seed", at_least=0, whole=True)
APPROACH_S = 2.0
"""Per program item, on top of its own time: the approach and the stop, the bound a
run is given before it is taken for stuck."""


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
            " this process on simulated time with seeded noise (deterministic). A status"
            " line while they run; at the end the failing tests first, each failing limit"
            " with its value and margin; in --out DIR the report (report.md, report.html,"
            " report.json) and its figures (PNG), naming the rig id, the configuration's"
            " checksum, the software version, the date and the mode."
        ),
        exits=ACCEPTANCE_EXITS,
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="the procedure file (TOML)")
    add_config(parser, f"{CONFIG_HELP}: the controller, and in lockstep the plant")
    parser.add_argument(
        "--lockstep", action="store_true", required=True,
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
    parser.set_defaults(handler=cmd_acceptance)


# --- where a test runs -------------------------------------------------------------------

OnSegment = Callable[[str, float], None]


class RunFailed(Exception):
    """The run did not complete its program (a fault, a stop): the message says why."""


def run_samples(
    config: RigConfig, program: Sequence[ProgramItem], on_segment: OnSegment | None = None
) -> Samples:
    """The program in lockstep (simulated time, seeded noise), armed automatically,
    until the reference rests after it: its state samples. RunFailed naming the fault
    if one latches, or if the program does not end in time."""
    from rig.acceptance.analyse import Samples
    from rig.cli.lockstep import Lockstep

    period = 1.0 / config.controller.rate_hz
    limit = round(bound_s(program) / period)
    records = []
    last, started = "", False
    with Lockstep(config, autostart=list(program)) as lockstep:
        for _ in range(limit):
            record = lockstep.step()
            if record is None:
                continue
            records.append(record)
            if record.faults:
                raise RunFailed(f"fault at t {record.t_s:.3f} s: {'; '.join(record.faults)}")
            if record.segment != last:
                last = record.segment
                if " " in last and last.split(" ", 1)[0].isdigit():
                    started = True
                elif started and last == "hold":
                    break
                if on_segment is not None:
                    on_segment(last, record.t_s)
        else:
            raise RunFailed(f"the program did not end within {limit * period:.1f} s (at {last!r})")
    return Samples.from_records(records)


def bound_s(program: Sequence[ProgramItem]) -> float:
    """How long a run of the program may take before it is taken for stuck: each
    item's own time (a stepped sine's sines each), APPROACH_S for each approach and
    stop on top, and 2 s more."""
    from rig.program import SteppedSine, Triangle

    total = 2.0
    for item in program:
        parts = item.sines() if isinstance(item, SteppedSine) else (item,)
        for part in parts:
            if isinstance(part, Triangle):  # a period: four quarter strokes, turns aside
                amplitude = max(part.alpha_amplitude_rad, part.beta_amplitude_rad)
                own = part.cycles * 4.0 * amplitude / part.rate_rad_s
            else:
                own = float(getattr(part, "duration_s", 0.0) or getattr(part, "dwell_s", 0.0))
            total += own + APPROACH_S
    return total


def program_refusal(config: RigConfig, program: Sequence[ProgramItem]) -> str | None:
    """Why the trajectory generator refuses the program, naming the limit (None: it
    accepts it), as a run checks it."""
    from rig.cli.campaign_run import program_refusal

    return program_refusal(config, program)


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


def effective_config(config: RigConfig, seed: int | None) -> RigConfig:
    """The configuration as the run uses it: --seed, when given, as [plant] seed."""
    if seed is None:
        return config
    return dataclasses.replace(config, plant=dataclasses.replace(config.plant, seed=seed))


# --- the command -------------------------------------------------------------------------


def cmd_acceptance(args: argparse.Namespace) -> int:
    from rig.acceptance.parse import load_procedure

    try:
        procedure = load_procedure(args.file)
    except ConfigError as exc:
        print(f"rigctl: invalid acceptance procedure {exc}", file=sys.stderr)
        return EXIT_USAGE
    loaded = load_or_report(args.config)
    if loaded is None:
        return EXIT_USAGE
    config = effective_config(loaded, args.seed)
    rig_id = config.zenoh.rig_id
    if procedure.rig_id is not None and procedure.rig_id != rig_id:
        print(
            f"rigctl: {args.file}: rig_id = {procedure.rig_id!r}: this procedure is for that"
            f" rig, but --config's is {rig_id!r} ([zenoh] rig_id); nothing moved",
            file=sys.stderr,
        )
        return EXIT_USAGE
    return _run(args, procedure, config)


def _run(args: argparse.Namespace, procedure: Procedure, config: RigConfig) -> int:
    from rig.acceptance.analyse import AnalysisError, Status, analyse, not_judged, program
    from rig.acceptance.figures import draw
    from rig.acceptance.report import ReportHeader, failing_first, terminal_lines, write_report
    from rig.config import config_hash
    from rig.console import console_session

    started = time.monotonic()
    date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    tests = procedure.tests
    results: list[TestResult] = []
    interrupted = False
    with console_session() as writer:
        mode = f"lockstep, seed {config.plant.seed}"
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
                        samples = run_samples(config, programs[test.index], progress.on_segment)
                        result = analyse(test, samples)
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
                config.zenoh.rig_id, str(args.config), config_hash(config), CONFIG_HASHED,
                version, commit, date, mode, time.monotonic() - started,
            )  # fmt: skip
            ordered = failing_first(results)
            for line in terminal_lines(ordered):
                writer.line(line)
            passed = sum(r.passed for r in results)
            writer.line(
                f"{'PASS' if passed == len(tests) else 'FAIL'}: {passed} of {len(tests)} tests"
                " pass" + (f", {len(tests) - len(results)} not run (interrupted)" if interrupted
                           else "")
            )  # fmt: skip
            paths = write_report(out, header, results)
        except OSError as exc:
            writer.log(f"rigctl: the report could not be written in {out}: {exc}")
            return EXIT_INTERRUPTED if interrupted else EXIT_FAILURE
        writer.line("report: " + ", ".join(str(p) for p in paths))
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if passed == len(tests) else EXIT_FAILURE


class _Progress:
    """The status line of one test: its place, name and the segment it is in."""

    def __init__(self, writer: LineWriter, n: int, total: int, test: AcceptanceTest) -> None:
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
