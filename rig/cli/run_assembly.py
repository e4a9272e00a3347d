"""A `rigctl run` assembled from its typed specification (`RunSpec`, built from the
command line by rig.cli.run_command) and run: in lockstep (`run_in_lockstep`) or in
real time (`run_in_real_time`: the simulator process, the bus, Zenoh, the flight
recorder and the CAN log opened in one place, `_RealTimeRun`, and closed by one
ExitStack in reverse order, each step bounded); and what both print at the end.

It assembles the controller, the simulator and Zenoh: their imports sit inside
functions, because `rigctl --help` and the client commands must not pay for them
(start-up time); the types below are imported for the checker only.
"""

from __future__ import annotations

import contextlib
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.cli.usage import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from rig.config import RigConfig
from rig.modes import Mode

if TYPE_CHECKING:
    import can

    from controller.os_realtime import RealtimeReport
    from controller.recorder import FlightRecorder
    from controller.service import CycleRecord
    from controller.timing import TimingSnapshot
    from controller.trajectory import ProgramItem
    from controller.zenoh_config import ServiceConfig
    from controller.zenoh_service import ZenohService
    from plant_sim.scenario import Scenario
    from rig.canlog import CanLogWriter
    from rig.cli.bus_open import PythonCanLog
    from rig.cli.run import RunResult, StopFlag
    from rig.cli.sim_process import SimulatorProcess
    from rig.console import LineWriter


@dataclass(frozen=True)
class RunSpec:
    """What one `rigctl run` runs, checked (rig.cli.run_command.run_spec builds it)."""

    config: RigConfig
    config_source: Path  # what --config named (the simulator process reads it too)
    sim: bool  # the built-in simulator (True) or hardware at `channel`
    channel: str | None  # --hw: a SocketCAN interface, socketcand:// URL or python-can spec
    lockstep: bool  # simulated time, one process (with sim only)
    scenario_path: Path | None  # the simulator's faults (--scenario), with sim only
    scenario: Scenario | None  # loaded from scenario_path (None: no faults)
    program: tuple[ProgramItem, ...] | None  # what the simulation runs by itself (None: nothing)
    program_path: Path | None  # where that program came from (--program), None: the demo
    duration_s: float | None  # None: until Ctrl-C (lockstep: 20 s)
    zenoh: ServiceConfig | None  # the service's Zenoh settings (None in lockstep)
    flight_dir: str  # where flight records go
    can_log: Path | None  # --can-log FILE


class _Refused(Exception):
    """A part of the run that cannot be opened: the line said, the exit status."""

    def __init__(self, status: int, line: str) -> None:
        super().__init__(line)
        self.status = status
        self.line = line


# --- in lockstep ------------------------------------------------------------------------


def run_in_lockstep(spec: RunSpec) -> int:
    """The run in simulated time, in this process: its progress, its summary; the exit
    status."""
    from controller.compiled_law import prepare_if_used as prepare_compiled_law
    from plant_sim.compiled import prepare as prepare_compiled_physics
    from rig.cli.lockstep import run_lockstep
    from rig.cli.run import print_summary

    duration = 20.0 if spec.duration_s is None else spec.duration_s
    terminal = sys.stdout.isatty()  # redrawn in place on a terminal; else a line each
    prepare_compiled_physics(lambda line: print(line, flush=True))  # says if it compiles
    prepare_compiled_law(spec.config.controller, lambda line: print(line, flush=True))
    try:
        result = run_lockstep(
            spec.config, list(spec.program or ()), duration, spec.scenario, keep_records=False,
            on_cycle=_progress(spec.config, terminal),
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
        print_can_log(spec.can_log, result.can_log)
    return run_exit(result)


def _progress(config: RigConfig, terminal: bool) -> Callable[[CycleRecord], None]:
    """The lockstep run's progress line, every 0.5 s of simulated time."""
    every = round(0.5 / (1.0 / config.controller.rate_hz))

    def progress(record: CycleRecord) -> None:
        if record.seq % every == 0:
            line = f" t {record.t_s:6.2f} s  {record.mode.value:<8} {record.segment[:28]:<28}"
            if terminal:
                print("\r" + line, end="", flush=True)
            else:
                print(line.rstrip(), flush=True)

    return progress


# --- in real time -----------------------------------------------------------------------


def run_in_real_time(spec: RunSpec, stop: StopFlag, out: LineWriter) -> int:
    """The run in real time (`--sim` or `--hw`), inside its console session (`out`,
    the LineWriter): start-up, the loop, the teardown, the summary; the exit status."""
    from rig.cli import run
    from rig.cli.host_steal import read_steal, steal_between, steal_line

    assembly = _RealTimeRun(spec, stop, out)
    steal_before = read_steal()
    try:
        with contextlib.ExitStack() as stack:
            try:
                result, timing, report = assembly.run(stack)
            except _Refused as exc:  # said before what was opened is closed
                print(exc.line, file=sys.stderr)
                return exc.status
    except run.StartupInterrupted as exc:
        print(f"rigctl: {exc} during start-up: stopped before the loop ran", file=sys.stderr)
        return EXIT_OK
    # nothing waits on the process any more: a slow reader gets the summary, a
    # stuck one costs it (dropped, counted) but not the exit; after a signal, within
    # what is left of the stop's budget
    with out.patience(run.step_bound(run.SUMMARY_PATIENCE_S, stop.at_s, time.monotonic())):
        print(f"real time: {report.summary}")
        run.print_summary(result, timing.line())
        # a held CPU stops the loop and the simulator whatever their priority: said,
        # so that a fault the host made is not taken for the rig's
        held = steal_line(steal_between(steal_before, read_steal()))
        if held is not None:
            print(held)
        said = assembly.python_can_log.summary_line() if assembly.python_can_log else None
        if said is not None:
            print(said)
        _print_flight_records(assembly.recorder)
        if assembly.can_log is not None:
            print_can_log(assembly.can_log.path, assembly.can_log)
        return run_exit(result)


class _RealTimeRun:
    """The parts of a real-time run, each opened by its method and closed by the run's
    ExitStack (a callback registered as it opens: the reverse order on the way out)."""

    def __init__(self, spec: RunSpec, stop: StopFlag, out: LineWriter) -> None:
        self.spec, self.stop, self.out = spec, stop, out
        self.children: list[SimulatorProcess] = []  # killed on a second signal
        self.sim: SimulatorProcess | None = None
        self.bus: can.BusABC | None = None  # (the LoggedBus, with --can-log)
        self.recorder: FlightRecorder | None = None
        self.can_log: CanLogWriter | None = None
        self.python_can_log: PythonCanLog | None = None  # python-can's records, once open

    def run(self, stack: contextlib.ExitStack) -> tuple[RunResult, TimingSnapshot, RealtimeReport]:
        """Everything opened in order, then the loop: its result, timing and report."""
        from rig.cli import run

        spec = self.spec
        loop_starting = _install_shutdown(self.stop, self.out, self.children)
        if spec.sim:
            channel = self._start_simulator(stack)
        else:
            channel = spec.channel
            run.import_controller(spec.config, lambda line: print(line, flush=True))
            run.raise_if_interrupted(self.stop)  # (StartupInterrupted: why here)
        assert channel is not None and spec.zenoh is not None  # (run_spec: with --hw, not lockstep)
        self._open_bus(stack, channel)
        service = self._open_zenoh(stack, spec.zenoh)
        self._say_what_runs()
        self.recorder = self._open_recorder(stack)
        self._open_can_log(stack, channel, spec.zenoh.rig_id)
        if self.sim is not None:
            # first on the way out (after the loop's nulls): it stops meanwhile
            stack.callback(self.sim.terminate)
        return run.run_realtime(
            spec.config,
            self.bus,
            list(spec.program or ()) if spec.sim else None,
            spec.duration_s,
            self.stop,
            status=self.out.status,
            zenoh=service,
            recorder=self.recorder,
            log=self.out.log,
            on_start=loop_starting,
            can_log=self.can_log,
        )

    def _close(self, what: str, seconds: float, call: Callable[[], object]) -> None:
        """A closing step within its own bound, cut to what is left of the stop's budget."""
        from rig.cli import run

        bound = run.step_bound(seconds, self.stop.at_s, time.monotonic())
        note = run.bounded(what, bound, call)
        if note is not None:
            print(f"rigctl: {note}", file=sys.stderr)

    def _start_simulator(self, stack: contextlib.ExitStack) -> str:
        """`rigctl sim` as a child process on a loopback port; the channel to it."""
        from rig.cli import run, sim_process

        spec = self.spec
        command = [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0"]
        # the controller's bus: can_frame records on a Unix socket of a name the kernel
        # picks (a write costs less there than on loopback TCP: no TCP stack on the
        # way); the simulator's socketcand stays for other clients
        command += ["--listen-canframe", "@"]
        command += ["--config", str(spec.config_source)]
        if spec.scenario_path is not None:
            command += ["--scenario", str(spec.scenario_path)]
        self.sim = sim = sim_process.SimulatorProcess(command)
        self.children.append(sim)
        stack.callback(_stop_simulator, sim, self.stop)  # registered before it exists
        try:
            sim.spawn()
            # meanwhile: the two start-ups overlap
            run.import_controller(self.spec.config, lambda line: print(line, flush=True))
            run.raise_if_interrupted(self.stop)  # (StartupInterrupted: why here)
            sim.wait_ready(on_line=print)
        except sim_process.SimulatorStartError as exc:
            raise _Refused(EXIT_FAILURE, f"rigctl: the simulator did not start: {exc}") from None
        print(sim.banner)
        return sim.channel  # its can_frame records: no text per frame, either way

    def _open_bus(self, stack: contextlib.ExitStack, channel: str) -> None:
        from rig.cli import bus_open, run

        try:
            self.bus = bus_open.open_hardware_bus(
                channel, say=lambda line: print(f"rigctl: {line}")
            )
        except bus_open.BusOpenError as exc:
            from rig.cli.can_info import open_hint

            hint = open_hint(channel, self.spec.config.bus.bitrate_bit_s, exc)
            raise _Refused(
                EXIT_USAGE, f"rigctl: cannot open CAN bus {channel!r}: {exc}; {hint}"
            ) from None
        # from here python-can logs nothing to the terminal (per frame, some of its
        # interfaces do): its records go to the run's log a level lower, counted for the
        # summary; registered before the bus's close, so it covers that too
        self.python_can_log = stack.enter_context(bus_open.python_can_log_during_run())
        # self.bus is read when the stack unwinds: the LoggedBus, with --can-log
        stack.callback(lambda: self._close("closing the CAN bus", run.BUS_CLOSE_S, self._shutdown))

    def _shutdown(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()

    def _open_zenoh(self, stack: contextlib.ExitStack, zenoh_config: ServiceConfig) -> ZenohService:
        import zenoh

        from controller.zenoh_service import ZenohService
        from rig.cli import run

        zenoh.init_log_from_env_or("error")  # zenoh logs only errors unless RUST_LOG says
        service = ZenohService(zenoh_config)
        stack.callback(self._close, "closing Zenoh", run.ZENOH_CLOSE_S, service.close)
        try:
            service.open()
        except Exception as exc:
            where = ", ".join(zenoh_config.session.listen) or "(no listen endpoint)"
            raise _Refused(
                EXIT_USAGE,
                f"rigctl: cannot start Zenoh on {where}: {exc} (another controller on the"
                " same port? choose one with --zenoh-listen tcp/127.0.0.1:PORT)",
            ) from None
        listen, connect = zenoh_config.session.listen, zenoh_config.session.connect
        print(
            f"zenoh: rig/{zenoh_config.rig_id}/** on {', '.join(listen) or '-'}"
            + (f", connected to {', '.join(connect)}" if connect else "")
            + ("; commands need an operator login" if zenoh_config.access.operators else "")
        )
        return service

    def _say_what_runs(self) -> None:
        spec = self.spec
        if not spec.sim:
            print("hardware: spools at null until an operator arms (rigctl arm)")
            return
        demo = spec.program and spec.program_path is None
        print(
            "simulation: arms by itself once the interlocks pass"
            + (", then runs the demo program" if demo else "")
            + (f", then runs {spec.program_path}" if spec.program_path is not None else "")
        )

    def _open_recorder(self, stack: contextlib.ExitStack) -> FlightRecorder:
        from controller.recorder import FlightRecorder
        from rig.config import config_hash

        config = self.spec.config
        recorder = FlightRecorder(
            config.recorder.capacity_cycles,
            directory=self.spec.flight_dir,
            config_hash=config_hash(config),
        )
        stack.callback(_close_recorder, recorder, self.stop)
        return recorder

    def _open_can_log(self, stack: contextlib.ExitStack, channel: str, rig_id: str) -> None:
        """With --can-log: the log's writer, and the bus wrapped to feed it."""
        spec = self.spec
        if spec.can_log is None:
            return
        from rig.canlog import CanLogError, CanLogWriter, LoggedBus
        from rig.cli import run

        header = run.journal_header(
            spec.config, "sim" if spec.sim else "hw", channel=channel, rig_id=rig_id,
            config_source=str(spec.config_source), scenario=str(spec.scenario_path or "") or None,
        )  # fmt: skip
        # one channel name in the log: the SocketCAN interface's, else can0
        log_channel = channel if re.fullmatch(r"[A-Za-z]+\d{1,3}", channel) else "can0"
        try:
            self.can_log = can_log = CanLogWriter(spec.can_log, header, channel=log_channel)
        except CanLogError as exc:
            raise _Refused(EXIT_USAGE, f"rigctl: {exc}") from None

        def close_log() -> None:
            bound = run.CAN_LOG_CLOSE_S if self.stop.is_set() else run.EVIDENCE_AFTER_END_S
            self._close("closing the CAN log", bound, can_log.close)

        stack.callback(close_log)
        self.bus = LoggedBus(self.bus, can_log)


def _install_shutdown(
    stop: StopFlag, out: LineWriter, children: list[SimulatorProcess]
) -> Callable[[], None]:
    """SIGINT and SIGTERM for `rigctl run`; returns the call that marks the loop's start.

    | signal | before the loop starts | once it runs |
    | --- | --- | --- |
    | first | start-up abandoned (`StartupInterrupted`), exit 0 | `stop`: nulls, close, exit 0 |
    | second | exit at once (status 1), `children` (the simulator) killed | the same |

    An abandoned start-up closes everything opened so far (the run's ExitStack). It is
    abandoned at once, or, where the signal found numba's or llvmlite's code
    (`rig.cli.run.raise_now`) or Python could not raise on (`StartupInterrupted`), at the
    start-up's next step: after the controller's imports, or before the loop.

    After a second signal the valve nodes go to fail-safe on their command timeout.
    Nothing here waits on output: the message is one non-blocking write (`out`, the
    run's LineWriter), without its lock, which the interrupted thread may hold.
    """
    import os
    import signal

    from rig.cli.run import hush_lost_interrupts, on_startup_signal, raise_if_interrupted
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
        on_startup_signal(stop, signum, frame, starting)

    def loop_starting() -> None:
        nonlocal starting
        raise_if_interrupted(stop)  # a signal whose raise Python lost (StartupInterrupted)
        starting = False

    hush_lost_interrupts()
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return loop_starting


def _stop_simulator(sim: SimulatorProcess, stop: StopFlag) -> None:
    """Stops `rigctl run --sim`'s simulator (bounded: after a signal, by what is left of
    the stop's budget, then SIGKILL) and prints its last line."""
    from rig.cli.run import SIMULATOR_STOP_S, step_bound

    final = sim.stop(step_bound(SIMULATOR_STOP_S, stop.at_s, time.monotonic()))
    if final:
        print(final)


def _close_recorder(recorder: FlightRecorder, stop: StopFlag) -> None:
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


# --- the end ----------------------------------------------------------------------------


def _print_flight_records(recorder: FlightRecorder | None) -> None:
    """What the recorder's thread finished, written or not (the recorder is closed by
    now: a record still being written then is said by _close_recorder)."""
    if recorder is None:
        return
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


def print_can_log(path: Path, writer: CanLogWriter | None = None) -> None:
    """Where the CAN log and its journal are, and what the writer counted."""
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


def run_exit(result: RunResult) -> int:
    """`rigctl run`'s status: 1 when the run ended with a latched fault (said in the
    summary's last line), else 0 (a clean end, a duration reached, Ctrl-C)."""
    if result.final_mode in (Mode.FAULT.value, Mode.ESTOP.value):
        count = len(result.faults)
        print(
            f"run ended in {result.final_mode} (exit 1): {count} fault"
            f"{'' if count == 1 else 's'} latched, listed above"
        )
        return EXIT_FAILURE
    return EXIT_OK
