"""`rigctl sim`: the plant simulator as a socketcand server, in real time."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.cli.common import CONFIG_HELP, add_config, collector_paused, with_config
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
    # for the checker only: `rigctl --help` and the client commands must not import
    # the simulator (start-up time)
    from plant_sim.scenario import Scenario
    from plant_sim.simulator import Simulator
    from rig.canframe import Endpoint


def _parse_listen(spec: str) -> tuple[str, int]:
    host, sep, port = spec.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:29536), got {spec!r}")
    return host.strip("[]"), int(port)


def _parse_records_listen(spec: str) -> Endpoint:
    from rig.canframe import parse_channel

    try:
        return parse_channel(spec, listening=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@with_config
def cmd_sim(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.cli.run import StartupInterrupted, raise_if_interrupted
    from rig.cli.sim_process import exit_with_parent
    from rig.console import console_session

    signals = _Signals()
    # its output never blocks it either (its stdout is the run's pipe, its stderr the
    # run's): a stuck reader must not stall the plant the controller is sampling
    with console_session():
        try:
            # no collector until _prepare's collection and freeze (collector_paused)
            with collector_paused():
                if args.parent_fd is not None:  # started by `rigctl run --sim`: end with it
                    exit_with_parent(args.parent_fd)
                from plant_sim.scenario import NO_FAULTS, load_scenario

                scenario = NO_FAULTS
                if args.scenario is not None:
                    try:
                        scenario = load_scenario(args.scenario, config.plant.mismatch)
                    except ConfigError as exc:
                        print(f"rigctl: invalid scenario {exc}", file=sys.stderr)
                        return EXIT_FAILURE
                simulator, rt_summary = _prepare(config, scenario)
            raise_if_interrupted(signals.stop)  # a signal whose raise Python lost
            served = _serve(args, simulator, scenario.name, rt_summary, signals)
            if isinstance(served, int):
                return served
        except StartupInterrupted:
            return EXIT_OK
        finally:
            signals.serving = True  # the way out is short: a signal on it only sets `stop`
        print(_stopped_line(simulator, served), flush=True)
    return EXIT_OK


class _Signals:
    """SIGTERM and SIGINT for `rigctl sim`: they set `stop`; before it serves, they
    abandon the start (compiling the physics takes seconds) at once, or after `_prepare`
    where the signal found numba's or llvmlite's code (`rig.cli.run.raise_now`) or
    Python could not raise on (`rig.cli.run.StartupInterrupted`)."""

    def __init__(self) -> None:
        import signal

        from rig.cli.run import StopFlag, hush_lost_interrupts

        self.stop = StopFlag()  # set from the signal handler: no lock (StopFlag says why)
        self.serving = False
        hush_lost_interrupts()  # (StartupInterrupted says why)
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, signum: int, frame: Any) -> None:
        from rig.cli.run import on_startup_signal

        on_startup_signal(self.stop, signum, frame, starting=not self.serving)


def _prepare(config: RigConfig, scenario: Scenario) -> tuple[Simulator, str]:
    """The simulator at t = 0, its physics compiled (saying so: it takes long) or
    loaded before anyone connects, this process set up for real time; and what that
    setup says."""
    import dataclasses
    import gc

    from controller.os_realtime import setup_realtime
    from plant_sim.compiled import prepare as prepare_compiled_physics
    from plant_sim.simulator import Simulator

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
    # controller's, best effort (it sleeps between frames, never holds a core long),
    # and its memory locked as the controller's is (a host that pages out what it
    # deems cold, as DAMON's reclaim does, would otherwise stall it on a page fault,
    # which the controller sees as its sensors falling silent)
    wanted = config.controller.realtime
    rt = setup_realtime(
        dataclasses.replace(
            wanted,
            priority=max(0, wanted.priority - 1),
            lock_memory=wanted.lock_memory,
            cpu=config.plant.cpu,
            # its CPU idles: with both CPUs of the 2-core VM kept busy, the host held
            # them more (one 20 s run each, 2026-12-18: misses 2 -> 15, steal 20 -> 60 ms)
            idle_poll=False,
        ),
        # its server threads stay off the controller's CPU
        others_elsewhere=False,
    )
    return simulator, rt.summary


def _serve(
    args: argparse.Namespace, simulator: Simulator, scenario: str, rt_summary: str,
    signals: _Signals,
) -> tuple[Any, ...] | int:  # fmt: skip
    """The simulator served on --listen (socketcand) and --listen-canframe (`struct
    can_frame` records), one bus, until --duration or a signal: each server's counts,
    or the exit status when it cannot listen."""
    import os

    from plant_sim.canframe_server import CanframeServer
    from plant_sim.endpoints import serve_realtime
    from plant_sim.served_bus import ServedBus
    from plant_sim.socketcand import SocketcandServer
    from rig.canframe import Endpoint

    host, port = args.listen
    records: Endpoint = args.listen_canframe or Endpoint(host=host, port=0)
    with contextlib.ExitStack() as stack:
        try:
            server = stack.enter_context(SocketcandServer(host, port, threaded=False))
        except (OSError, ValueError) as exc:
            print(f"rigctl: cannot listen on {host}:{port}: {exc}", file=sys.stderr)
            return EXIT_USAGE
        try:
            frames = stack.enter_context(
                CanframeServer(records.host, records.port, path=records.path or None)
            )
        except (OSError, ValueError) as exc:
            print(f"rigctl: cannot listen on {records.text}: {exc}", file=sys.stderr)
            return EXIT_USAGE
        bus = ServedBus((server, frames))
        stack.callback(bus.close)
        print(
            f"plant simulator listening on {server.host}:{server.port}"
            f" (socketcand, any channel name; can_frame records on {frames.endpoint.text};"
            f" scenario: {scenario}; pid {os.getpid()}; {rt_summary})",
            flush=True,
        )
        signals.serving = True  # from here a signal sets `stop`: serving ends within a period
        if not signals.stop.is_set():
            serve_realtime(
                simulator,
                bus.receive_pending,
                bus.send_many,
                signals.stop,
                duration_s=args.duration,
                wait_for_frames=bus.poll,
            )
        return bus.stats()


def _stopped_line(simulator: Simulator, stats: tuple[Any, ...]) -> str:
    last = ", ".join(
        f"valve {node.valve} {node.last_mode.name if node.last_mode else 'none'}"
        f" at t = {node.last_command_s:.3f} s"
        for node in simulator.valves.values()
    )
    frames_in = sum(each.frames_in for each in stats)
    frames_out = sum(each.frames_out for each in stats)
    dropped = sum(each.frames_dropped for each in stats)
    return (
        f"plant simulator stopped at t = {simulator.t_s:.3f} s:"
        f" {frames_in} frames in, {frames_out} out,"
        f" {dropped} dropped; last commands: {last}"
    )


SIM_EXITS = ExitStatus(
    (
        (EXIT_OK, "stopped: its --duration reached, or SIGTERM or Ctrl-C (also in its start)"),
        (EXIT_FAILURE, "the configuration or the scenario is invalid"),
        (EXIT_USAGE, "bad usage: a bad option or value, or HOST:PORT cannot be listened on"),
    )
)


def register(sub: argparse._SubParsersAction) -> None:
    sim = add_command(
        sub,
        "sim",
        help="the plant simulator alone, serving the socketcand protocol in real time",
        description=(
            "The plant simulator alone, in real time: the rig's two actuators, their"
            " transducers, valve and HPU nodes on a CAN bus served by the socketcand"
            " protocol on --listen (any channel name), for a controller to connect to"
            " (rigctl run --hw socketcand://HOST:PORT/can0), and the same bus as Linux"
            " struct can_frame records on --listen-canframe (rigctl run --hw"
            " canframe://ADDRESS). Prints a line when it listens (with the ports, when 0"
            " picked them) and one when it stops; runs"
            " until --duration, SIGTERM or Ctrl-C. rigctl run --sim starts it by itself."
        ),
        exits=SIM_EXITS,
    )
    sim.add_argument(
        "--listen",
        type=_parse_listen,
        required=True,
        metavar="HOST:PORT",
        help="loopback address to serve socketcand on (port 0 picks a free port)",
    )
    sim.add_argument(
        "--listen-canframe",
        type=_parse_records_listen,
        default=None,
        metavar="ADDRESS",
        help="where to serve the bus as struct can_frame records, for rigctl run --hw"
        " canframe://ADDRESS: HOST:PORT (loopback), @NAME (a Unix socket's abstract name;"
        " @ picks one) or a Unix socket's /PATH (default: --listen's host, a free port)",
    )
    add_config(sim, f"{CONFIG_HELP}: the plant and its nodes")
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
    # rigctl run --sim's lifeline (rig.cli.sim_process.SimulatorProcess): the read end of a pipe
    # whose EOF means the run is gone
    sim.add_argument("--parent-fd", type=int, default=None, help=argparse.SUPPRESS)
    sim.set_defaults(handler=cmd_sim)
