"""`rigctl run`: the controller on hardware, against the simulator, or in lockstep;
its start-up, its signals (Ctrl-C at any moment) and its teardown, each step bounded."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.cli.common import CONFIG_HELP, add_config, unusable_here, with_config
from rig.cli.usage import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_USAGE,
    SECONDS,
    ExitStatus,
    add_command,
)
from rig.config import ConfigError, RigConfig

if TYPE_CHECKING:
    from rig.cli.run import StopFlag
    from rig.console import LineWriter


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


@dataclass(frozen=True)
class RunSpec:
    """What one `rigctl run` runs, checked: built from its command line by `run_spec`,
    then run in lockstep (`_run_in_lockstep`) or in real time (`_run_realtime`, which
    assembles the simulator process, the bus, Zenoh, the flight recorder and the CAN
    log from it and tears them down in one ExitStack)."""

    config: RigConfig
    config_source: Path  # what --config named (the simulator process reads it too)
    sim: bool  # the built-in simulator (True) or hardware at `channel`
    channel: str | None  # --hw: a SocketCAN interface, socketcand:// URL or python-can spec
    lockstep: bool  # simulated time, one process (with sim only)
    scenario_path: Path | None  # the simulator's faults (--scenario), with sim only
    scenario: Any  # its plant_sim.scenario.Scenario, loaded (None: no faults)
    program: tuple[Any, ...] | None  # what the simulation runs by itself (None: nothing)
    program_path: Path | None  # where that program came from (--program), None: the demo
    duration_s: float | None  # None: until Ctrl-C (lockstep: 20 s)
    zenoh: Any  # the service's rig.zenoh_session.ZenohConfig (None in lockstep)
    flight_dir: str  # where flight records go
    can_log: Path | None  # --can-log FILE


def run_spec(args: argparse.Namespace, config: RigConfig) -> RunSpec | int:
    """The run `args` asks for, or the exit status after saying in one line why not."""
    from rig.cli.run import demo_program

    if not args.lockstep and unusable_here(config, args.config):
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
    zenoh_config = None
    if not args.lockstep:
        try:
            zenoh_config = _zenoh_config(args, config)
        except ValueError as exc:
            print(f"rigctl: invalid Zenoh settings: {exc}", file=sys.stderr)
            return EXIT_USAGE
    return RunSpec(
        config=config,
        config_source=args.config,
        sim=args.sim,
        channel=None if args.sim else args.hw,
        lockstep=args.lockstep,
        scenario_path=args.scenario,
        scenario=scenario,
        program=tuple(program) if program is not None else None,
        program_path=args.program,
        duration_s=args.duration,
        zenoh=zenoh_config,
        flight_dir=args.flight_dir or config.recorder.directory,
        can_log=args.can_log,
    )


@with_config
def cmd_run(args: argparse.Namespace, config: RigConfig) -> int:
    spec = run_spec(args, config)
    if isinstance(spec, int):
        return spec
    if spec.lockstep:
        return _run_in_lockstep(spec)
    from rig.cli import run
    from rig.console import console_session

    stop = run.StopFlag()  # set from the signal handler: no lock (StopFlag says why)
    # Every line of the run goes through one LineWriter (rig.console), none of them
    # waiting for a reader; everything opened is closed on every way out, in reverse
    # order, each step bounded (rig.cli.run's teardown bounds), so that a signal ends
    # the run within a second whatever its output is connected to.
    with console_session() as out:
        try:
            return _run_realtime(spec, stop, out)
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


def _run_in_lockstep(spec: RunSpec) -> int:
    """The run in simulated time, in this process: its progress, its summary; the exit
    status."""
    from rig.cli.lockstep import run_lockstep
    from rig.cli.run import print_summary

    config = spec.config
    duration = 20.0 if spec.duration_s is None else spec.duration_s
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
            config, list(spec.program or ()), duration, spec.scenario, keep_records=False,
            on_cycle=progress,
            log=lambda line: print(("\n" if terminal else "") + line, flush=True),
            can_log=spec.can_log,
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
    if spec.can_log is not None:
        _print_can_log(spec.can_log, result.can_log)
    return _run_exit(result)


def _run_realtime(spec: RunSpec, stop: StopFlag, out: LineWriter) -> int:
    """The run in real time (`--sim` or `--hw`), inside its console session (`out`,
    the LineWriter): start-up, the loop, the teardown, the summary; the exit status."""
    import re

    from rig.cli import bus_open, run, sim_process
    from rig.cli.run import print_summary

    config, zenoh_config, program = spec.config, spec.zenoh, spec.program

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
            if spec.sim:
                command = [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0"]
                command += ["--config", str(spec.config_source)]
                if spec.scenario_path is not None:
                    command += ["--scenario", str(spec.scenario_path)]
                sim = sim_process.SimulatorProcess(command)
                children.append(sim)
                stack.callback(_stop_simulator, sim, stop)  # registered before it exists
                try:
                    sim.spawn()
                    run.import_controller()  # meanwhile: the two start-ups overlap
                    port = sim.wait_ready(on_line=print)
                except sim_process.SimulatorStartError as exc:
                    print(f"rigctl: the simulator did not start: {exc}", file=sys.stderr)
                    return EXIT_FAILURE
                print(sim.banner)
                channel = f"socketcand://127.0.0.1:{port}/can0"
            else:
                channel = spec.channel
            try:
                bus = bus_open.open_hardware_bus(channel, say=lambda line: print(f"rigctl: {line}"))
            except bus_open.BusOpenError as exc:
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
            if spec.sim:
                print(
                    "simulation: arms by itself once the interlocks pass"
                    + (
                        ", then runs the demo program"
                        if program and spec.program_path is None
                        else ""
                    )
                    + (f", then runs {spec.program_path}" if spec.program_path is not None else "")
                )
            else:
                print("hardware: spools at null until an operator arms (rigctl arm)")
            recorder = FlightRecorder(
                config.recorder.capacity_cycles,
                directory=spec.flight_dir,
                config_hash=config_hash(config),
            )
            stack.callback(_close_recorder, recorder, stop)
            can_log = None
            if spec.can_log is not None:
                from rig.canlog import CanLogError, CanLogWriter, LoggedBus

                header = run.journal_header(
                    config, "sim" if spec.sim else "hw", channel=channel,
                    rig_id=zenoh_config.rig_id, config_source=str(spec.config_source),
                    scenario=str(spec.scenario_path or "") or None,
                )  # fmt: skip
                # one channel name in the log: the SocketCAN interface's, else can0
                log_channel = channel if re.fullmatch(r"[A-Za-z]+\d{1,3}", channel) else "can0"
                try:
                    can_log = CanLogWriter(spec.can_log, header, channel=log_channel)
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
                list(program or ()) if spec.sim else None,
                spec.duration_s,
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


def register(sub: argparse._SubParsersAction) -> None:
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
    add_config(run, f"{CONFIG_HELP}: model, controller, safety limits, [zenoh], [recorder]")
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
