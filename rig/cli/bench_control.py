"""Benchmarks of the closed loop: tracking (lockstep), lockstep speed, real-time timing
(`measure_loop`: a cycle in the rate loop under the real-time setup; `empty_cycle`, none).

Figures are printed, never asserted (tests assert the deterministic tracking figures
with a margin). Each compares against a baseline measured in the same run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rig.config import ControlLaw, RealtimeConfig, RigConfig

if TYPE_CHECKING:  # at run time imported where used: rig/cli imports the parts inside functions
    from controller.rate_loop import Cycle
    from controller.timing import TimingSnapshot

CONE_THETA_DEG = 15.0
CONE_RATE_RAD_S = 2.0 * math.pi  # 1 Hz
CONE_TURNS = 4.0


@dataclass(frozen=True)
class Tracking:
    law: str
    cone_rms_mrad: float
    cone_max_mrad: float
    steps_rms_mrad: float
    steps_max_mrad: float
    faults: tuple[str, ...]


def _with_law(config: RigConfig, law: ControlLaw) -> RigConfig:
    return dataclasses.replace(config, controller=dataclasses.replace(config.controller, law=law))


def cone_program() -> list:
    from controller.trajectory import ConeSweep

    return [ConeSweep(math.radians(CONE_THETA_DEG), CONE_RATE_RAD_S, CONE_TURNS)]


def step_program() -> list:
    from controller.trajectory import Target

    ten = math.radians(10.0)
    return [
        Target(ten, 0.0, 0.5),
        Target(0.0, 0.0, 0.5),
        Target(0.0, ten, 0.5),
        Target(0.0, 0.0, 0.5),
    ]


def _errors(result: Any, keep: Any) -> list[float]:
    return [
        math.hypot(actual[0] - rec.q_ref[0], actual[1] - rec.q_ref[1])
        for i, (rec, actual) in enumerate(zip(result.records, result.truth, strict=True))
        if keep(i, rec)
    ]


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


def cone_errors(config: RigConfig, scenario: Any) -> tuple[list[float], tuple[str, ...]]:
    """Truth minus reference on the cone, after its first turn (rad)."""
    from rig.cli.lockstep import run_lockstep

    duration = CONE_TURNS * 2 * math.pi / CONE_RATE_RAD_S + 1.5
    result = run_lockstep(config, cone_program(), duration, scenario)
    sweep = [i for i, r in enumerate(result.records) if r.segment.endswith("cone_sweep")]
    if not sweep:
        return [math.inf], result.faults
    first_turn = sweep[0] + round(2 * math.pi / CONE_RATE_RAD_S * config.controller.rate_hz)
    return _errors(result, lambda i, r: i >= first_turn and r.segment.endswith("cone_sweep")), (
        result.faults
    )


def step_errors(config: RigConfig, scenario: Any) -> tuple[list[float], tuple[str, ...]]:
    """Truth minus reference over the step program's moves and dwells (rad)."""
    from rig.cli.lockstep import run_lockstep

    result = run_lockstep(config, step_program(), 4.5, scenario)
    return _errors(result, lambda i, r: r.segment[:1].isdigit()), result.faults


def bench_tracking(config: RigConfig, scenario: Any) -> list[Tracking]:
    """The configured law, the law before the robust one (with its gains) and PD (with
    those gains)."""
    from rig.cli.bench_robustness import previous_law

    out = []
    previous = previous_law(config)
    # PD with the previous law's gains, as before: the robust law's lower gains make a
    # feedback-only loop fall behind (FOLLOWING_ERROR), which says nothing of either
    for cfg in (config, previous, _with_law(previous, ControlLaw.PD)):
        law = cfg.controller.law
        cone, cone_faults = cone_errors(cfg, scenario)
        steps, step_faults = step_errors(cfg, scenario)
        out.append(
            Tracking(
                law.value,
                _rms(cone) * 1e3,
                max(cone) * 1e3,
                _rms(steps) * 1e3,
                max(steps) * 1e3,
                cone_faults + step_faults,
            )
        )
    return out


LOCKSTEP_SPEED_STAGES = (
    ("lockstep: one step (whole)", "lockstep", "step"),
    ("controller: ControllerNode.step", "node", "step"),
    ("controller: bus read (drain + decode)", "controller.io", "read"),
    ("controller: bus write, SYNC", "controller.io", "send_sync"),
    ("controller: bus write, valve commands", "controller.io", "send_commands"),
    ("plant: LockstepPlant.step_to", "plant", "step_to"),
    ("plant: receive (the controller's frames)", "simulator", "receive_raw"),
    ("plant: advance (physics, nodes, encoding)", "simulator", "advance_raw"),
    ("plant: the physics (compiled)", "simulator", "_physics"),
)
"""`rigctl bench lockstep`'s breakdown (row, object, method): what one lockstep step
spends where, each nested in the row above it that calls it (the controller's node step
holds its bus I/O; the plant's step_to holds its receive and advance, which hold the
physics)."""


@dataclass(frozen=True)
class StageShare:
    """One row of the breakdown: its time per simulated millisecond (the mean over the
    run: all its calls' time / simulated ms), and its median call."""

    row: str
    calls: int
    us_per_ms: float
    p50_us: float


def _closed_loop_rtf(config: RigConfig, seconds: float, interface: str | None) -> float:
    from rig.cli.lockstep import run_lockstep
    from rig.cli.run import demo_program

    gc.collect()  # (a heap left by what ran before must not be collected in the run)
    result = run_lockstep(config, demo_program(), seconds, keep_records=False, interface=interface)
    return result.simulated_s / result.wall_s


def lockstep_breakdown(config: RigConfig, seconds: float) -> tuple[StageShare, ...]:
    """The demo program in lockstep (as `run_lockstep` runs it) with a timer on each of
    `LOCKSTEP_SPEED_STAGES` (rig.cli.bench_cycle's timers, on the live instances)."""
    from rig.cli.bench_cycle import Stage, figures_of, install_timers
    from rig.cli.lockstep import Lockstep
    from rig.cli.run import demo_program

    stages = tuple(Stage(row, path, method) for row, path, method in LOCKSTEP_SPEED_STAGES)
    samples: dict[str, list[int]] = {stage.row: [] for stage in stages}
    with (
        Lockstep(config, autostart=demo_program(), log=lambda _line: None) as lockstep,
        contextlib.ExitStack() as timers,
    ):
        roots = {
            "lockstep": lockstep,
            "node": lockstep.node,
            "controller": lockstep.controller,
            "plant": lockstep.plant,
            "simulator": lockstep.simulator,
        }
        install_timers(timers, stages, roots, samples)
        cycles = round(seconds / lockstep.period_s)
        for _ in range(cycles):
            lockstep.step()
    simulated_ms = cycles * lockstep.period_s * 1e3
    out = []
    for stage in stages:
        taken = samples[stage.row]
        out.append(
            StageShare(
                stage.row,
                len(taken),
                sum(taken) / 1e3 / simulated_ms,
                figures_of(stage.row, taken).p50_us,
            )
        )
    return tuple(out)


def bench_lockstep_speed(config: RigConfig, seconds: float, rounds: int = 3) -> dict[str, Any]:
    """Real-time factor of controller + plant in lockstep on the in-process records bus
    (`rig_lockstep`, what lockstep runs on), beside the same on python-can's virtual
    bus (what it ran on before) and the plant alone (same buses, open loop) as the
    baselines measured in the same run; the closed loops run `rounds` times, in turn,
    the fastest kept. Then where the time goes (`lockstep_breakdown`)."""
    from rig.cli.bench_plant import bench_plant
    from rig.cli.lockstep import run_lockstep
    from rig.cli.run import demo_program

    run_lockstep(config, demo_program(), 0.05)  # compile outside the timed runs
    best = {"rig_lockstep": math.inf, "virtual": math.inf}
    for r in range(max(1, rounds)):
        for interface in list(best)[r % 2 :] + list(best)[: r % 2]:
            best[interface] = min(
                best[interface], 1.0 / _closed_loop_rtf(config, seconds, interface)
            )
    plant = bench_plant(config, seconds, rounds=1)
    period_us = 1e6 / config.controller.rate_hz
    return {
        "closed_loop_rtf": 1.0 / best["rig_lockstep"],
        "closed_loop_cycle_us": best["rig_lockstep"] * period_us,
        "closed_loop_virtual_rtf": 1.0 / best["virtual"],
        "closed_loop_virtual_cycle_us": best["virtual"] * period_us,
        "plant_alone_rtf": plant.plant_rtf,
        "plant_on_lockstep_bus_rtf": plant.lockstep_bus_rtf,
        "plant_on_virtual_bus_rtf": plant.lockstep_rtf,
        "rounds": max(1, rounds),
        "stages": lockstep_breakdown(config, seconds),
    }


def print_lockstep_speed(f: dict[str, Any], seconds: float) -> None:
    """`rigctl bench lockstep`'s figures."""
    print(
        f"lockstep, controller + plant, demo program, {seconds:g} s simulated, the fastest"
        f" of {f['rounds']} rounds:"
    )
    print(
        f"  closed loop on the rig_lockstep bus (records): {f['closed_loop_rtf']:.1f}x real"
        f" time ({f['closed_loop_cycle_us']:.0f} us per 1 ms cycle; target >= 10x)"
    )
    print(
        f"  closed loop on python-can's virtual bus:       {f['closed_loop_virtual_rtf']:.1f}x"
        f" real time ({f['closed_loop_virtual_cycle_us']:.0f} us per 1 ms cycle)"
    )
    print(
        f"  baselines in the same run: plant alone {f['plant_alone_rtf']:.1f}x,"
        f" plant behind the rig_lockstep bus {f['plant_on_lockstep_bus_rtf']:.1f}x,"
        f" behind the virtual bus {f['plant_on_virtual_bus_rtf']:.1f}x"
    )
    print(
        "  where a step's time goes on the rig_lockstep bus (a timer on each row, nested"
        " rows inside the one above; each timer adds ~0.3 us a call to the rows around it):"
    )
    print(f"    {'':<46}{'us per ms':>10}{'p50 us':>9}{'calls':>8}")
    for s in f["stages"]:
        indent = "" if s.row.startswith("lockstep") else "  "
        print(f"    {indent + s.row:<46}{s.us_per_ms:10.1f}{s.p50_us:9.1f}{s.calls:8d}")


def empty_cycle(t_s: float, k: int) -> None:
    """No work: the baseline of the loop's own cost and the machine's wake-up jitter."""


def measure_loop(
    cycle: Cycle,
    rate_hz: float,
    duration_s: float,
    realtime_config: RealtimeConfig,
    *,
    warm_up_cycles: int = 100,
    freeze_gc_first: bool = True,
) -> TimingSnapshot:
    """Run `cycle` in a `RateLoop` for `duration_s` in the calling thread, under
    `setup_realtime(realtime_config)` (restored afterwards), and return the timing of
    the cycles after the first `warm_up_cycles`.

    The gc is frozen before the first deadline, as `rigctl run` does: collecting a
    large heap takes tens of milliseconds, which must not land inside the loop."""
    from controller.os_realtime import freeze_gc, restore, setup_realtime
    from controller.rate_loop import RateLoop

    report = setup_realtime(realtime_config)
    try:
        if freeze_gc_first:
            freeze_gc()
        loop = RateLoop(
            cycle,
            rate_hz,
            spin_margin_s=realtime_config.spin_margin_s,
            warm_up_cycles=warm_up_cycles,
            reset_stats_after_warm_up=warm_up_cycles > 0,
        )
        duration = duration_s + warm_up_cycles / rate_hz
        return loop.run(duration_s=duration)
    finally:
        restore(report)


def bench_timing(config: RigConfig, seconds: float, stages: bool = False) -> dict[str, Any]:
    """The full loop against the real-time simulator process, and an empty loop with the
    same scheduler setup, both for `seconds`.

    stages: also time each stage of every cycle of the full loop per call
    (`rig.cli.bench_cycle.REALTIME_STAGES`, timers on the live instances for the run
    only), then the timer alone and the yardstick alone: "stages" in the figures
    (None without)."""
    import sys
    import tempfile
    import threading

    import zenoh

    from controller.os_realtime import restore, setup_realtime
    from controller.recorder import FlightRecorder
    from controller.zenoh_config import ServiceConfig
    from controller.zenoh_service import ZenohService
    from rig.cli.bench_cycle import (
        REALTIME_STAGES,
        figures_of,
        install_timers,
        timer_figures,
        yardstick_figures,
    )
    from rig.cli.bus_open import open_hardware_bus, python_can_log_during_run
    from rig.cli.host_steal import read_steal, steal_between
    from rig.cli.run import demo_program, run_realtime
    from rig.cli.run_command import RUN_COMMAND_INTAKE
    from rig.cli.sim_process import SimulatorProcess
    from rig.zenoh_session import free_loopback_endpoint

    steal_before_empty = read_steal()
    empty = measure_loop(
        empty_cycle, config.controller.rate_hz, seconds, config.controller.realtime
    )
    empty_steal = steal_between(steal_before_empty, read_steal())
    # as `rigctl run --sim` runs it: the simulator's can_frame records, python-can's
    # log records kept off the terminal
    command = [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0"]
    sim = SimulatorProcess([*command, "--listen-canframe", "@"])
    with contextlib.ExitStack() as stack:
        # what it says while it starts (compiling, the first time) is said here too
        sim.start(on_line=print)
        stack.callback(sim.stop, 10.0)
        bus = open_hardware_bus(sim.channel)
        stack.callback(bus.shutdown)
        # the state sample published every cycle and the flight recorder on, as
        # `rigctl run --sim` runs (its Zenoh on a free loopback port)
        zenoh.init_log_from_env_or("error")
        service = ZenohService(
            ServiceConfig.from_rig(
                config, listen=(free_loopback_endpoint(),), connect=(), **RUN_COMMAND_INTAKE
            )
        )
        stack.callback(service.close)
        service.open()
        flight = stack.enter_context(tempfile.TemporaryDirectory(prefix="rig-bench-timing-"))
        recorder = FlightRecorder(config.recorder.capacity_cycles, directory=flight)
        stack.callback(recorder.close, 5.0)
        program = demo_program() * max(1, math.ceil(seconds / 7.0))
        samples: dict[str, list[int]] = {stage.row: [] for stage in REALTIME_STAGES}
        # the timers go once the run is over (the stack closes inside this one's)
        timers = stack.enter_context(contextlib.ExitStack())

        def time_stages(node: Any) -> None:
            roots = {
                "node": node,
                "controller": node.controller,
                "zenoh": node.zenoh,
                "recorder": node.recorder,
            }
            install_timers(timers, REALTIME_STAGES, roots, samples)

        steal_before_full = read_steal()
        with python_can_log_during_run():
            result, full, report = run_realtime(
                config, bus, program, seconds, threading.Event(), zenoh=service,
                recorder=recorder, on_node=time_stages if stages else None,
            )  # fmt: skip
        full_steal = steal_between(steal_before_full, read_steal())
        timers.close()
    stage_figures = None
    if stages:
        rows = tuple(figures_of(stage.row, samples[stage.row]) for stage in REALTIME_STAGES)
        # under the loop's scheduler setup again (else the host's other work preempts them)
        realtime = setup_realtime(config.controller.realtime)
        try:
            calls = min(full.cycles, 5000)  # the yardstick's ~60 us: at most 0.3 s of it
            alone = (yardstick_figures(config, calls), *timer_figures(full.cycles))
        finally:
            restore(realtime)
        stage_figures = (*rows, *alone)
    return {
        "empty": empty,
        "full": full,
        "report": report.summary,
        "faults": result.faults,
        "steal": {"empty": empty_steal, "full": full_steal},
        "stages": stage_figures,
    }


def timing_json(figures: dict[str, Any]) -> dict[str, Any]:
    """`bench_timing`'s figures as plain data for JSON (NaN, nothing measured, is None)."""
    from rig.cli.bench_cycle import stage_dict

    stages = figures["stages"]
    return {
        "empty": figures["empty"].as_dict(),
        "full": figures["full"].as_dict(),
        "report": figures["report"],
        "faults": list(figures["faults"]),
        "steal": figures["steal"],
        "stages": None if stages is None else [stage_dict(f) for f in stages],
    }


def print_timing(figures: dict[str, Any], seconds: float) -> None:
    empty, full = figures["empty"], figures["full"]
    print(f"real-time setup: {figures['report']}")
    print(f"{seconds:g} s each at the configured rate; microseconds:")
    header = f"  {'':<30}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}   misses (longest run)"
    print(header)
    for name, snap in (("empty loop, lateness", empty), ("full loop, lateness", full)):
        d = snap.lateness
        print(
            f"  {name:<30}{d.p50_us:9.1f}{d.p99_us:9.1f}{d.p999_us:9.1f}{d.max_us:9.1f}"
            f"   {snap.misses} of {snap.cycles + snap.misses} ({snap.longest_miss_run})"
        )
    for name, snap in (("empty loop, compute", empty), ("full loop, compute", full)):
        d = snap.compute
        print(f"  {name:<30}{d.p50_us:9.1f}{d.p99_us:9.1f}{d.p999_us:9.1f}{d.max_us:9.1f}")
    ratio = full.lateness.p99_us / empty.lateness.p99_us if empty.lateness.p99_us else math.inf
    total = full.cycles + full.misses
    print(
        f"  full-loop lateness p99 / empty p99 = {ratio:.2f} (target <= 1.5);"
        f" compute p99 {full.compute.p99_us:.0f} us (target <= 150);"
        f" misses {100.0 * full.misses / max(total, 1):.3f} % (target <= 0.05 %)"
    )
    from rig.cli.host_steal import steal_text

    steal = figures["steal"]
    print(
        f"  host steal (the hypervisor holding a CPU, /proc/stat): empty loop"
        f" {steal_text(steal['empty'])}; full loop {steal_text(steal['full'])}"
    )
    for fault in figures["faults"]:
        print(f"  fault during the run: {fault}")
    if figures["stages"] is not None:
        print_realtime_stages(figures["stages"], full.cycles)


def print_realtime_stages(stages: tuple[Any, ...], cycles: int) -> None:
    from rig.cli.bench_cycle import (
        REALTIME_INSIDE,
        TIMER,
        print_stages,
        timer_line,
        yardstick_line,
    )

    timer = next(f for f in stages if f.stage == TIMER)
    print_stages(
        "the full loop's stages in real time, microseconds per call, over all its"
        f" {cycles} cycles (timers on the live instances: each adds ~0.1-0.3 us a call"
        f" to its row, {timer.p50_us:.2f} us p50 here, and more to the stages around it,"
        " see below; the yardstick and the timers timed alone after the loop, under its"
        " scheduler setup)",
        stages,
        REALTIME_INSIDE,
    )
    print(timer_line(stages))
    line = yardstick_line(stages, "ControllerNode.step (whole)")
    if line is not None:
        print(line)
