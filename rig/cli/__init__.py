"""`rigctl`: the one front door that assembles the rig's parts.

Each subcommand imports what it needs inside its handler, so that `rigctl
check-config` does not pay for matplotlib, and so that `rig` never imports the
controller or the simulator at module level (docs/design.md, layout and boundaries).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import textwrap
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig import shipped
from rig.cli.usage import (
    COUNT,
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    SECONDS,
    WIDTH,
    ExitStatus,
    Number,
    add_command,
)
from rig.config import DEFAULT_CONFIG_PATH, ConfigError, RigConfig, load_config

if TYPE_CHECKING:
    from rig.cli.run import StopFlag
    from rig.console import LineWriter


def _load_or_report(path: Path) -> RigConfig | None:
    try:
        return load_config(path)
    except ConfigError as exc:
        print(f"rigctl: invalid configuration {exc}", file=sys.stderr)
        return None


def _unusable_here(config: RigConfig, source: Path) -> bool:
    """Report what this machine cannot give the configuration (files, memory), as a
    configuration error; True when there is something (`rig.config.environment_issues`:
    checked by check-config and run, not by every load: a replay elsewhere needs none
    of the run's files)."""
    from rig.config import environment_issues

    issues = environment_issues(config)
    if issues:
        print(f"rigctl: invalid configuration {ConfigError(str(source), issues)}", file=sys.stderr)
    return bool(issues)


def with_config(
    handler: Callable[[argparse.Namespace, RigConfig], int],
) -> Callable[[argparse.Namespace], int]:
    """A subcommand that needs `--config`: loaded and validated first, or exit 1."""

    def run(args: argparse.Namespace) -> int:
        config = _load_or_report(args.config)
        return EXIT_FAILURE if config is None else handler(args, config)

    return run


def cmd_check_config(args: argparse.Namespace) -> int:
    config = _load_or_report(args.file)
    if config is None or _unusable_here(config, args.file):
        return EXIT_FAILURE
    from rig.config import environment_notes
    from rig.kinematics import actuator_lengths
    from rig.model import RigModel

    model = RigModel.from_config(config)
    d1, d2 = actuator_lengths(model, 0.0, 0.0)
    print(f"{args.file}: OK")
    print(
        f"  actuator lengths at alpha = beta = 0: d1 = {d1 * 1e3:.2f} mm, d2 = {d2 * 1e3:.2f} mm"
        f" (strokes {model.stroke_min_m * 1e3:.1f}..{model.stroke_max_m * 1e3:.1f} mm)"
    )
    for note in [*config.notes(), *environment_notes(config)]:
        print(f"  note: {note}")
    return EXIT_OK


@with_config
def cmd_paper(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.model import RigModel
    from rig.paper import simulate_cone, simulate_direct_dynamics, write_outputs
    from rig.paper_figures import write_figures

    if config.paper is None:
        print(
            f"rigctl: paper: {args.config} has no [paper] section (the two simulations'"
            " inputs: [paper.simulation1] and [paper.simulation2], as config/rig.toml has"
            " them)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    model = RigModel.from_config(config)
    sim1 = simulate_direct_dynamics(model, config.paper.simulation1)
    sim2 = simulate_cone(model, config.paper.simulation2)
    out: Path = args.out
    summary = write_outputs(out, model, sim1, sim2)
    figures = write_figures(out, model, sim1, sim2)
    s1, s2 = summary["simulation1"], summary["simulation2"]
    if s1["limit_actuator"] is None:
        end = "no stroke limit reached"
    else:
        end = f"actuator {s1['limit_actuator']} at its {s1['limit']} stroke {s1['limit_m']} m"
    print(
        f"simulation 1: {s1['rows']} rows, RK4 step {s1['step_s']} s;"
        f" ended at t = {s1['end_time_s']:.4f} s with {end};"
        f" alpha = {s1['alpha_end_deg']:.2f} deg, beta = {s1['beta_end_deg']:.2f} deg,"
        f" d1 = {s1['d1_end_m'] * 1e3:.2f} mm, d2 = {s1['d2_end_m'] * 1e3:.2f} mm;"
        f" max |mz| = {s1['max_abs_mz_n_m']:.3f} N*m"
    )
    zeros = ", ".join(f"{z:.4f}" for z in s2["mz_zero_phi_rad"])
    print(
        f"simulation 2: theta = {s2['theta_deg']:g} deg, max |mz| = {s2['max_abs_mz_n_m']:.3f} N*m"
        f" at phi = {s2['max_abs_mz_at_phi_deg']:.2f} deg; mz = 0 at phi = {zeros} rad"
    )
    print(f"ratio of the maxima (sim 2 / sim 1): {summary['max_abs_mz_ratio_sim2_over_sim1']:.2f}")
    written = ["sim1.csv", "sim2.csv", "summary.json", *(p.name for p in figures)]
    print(f"wrote {out}/: {', '.join(written)}")
    return EXIT_OK


@with_config
def cmd_bench_model(args: argparse.Namespace, config: RigConfig) -> int:
    from rich.console import Console
    from rich.table import Table

    from rig.bench import bench_model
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
    from plant_sim.bench import bench_plant

    b = bench_plant(config, args.seconds)
    print(
        f"plant in lockstep, open loop, {b.simulated_s:g} s simulated"
        f" ({b.frames} frames sent, 1 kHz SYNC and commands):"
    )
    print(
        f"  whole plant (physics, nodes, CAN encoding): {b.plant_wall_s * 1e3:8.1f} ms wall"
        f"  -> {b.plant_rtf:6.1f}x real time (target >= 50x);"
        f" per 1 ms step p50 {b.step_p50_us:.1f} us, p99 {b.step_p99_us:.1f} us"
    )
    print(
        f"  baseline, physics alone (same commands):    {b.physics_wall_s * 1e3:8.1f} ms wall"
        f"  -> {b.physics_rtf:6.1f}x real time"
    )
    print(
        f"  plant behind a python-can virtual bus:      {b.lockstep_wall_s * 1e3:8.1f} ms wall"
        f"  -> {b.lockstep_rtf:6.1f}x real time"
    )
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
    from rig.cli.bench_control import bench_lockstep_speed

    f = bench_lockstep_speed(config, args.seconds)
    print(
        f"lockstep, controller + plant over a python-can virtual bus, demo program,"
        f" {args.seconds:g} s simulated:"
    )
    print(
        f"  closed loop: {f['closed_loop_rtf']:.1f}x real time"
        f" ({f['closed_loop_cycle_us']:.0f} us per 1 ms cycle; target >= 10x)"
    )
    print(
        f"  baselines in the same run: plant alone {f['plant_alone_rtf']:.1f}x,"
        f" plant behind the virtual bus {f['plant_on_virtual_bus_rtf']:.1f}x"
    )
    return EXIT_OK


@with_config
def cmd_bench_timing(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.bench_control import bench_timing, print_timing

    print_timing(bench_timing(config, args.seconds), args.seconds)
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

    if _load_or_report(args.config) is None:
        return EXIT_FAILURE
    with tempfile.TemporaryDirectory(prefix="rig-bench-flight-") as flight:
        runs = bench_service(
            args.seconds, args.config, args.stall, Path(flight), can_log=args.can_log
        )
    print_runs(runs, args.seconds)
    return EXIT_FAILURE if any(r.error for r in runs) else EXIT_OK


def _parse_listen(spec: str) -> tuple[str, int]:
    host, sep, port = spec.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:29536), got {spec!r}")
    return host.strip("[]"), int(port)


@with_config
def cmd_sim(args: argparse.Namespace, config: RigConfig) -> int:
    import dataclasses
    import gc
    import os
    import signal

    from rig.cli.run import StartupInterrupted, StopFlag, exit_with_parent
    from rig.console import console_session

    stop = StopFlag()  # set from the signal handler: no lock (StopFlag says why)
    serving = False

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()
        if not serving:  # the start (compiling the physics) takes seconds: abandon it now
            raise StartupInterrupted(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # its output never blocks it either (its stdout is the run's pipe, its stderr the
    # run's): a stuck reader must not stall the plant the controller is sampling
    with console_session():
        try:
            if args.parent_fd is not None:  # started by `rigctl run --sim`: end with it
                exit_with_parent(args.parent_fd)
            from controller.os_realtime import setup_realtime
            from plant_sim.compiled import prepare as prepare_compiled_physics
            from plant_sim.endpoints import serve_realtime
            from plant_sim.scenario import NO_FAULTS, load_scenario
            from plant_sim.simulator import Simulator
            from plant_sim.socketcand import SocketcandServer

            scenario = NO_FAULTS
            if args.scenario is not None:
                try:
                    scenario = load_scenario(args.scenario, config.plant.mismatch)
                except ConfigError as exc:
                    print(f"rigctl: invalid scenario {exc}", file=sys.stderr)
                    return EXIT_FAILURE
            host, port = args.listen
            # before anyone connects: compiled (saying so: it takes long) or loaded
            prepare_compiled_physics(lambda line: print(line, flush=True))
            simulator = Simulator(config, scenario)
            simulator.advance_to(0.0)
            # numba leaves a large heap behind; a full collection of it takes tens of ms,
            # which the nodes cannot afford in real time. Frozen, it is never scanned again.
            gc.collect()
            gc.freeze()
            # the server's I/O thread and the plant's loop share the GIL: hand it over often
            sys.setswitchinterval(1e-4)
            # The simulator stands in for the hardware, whose nodes answer a SYNC within
            # their latency whatever the host does: one priority step under the
            # controller's, best effort (it sleeps between frames, never holds a core long)
            wanted = config.controller.realtime
            rt = setup_realtime(
                dataclasses.replace(wanted, priority=max(0, wanted.priority - 1), lock_memory=False)
            )
            try:
                server = SocketcandServer(host, port, threaded=False)
            except (OSError, ValueError) as exc:
                print(f"rigctl: cannot listen on {host}:{port}: {exc}", file=sys.stderr)
                return EXIT_USAGE
            with server:
                print(
                    f"plant simulator listening on {server.host}:{server.port}"
                    f" (socketcand, any channel name; scenario: {scenario.name};"
                    f" pid {os.getpid()}; {rt.summary})",
                    flush=True,
                )
                serving = True  # from here a signal sets `stop`: serving ends within a period
                if not stop.is_set():
                    serve_realtime(
                        simulator,
                        server.receive_pending,
                        server.send_many,
                        stop,
                        duration_s=args.duration,
                        wait_for_frames=server.poll,
                    )
                stats = server.stats()
        except StartupInterrupted:
            return EXIT_OK
        finally:
            serving = True  # the way out is short: a signal on it only sets `stop`
        last = ", ".join(
            f"valve {node.valve} {node.last_mode.name if node.last_mode else 'none'}"
            f" at t = {node.last_command_s:.3f} s"
            for node in simulator.valves.values()
        )
        print(
            f"plant simulator stopped at t = {simulator.t_s:.3f} s:"
            f" {stats.frames_in} frames in, {stats.frames_out} out,"
            f" {stats.frames_dropped} dropped; last commands: {last}",
            flush=True,
        )
    return EXIT_OK


def _zenoh_config(args: argparse.Namespace, config: RigConfig) -> Any:
    """The service's ZenohConfig: the [zenoh] and [commands] sections, then the command
    line's overrides, which are held to the same rules as the file (a listener beyond
    loopback needs authentication): raises ValueError naming what is wrong."""
    import dataclasses

    from rig.zenoh_session import ZenohConfig

    z = config.zenoh
    if args.zenoh_listen or args.zenoh_connect:
        z = dataclasses.replace(
            z,
            listen=tuple(args.zenoh_listen) if args.zenoh_listen else z.listen,
            connect=tuple(args.zenoh_connect) if args.zenoh_connect else z.connect,
        )
        issues = z.cross_check("zenoh.")
        if issues:
            found = "; ".join(str(issue) for issue in issues)
            raise ValueError(f"with the command line's endpoints, {found}")
    commands = config.commands
    return ZenohConfig(
        rig_id=args.rig_id or z.rig_id,
        listen=z.listen,
        connect=z.connect,
        state_decimation=z.state_decimation,
        status_period_s=z.status_period_s,
        user=z.user or None,
        password=z.password or None,
        dictionary_file=z.dictionary_file or None,
        operators=z.operators,
        tls_certificate=z.tls_certificate_file or None,
        tls_private_key=z.tls_private_key_file or None,
        tls_root_ca=z.tls_root_ca_file or None,
        # commands are taken on the loop's thread, a few a cycle (take_commands), where a
        # short payload is limited, parsed and refused in microseconds; a program over 4
        # KiB (~60 items) is handed unread to the checker's process. Measured on the
        # 2-core host: Python callback threads parsing and refusing a flood competed
        # with the loop for Python's lock and cost it 4-62 deadlines per 2000 malformed
        # targets (polled: 0-28), and parsing programs on a thread still cost hundreds
        command_callbacks=False,
        parse_motion_up_to_bytes=4096,
        max_program_items=commands.max_program_items,
        max_payload_bytes=commands.max_payload_bytes,
        rate_per_session_hz=commands.rate_per_session_hz,
        burst_per_session=commands.burst_per_session,
    )


def _install_shutdown(stop: Any, out: Any, children: list[Any]) -> Callable[[], None]:
    """SIGINT and SIGTERM for `rigctl run`; returns the call that marks the loop's start.

    | signal | before the loop starts | once it runs |
    | --- | --- | --- |
    | first | start-up abandoned (`StartupInterrupted`), exit 0 | `stop`: nulls, close, exit 0 |
    | second | exit at once (status 1), `children` (the simulator) killed | the same |

    An abandoned start-up closes everything opened so far (cmd_run's ExitStack).

    After a second signal the valve nodes go to fail-safe on their command timeout.
    Nothing here waits on output: the message is one non-blocking write (`out`, the
    run's LineWriter), without its lock, which the interrupted thread may hold.
    """
    import os
    import signal

    from rig.cli.run import StartupInterrupted
    from rig.console import Stream

    starting = True

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            for child in children:
                with contextlib.suppress(Exception):
                    child.kill()
            out.emergency(
                Stream.ERR,
                "rigctl: second signal, exiting at once (the valve nodes go to fail-safe on"
                " their command timeout)",
            )
            os._exit(EXIT_FAILURE)
        stop.set()
        if starting:
            raise StartupInterrupted(signal.Signals(signum).name)

    def loop_starting() -> None:
        nonlocal starting
        starting = False

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return loop_starting


@with_config
def cmd_run(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.run import demo_program, print_summary, run_lockstep

    if not args.lockstep and _unusable_here(config, args.config):
        return EXIT_FAILURE

    scenario = None
    if args.scenario is not None:
        if not args.sim:
            print("rigctl: --scenario goes with --sim (faults of the simulator)", file=sys.stderr)
            return EXIT_USAGE
        from plant_sim.scenario import load_scenario

        try:
            scenario = load_scenario(args.scenario, config.plant.mismatch)
        except ConfigError as exc:
            print(f"rigctl: invalid scenario {exc}", file=sys.stderr)
            return EXIT_FAILURE
    if args.lockstep and not args.sim:
        print("rigctl: --lockstep goes with --sim (the simulator in this process)", file=sys.stderr)
        return EXIT_USAGE
    program: list | None = None
    if args.program is not None:
        from rig.cli.client import load_program_file

        loaded = load_program_file(args.program)
        if isinstance(loaded, str):
            print(f"rigctl: {loaded}", file=sys.stderr)
            return EXIT_USAGE
        program = loaded
    if args.program is not None and not args.sim:
        print(
            "rigctl: --program starts motion by itself, so it goes with --sim only;"
            " on hardware: rigctl arm, then rigctl program FILE",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.sim and program is None and not args.no_demo:
        program = demo_program()
    if args.can_log is not None:
        from rig.canlog import CanLogError, check_log_path

        try:
            check_log_path(args.can_log)
        except CanLogError as exc:
            print(f"rigctl: {exc}", file=sys.stderr)
            return EXIT_USAGE
    if args.sim and args.lockstep:
        duration = 20.0 if args.duration is None else args.duration
        period = 1.0 / config.controller.rate_hz
        every = round(0.5 / period)
        # redrawn in place on a terminal; in a file or a pipe, a line each
        terminal = sys.stdout.isatty()

        def progress(record: Any) -> None:
            if record.seq % every == 0:
                line = f" t {record.t_s:6.2f} s  {record.mode.value:<8} {record.segment[:28]:<28}"
                if terminal:
                    print("\r" + line, end="", flush=True)
                else:
                    print(line.rstrip(), flush=True)

        from plant_sim.compiled import prepare as prepare_compiled_physics

        prepare_compiled_physics(lambda line: print(line, flush=True))  # says if it compiles
        try:
            result = run_lockstep(
                config, program or [], duration, scenario, keep_records=False,
                on_cycle=progress,
                log=lambda line: print(("\n" if terminal else "") + line, flush=True),
                can_log=args.can_log,
            )  # fmt: skip
        except ValueError as exc:
            print(f"\nrigctl: {exc}", file=sys.stderr)
            return EXIT_USAGE
        if terminal:
            print()
        print_summary(result)
        print(
            f"lockstep: {result.simulated_s:.2f} s simulated in {result.wall_s:.2f} s wall"
            f" ({result.simulated_s / result.wall_s:.1f}x real time)"
        )
        if args.can_log is not None:
            _print_can_log(args.can_log, result.can_log)
        return _run_exit(result)

    try:
        zenoh_config = _zenoh_config(args, config)
    except ValueError as exc:
        print(f"rigctl: invalid Zenoh settings: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from rig.cli import run
    from rig.console import console_session

    stop = run.StopFlag()  # set from the signal handler: no lock (StopFlag says why)
    # Every line of the run goes through one LineWriter (rig.console), none of them
    # waiting for a reader; everything opened is closed on every way out, in reverse
    # order, each step bounded (rig.cli.run's teardown bounds), so that a signal ends
    # the run within a second whatever its output is connected to.
    with console_session() as out:
        try:
            return _run_realtime(args, config, program, zenoh_config, stop, out)
        except Exception:
            # Said here, inside the session: past it, stderr is the real one again,
            # blocking, and a pipe nobody reads would hang the process in the
            # traceback's write for good. (What was opened is closed by now: the
            # ExitStack unwound on the way here, the simulator stopped with it.)
            import traceback

            patience = run.step_bound(run.SUMMARY_PATIENCE_S, stop.at_s, time.monotonic())
            with out.patience(patience):
                out.log("rigctl: the run failed on an unexpected error:\n" + traceback.format_exc())
            return EXIT_FAILURE


def _run_realtime(
    args: argparse.Namespace,
    config: RigConfig,
    program: list | None,
    zenoh_config: Any,
    stop: StopFlag,
    out: LineWriter,
) -> int:
    """cmd_run's real-time part (`--sim` or `--hw`), inside its console session (`out`,
    the LineWriter): start-up, the loop, the teardown, the summary; the exit status."""
    import re

    from rig.cli import run
    from rig.cli.run import print_summary

    children: list[Any] = []
    loop_starting = _install_shutdown(stop, out, children)

    def close(what: str, seconds: float, call: Callable[[], object]) -> None:
        # its own bound, cut to what is left of the stop's budget (run.step_bound)
        note = run.bounded(what, run.step_bound(seconds, stop.at_s, time.monotonic()), call)
        if note is not None:
            print(f"rigctl: {note}", file=sys.stderr)

    try:
        with contextlib.ExitStack() as stack:
            sim = None
            if args.sim:
                command = [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0"]
                command += ["--config", str(args.config)]
                if args.scenario is not None:
                    command += ["--scenario", str(args.scenario)]
                sim = run.SimulatorProcess(command)
                children.append(sim)
                stack.callback(_stop_simulator, sim, stop)  # registered before it exists
                try:
                    sim.spawn()
                    run.import_controller()  # meanwhile: the two start-ups overlap
                    port = sim.wait_ready(on_line=print)
                except run.SimulatorStartError as exc:
                    print(f"rigctl: the simulator did not start: {exc}", file=sys.stderr)
                    return EXIT_FAILURE
                print(sim.banner)
                channel = f"socketcand://127.0.0.1:{port}/can0"
            else:
                channel = args.hw
            try:
                bus = run.open_hardware_bus(channel, say=lambda line: print(f"rigctl: {line}"))
            except run.BusOpenError as exc:
                from rig.cli.can_info import open_hint

                hint = open_hint(channel, config.bus.bitrate_bit_s, exc)
                print(f"rigctl: cannot open CAN bus {channel!r}: {exc}; {hint}", file=sys.stderr)
                return EXIT_USAGE
            # (bus is read when the stack unwinds: the LoggedBus, with --can-log)
            stack.callback(lambda: close("closing the CAN bus", run.BUS_CLOSE_S, bus.shutdown))
            import zenoh

            from controller.recorder import FlightRecorder
            from controller.zenoh_service import ZenohService
            from rig.config import config_hash

            # zenoh logs only errors unless RUST_LOG says otherwise
            zenoh.init_log_from_env_or("error")
            service = ZenohService(zenoh_config)
            stack.callback(close, "closing Zenoh", run.ZENOH_CLOSE_S, service.close)
            try:
                service.open()
            except Exception as exc:
                where = ", ".join(zenoh_config.listen) or "(no listen endpoint)"
                print(
                    f"rigctl: cannot start Zenoh on {where}: {exc} (another controller on"
                    " the same port? choose one with --zenoh-listen tcp/127.0.0.1:PORT)",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            listen, connect = zenoh_config.listen, zenoh_config.connect
            print(
                f"zenoh: rig/{zenoh_config.rig_id}/** on {', '.join(listen) or '-'}"
                + (f", connected to {', '.join(connect)}" if connect else "")
                + ("; commands need an operator login" if zenoh_config.operators else "")
            )
            if args.sim:
                print(
                    "simulation: arms by itself once the interlocks pass"
                    + (", then runs the demo program" if program and args.program is None else "")
                    + (f", then runs {args.program}" if args.program is not None else "")
                )
            else:
                print("hardware: spools at null until an operator arms (rigctl arm)")
            recorder = FlightRecorder(
                config.recorder.capacity_cycles,
                directory=args.flight_dir or config.recorder.directory,
                config_hash=config_hash(config),
            )
            stack.callback(_close_recorder, recorder, stop)
            can_log = None
            if args.can_log is not None:
                from rig.canlog import CanLogError, CanLogWriter, LoggedBus

                header = run.journal_header(
                    config, "sim" if args.sim else "hw", channel=channel,
                    rig_id=zenoh_config.rig_id, config_source=str(args.config),
                    scenario=str(args.scenario or "") or None,
                )  # fmt: skip
                # one channel name in the log: the SocketCAN interface's, else can0
                log_channel = channel if re.fullmatch(r"[A-Za-z]+\d{1,3}", channel) else "can0"
                try:
                    can_log = CanLogWriter(args.can_log, header, channel=log_channel)
                except CanLogError as exc:
                    print(f"rigctl: {exc}", file=sys.stderr)
                    return EXIT_USAGE
                stack.callback(
                    lambda: close(
                        "closing the CAN log",
                        run.CAN_LOG_CLOSE_S if stop.is_set() else run.EVIDENCE_AFTER_END_S,
                        can_log.close,
                    )
                )
                bus = LoggedBus(bus, can_log)
            if sim is not None:
                # first on the way out (after the loop's nulls): it stops meanwhile
                stack.callback(sim.terminate)
            result, timing, report = run.run_realtime(
                config,
                bus,
                (program if program is not None else []) if args.sim else None,
                args.duration,
                stop,
                status=out.status,
                zenoh=service,
                recorder=recorder,
                log=out.log,
                on_start=loop_starting,
                can_log=can_log,
            )
    except run.StartupInterrupted as exc:
        print(f"rigctl: {exc} during start-up: stopped before the loop ran", file=sys.stderr)
        return EXIT_OK
    # nothing waits on the process any more: a slow reader gets the summary, a
    # stuck one costs it (dropped, counted) but not the exit; after a signal, within
    # what is left of the stop's budget
    with out.patience(run.step_bound(run.SUMMARY_PATIENCE_S, stop.at_s, time.monotonic())):
        print(f"real time: {report.summary}")
        print_summary(result, timing.line())
        # what the recorder's thread finished, written or not (the recorder is
        # closed by now: a record still being written then is said above)
        for outcome in recorder.outcomes():
            if outcome.error is None:
                print(f"flight record: {outcome.path}")
            else:
                print(f"flight record {outcome.path} NOT written: {outcome.error}")
        for job in recorder.jobs:
            if not job.done:
                print(
                    f"flight record {job.path} NOT written: still being written when the"
                    " run ended (its .part file holds what was written)"
                )
        if can_log is not None:
            _print_can_log(can_log.path, can_log)
        return _run_exit(result)


def _stop_simulator(sim: Any, stop: Any) -> None:
    """Stops `rigctl run --sim`'s simulator (bounded: after a signal, by what is left of
    the stop's budget, then SIGKILL) and prints its last line."""
    from rig.cli.run import SIMULATOR_STOP_S, step_bound

    final = sim.stop(step_bound(SIMULATOR_STOP_S, stop.at_s, time.monotonic()))
    if final:
        print(final)


def _close_recorder(recorder: Any, stop: Any) -> None:
    """Lets the flight recorder finish a record still being written, within a bound
    (after a signal, also within what is left of the stop's budget)."""
    from rig.cli.run import EVIDENCE_AFTER_END_S, FLIGHT_RECORD_AFTER_SIGNAL_S, step_bound

    bound = FLIGHT_RECORD_AFTER_SIGNAL_S if stop.is_set() else EVIDENCE_AFTER_END_S
    bound = step_bound(bound, stop.at_s, time.monotonic())
    if not recorder.close(timeout=bound):
        print(
            f"rigctl: a flight record was still being written after {bound:g} s: its .part"
            " file holds what was written",
            file=sys.stderr,
        )


def _print_can_log(path: Any, writer: Any = None) -> None:
    from rig.canlog import journal_path

    counts = f" ({writer.frames} frames)" if writer is not None else ""
    print(f"CAN log: {path}{counts}, journal {journal_path(path)}; replay: rigctl replay {path}")
    if writer is None:
        return
    if writer.restamped:
        print(f"CAN log: {writer.restamped} frames stamped NaN or inf, logged at the clock's time")
    if writer.retimed:
        print(
            f"CAN log: {writer.retimed} frames too late for the time order (or stamped ahead"
            " of the clock), logged at the time of the frame before them; the journal has"
            " their own"
        )
    if writer.error_count:
        print(
            f"CAN log: {writer.error_count} write failures, {writer.lost} frames and"
            f" {writer.journal_lost} journal lines lost; first: {writer.errors[0]}"
            " (a replay of this log stops before the first loss)"
        )


# --- the command line ----------------------------------------------------------------

CONFIG_HELP = "the rig's configuration (TOML)"

CHECK_CONFIG_EXITS = ExitStatus(
    (
        (EXIT_OK, "the configuration is valid and this machine gives it what it needs"),
        (
            EXIT_FAILURE,
            "it is not: every error printed with its key, its value and what was expected",
        ),
        (EXIT_USAGE, "bad usage"),
    )
)
PAPER_EXITS = ExitStatus(
    (
        (EXIT_OK, "the tables, the summary and the figures were written into --out"),
        (EXIT_FAILURE, "the configuration is invalid"),
        (EXIT_USAGE, "bad usage"),
    )
)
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
BENCH_GROUP_EXITS = ExitStatus(
    (
        BENCH_EXITS.codes[0],
        (
            EXIT_FAILURE,
            "the configuration (tracking: or the scenario) is invalid; service: or a run failed",
        ),
        (EXIT_USAGE, "bad usage: no benchmark named, a bad option or value"),
    )
)
RUN_EXITS = ExitStatus(
    (
        (
            EXIT_OK,
            "the run ended cleanly: its --duration reached, or Ctrl-C or SIGTERM (at any"
            " moment, the start-up included)",
        ),
        (
            EXIT_FAILURE,
            "the run ended with a latched fault or e-stop (the summary's last line says"
            " so); or it could not run: an invalid configuration or scenario, what this"
            " machine lacks for it (see rigctl check-config), a simulator that did not"
            " start, an unexpected error (said); or a second Ctrl-C or SIGTERM (exit at"
            " once)",
        ),
        (
            EXIT_USAGE,
            "bad usage, nothing run: a bad option or value, options that do not go"
            " together (--lockstep, --scenario and --program go with --sim), a"
            " --program file that cannot be used, a CAN bus that cannot be opened, Zenoh"
            " endpoints that cannot be used or are taken, a --can-log FILE that cannot be"
            " written",
        ),
    )
)
SIM_EXITS = ExitStatus(
    (
        (EXIT_OK, "stopped: its --duration reached, or SIGTERM or Ctrl-C (also in its start)"),
        (EXIT_FAILURE, "the configuration or the scenario is invalid"),
        (EXIT_USAGE, "bad usage: a bad option or value, or HOST:PORT cannot be listened on"),
    )
)
RIGCTL_EXITS = ExitStatus(
    (
        (
            EXIT_OK,
            "--help or --version; for a command, what its --help says; also when the reader"
            " of its output went away (a closed pipe: quietly, as a filter)",
        ),
        (
            EXIT_FAILURE,
            "a command failed, as its --help says (an unexpected error, with a traceback,"
            " is 1 too)",
        ),
        (EXIT_USAGE, "bad usage, for every command: a bad option or value, nothing done"),
        (
            EXIT_INTERRUPTED,
            "Ctrl-C before the command started, nothing done (run and sim: 0, as a Ctrl-C"
            " ends them)",
        ),
    )
)
COMMAND_GROUPS = (
    ("run the rig", ("run", "sim")),
    ("command a running controller", ("arm", "disarm", "estop", "reset", "target", "program")),
    ("watch it", ("status", "monitor", "record")),
    ("offline", ("plot", "replay", "check-config", "can-info", "paper", "bench")),
)
"""The commands as `rigctl --help` introduces them (each named once: a test holds this
to the parser's commands)."""


def _description() -> str:
    from rig.cli.client import DEFAULT_CONNECT

    groups = "; ".join(f"{what}: {', '.join(names)}" for what, names in COMMAND_GROUPS)
    return textwrap.fill(
        "Controller, simulator and tools of the TVC test rig. `rigctl run --sim` runs the"
        " controller against the plant simulator, serving telemetry and commands on"
        f" Zenoh (by default {DEFAULT_CONNECT}), where the client commands find it."
        f" Commands by task: {groups}. `rigctl COMMAND --help` says what each does, what"
        " it needs, its options and its exit statuses.",
        WIDTH,
        break_on_hyphens=False,
    )


def _add_config(parser: argparse.ArgumentParser, what: str = CONFIG_HELP) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help=f"{what} (default: %(default)s)",
    )


def build_parser(clients_only: bool = False) -> argparse.ArgumentParser:
    """rigctl's parser; `clients_only`: with only the client commands
    (`rig.cli.client.COMMANDS`), parsed the same way: `main` builds that one for them,
    so that a client's start-up neither imports nor builds every other command (the
    whole parser costs ~0.15 s, a third of what a client command may take)."""
    parser = argparse.ArgumentParser(
        prog="rigctl",
        description=_description(),
        epilog=RIGCTL_EXITS.epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    if clients_only:
        from rig.cli import client

        client.register(sub)
        return parser
    _add_offline(sub)
    _add_bench(sub)
    _add_run(sub)
    _add_sim(sub)

    from rig.cli import can_info, client, monitor, plot, record, replay

    can_info.register(sub)
    client.register(sub)
    monitor.register(sub)
    record.register(sub)
    plot.register(sub)
    replay.register(sub)
    return parser


def _add_offline(sub: argparse._SubParsersAction) -> None:
    check = add_command(
        sub,
        "check-config",
        help="validate a rig configuration file",
        description=(
            "Validate a rig configuration file (TOML): every key, its type and range,"
            " and the checks across keys; and what it needs of this machine (the Zenoh"
            " credentials and TLS files it names, the memory the flight recorder"
            " preallocates). Prints the actuator lengths at the centre and notes on legal"
            " but surprising values, or every error with its key, value and what was"
            " expected. Needs nothing else: no controller, no bus."
        ),
        exits=CHECK_CONFIG_EXITS,
    )
    check.add_argument(
        "file",
        nargs="?",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help="the configuration to check (default: %(default)s)",
    )
    check.set_defaults(handler=cmd_check_config)

    paper = add_command(
        sub,
        "paper",
        help="reproduce the seed paper's two simulations",
        description=(
            "Reproduce the seed paper's two simulations with the configured model: the"
            " direct dynamics under constant actuator forces, up to the first stroke limit"
            " (sim1.csv), and the moments along a cone swept at a constant rate"
            " (sim2.csv); with summary.json and the figures, all written into --out, and"
            " what they show printed. Runs offline, in seconds."
        ),
        exits=PAPER_EXITS,
    )
    paper.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="the folder to write into"
    )
    _add_config(paper, f"{CONFIG_HELP}: the model and the [paper] inputs")
    paper.set_defaults(handler=cmd_paper)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    bench = add_command(
        sub,
        "bench",
        help="benchmarks that print timing figures",
        description=(
            "Benchmarks that print figures measured on this machine, each beside a"
            " baseline measured in the same run (never asserted: machines are shared)."
            " model, plant, tracking, robustness and lockstep run in this process"
            " (lockstep: simulated time); timing and service run the loop in real time"
            " against the simulator in its own process, for as long as they say."
        ),
        exits=BENCH_GROUP_EXITS,
    )
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")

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
    _add_config(model)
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

    plant = add_command(
        bench_sub,
        "plant",
        help="real-time factor of the plant simulator",
        description=(
            "The plant simulator's real-time factor in lockstep, open loop (1 kHz SYNC"
            " and controller commands): the whole plant (physics, nodes, CAN encoding),"
            " the physics alone, and the plant behind a python-can virtual bus. Runs in"
            " this process; the physics is compiled first, outside the timed runs."
        ),
        exits=BENCH_EXITS,
    )
    _add_config(plant)
    plant.add_argument(
        "--seconds",
        type=SECONDS,
        default=5.0,
        metavar="S",
        help="simulated seconds (default: %(default)s)",
    )
    plant.set_defaults(handler=cmd_bench_plant)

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
    _add_config(tracking)
    tracking.add_argument(
        "--scenario",
        type=Path,
        default=shipped.SCENARIOS / "mismatch.toml",
        metavar="FILE",
        help="the plant's mismatch (default: %(default)s: +10%% load mass, +20%% friction,"
        " -10%% bulk modulus)",
    )
    tracking.set_defaults(handler=cmd_bench_tracking)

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
    _add_config(robust)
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

    lockstep = add_command(
        bench_sub,
        "lockstep",
        help="real-time factor of the closed loop",
        description=(
            "The real-time factor of the controller and the plant together in lockstep"
            " over a python-can virtual bus, running the demo program, beside the plant"
            " alone and the plant behind the same bus, measured in the same run. Runs in"
            " this process."
        ),
        exits=BENCH_EXITS,
    )
    _add_config(lockstep)
    lockstep.add_argument(
        "--seconds",
        type=SECONDS,
        default=5.0,
        metavar="S",
        help="simulated seconds (default: %(default)s)",
    )
    lockstep.set_defaults(handler=cmd_bench_lockstep)

    timing = add_command(
        bench_sub,
        "timing",
        help="loop timing against the real-time simulator",
        description=(
            "Loop timing in real time: an empty loop with the controller's scheduler"
            " setup, then the full loop against the plant simulator (rigctl sim, started"
            " here on loopback), each for --seconds: lateness and compute percentiles and"
            " missed deadlines. Takes twice --seconds and the simulator's start."
        ),
        exits=BENCH_EXITS,
    )
    _add_config(timing)
    timing.add_argument(
        "--seconds",
        type=SECONDS,
        default=30.0,
        metavar="S",
        help="wall-clock seconds of each loop (default: %(default)s)",
    )
    timing.set_defaults(handler=cmd_bench_timing)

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
    _add_config(service)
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
        help="the rigctl script to time (default: the one on PATH)",
    )
    startup.set_defaults(handler=cmd_bench_startup)


def _add_run(sub: argparse._SubParsersAction) -> None:
    run = add_command(
        sub,
        "run",
        help="run the controller (on hardware or the simulator)",
        description=(
            "Run the controller: its 1 kHz loop on a CAN bus, its telemetry and its"
            " command queryables on Zenoh (rig/<id>/...; --zenoh-listen), a flight record"
            " written on every fault (--flight-dir). --sim: against the plant simulator,"
            " started here as its own process (rigctl sim on a loopback port); it arms by"
            " itself and runs the demo program (or --program, or holds with --no-demo)."
            " --hw CHANNEL: on a real bus, spools at null until an operator arms (rigctl"
            " arm). --sim --lockstep: the simulator in this process on simulated time,"
            " deterministic, without Zenoh. A status line every 0.5 s, a summary at the"
            " end; runs until --duration, Ctrl-C or SIGTERM."
        ),
        exits=RUN_EXITS,
    )
    target = run.add_mutually_exclusive_group(required=True)
    target.add_argument(
        "--hw",
        metavar="CHANNEL",
        help="a real bus: can0 (SocketCAN), socketcand://HOST:PORT/CHANNEL, INTERFACE:CHANNEL",
    )
    target.add_argument(
        "--sim", action="store_true", help="against the plant simulator (its own process)"
    )
    run.add_argument(
        "--lockstep",
        action="store_true",
        help="with --sim: simulator in this process, on simulated time (deterministic)",
    )
    run.add_argument(
        "--duration",
        type=SECONDS,
        default=None,
        metavar="S",
        help="stop after S seconds (default: until Ctrl-C or SIGTERM; --lockstep: 20)",
    )
    _add_config(run, f"{CONFIG_HELP}: model, controller, safety limits, [zenoh], [recorder]")
    run.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --sim: the simulator's fault scenario (TOML; default: none)",
    )
    run.add_argument(
        "--program",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --sim: run this program (JSON or TOML, as `rigctl program`) instead of the demo",
    )
    run.add_argument(
        "--no-demo",
        action="store_true",
        help="with --sim: arm and hold, waiting for commands, instead of running the demo",
    )
    run.add_argument(
        "--rig-id", default=None, metavar="ID", help="Zenoh keys rig/<ID>/... (default: [zenoh])"
    )
    run.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="listen here instead of [zenoh] listen (repeatable), e.g. tcp/127.0.0.1:7448",
    )
    run.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="connect to this peer or router instead of [zenoh] connect (repeatable)",
    )
    run.add_argument(
        "--flight-dir",
        default=None,
        metavar="DIR",
        help="where flight records go (default: [recorder] directory)",
    )
    run.add_argument(
        "--can-log",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the bus traffic to FILE (.blf, .asc or .log, by python-can) and a replay"
        " journal beside it (FILE.journal.jsonl), for rigctl replay",
    )
    run.set_defaults(handler=cmd_run)


def _add_sim(sub: argparse._SubParsersAction) -> None:
    sim = add_command(
        sub,
        "sim",
        help="the plant simulator alone, serving the socketcand protocol in real time",
        description=(
            "The plant simulator alone, in real time: the rig's two actuators, their"
            " transducers, valve and HPU nodes on a CAN bus served by the socketcand"
            " protocol on --listen (any channel name), for a controller to connect to"
            " (rigctl run --hw socketcand://HOST:PORT/can0). Prints a line when it"
            " listens (with the port, when 0 picked one) and one when it stops; runs"
            " until --duration, SIGTERM or Ctrl-C. rigctl run --sim starts it by itself."
        ),
        exits=SIM_EXITS,
    )
    sim.add_argument(
        "--listen",
        type=_parse_listen,
        required=True,
        metavar="HOST:PORT",
        help="loopback address to serve on (port 0 picks a free port)",
    )
    _add_config(sim, f"{CONFIG_HELP}: the plant and its nodes")
    sim.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="FILE",
        help="fault scenario (TOML; default: none)",
    )
    sim.add_argument(
        "--duration",
        type=SECONDS,
        default=None,
        metavar="S",
        help="stop after S seconds (default: until SIGTERM or Ctrl-C)",
    )
    # rigctl run --sim's lifeline (rig.cli.run.SimulatorProcess): the read end of a pipe
    # whose EOF means the run is gone
    sim.add_argument("--parent-fd", type=int, default=None, help=argparse.SUPPRESS)
    sim.set_defaults(handler=cmd_sim)


class _VersionAction(argparse.Action):
    """`--version`, looked up only when asked for: importlib.metadata costs ~25-200 ms,
    which every client command would pay at start-up (argparse's own "version" action
    takes the text when the parser is built)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("help", "print rigctl's version and exit")
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(f"rigctl {_version()}")
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rig")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _run_exit(result: Any) -> int:
    """`rigctl run`'s status: 1 when the run ended with a latched fault (said in the
    summary's last line), else 0 (a clean end, a duration reached, Ctrl-C)."""
    if result.final_mode in ("fault", "estop"):
        count = len(result.faults)
        print(
            f"run ended in {result.final_mode} (exit 1): {count} fault"
            f"{'' if count == 1 else 's'} latched, listed above"
        )
        return EXIT_FAILURE
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    from rig.cli.client import COMMANDS as CLIENT_COMMANDS

    argv = list(sys.argv[1:] if argv is None else argv)
    clients_only = bool(argv) and argv[0] in CLIENT_COMMANDS
    args = build_parser(clients_only).parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
