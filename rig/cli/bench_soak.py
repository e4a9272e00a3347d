"""`rigctl bench soak`: N consecutive `rigctl run --sim` runs, as an operator runs them.

Each run is its own process, `rigctl run --sim --duration S` (the demo program, the
simulator in its own process, a loopback Zenoh port and a flight directory of its
own), through a `rigctl` script (this install's, or `--rigctl PATH`). With several
(`--rigctl` given again: another install's, for before and after), each round runs
each of them in turn, the first of the round rotating, so that a shared host whose
load drifts over the minutes weighs on both alike. Its summary is parsed: the `timing:`
line (cycles, missed deadlines, the longest run of them, compute p50 and p99), its
`fault:` lines and its exit status.

The baseline, measured beside each run in the same process as this benchmark: an
empty loop (`rig.cli.bench_control.measure_loop` of `empty_cycle`, the controller's
scheduler setup) for the same S seconds just before the run, while nothing of the
run is alive: the host's own misses at that moment. Beside both, the host's steal time
per CPU (`rig.cli.host_steal`): in a virtual machine, how long the hypervisor held
each CPU, which stops the controller or the simulator whatever their priority. Prints
a table and a last line, `runs without a fault: K of N`. Figures are printed, never
asserted.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rig.config import RigConfig
from rig.fault_kinds import kind_named

RUN_PATIENCE_S = 180.0
"""Beyond --duration, how long a run may take to start (a cold start compiles the
plant: a minute on a busy 2-core host) and to write its summary."""


@dataclass(frozen=True)
class SoakRun:
    """One run's figures; `error`: why there are none (no summary)."""

    index: int
    exit_status: int | None
    rigctl: str = ""
    """The script that ran it."""
    cycles: int = 0
    missed: int = 0
    longest_miss_run: int = 0
    compute_p50_us: float = float("nan")
    compute_p99_us: float = float("nan")
    faults: tuple[str, ...] = ()
    empty_cycles: int = 0
    empty_missed: int = 0
    empty_longest_miss_run: int = 0
    error: str = ""
    steal_s: dict[int, float] | None = None
    """The host's steal time per CPU during the run (s; `rig.cli.host_steal`), or None."""
    empty_steal_s: dict[int, float] | None = None
    """The same during the empty loop."""

    @property
    def clean(self) -> bool:
        """Ended without a fault: a summary, no fault in it, exit status 0."""
        return not self.error and not self.faults and self.exit_status == 0


def parse_summary(index: int, exit_status: int | None, out: str) -> SoakRun:
    """A run's figures from what `rigctl run` printed (its summary's `timing:` and
    `fault:` lines); the empty loop's are added by the caller."""
    from rig.cli.bench_service import TIMING_LINE  # one reading of the summary's timing line

    faults = tuple(
        line.removeprefix("fault: ") for line in out.splitlines() if line.startswith("fault: ")
    )
    found = TIMING_LINE.search(out)
    if found is None:
        tail = out.strip().splitlines()[-3:]
        return SoakRun(
            index, exit_status, faults=faults, error=f"no timing line: {' | '.join(tail)}"
        )
    return SoakRun(
        index,
        exit_status,
        cycles=int(found.group(1)),
        missed=int(found.group(2)),
        longest_miss_run=int(found.group(3)),
        compute_p50_us=float(found.group(8)),
        compute_p99_us=float(found.group(9)),
        faults=faults,
    )


def soak_run(
    index: int, rigctl: Path, seconds: float, config_path: Path | None, flight_dir: Path
) -> SoakRun:
    """One `rigctl run --sim --duration seconds`, its own process; its figures.
    config_path None: the run's own default (another install's shipped configuration,
    whose schema may differ from this one's)."""
    from rig.zenoh_session import free_loopback_endpoint

    command = [
        str(rigctl), "run", "--sim", "--duration", f"{seconds:g}",
        "--zenoh-listen", free_loopback_endpoint(), "--flight-dir", str(flight_dir),
    ]  # fmt: skip
    if config_path is not None:
        command += ["--config", str(config_path.resolve())]
    try:
        done = subprocess.run(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            timeout=seconds + RUN_PATIENCE_S,
        )
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout if isinstance(exc.stdout, str) else ""
        run = parse_summary(index, None, out)
        return SoakRun(index, None, faults=run.faults, error="timed out")
    return parse_summary(index, done.returncode, done.stdout)


def bench_soak(
    config: RigConfig,
    config_path: Path | None,
    rigctls: Sequence[Path],
    runs: int,
    seconds: float,
    flight_dir: Path | None = None,
) -> list[SoakRun]:
    """`runs` rounds: an empty loop of `seconds` (at `config`'s rate and scheduler
    setup), then a run of `seconds` through each of `rigctls`, the first rotating from
    round to round; config_path: the runs' --config (None: none). In the order run."""
    import dataclasses

    from controller.os_realtime import unfreeze_gc
    from rig.cli.bench_control import empty_cycle, measure_loop
    from rig.cli.host_steal import read_steal, steal_between

    out = []
    with contextlib.ExitStack() as stack:
        if flight_dir is None:
            flight_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rig-soak-")))
        for k in range(1, runs + 1):
            each = "the run" if len(rigctls) == 1 else f"a run through each of {len(rigctls)}"
            print(f"  round {k} of {runs}: empty loop {seconds:g} s, then {each} ...", flush=True)
            steal_before_empty = read_steal()
            try:
                empty = measure_loop(
                    empty_cycle, config.controller.rate_hz, seconds, config.controller.realtime
                )
            finally:
                unfreeze_gc()  # measure_loop froze it; this process's gc is not measured
            empty_steal = steal_between(steal_before_empty, read_steal())
            first = (k - 1) % len(rigctls)
            for rigctl in (*rigctls[first:], *rigctls[:first]):
                steal_before_run = read_steal()
                run = soak_run(k, rigctl, seconds, config_path, flight_dir)
                out.append(
                    dataclasses.replace(
                        run,
                        rigctl=str(rigctl),
                        empty_cycles=empty.cycles,
                        empty_missed=empty.misses,
                        empty_longest_miss_run=empty.longest_miss_run,
                        steal_s=steal_between(steal_before_run, read_steal()),
                        empty_steal_s=empty_steal,
                    )
                )
    return out


def _percent(missed: int, cycles: int) -> str:
    total = missed + cycles
    return f"{100.0 * missed / total:.3f}" if total else "-"


def fault_kinds(faults: Sequence[str]) -> list[str]:
    """The kinds of a run's faults ("SENSOR_TIMEOUT: ..." -> "SENSOR_TIMEOUT"), in order."""
    return [kind_named(fault) for fault in faults]


def _steal_ms(steal: dict[int, float] | None) -> str:
    """Steal per CPU in ms, "cpu0/cpu1/...": the table's column."""
    if steal is None:
        return "-"
    return "/".join(f"{seconds * 1e3:.0f}" for seconds in steal.values())


def print_soak(runs: list[SoakRun], seconds: float) -> None:
    """The table of `runs` (one per rigctl, in the order given), then the totals."""
    scripts = list(dict.fromkeys(r.rigctl for r in runs))
    for script in scripts:
        _print_one_rigctl(script, [r for r in runs if r.rigctl == script], seconds)
    if len(scripts) > 1:
        print("side by side, run in turn in each round:")
        for script in scripts:
            mine = [r for r in runs if r.rigctl == script]
            print(f"  {script}: runs without a fault: {sum(r.clean for r in mine)} of {len(mine)}")


def _print_one_rigctl(rigctl: str, runs: list[SoakRun], seconds: float) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=(
            f"rigctl run --sim --duration {seconds:g}, {len(runs)} runs ({rigctl});"
            f" an empty loop of {seconds:g} s before each round"
        )
    )
    columns = (
        "run", "exit", "cycles", "missed", "%", "longest",
        "compute us p50/p99", "empty loop: % (longest)", "host steal ms: run / empty",
        "faults",
    )  # fmt: skip
    for column in columns:
        table.add_column(column, justify="left" if column == "faults" else "right")
    for r in runs:
        empty = (
            f"{_percent(r.empty_missed, r.empty_cycles)} ({r.empty_longest_miss_run})"
            if r.empty_cycles
            else "-"
        )
        status = "-" if r.exit_status is None else str(r.exit_status)
        steal = f"{_steal_ms(r.steal_s)} / {_steal_ms(r.empty_steal_s)}"
        if r.error:
            faults = "; ".join((r.error, *fault_kinds(r.faults)))
            table.add_row(str(r.index), status, "-", "-", "-", "-", "-", empty, steal, faults)
            continue
        table.add_row(
            str(r.index),
            status,
            str(r.cycles),
            str(r.missed),
            _percent(r.missed, r.cycles),
            str(r.longest_miss_run),
            f"{r.compute_p50_us:.0f} / {r.compute_p99_us:.0f}",
            empty,
            steal,
            ", ".join(fault_kinds(r.faults)) or "none",
        )
    # into a file or a pipe rich assumes 80 columns, and this table's cells would wrap a
    # few letters a line: there it gets the width it needs
    console = Console() if sys.stdout.isatty() else Console(width=200)
    console.print(table)
    # the whole of each fault below the table (the table names the kinds)
    for r in runs:
        for fault in r.faults:
            print(f"  run {r.index}: {fault}")
    measured = [r for r in runs if not r.error]
    if measured:
        missed = sum(r.missed for r in measured)
        cycles = sum(r.cycles for r in measured)
        empty_missed = sum(r.empty_missed for r in measured)
        empty_cycles = sum(r.empty_cycles for r in measured)
        print(
            f"missed deadlines over the runs: {_percent(missed, cycles)} %"
            f" ({missed} of {missed + cycles}); the empty loop beside them:"
            f" {_percent(empty_missed, empty_cycles)} % ({empty_missed} of"
            f" {empty_missed + empty_cycles})"
        )
    print(f"runs without a fault: {sum(r.clean for r in runs)} of {len(runs)}")
    if any(r.steal_s for r in runs):
        print(
            "host steal: the time the hypervisor held each CPU (cpu0/cpu1/..., /proc/stat),"
            " during the run and during its empty loop; a held CPU stops every thread on it"
        )
