"""The plant envelope the control law must hold, its cells' runs, `rigctl bench robustness`.

The envelope is the plant as it really is against the controller's model (the factors
apply to the simulated plant only, `[plant.mismatch]`): seal friction x0.05..2,
effective bulk modulus x0.4..1.5, load mass x0.5..2.5, valve flow gain x0.7..1.3, each
valve's null bias within +-2 % of spool travel, and transducer samples one period
late. A cell is one such plant; each runs in lockstep (simulated time, seeded noise):

- the demo program (`rigctl run --sim`'s), 12 s, with a 1.5 mrad sensor offset step on
  alpha at 9 s in its final hold at (0, 0);
- a 15 deg cone at 1 Hz (RMS and max of truth against reference after its first turn),
  then a hold at (3 deg, -2 deg) disturbed by a +1.5 mrad and then a -3 mrad sensor
  offset step on alpha, each given 0.7 s; the hold settles when the true alpha's
  peak-to-peak over the last 0.3 s before the next step (or the end) is under 0.25 mrad.

A cell holds when no run faults, the cone's RMS is at most 1 mrad, and the hold settles
after both steps (and after the demo's step). A run stops at its first fault: what it
would do later is not the question. The tests (`tests/test_control_stability.py`) run
the corners through the same functions.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rig.config import ControlLaw, RigConfig

FRICTION_FACTORS = (0.05, 2.0)
BULK_MODULUS_FACTORS = (0.4, 1.5)
LOAD_MASS_FACTORS = (0.5, 2.5)
VALVE_GAIN_FACTORS = (0.7, 1.3)
MAX_NULL_BIAS = 0.02  # fraction of spool travel, either sign, per valve
LATE_SAMPLE_LATENCY_S = 1.2e-3  # past one period: every sample answers the SYNC before

CONE_THETA_DEG = 15.0
CONE_RATE_RAD_S = 2.0 * math.pi  # 1 Hz
HOLD_DEG = (3.0, -2.0)
HOLD_STEPS_RAD = (1.5e-3, -3.0e-3)  # +1.5 mrad, then a 3 mrad step back to -1.5 mrad
STEP_SETTLE_S = 0.7  # each hold step is given this long before the next (or the end)
SETTLED_TAIL_S = 0.3
SETTLED_PP_RAD = 0.25e-3
CONE_RMS_LIMIT_RAD = 1.0e-3
DEMO_DURATION_S = 12.0
DEMO_STEP_AT_S = 9.0
DEMO_STEP_RAD = 1.5e-3

# the law the robust one replaced: computed torque on the nominal model, its gains
PREVIOUS_LAW = ControlLaw.COMPUTED_TORQUE
PREVIOUS_KP_PER_S2 = 900.0
PREVIOUS_KD_PER_S = 60.0


@dataclass(frozen=True)
class Plant:
    """One cell of the envelope: the simulated plant against the controller's model."""

    friction_factor: float = 1.0
    bulk_modulus_factor: float = 1.0
    load_mass_factor: float = 1.0
    valve_gain_factor: float = 1.0
    valve_null_bias: tuple[float, float] = (0.0, 0.0)
    late_samples: bool = False

    def label(self) -> str:
        b1, b2 = self.valve_null_bias
        return (
            f"friction x{self.friction_factor:g}, bulk x{self.bulk_modulus_factor:g}, "
            f"mass x{self.load_mass_factor:g}, gain x{self.valve_gain_factor:g}, "
            f"null {b1 * 100:+.1f}/{b2 * 100:+.1f} %{', late' if self.late_samples else ''}"
        )


NOMINAL = Plant()


def corners() -> list[Plant]:
    """The envelope's 64 corners (the two valves' biases of opposite sign: the worst
    case for a hold, the platform is pulled two ways)."""
    return [
        Plant(f, b, m, g, (s * MAX_NULL_BIAS, -s * MAX_NULL_BIAS), late)
        for f, b, m, g, s, late in itertools.product(
            FRICTION_FACTORS,
            BULK_MODULUS_FACTORS,
            LOAD_MASS_FACTORS,
            VALVE_GAIN_FACTORS,
            (1.0, -1.0),
            (False, True),
        )
    ]


def interior(count: int, seed: int) -> list[Plant]:
    """`count` plants drawn inside the envelope (factors log-uniform, biases uniform)."""
    rng = random.Random(seed)

    def factor(bounds: tuple[float, float]) -> float:
        low, high = bounds
        return round(math.exp(rng.uniform(math.log(low), math.log(high))), 3)

    return [
        Plant(
            factor(FRICTION_FACTORS),
            factor(BULK_MODULUS_FACTORS),
            factor(LOAD_MASS_FACTORS),
            factor(VALVE_GAIN_FACTORS),
            (
                round(rng.uniform(-MAX_NULL_BIAS, MAX_NULL_BIAS), 4),
                round(rng.uniform(-MAX_NULL_BIAS, MAX_NULL_BIAS), 4),
            ),
            rng.random() < 0.5,
        )
        for _ in range(count)
    ]


def plant_config(config: RigConfig, plant: Plant) -> RigConfig:
    """`config` with its simulated plant made `plant` (the controller's model unchanged)."""
    mm = dataclasses.replace(
        config.plant.mismatch,
        friction_factor=plant.friction_factor,
        bulk_modulus_factor=plant.bulk_modulus_factor,
        load_mass_factor=plant.load_mass_factor,
        valve_gain_factor=plant.valve_gain_factor,
        valve_null_bias=plant.valve_null_bias,
    )
    out = dataclasses.replace(config, plant=dataclasses.replace(config.plant, mismatch=mm))
    if plant.late_samples:
        transducers = dataclasses.replace(config.transducers, latency_s=LATE_SAMPLE_LATENCY_S)
        out = dataclasses.replace(out, transducers=transducers)
    return out


def previous_law(config: RigConfig) -> RigConfig:
    """`config` with the law the robust one replaced (the baseline of the bench)."""
    controller = dataclasses.replace(
        config.controller,
        law=PREVIOUS_LAW,
        kp_per_s2=PREVIOUS_KP_PER_S2,
        kd_per_s=PREVIOUS_KD_PER_S,
    )
    return dataclasses.replace(config, controller=controller)


@dataclass(frozen=True)
class CellResult:
    plant: Plant
    law: str
    faults: tuple[str, ...]
    """Every fault of the cell's runs, 'KIND: cause' (each run stops at its first)."""
    cone_rms_mrad: float
    cone_max_mrad: float
    hold_pp_mrad: tuple[float, ...]
    """True alpha peak-to-peak at the end of each hold step, then of the demo's (mrad)."""

    @property
    def holds(self) -> bool:
        return (
            not self.faults
            and self.cone_rms_mrad <= CONE_RMS_LIMIT_RAD * 1e3
            and all(pp < SETTLED_PP_RAD * 1e3 for pp in self.hold_pp_mrad)
        )


def offset_steps(config: RigConfig, steps: Sequence[tuple[float, float]]) -> Any:
    """A scenario of sensor offset steps on alpha: (time s, step rad) each."""
    from plant_sim.scenario import parse_scenario

    text = "".join(
        f'[[event]]\nat_s = {at!r}\nfault = "sensor_offset_step"\naxis = "alpha"\n'
        f"offset_rad = {step!r}\n\n"
        for at, step in steps
    )
    return parse_scenario(text, config.plant.mismatch)


def _run(config: RigConfig, program: list, duration_s: float, scenario: Any) -> tuple:
    """Lockstep until `duration_s` or the first fault: (truth, records, faults)."""
    from rig.cli.lockstep import run_lockstep

    result = run_lockstep(config, program, duration_s, scenario, stop_at_first_fault=True)
    return result.truth, result.records, result.faults


def _peak_to_peak(truth: list, end: int, cycles: int) -> float:
    tail = [a for a, _ in truth[max(0, end - cycles) : end]]
    return max(tail) - min(tail) if len(tail) == cycles else math.inf


ARMED_AT_S = 0.1  # a simulation arms itself here (its first autostart check after INIT)


def hold_start_s(config: RigConfig, program: list) -> float:
    """When `program`'s last item (a Target) reaches its dwell, on the run's clock:
    the trajectory alone, stepped as the loop will step it from its arming."""
    from controller.trajectory import TrajectoryGenerator
    from rig.model import RigModel

    period = 1.0 / config.controller.rate_hz
    generator = TrajectoryGenerator(RigModel.from_config(config), config.controller, period)
    refusal = generator.run_program(program)
    if refusal is not None:
        raise ValueError(f"program refused: {refusal}")
    last = len(program) - 1
    for k in range(round(60.0 / period)):
        step = generator.step()
        if step.program_index == last and step.segment.value == "dwell":
            return ARMED_AT_S + (k + 1) * period
    raise ValueError("the program never reached its last dwell")


def cone_and_hold(config: RigConfig, turns: float = 3.0) -> tuple:
    """The cone, then the disturbed hold: (cone RMS, cone max (rad), hold p-p per step
    (rad), faults)."""
    from controller.trajectory import ConeSweep, Target

    period = 1.0 / config.controller.rate_hz
    program = [
        ConeSweep(math.radians(CONE_THETA_DEG), CONE_RATE_RAD_S, turns),
        Target(math.radians(HOLD_DEG[0]), math.radians(HOLD_DEG[1]), 60.0),
    ]
    start = hold_start_s(config, program) + 0.3
    steps = [(start + i * STEP_SETTLE_S, s) for i, s in enumerate(HOLD_STEPS_RAD)]
    duration = start + len(steps) * STEP_SETTLE_S
    truth, records, faults = _run(config, program, duration, offset_steps(config, steps))
    if not faults:
        first = round(steps[0][0] / period)
        if records[first].segment != f"{len(program) - 1} dwell":
            raise RuntimeError(f"the first hold step fell in {records[first].segment!r}")
    sweep = [i for i, r in enumerate(records) if r.segment.endswith("cone_sweep")]
    first_turn = round(2.0 * math.pi / CONE_RATE_RAD_S / period)
    errors = [
        math.hypot(truth[i][0] - records[i].q_ref[0], truth[i][1] - records[i].q_ref[1])
        for i in sweep[first_turn:]
    ]
    rms = math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else math.inf
    peak = max(errors) if errors else math.inf
    tail = round(SETTLED_TAIL_S / period)
    pp = tuple(_peak_to_peak(truth, round((at + STEP_SETTLE_S) / period), tail) for at, _ in steps)
    return rms, peak, pp, faults


def demo_with_step(config: RigConfig) -> tuple[float, tuple[str, ...]]:
    """The demo program with its final hold disturbed: (true alpha p-p at the end, rad;
    faults)."""
    from rig.cli.run import demo_program

    scenario = offset_steps(config, [(DEMO_STEP_AT_S, DEMO_STEP_RAD)])
    truth, _, faults = _run(config, demo_program(), DEMO_DURATION_S, scenario)
    period = 1.0 / config.controller.rate_hz
    end = round(DEMO_DURATION_S / period)
    return _peak_to_peak(truth, end, round(SETTLED_TAIL_S / period)), faults


def run_cell(job: tuple[RigConfig, Plant, str, float, bool]) -> CellResult:
    """One cell: (the controller's config, the plant, the law's name, cone turns,
    with the demo) -> its figures. A plain function of its job: a process pool's."""
    config, plant, law, turns, with_demo = job
    cfg = plant_config(config, plant)
    rms, peak, pp, faults = cone_and_hold(cfg, turns)
    if with_demo:
        demo_pp, demo_faults = demo_with_step(cfg)
        pp, faults = (*pp, demo_pp), faults + demo_faults
    return CellResult(plant, law, faults, rms * 1e3, peak * 1e3, tuple(x * 1e3 for x in pp))


def run_cells(
    config: RigConfig,
    plants: Sequence[Plant],
    turns: float = 3.0,
    with_demo: bool = True,
    jobs: int = 1,
    on_result: Any = None,
) -> list[CellResult]:
    """`plants` under `config`'s law, in order; `jobs` processes (spawned: the parent
    may hold threads a fork would copy mid-flight)."""
    law = config.controller.law.value
    work = [(config, plant, law, turns, with_demo) for plant in plants]
    if jobs <= 1:
        results = []
        for job in work:
            results.append(run_cell(job))
            if on_result is not None:
                on_result(results[-1])
        return results
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool:
        results = []
        for result in pool.map(run_cell, work):
            results.append(result)
            if on_result is not None:
                on_result(result)
        return results


@dataclass(frozen=True)
class Robustness:
    """`rigctl bench robustness`'s figures: per cell, the configured law and the
    previous one (None when skipped)."""

    plants: tuple[Plant, ...]
    corners: int
    seed: int
    turns: float
    law: tuple[CellResult, ...]
    previous: tuple[CellResult, ...] | None
    wall_s: float


def robustness(
    config: RigConfig,
    interior_count: int = 8,
    seed: int = 1,
    jobs: int = 2,
    turns: float = 3.0,
    baseline: bool = True,
    on_result: Any = None,
) -> Robustness:
    """The nominal plant, the envelope's corners and `interior_count` cells inside,
    under the configured law and (`baseline`) the previous one, `jobs` processes."""
    import sys
    import time

    plants = [NOMINAL, *corners(), *interior(interior_count, seed)]
    start = time.perf_counter()

    def progress(result: CellResult) -> None:
        if on_result is not None:
            on_result(result)
        mark = "holds" if result.holds else "FAILS"
        print(f"  {result.law}: {mark}  {result.plant.label()}", file=sys.stderr, flush=True)

    law = run_cells(config, plants, turns, True, jobs, progress)
    previous = None
    if baseline:
        previous = run_cells(previous_law(config), plants, turns, True, jobs, progress)
    return Robustness(
        tuple(plants),
        64,
        seed,
        turns,
        tuple(law),
        tuple(previous) if previous is not None else None,
        time.perf_counter() - start,
    )


def _cell_text(r: CellResult) -> str:
    if r.faults:
        return f"{'FAULT':<6} {r.faults[0].split(' (')[0][:46]}"
    pp = "/".join(f"{x:.2f}" for x in r.hold_pp_mrad)
    mark = "holds" if r.holds else "FAILS"
    return f"{mark:<6} {r.cone_rms_mrad:5.3f} {r.cone_max_mrad:5.3f} {pp}"


def print_robustness(figures: Robustness, file: Any = None) -> None:
    """The table: one row per cell, the law's figures and the previous law's; then the
    counts; the last line `N of M cells hold` (the configured law)."""
    import sys

    out = file if file is not None else sys.stdout
    law = figures.law[0].law
    n = len(figures.plants)
    print(
        f"robustness in lockstep (simulated time, seeded noise): {n} cells: the nominal plant, "
        f"the envelope's {figures.corners} corners and {n - 1 - figures.corners} inside "
        f"(seed {figures.seed}); {figures.wall_s:.0f} s wall",
        file=out,
    )
    print(
        f"each cell: the demo with a {DEMO_STEP_RAD * 1e3:g} mrad sensor step at "
        f"{DEMO_STEP_AT_S:g} s; a {CONE_THETA_DEG:g} deg cone at 1 Hz, {figures.turns:g} turns "
        f"(RMS and max after turn 1); a hold at ({HOLD_DEG[0]:g}, {HOLD_DEG[1]:g}) deg with a "
        f"+1.5 and a -3 mrad sensor step",
        file=out,
    )
    print(
        "figures: cone RMS and max (mrad); true alpha peak-to-peak over the last 0.3 s after "
        "each hold step and at the demo's end (mrad); holds: no fault, RMS <= 1, each "
        "peak-to-peak < 0.25",
        file=out,
    )
    previous_name = f"{PREVIOUS_LAW.value} (kp {PREVIOUS_KP_PER_S2:g}, kd {PREVIOUS_KD_PER_S:g})"
    width = 2 + max(len(p.label()) for p in figures.plants)
    header = f"  {'plant':<{width}}{law:<44}"
    if figures.previous is not None:
        header += previous_name
    print(header, file=out)
    rows = zip(figures.law, figures.previous or [None] * n, strict=True)
    for r, p in rows:
        line = f"  {r.plant.label():<{width}}{_cell_text(r):<44}"
        if p is not None:
            line += _cell_text(p)
        print(line, file=out)
    held = sum(r.holds for r in figures.law)
    nominal = figures.law[0]
    worst = max(r.cone_rms_mrad for r in figures.law)
    print(
        f"{law}: nominal cone RMS {nominal.cone_rms_mrad:.3f} mrad (target <= 0.1); worst cell "
        f"cone RMS {worst:.3f} mrad (target <= 1)",
        file=out,
    )
    if figures.previous is not None:
        before = sum(r.holds for r in figures.previous)
        print(f"{previous_name}: {before} of {n} cells hold", file=out)
    print(f"{held} of {n} cells hold", file=out)
