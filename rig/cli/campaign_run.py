"""A campaign's cases made runnable and run: each case's job (`CaseJob`: its
configuration, scenario and program resolved here, so that a worker needs nothing but
the `rig` package), one case in lockstep (`run_case`, a plain function of its job), and
where the cases run (`Engine`): this process, local worker processes (spawned, up to
the CPU count), or a Dask cluster (`--scheduler tcp://HOST:PORT`).

This module assembles controller and simulator; it imports them inside functions only
(the layout rule: rig/ is the ground floor, rig/cli the roof).
"""

from __future__ import annotations

import dataclasses
import enum
import os
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.campaign.figures import CaseResult
from rig.campaign.model import Campaign, Case, PlantSet, PlantSpec
from rig.config import DEFAULT_CONFIG_PATH, ConfigError, ConfigIssue, RigConfig

if TYPE_CHECKING:
    from plant_sim.scenario import Scenario
    from rig.program import ProgramItem

DASK_CONNECT_TIMEOUT_S = 10.0
"""How long `--scheduler` waits for the scheduler to answer before giving up."""


@dataclass(frozen=True)
class CaseJob:
    """Everything one case's run needs, resolved: what crosses to a worker (pickled)."""

    case: Case
    config: RigConfig
    """The rig's configuration with the case's plant ([plant.mismatch], the transducers'
    latency) and seed."""
    scenario: Scenario | None
    program: tuple[ProgramItem, ...]
    first_event_s: float | None
    reproduce: str
    """The command that runs this case alone."""


def segment_phases() -> frozenset[str]:
    """The phases a `tracking` bound may name: the trajectory's segments."""
    from controller.trajectory.reference import Segment

    return frozenset(s.phase for s in Segment)


def load(path: Path, config: RigConfig) -> Campaign:
    """The campaign file parsed and every file it names read: ConfigError listing every
    problem of the campaign and of its scenario and program files at once."""
    from rig import shipped
    from rig.campaign.parse import load_campaign

    campaign = load_campaign(path, config, shipped.SCENARIOS, segment_phases())
    issues: list[ConfigIssue] = []
    for key, scenario_path in _named_files(campaign, "scenarios"):
        _scenario(scenario_path, config.plant.mismatch, key, issues)
    for key, program_path in _named_files(campaign, "programs"):
        _program(program_path, config, key, issues)
    if issues:
        raise ConfigError(str(path), issues)
    return campaign


def _named_files(campaign: Campaign, axis: str) -> list[tuple[str, Path]]:
    """(where it is named, path) of each file an axis names, each path once."""
    seen: dict[Path, str] = {}
    for matrix in campaign.matrices:
        for ref in getattr(matrix, axis):
            if ref.path is not None and ref.path not in seen:
                seen[ref.path] = ref.key
    return [(key, path) for path, key in seen.items()]


def _scenario(path: Path, base: Any, key: str, issues: list[ConfigIssue]) -> Scenario | None:
    from plant_sim.scenario import load_scenario

    try:
        return load_scenario(path, base)
    except ConfigError as exc:
        issues.extend(
            ConfigIssue(key, str(path), f"a valid scenario file ({issue})") for issue in exc.issues
        )
        return None


def _program(
    path: Path, config: RigConfig, key: str, issues: list[ConfigIssue]
) -> tuple[ProgramItem, ...] | None:
    """A program file read as `rigctl program` reads it, and checked as a run checks it
    before it starts (the trajectory's acceptance: workspace, limits, forces)."""
    from rig.cli.client.commands import read_program_file

    try:
        items = read_program_file(path)[1]
    except ValueError as exc:
        issues.append(ConfigIssue(key, str(path), f"a valid program ({exc})"))
        return None
    refusal = program_refusal(config, items)
    if refusal is not None:
        issues.append(ConfigIssue(key, str(path), f"a program the rig accepts ({refusal})"))
        return None
    return tuple(items)


def program_refusal(config: RigConfig, items: Sequence[ProgramItem]) -> str | None:
    """Why the trajectory generator refuses `items` (None: it accepts them), as
    `rig.cli.lockstep.run_lockstep` checks a program before it runs."""
    from controller.trajectory import TrajectoryGenerator
    from rig.hydraulics import hydraulic_params
    from rig.model import RigModel

    period = 1.0 / config.controller.rate_hz
    check = TrajectoryGenerator(
        RigModel.from_config(config), config.controller, period, hydraulic_params(config)
    )
    refusal = check.run_program(list(items))
    return None if refusal is None else str(refusal)


def envelope_corners(config: RigConfig) -> list[PlantSpec]:
    """The robust law's 64 envelope corners (`rigctl bench robustness`'s), as plants."""
    from rig.cli.bench_robustness import corners, plant_config

    plants = []
    for i, corner in enumerate(corners()):
        made = plant_config(config, corner)
        latency = made.transducers.latency_s if corner.late_samples else None
        plants.append(PlantSpec(f"corner{i:02d}", made.plant.mismatch, latency, corner.label()))
    return plants


def reproduce_command(campaign_path: Path, case_id: str, config_path: Path) -> str:
    """`rigctl campaign FILE --case ID` (and the configuration, when not the default)."""
    words = ["rigctl", "campaign", str(campaign_path), "--case", case_id]
    if Path(config_path) != Path(DEFAULT_CONFIG_PATH):
        words += ["--config", str(config_path)]
    return shlex.join(words)


def jobs_of(
    campaign: Campaign, cases: Sequence[Case], config: RigConfig, config_path: Path
) -> list[CaseJob]:
    """Each case's job: its configuration, its scenario (loaded over the case's plant:
    the scenario's own [mismatch] keys win), its program."""
    from rig.cli.run import demo_program

    scenarios: dict[tuple[Path, Any], Scenario | None] = {}
    programs: dict[Path | None, tuple[ProgramItem, ...]] = {None: tuple(demo_program())}
    jobs = []
    for case in cases:
        plant = dataclasses.replace(config.plant, seed=case.seed, mismatch=case.plant.mismatch)
        made = dataclasses.replace(config, plant=plant)
        if case.plant.transducer_latency_s is not None:
            transducers = dataclasses.replace(
                config.transducers, latency_s=case.plant.transducer_latency_s
            )
            made = dataclasses.replace(made, transducers=transducers)
        scenario = None
        if case.scenario.path is not None:
            key = (case.scenario.path, case.plant.mismatch)
            if key not in scenarios:
                issues: list[ConfigIssue] = []
                scenarios[key] = _scenario(key[0], key[1], case.id, issues)
                if issues:  # (load() read it over the configuration's plant)
                    raise ConfigError(str(campaign.source), issues)
            scenario = scenarios[key]
        path = case.program.path
        if path not in programs:
            issues = []
            program = _program(path, config, case.id, issues)
            if program is None:
                raise ConfigError(str(campaign.source), issues)
            programs[path] = program
        first_event = scenario.events[0].at_s if scenario is not None and scenario.events else None
        jobs.append(
            CaseJob(
                case, made, scenario, programs[path], first_event,
                reproduce_command(campaign.source, case.id, config_path),
            )
        )  # fmt: skip
    return jobs


def plant_sets(config: RigConfig) -> Callable[[PlantSet], list[PlantSpec]]:
    """What `rig.campaign.model.expand` needs: a named set's plants."""

    def expand(named: PlantSet) -> list[PlantSpec]:
        if named is PlantSet.ENVELOPE_CORNERS:
            return envelope_corners(config)
        raise ValueError(f"no such plant set: {named}")

    return expand


# --- one case ------------------------------------------------------------------------


def run_case(job: CaseJob) -> CaseResult:
    """One case in lockstep until its duration or its first fault, and its verdict. A
    plain function of its job, for any worker; never raises (a run that raises is a
    failed case that says why)."""
    from rig.campaign.figures import case_result, error_result, segment_figures
    from rig.cli.lockstep import run_lockstep

    start = time.perf_counter()
    try:
        result = run_lockstep(
            job.config, list(job.program), job.case.duration_s, job.scenario,
            stop_at_first_fault=True,
        )  # fmt: skip
        return case_result(
            job.case,
            period_s=1.0 / job.config.controller.rate_hz,
            first_event_s=job.first_event_s,
            records=result.records,
            truth=result.truth,
            faults=result.faults,
            segments=segment_figures(result.segments),
            wall_s=time.perf_counter() - start,
            reproduce=job.reproduce,
        )
    except Exception as exc:  # a refused program, a bug: the case fails, saying so
        error = f"{type(exc).__name__}: {exc}"
        return error_result(job.case, error, time.perf_counter() - start, job.reproduce)


# --- where the cases run -----------------------------------------------------------


class Where(enum.Enum):
    HERE = "this process"
    PROCESSES = "local worker processes"
    DASK = "a Dask cluster"


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # (not Linux)
        return max(1, os.cpu_count() or 1)


OnResult = Callable[[int, CaseResult], None]
"""Called with each case's index in the job list and its result, as each ends."""


class EngineError(Exception):
    """The engine could not be reached or started (one line: what and why)."""


@dataclass
class Engine:
    """Where the jobs run: `start()` it, `run(jobs, on_result)`, `close()`."""

    where: Where
    workers: int = 1
    scheduler: str | None = None
    client: Any = None

    @property
    def label(self) -> str:
        """Where, as a phrase: 'in this process', 'on the Dask cluster at ...'."""
        if self.where is Where.HERE:
            return "in this process"
        if self.where is Where.PROCESSES:
            return f"in {self.workers} local worker processes"
        return f"on the Dask cluster at {self.scheduler} ({self.workers} worker threads)"

    def start(self) -> None:
        if self.where is not Where.DASK:
            return
        try:
            from distributed import Client
        except ImportError:
            raise EngineError(
                "--scheduler needs Dask's distributed package: pip install 'rig[cluster]'"
            ) from None
        try:
            self.client = Client(
                self.scheduler, timeout=DASK_CONNECT_TIMEOUT_S, set_as_default=False
            )
        except (OSError, TimeoutError, ValueError) as exc:
            raise EngineError(f"no Dask scheduler at {self.scheduler}: {exc}") from None
        self.workers = max(1, sum(self.client.nthreads().values()))

    def run(self, jobs: Sequence[CaseJob], on_result: OnResult) -> None:
        if self.where is Where.HERE:
            for i, job in enumerate(jobs):
                on_result(i, run_case(job))
        elif self.where is Where.PROCESSES:
            _run_in_processes(jobs, self.workers, on_result)
        else:
            _run_on_dask(self.client, jobs, on_result)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None


def _lost(job: CaseJob, exc: BaseException) -> CaseResult:
    from rig.campaign.figures import error_result

    return error_result(job.case, f"worker lost: {type(exc).__name__}: {exc}", 0.0, job.reproduce)


def _run_in_processes(jobs: Sequence[CaseJob], workers: int, on_result: OnResult) -> None:
    """Spawned processes (not forked: the parent may hold threads a fork would copy
    mid-flight), each running case after case."""
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context)
    try:
        futures = {pool.submit(run_case, job): i for i, job in enumerate(jobs)}
        for future in concurrent.futures.as_completed(futures):
            i = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # the process died (killed, out of memory)
                result = _lost(jobs[i], exc)
            on_result(i, result)
    finally:
        # on Ctrl-C too: what has not started is cancelled, nothing is waited for
        pool.shutdown(wait=False, cancel_futures=True)


def _run_on_dask(client: Any, jobs: Sequence[CaseJob], on_result: OnResult) -> None:
    """Each job a task (`pure=False`: run even if two jobs were alike, and no hashing of
    the jobs), results taken as they complete."""
    from distributed import as_completed

    futures = client.map(run_case, list(jobs), pure=False)
    index = {future.key: i for i, future in enumerate(futures)}
    try:
        for future in as_completed(futures, loop=client.loop):  # (not the default client)
            i = index[future.key]
            try:
                result = future.result()
            except Exception as exc:  # the worker died more often than Dask retries
                result = _lost(jobs[i], exc)
            on_result(i, result)
    finally:
        client.cancel([f for f in futures if not f.done()])
