"""`rigctl bench ...`: the benchmarks' commands (their work is in rig/cli/bench_*.py,
rig/bench.py and plant_sim/bench.py; each prints figures, never asserts them).

One module at this size: a handler and a flat argparse registration per benchmark, the
one place where `rigctl bench`'s command line is declared (split, it would be read in
pieces)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig import shipped
from rig.cli.common import add_config, load_or_report, with_config
from rig.cli.usage import (
    COUNT,
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_USAGE,
    SECONDS,
    ExitStatus,
    Number,
    add_command,
)
from rig.config import DEFAULT_CONFIG_PATH, RigConfig

if TYPE_CHECKING:
    pass


@with_config
def cmd_bench_model(args: argparse.Namespace, config: RigConfig) -> int:
    from rich.console import Console
    from rich.table import Table

    from rig.cli.bench_model import bench_model
    from rig.model import RigModel

    figures = bench_model(RigModel.from_config(config), args.calls, args.batches)
    table = Table(
        title=f"rig model, microseconds per call ({args.batches} batches of {args.calls} calls)"
    )
    for column in ("function", "p50", "p99", "min", "max"):
        table.add_column(column, justify="left" if column == "function" else "right")
    for f in figures:
        table.add_row(f.name, *(f"{v:.2f}" for v in (f.p50_us, f.p99_us, f.min_us, f.max_us)))
    Console().print(table)
    both = next(f for f in figures if f.name == "forward + inverse")
    print(f"forward + inverse: p50 {both.p50_us:.2f} us per call (target < 20 us)")
    if args.json:
        print(json.dumps([f.__dict__ for f in figures]))
    return EXIT_OK


@with_config
def cmd_bench_plant(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_plant import bench_plant, print_plant_bench

    print_plant_bench(bench_plant(config, args.seconds))
    return EXIT_OK


@with_config
def cmd_bench_tracking(args: argparse.Namespace, config: RigConfig) -> int:
    from plant_sim.scenario import load_scenario
    from rig.cli.bench_control import CONE_THETA_DEG, bench_tracking

    scenario = load_scenario(args.scenario, config.plant.mismatch)
    rows = bench_tracking(config, scenario)
    print(
        f"tracking in lockstep, plant '{scenario.name}' ({scenario.description}), sensor noise on;"
        " error = true angle - reference, mrad:"
    )
    print(
        f"  {'law':<18}{f'{CONE_THETA_DEG:g} deg cone at 1 Hz, after turn 1':>36}"
        f"{'10 deg steps':>26}"
    )
    print(f"  {'':<18}{'RMS':>18}{'max':>18}{'RMS':>13}{'max':>13}")
    for r in rows:
        print(
            f"  {r.law:<18}{r.cone_rms_mrad:18.4f}{r.cone_max_mrad:18.4f}"
            f"{r.steps_rms_mrad:13.4f}{r.steps_max_mrad:13.4f}"
            + (f"   faults: {'; '.join(r.faults)}" if r.faults else "")
        )
    ct, pd = rows[0], rows[-1]
    print(
        f"  cone RMS {ct.cone_rms_mrad:.3f} mrad (target <= 1); PD baseline / {ct.law}:"
        f" cone {pd.cone_rms_mrad / ct.cone_rms_mrad:.0f}x, steps"
        f" {pd.steps_rms_mrad / ct.steps_rms_mrad:.0f}x (target >= 5x)"
    )
    return EXIT_OK


@with_config
def cmd_bench_robustness(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_robustness import print_robustness, robustness

    figures = robustness(
        config, args.interior, args.seed, args.jobs, args.turns, not args.no_baseline
    )
    print_robustness(figures)
    return EXIT_OK


@with_config
def cmd_bench_lockstep(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_control import bench_lockstep_speed, print_lockstep_speed

    print_lockstep_speed(bench_lockstep_speed(config, args.seconds), args.seconds)
    return EXIT_OK


@with_config
def cmd_bench_timing(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_control import bench_timing, print_timing, timing_json

    figures = bench_timing(config, args.seconds, stages=args.stages)
    print_timing(figures, args.seconds)
    if args.json:
        print(json.dumps(timing_json(figures)))
    return EXIT_OK


@with_config
def cmd_bench_cycle(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_cycle import bench_cycle, print_cycle

    figures = bench_cycle(config, args.seconds)
    print_cycle(figures)
    if args.json:
        print(json.dumps(figures.as_dict()))
    return EXIT_OK


@with_config
def cmd_bench_soak(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_soak import bench_soak, print_soak
    from rig.cli.bench_startup import default_rigctl

    rigctls = args.rigctl or [default_rigctl()]
    for rigctl in rigctls:
        if rigctl is None or not rigctl.is_file():
            print(f"rigctl: bench soak: no rigctl script at {rigctl or 'PATH'}", file=sys.stderr)
            return EXIT_USAGE
    # the shipped configuration is each install's own: an older one's may differ
    given = None if args.config == DEFAULT_CONFIG_PATH else args.config
    runs = bench_soak(config, given, rigctls, args.runs, args.seconds, args.flight_dir)
    print_soak(runs, args.seconds)
    return EXIT_FAILURE if any(r.error for r in runs) else EXIT_OK


def _print_per_call(title: str, figures: dict[str, tuple[float, float, float]]) -> None:
    """A table of per-call costs, us: (mean, p50, p99) each, baselines included."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for column in ("call", "mean", "p50", "p99"):
        table.add_column(column, justify="left" if column == "call" else "right")
    for name, values in figures.items():
        table.add_row(name, *(f"{v:.2f}" for v in values))
    Console().print(table)


def cmd_bench_trajectory(args: argparse.Namespace) -> int:
    from rig.cli.bench_trajectory import bench_trajectory

    figures = bench_trajectory(args.cycles)
    _print_per_call(f"trajectory, microseconds per call ({args.cycles} cycles)", figures)
    return EXIT_OK


def cmd_bench_telemetry(args: argparse.Namespace) -> int:
    from rig.cli.bench_telemetry import bench_telemetry

    figures = bench_telemetry(args.calls)
    _print_per_call(f"state sample, microseconds per call ({args.calls} calls)", figures)
    return EXIT_OK


def cmd_bench_socketcand(args: argparse.Namespace) -> int:
    from rig.cli.bench_socketcand import bench_socketcand

    bench_socketcand(args.rounds)
    return EXIT_OK


def cmd_bench_startup(args: argparse.Namespace) -> int:
    from rig.cli.bench_startup import default_rigctl, print_trials, trial

    rigctl = args.rigctl or default_rigctl()
    if rigctl is None or not rigctl.is_file():
        print(f"rigctl: bench startup: no rigctl script at {rigctl or 'PATH'}", file=sys.stderr)
        return EXIT_USAGE
    trials = []
    for k in range(args.trials):
        print(f"  trial {k + 1} of {args.trials} ...", flush=True)
        trials.append(trial(rigctl, args.cold))
    print_trials(rigctl, trials, args.cold)
    return EXIT_OK


def cmd_bench_service(args: argparse.Namespace) -> int:
    import tempfile

    from rig.cli.bench_service import bench_service, print_runs

    if load_or_report(args.config) is None:
        return EXIT_FAILURE
    with tempfile.TemporaryDirectory(prefix="rig-bench-flight-") as flight:
        runs = bench_service(
            args.seconds, args.config, args.stall, Path(flight), can_log=args.can_log
        )
    print_runs(runs, args.seconds)
    return EXIT_FAILURE if any(r.error for r in runs) else EXIT_OK


BENCH_EXITS = ExitStatus(
    (
        (EXIT_OK, "the figures were printed"),
        (EXIT_FAILURE, "the configuration is invalid"),
        (EXIT_USAGE, "bad usage: a bad option or value"),
    )
)

BENCH_TRACKING_EXITS = ExitStatus(
    (
        BENCH_EXITS.codes[0],
        (EXIT_FAILURE, "the configuration or the scenario is invalid"),
        BENCH_EXITS.codes[2],
    )
)

BENCH_SERVICE_EXITS = ExitStatus(
    (
        (EXIT_OK, "every run completed and the figures were printed"),
        (EXIT_FAILURE, "the configuration is invalid, or a run failed (said beside its figures)"),
        (EXIT_USAGE, "bad usage: a bad option or value"),
    )
)

BENCH_STARTUP_EXITS = ExitStatus(
    (
        BENCH_EXITS.codes[0],
        (EXIT_USAGE, "bad usage: a bad option or value, or no rigctl script to time"),
    )
)

BENCH_SOAK_EXITS = ExitStatus(
    (
        (
            EXIT_OK,
            "every run wrote its summary and the figures were printed (runs that ended"
            " in a fault included: the table says so)",
        ),
        (EXIT_FAILURE, "the configuration is invalid, or a run wrote no summary (said)"),
        (EXIT_USAGE, "bad usage: a bad option or value, or no rigctl script to run"),
    )
)

BENCH_GROUP_EXITS = ExitStatus(
    (
        BENCH_EXITS.codes[0],
        (
            EXIT_FAILURE,
            "the configuration (tracking: or the scenario) is invalid; service, soak: or a"
            " run failed",
        ),
        (EXIT_USAGE, "bad usage: no benchmark named, a bad option or value"),
    )
)


def register(sub: argparse._SubParsersAction) -> None:
    bench = add_command(
        sub,
        "bench",
        help="benchmarks that print timing figures",
        description=(
            "Benchmarks that print figures measured on this machine, each beside a"
            " baseline measured in the same run (never asserted: machines are shared)."
            " model, plant, tracking, robustness, trajectory, telemetry, lockstep and cycle"
            " run in this process (lockstep, cycle: simulated time); timing, service and"
            " soak run the loop in real time against the simulator in its own process,"
            " for as long as they say."
        ),
        exits=BENCH_GROUP_EXITS,
    )
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    _add_model(bench_sub)
    _add_plant(bench_sub)
    _add_tracking(bench_sub)
    _add_robust(bench_sub)
    _add_trajectory(bench_sub)
    _add_telemetry(bench_sub)
    _add_socketcand(bench_sub)
    _add_lockstep(bench_sub)
    _add_cycle(bench_sub)
    _add_timing(bench_sub)
    _add_service(bench_sub)
    _add_soak(bench_sub)
    _add_startup(bench_sub)


def _add_model(bench_sub: argparse._SubParsersAction) -> None:
    model = add_command(
        bench_sub,
        "model",
        help="cost per call of kinematics and dynamics",
        description=(
            "The cost per call of the model functions the controller calls every cycle"
            " (kinematics, dynamics, workspace), in microseconds, with an empty call of"
            " the same arity as the baseline: each figure is the mean of a batch, the"
            " percentiles are over the batches. Runs in this process."
        ),
        exits=BENCH_EXITS,
    )
    add_config(model)
    model.add_argument(
        "--calls",
        type=COUNT,
        default=1000,
        metavar="N",
        help="calls per batch (default: %(default)s)",
    )
    model.add_argument(
        "--batches", type=COUNT, default=200, metavar="B", help="batches (default: %(default)s)"
    )
    model.add_argument("--json", action="store_true", help="also print the figures as JSON")
    model.set_defaults(handler=cmd_bench_model)


def _add_plant(bench_sub: argparse._SubParsersAction) -> None:
    plant = add_command(
        bench_sub,
        "plant",
        help="real-time factor of the plant simulator",
        description=(
            "The plant simulator's real-time factor in lockstep, open loop (1 kHz SYNC"
            " and controller commands): the whole plant (physics, nodes, CAN encoding) on"
            " its record path and on can.Message, the node layer as it was (the"
            " reference), the physics alone, and the plant behind the in-process"
            " rig_lockstep bus and behind a python-can virtual bus; the fastest of three"
            " rounds, the rows in turn. Runs in this process; the physics is compiled"
            " first, outside the timed runs."
        ),
        exits=BENCH_EXITS,
    )
    add_config(plant)
    plant.add_argument(
        "--seconds",
        type=SECONDS,
        default=5.0,
        metavar="S",
        help="simulated seconds (default: %(default)s)",
    )
    plant.set_defaults(handler=cmd_bench_plant)


def _add_tracking(bench_sub: argparse._SubParsersAction) -> None:
    tracking = add_command(
        bench_sub,
        "tracking",
        help="tracking error in lockstep, CT vs PD",
        description=(
            "Tracking error (true angle minus reference, mrad) of the configured control"
            " law, the law before it and PD, on a 15 deg cone at 1 Hz and on 10 deg"
            " steps, in lockstep against a plant unlike the controller's model (--scenario),"
            " sensor noise on. Deterministic: simulated time, seeded noise."
        ),
        exits=BENCH_TRACKING_EXITS,
    )
    add_config(tracking)
    tracking.add_argument(
        "--scenario",
        type=Path,
        default=shipped.SCENARIOS / "mismatch.toml",
        metavar="FILE",
        help="the plant's mismatch (default: %(default)s: +10%% load mass, +20%% friction,"
        " -10%% bulk modulus)",
    )
    tracking.set_defaults(handler=cmd_bench_tracking)


def _add_robust(bench_sub: argparse._SubParsersAction) -> None:
    robust = add_command(
        bench_sub,
        "robustness",
        help="the control law over the plant envelope, the previous law beside it",
        description=(
            "The configured control law over the plant envelope (friction, bulk modulus,"
            " load mass, valve gain and null bias, transducer delay): the nominal plant,"
            " the envelope's corners and --interior seeded cells inside, each run in"
            " lockstep (the demo program, a cone, a disturbed hold), with the previous"
            " law beside it; a table per cell and a last line saying how many cells hold."
            " Takes minutes; --jobs processes."
        ),
        exits=BENCH_EXITS,
    )
    add_config(robust)
    robust.add_argument(
        "--interior",
        type=Number("a whole number", at_least=0, whole=True),
        default=8,
        metavar="N",
        help="seeded cells inside the envelope (default: %(default)s)",
    )
    robust.add_argument(
        "--seed", type=int, default=1, help="of the cells inside (default: %(default)s)"
    )
    robust.add_argument(
        "--jobs", type=COUNT, default=2, metavar="J", help="processes (default: %(default)s)"
    )
    robust.add_argument(
        "--turns",
        type=Number("a number of turns", at_least=2.0),
        default=3.0,
        metavar="T",
        help="cone turns, measured after the first (default: %(default)s)",
    )
    robust.add_argument(
        "--no-baseline", action="store_true", help="skip the previous law (half the time)"
    )
    robust.set_defaults(handler=cmd_bench_robustness)


def _add_trajectory(bench_sub: argparse._SubParsersAction) -> None:
    trajectory = add_command(
        bench_sub,
        "trajectory",
        help="cost per call of the trajectory's step, stop and checks",
        description=(
            "The cost per call of the trajectory generator (a target while moving and"
            " holding, cone sweeps, a stop, accepting commands), in microseconds, with"
            " ruckig's bare update on the same inputs as the baseline measured in the"
            " same run. Runs in this process."
        ),
        exits=BENCH_EXITS,
    )
    trajectory.add_argument(
        "--cycles", type=COUNT, default=20000, metavar="N", help="cycles (default: %(default)s)"
    )
    trajectory.set_defaults(handler=cmd_bench_trajectory)


def _add_telemetry(bench_sub: argparse._SubParsersAction) -> None:
    telemetry = add_command(
        bench_sub,
        "telemetry",
        help="cost per call of the state sample's encoding",
        description=(
            "The cost per call of one state sample's JSON (the precomputed template the"
            " service publishes every cycle), with json.dumps of the same dict as the"
            " baseline measured in the same run. Runs in this process."
        ),
        exits=BENCH_EXITS,
    )
    telemetry.add_argument(
        "--calls", type=COUNT, default=20000, metavar="N", help="calls (default: %(default)s)"
    )
    telemetry.set_defaults(handler=cmd_bench_telemetry)


def _add_socketcand(bench_sub: argparse._SubParsersAction) -> None:
    socketcand = add_command(
        bench_sub,
        "socketcand",
        help="round trip through the simulator's socketcand server",
        description=(
            "The round trip plant -> python-can's socketcand client (in its own process,"
            " echoing every frame) -> plant through the simulator's socketcand server on"
            " loopback: p50, p90, p99 and the maximum, and the server's counters."
        ),
        exits=BENCH_EXITS,
    )
    socketcand.add_argument(
        "--rounds", type=COUNT, default=500, metavar="N", help="round trips (default: %(default)s)"
    )
    socketcand.set_defaults(handler=cmd_bench_socketcand)


def _add_lockstep(bench_sub: argparse._SubParsersAction) -> None:
    lockstep = add_command(
        bench_sub,
        "lockstep",
        help="real-time factor of the closed loop",
        description=(
            "The real-time factor of the controller and the plant together in lockstep"
            " on the in-process rig_lockstep bus, running the demo program, beside the"
            " same on a python-can virtual bus and the plant alone and behind each bus,"
            " measured in the same run; then where a step's time goes (the controller's"
            " node step and its bus I/O, the plant's receive, advance and physics), each"
            " row timed on the live objects. Runs in this process."
        ),
        exits=BENCH_EXITS,
    )
    add_config(lockstep)
    lockstep.add_argument(
        "--seconds",
        type=SECONDS,
        default=5.0,
        metavar="S",
        help="simulated seconds (default: %(default)s)",
    )
    lockstep.set_defaults(handler=cmd_bench_lockstep)


def _add_cycle(bench_sub: argparse._SubParsersAction) -> None:
    cycle = add_command(
        bench_sub,
        "cycle",
        help="cost per call of each stage of one control cycle, in lockstep",
        description=(
            "Where one control cycle's time goes: the demo program in lockstep (simulated"
            " time, the seeded simulator, the flight recorder on), each stage of the live"
            " controller timed per call (bus read, each bus write, the estimator and its"
            " update and predict, the trajectory's step, the control law, the safety"
            " update, the state sample's encoding, the flight recorder, the whole"
            " Controller.cycle): p50, p99, p99.9 and max in microseconds, with filterpy's"
            " KalmanFilter predict + update (4 states, 2 measurements) timed in the same"
            " loop as the host's yardstick. Runs in this process."
        ),
        exits=BENCH_EXITS,
    )
    add_config(cycle)
    cycle.add_argument(
        "--seconds",
        type=SECONDS,
        default=5.0,
        metavar="S",
        help="simulated seconds timed, after a short warm-up (default: %(default)s)",
    )
    cycle.add_argument("--json", action="store_true", help="also print the figures as JSON")
    cycle.set_defaults(handler=cmd_bench_cycle)


def _add_timing(bench_sub: argparse._SubParsersAction) -> None:
    timing = add_command(
        bench_sub,
        "timing",
        help="loop timing against the real-time simulator",
        description=(
            "Loop timing in real time: an empty loop with the controller's scheduler"
            " setup, then the full loop against the plant simulator (rigctl sim, started"
            " here, its can_frame records on loopback) as rigctl run --sim runs it: the"
            " demo program, the state sample published on Zenoh every cycle (a free"
            " loopback port), the flight recorder on; each for --seconds: lateness and"
            " compute percentiles, missed deadlines and the host's steal time per CPU."
            " With --stages, the full loop's stages are timed per call too, as rigctl"
            " bench cycle times them in lockstep, plus those only the real-time loop has"
            " (Zenoh's publish_state and take_commands, the flight recorder's record, the"
            " whole ControllerNode.step): p50, p99, p99.9 and max in microseconds over"
            " every cycle, each timer adding its own cost (~0.1-0.3 us a call, measured"
            " and shown) to its stage and those around it."
            " Takes twice --seconds and the simulator's start."
        ),
        exits=BENCH_EXITS,
    )
    add_config(timing)
    timing.add_argument(
        "--seconds",
        type=SECONDS,
        default=30.0,
        metavar="S",
        help="wall-clock seconds of each loop (default: %(default)s)",
    )
    timing.add_argument(
        "--stages",
        action="store_true",
        help="also time each stage of the full loop per call, and print their table",
    )
    timing.add_argument(
        "--json",
        action="store_true",
        help="also print the figures as JSON (the stages' too, with --stages)",
    )
    timing.set_defaults(handler=cmd_bench_timing)


def _add_service(bench_sub: argparse._SubParsersAction) -> None:
    service = add_command(
        bench_sub,
        "service",
        help="missed deadlines with no, a live and a stalled Zenoh subscriber",
        description=(
            "Does a slow Zenoh subscriber cost the loop time? Runs rigctl run --sim (real"
            " time, its own process) for --seconds each: twice with no subscriber (the"
            " baseline and the machine's noise), with a live subscriber to rig/<id>/state"
            " and with a stalled one, and with --can-log once more logging the bus;"
            " prints each run's missed deadlines and lateness, and the samples the"
            " subscriber got. Uses loopback ports of its own."
        ),
        exits=BENCH_SERVICE_EXITS,
    )
    add_config(service)
    service.add_argument(
        "--seconds",
        type=SECONDS,
        default=10.0,
        metavar="S",
        help="of each run, 4 runs (default: %(default)s)",
    )
    service.add_argument(
        "--stall",
        type=SECONDS,
        default=1.0,
        metavar="S",
        help="the stalled subscriber's sleep per sample (default: %(default)s)",
    )
    service.add_argument(
        "--can-log", action="store_true", help="one more run, logging the bus to a .blf file"
    )
    service.set_defaults(handler=cmd_bench_service)


def _add_soak(bench_sub: argparse._SubParsersAction) -> None:
    soak = add_command(
        bench_sub,
        "soak",
        help="N consecutive rigctl run --sim runs: misses and faults per run",
        description=(
            "N consecutive runs of rigctl run --sim --duration S, each its own process as"
            " an operator runs it (its own loopback Zenoh port): per run, from its"
            " summary, the missed deadlines, the longest run of them, compute p50 and"
            " p99, the faults and the exit status; beside each, an empty loop with the"
            " controller's scheduler setup for S seconds just before it, and the host's"
            " steal time per CPU during both. Ends with 'runs without a fault: K of N'."
            " Takes N times (2 S and a run's start); with several --rigctl, N rounds"
            " of an empty loop and a run through each."
        ),
        exits=BENCH_SOAK_EXITS,
    )
    add_config(
        soak,
        "the rig's configuration (TOML): the empty loop's rate and scheduler setup and,"
        " when given, the runs' (else each rigctl's own shipped one)",
    )
    soak.add_argument(
        "--runs",
        type=COUNT,
        default=10,
        metavar="N",
        help="runs of each rigctl (rounds) (default: %(default)s)",
    )
    soak.add_argument(
        "--seconds",
        type=SECONDS,
        default=60.0,
        metavar="S",
        help="of each run, and of the empty loop before it (default: %(default)s)",
    )
    soak.add_argument(
        "--rigctl",
        type=Path,
        action="append",
        default=None,
        metavar="PATH",
        help=(
            "the rigctl script to run (default: this install's, the one running); given"
            " again, each round runs each in turn (before and after, side by side)"
        ),
    )
    soak.add_argument(
        "--flight-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="where the runs' flight records go (default: a temporary directory, removed)",
    )
    soak.set_defaults(handler=cmd_bench_soak)


def _add_startup(bench_sub: argparse._SubParsersAction) -> None:
    startup = add_command(
        bench_sub,
        "startup",
        help="how long rigctl run --sim and rigctl status take to answer",
        description=(
            "Start-up as a user meets it, each command its own process: per trial, the"
            " interpreter alone (python -c pass, the baseline in the same run), then"
            " rigctl run --sim on a loopback port of its own (its first line, the"
            " simulator listening, its first status line, SIGINT to exit) and rigctl"
            " status against it three times. --cold gives each run an empty"
            " compiled-code cache (a first run: the plant compiles); --rigctl times"
            " another install's rigctl (an older checkout's venv: before and after side"
            " by side). Prints p50 and max per figure."
        ),
        exits=BENCH_STARTUP_EXITS,
    )
    startup.add_argument(
        "--trials", type=COUNT, default=3, metavar="N", help="runs timed (default: %(default)s)"
    )
    startup.add_argument(
        "--cold",
        action="store_true",
        help="an empty compiled-code cache (RIG_CACHE_DIR) for each run: first runs",
    )
    startup.add_argument(
        "--rigctl",
        type=Path,
        default=None,
        metavar="PATH",
        help="the rigctl script to time (default: this install's, the one running)",
    )
    startup.set_defaults(handler=cmd_bench_startup)
