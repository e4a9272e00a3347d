"""`rigctl run`: the controller on hardware, against the simulator, or in lockstep. This
module is the command: its options, its exit status, and the typed run specification
(`RunSpec`) its command line asks for, checked (`run_spec`); rig.cli.run_assembly opens
the run's parts, runs it and tears it down."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.common import CONFIG_HELP, add_config, collector_paused, unusable_here, with_config
from rig.cli.run_assembly import RunSpec, run_in_lockstep, run_in_real_time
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
    # imported for the checker only: the command line's start-up (rigctl --help, the
    # client commands) must not import the simulator, the controller or Zenoh
    from controller.trajectory import ProgramItem
    from controller.zenoh_config import ServiceConfig
    from plant_sim.scenario import Scenario

__all__ = ["RUN_EXITS", "RunSpec", "cmd_run", "register", "run_spec"]


class _Unusable(Exception):
    """An option that cannot be used: the line said, the exit status."""

    def __init__(self, status: int, line: str) -> None:
        super().__init__(line)
        self.status = status
        self.line = line


def run_spec(args: argparse.Namespace, config: RigConfig) -> RunSpec | int:
    """The run `args` asks for, or the exit status after saying in one line why not."""
    if not args.lockstep and unusable_here(config, args.config):
        return EXIT_FAILURE
    try:
        scenario = _scenario(args, config)
        if args.lockstep and not args.sim:
            raise _Unusable(
                EXIT_USAGE, "rigctl: --lockstep goes with --sim (the simulator in this process)"
            )
        program = _program(args)
        _check_can_log(args)
        zenoh_config = None if args.lockstep else _zenoh(args, config)
    except _Unusable as exc:
        print(exc.line, file=sys.stderr)
        return exc.status
    return RunSpec(
        config=config,
        config_source=args.config,
        sim=args.sim,
        channel=None if args.sim else args.hw,
        lockstep=args.lockstep,
        scenario_path=args.scenario,
        scenario=scenario,
        program=program,
        program_path=args.program,
        duration_s=args.duration,
        zenoh=zenoh_config,
        flight_dir=args.flight_dir or config.recorder.directory,
        can_log=args.can_log,
    )


def _scenario(args: argparse.Namespace, config: RigConfig) -> Scenario | None:
    """--scenario's faults, loaded (with --sim only)."""
    if args.scenario is None:
        return None
    if not args.sim:
        raise _Unusable(EXIT_USAGE, "rigctl: --scenario goes with --sim (faults of the simulator)")
    from plant_sim.scenario import load_scenario

    try:
        return load_scenario(args.scenario, config.plant.mismatch)
    except ConfigError as exc:
        raise _Unusable(EXIT_FAILURE, f"rigctl: invalid scenario {exc}") from None


def _program(args: argparse.Namespace) -> tuple[ProgramItem, ...] | None:
    """What the simulation runs by itself: --program's, else the demo (with --sim only;
    none with --no-demo)."""
    from rig.cli.run import demo_program

    program = None
    if args.program is not None:
        from rig.cli.client import load_program_file

        loaded = load_program_file(args.program)
        if isinstance(loaded, str):
            raise _Unusable(EXIT_USAGE, f"rigctl: {loaded}")
        program = loaded
    if args.program is not None and not args.sim:
        raise _Unusable(
            EXIT_USAGE,
            "rigctl: --program starts motion by itself, so it goes with --sim only;"
            " on hardware: rigctl arm, then rigctl program FILE",
        )
    if args.sim and program is None and not args.no_demo:
        program = demo_program()
    return tuple(program) if program is not None else None


def _check_can_log(args: argparse.Namespace) -> None:
    if args.can_log is None:
        return
    from rig.canlog import CanLogError, check_log_path

    try:
        check_log_path(args.can_log)
    except CanLogError as exc:
        raise _Unusable(EXIT_USAGE, f"rigctl: {exc}") from None


def _zenoh(args: argparse.Namespace, config: RigConfig) -> ServiceConfig:
    try:
        return _zenoh_config(args, config)
    except ValueError as exc:
        raise _Unusable(EXIT_USAGE, f"rigctl: invalid Zenoh settings: {exc}") from None


def _zenoh_config(args: argparse.Namespace, config: RigConfig) -> ServiceConfig:
    """The service's ServiceConfig: the [zenoh] and [commands] sections, then the command
    line's overrides, which are held to the same rules as the file (a listener beyond
    loopback needs authentication): raises ValueError naming what is wrong."""
    import dataclasses

    from controller.zenoh_config import ServiceConfig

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
    return ServiceConfig.from_rig(
        config, rig_id=args.rig_id or z.rig_id, listen=z.listen, connect=z.connect,
        **RUN_COMMAND_INTAKE,
    )  # fmt: skip


RUN_COMMAND_INTAKE = {"command_callbacks": False, "parse_motion_up_to_bytes": 4096}
"""How a real-time run takes commands (ServiceConfig's options; `rigctl bench timing`
runs its loop the same way): on the loop's thread, a few a cycle (take_commands), where
a short payload is limited, parsed and refused in microseconds; a program over 4 KiB
(~60 items) is handed unread to the checker's process. Measured on the 2-core host:
Python callback threads parsing and refusing a flood competed with the loop for
Python's lock and cost it 4-62 deadlines per 2000 malformed targets (polled: 0-28),
and parsing programs on a thread still cost hundreds."""


@with_config
def cmd_run(args: argparse.Namespace, config: RigConfig) -> int:
    # a real-time run: no collector in its start-up, up to the heap's freeze before the
    # loop (rig.cli.run.run_realtime; collector_paused); a lockstep run keeps it
    with collector_paused(not args.lockstep):
        return _run(args, config)


def _run(args: argparse.Namespace, config: RigConfig) -> int:
    spec = run_spec(args, config)
    if isinstance(spec, int):
        return spec
    if spec.lockstep:
        return run_in_lockstep(spec)
    from rig.cli import run
    from rig.console import console_session

    stop = run.StopFlag()  # set from the signal handler: no lock (StopFlag says why)
    # Every line of the run goes through one LineWriter (rig.console), none of them
    # waiting for a reader; everything opened is closed on every way out, in reverse
    # order, each step bounded (rig.cli.run's teardown bounds), so that a signal ends
    # the run within a second whatever its output is connected to.
    with console_session() as out:
        try:
            return run_in_real_time(spec, stop, out)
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
