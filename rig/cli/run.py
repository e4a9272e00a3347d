"""`rigctl run`: the controller on hardware, against the simulator, or in lockstep.

This module assembles controller and simulator; it imports them inside functions only
(the layout rule: rig/ is the ground floor).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from rig.config import RigConfig


@dataclass
class SegmentStats:
    """Tracking error over one program segment (rad), in the units the operator reads."""

    name: str
    cycles: int = 0
    sum_sq: float = 0.0
    max_abs: float = 0.0

    def add(self, error_rad: float) -> None:
        self.cycles += 1
        self.sum_sq += error_rad * error_rad
        self.max_abs = max(self.max_abs, abs(error_rad))

    @property
    def rms(self) -> float:
        return math.sqrt(self.sum_sq / self.cycles) if self.cycles else math.nan


@dataclass
class RunResult:
    """What a run did: the per-segment tracking, modes, faults, and the records."""

    cycles: int = 0
    segments: dict[str, SegmentStats] = field(default_factory=dict)
    records: list[Any] = field(default_factory=list)
    truth: list[tuple[float, float]] = field(default_factory=list)
    faults: tuple[str, ...] = ()
    final_mode: str = ""
    error_source: str = "estimate"  # "truth" in lockstep: the simulator's true angles
    wall_s: float = 0.0
    simulated_s: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)  # estimator and bus counts
    bus_load: Any = None  # rig.busload.BusLoad: the frames the controller read and sent
    valve_balance: Any = None  # ((gain 1, gain 2), (null 1, null 2)): the robust law's estimates
    log: list[str] = field(default_factory=list)  # the node's notices and fault lines
    can_log: Any = None  # the rig.canlog.CanLogWriter of a --can-log run (closed)

    def add(self, record: Any, actual: tuple[float, float], keep: bool) -> None:
        self.cycles += 1
        if keep:
            self.records.append(record)
            self.truth.append(actual)
        if record.segment:
            stats = self.segments.get(record.segment)
            if stats is None:  # (not setdefault: that would build one every cycle)
                stats = self.segments[record.segment] = SegmentStats(record.segment)
            stats.add(math.hypot(actual[0] - record.q_ref[0], actual[1] - record.q_ref[1]))


def demo_program() -> list:
    """A few steps and a cone sweep: what `rigctl run --sim` does when told nothing."""
    from controller.trajectory import ConeSweep, Target

    return [
        Target(math.radians(5.0), 0.0, 0.5),
        Target(0.0, math.radians(5.0), 0.5),
        Target(math.radians(-5.0), math.radians(-5.0), 0.5),
        Target(0.0, 0.0, 0.5),
        ConeSweep(math.radians(10.0), 2.0 * math.pi, 3.0),
        Target(0.0, 0.0, 0.5),
    ]


class Lockstep:
    """Controller and simulator in one process on simulated time, over a virtual bus.

    A context manager for tests and tools: `step()` runs one control period (the
    controller's cycle, then the plant up to the next period), `run_for(s)` many;
    between steps, commands are plain calls on `controller` (or `node`). recorder: a
    `controller.recorder.FlightRecorder`, or None; one without a config hash gets this
    configuration's (`rig.config.config_hash`), as `rigctl run` gives its own.
    """

    def __init__(
        self,
        config: RigConfig,
        scenario: Any = None,
        *,
        recorder: Any = None,
        autostart: Sequence | None = None,
        log: Callable[[str], None] | None = None,
        safety: Any = None,
        zenoh: Any = None,
        can_log: Any = None,
        compiled: bool = True,
    ) -> None:
        import can

        from controller.node import ControllerNode
        from controller.service import Controller
        from plant_sim.endpoints import LockstepPlant
        from plant_sim.scenario import NO_FAULTS
        from plant_sim.simulator import Simulator

        channel = f"lockstep-{uuid.uuid4().hex}"
        self.period_s = 1.0 / config.controller.rate_hz
        # compiled=False: the plain-Python plant, no numba compile (~10 s a process)
        # for tests that need wall time more than fast simulation
        self.simulator = Simulator(config, scenario or NO_FAULTS, compiled=compiled)
        self.plant = LockstepPlant(self.simulator, channel)
        self.plant.__enter__()
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.k = 0  # before the log's clock (which reads it) is running
        self.can_log = None
        if can_log is not None:  # frames on simulated time: rx as the plant stamped them
            from rig.canlog import CanLogWriter, LoggedBus

            header = journal_header(config, "lockstep", scenario=getattr(scenario, "name", None))
            # one clock for the sent frames and any frame whose stamp is not finite
            self.can_log = CanLogWriter(can_log, header, clock=lambda: self.k * self.period_s)
            self.bus = LoggedBus(self.bus, self.can_log)
        self.controller = Controller(config, self.bus, safety)
        if recorder is not None and recorder.config_hash is None:
            from rig.config import config_hash

            recorder.config_hash = config_hash(config)  # its records say what ran
        self.log_lines: list[str] = []
        self.node = ControllerNode(
            self.controller,
            zenoh=zenoh,
            recorder=recorder,
            autostart=autostart,
            log=log if log is not None else self.log_lines.append,
            journal=self.can_log.event if self.can_log is not None else None,
        )

    @property
    def t_s(self) -> float:
        """The controller time of the next cycle, s."""
        return self.k * self.period_s

    def step(self) -> Any:
        """One period: the controller's step at t = k * period, then the plant to the next."""
        t = self.k * self.period_s
        record = self.node.step(t, self.k)
        self.k += 1
        self.plant.step_to(self.k * self.period_s)
        return record

    def run_for(self, seconds: float, until: Callable[[Any], bool] | None = None) -> list[Any]:
        """Steps for `seconds` (or until `until(record)` is true); the records."""
        records = []
        for _ in range(round(seconds / self.period_s)):
            record = self.step()
            records.append(record)
            if until is not None and until(record):
                break
        return records

    def close(self) -> None:
        self.node.deactivate()
        self.bus.shutdown()
        self.plant.__exit__(None, None, None)
        if self.can_log is not None:
            self.can_log.close()

    def __enter__(self) -> Lockstep:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_lockstep(
    config: RigConfig,
    program: Sequence,
    duration_s: float,
    scenario: Any = None,
    keep_records: bool = True,
    on_cycle: Callable[[Any], None] | None = None,
    log: Callable[[str], None] | None = None,
    can_log: Any = None,
    stop_at_first_fault: bool = False,
) -> RunResult:
    """The simulation demo on simulated time: armed automatically, then `program`;
    `stop_at_first_fault`: end with the cycle that latched the run's first fault.

    Raises ValueError when the program is refused (checked before anything runs).
    """
    from controller.node import controller_counters
    from controller.trajectory import TrajectoryGenerator
    from rig.hydraulics import hydraulic_params
    from rig.model import RigModel

    period = 1.0 / config.controller.rate_hz
    # refuse a bad program at once, not after the arming delay
    check = TrajectoryGenerator(
        RigModel.from_config(config), config.controller, period, hydraulic_params(config)
    )
    refusal = check.run_program(list(program))
    if refusal is not None:
        raise ValueError(f"program refused: {refusal}")
    result = RunResult(error_source="truth")
    start = time.perf_counter()
    with Lockstep(config, scenario, autostart=list(program), log=log, can_log=can_log) as lockstep:
        simulator = lockstep.simulator
        for _ in range(round(duration_s / period)):
            actual = simulator.true_angles()
            record = lockstep.step()
            result.add(record, actual, keep_records)
            if on_cycle is not None:
                on_cycle(record)
            if stop_at_first_fault and lockstep.controller.fault_history:
                break
        controller = lockstep.controller
        result.faults = tuple(str(f) for f in controller.fault_history)
        result.final_mode = controller.mode.value
        result.counters = controller_counters(controller)
        result.log = list(lockstep.log_lines)
        result.bus_load = _bus_load(config, controller, result.cycles * period)
        result.valve_balance = _valve_balance(controller)
    result.can_log = lockstep.can_log
    result.wall_s = time.perf_counter() - start
    result.simulated_s = result.cycles * period
    return result


def print_summary(result: RunResult, timing: Any = None, file: Any = None) -> None:
    out = file or sys.stdout
    print(
        f"run: {result.cycles} cycles, {result.simulated_s:.2f} s, final mode"
        f" {result.final_mode}; tracking error against the {result.error_source}:",
        file=out,
    )
    for stats in result.segments.values():
        print(
            f"  {stats.name:<32} RMS {stats.rms * 1e3:8.3f} mrad"
            f"   max {stats.max_abs * 1e3:8.3f} mrad   ({stats.cycles} cycles)",
            file=out,
        )
    if result.counters:
        print("counts: " + ", ".join(f"{k} {v}" for k, v in result.counters.items()), file=out)
    if result.bus_load is not None:
        print(result.bus_load.summary_line(), file=out)
    if result.valve_balance is not None:
        (g1, g2), (b1, b2) = result.valve_balance
        print(
            f"valve balance (the law's estimates): flow gain x{g1:.3f} / x{g2:.3f} of the"
            f" model's, null {b1 * 100:+.2f} / {b2 * 100:+.2f} % of spool travel",
            file=out,
        )
    if timing is not None:
        print(f"timing: {timing}", file=out)
    for fault in result.faults:
        print(f"fault: {fault}", file=out)


def _valve_balance(controller: Any) -> Any:
    """The robust law's valve estimates, or None for a law that makes none."""
    return controller.valve_balance if controller.uses_pressures else None


def _bus_load(config: RigConfig, controller: Any, duration_s: float) -> Any:
    """The bus load over the run, from the frames the controller's BusIO counted (every
    frame on the bus: it reads all the others', and sends its own)."""
    from rig.protocol import message_name

    return controller.io.bus_load.report(duration_s, config.bus.bitrate_bit_s, message_name)


def run_realtime(
    config: RigConfig,
    bus: Any,
    program: Sequence | None,
    duration_s: float | None,
    stop: Any,
    status: Callable[[str], None] | None = None,
    keep_records: bool = False,
    *,
    zenoh: Any = None,
    recorder: Any = None,
    log: Callable[[str], None] | None = None,
    null_frames_at_stop: int = 5,
    journal: Callable[[dict], None] | None = None,
    on_start: Callable[[], None] | None = None,
    can_log: Any = None,
) -> tuple[RunResult, Any, Any]:
    """The controller on the wall clock at its fixed rate, until duration or `stop`.

    program: run as soon as arming is allowed (simulation only), or None (hardware:
    the operator arms). zenoh: an open ZenohService, or None. recorder: a
    FlightRecorder, or None. At the end (duration, `stop`, or an exception) the spools
    go to null: `null_frames_at_stop` null commands, one per period, so that the valve
    nodes see one even if a frame is lost. Returns the run's result, the loop's timing
    snapshot and the real-time setup report. can_log: the run's
    `rig.canlog.CanLogWriter`, or None: its journal gets the replay's events and its
    write errors are said when they happen. journal: a journal of its own instead
    (None: the CAN log's, if any). on_start: called just before the loop's
    first deadline (`rigctl run`: from then on, a signal stops the loop instead of
    abandoning the start-up, which until then may still raise out of here).
    """
    from controller.node import ControllerNode, controller_counters
    from controller.os_realtime import freeze_gc, restore, setup_realtime
    from controller.rate_loop import RateLoop
    from controller.service import Controller

    result = RunResult(error_source="estimate")
    controller = Controller(config, bus)
    period = 1.0 / config.controller.rate_hz

    def timing() -> dict[str, Any]:
        snap = loop.stats.snapshot()
        return {
            "cycles": snap.cycles,
            "missed": snap.misses,
            "longest_miss_run": snap.longest_miss_run,
            "lateness_p50_us": snap.lateness.p50_us,
            "lateness_p99_us": snap.lateness.p99_us,
            "compute_p50_us": snap.compute.p50_us,
            "compute_p99_us": snap.compute.p99_us,
            "compute_max_us": snap.compute.max_us,
        }

    # The status line is written from the loop's own thread, between cycles: a second
    # Python thread would share the GIL, and one descheduled while holding it stalls
    # the loop for a scheduler time slice.
    every = max(1, round(0.5 * config.controller.rate_hz))
    clock_ns = time.monotonic_ns

    def cycle_and_report(t_s: float, k: int) -> None:
        lateness_us = (clock_ns() - loop.deadline_ns(k)) * 1e-3
        record = node.step(t_s, k, lateness_us)
        if record is None:  # the cycle raised: nulled and latched, the fault line says why
            return
        result.add(record, record.q_est, keep_records)
        if status is not None and k % every == every - 1:
            status(_status_line(record, loop.stats))

    loop = RateLoop.from_config(cycle_and_report, config.controller)
    # Everything that must be undone is made inside the try: a signal during the start
    # (StartupInterrupted) or an error between two of them still closes the node (its
    # threads, its Zenoh declarations) and restores the scheduling and memory locks.
    node: Any = None
    report: Any = None
    start = time.perf_counter()
    try:
        node = ControllerNode(
            controller,
            zenoh=zenoh,
            recorder=recorder,
            autostart=program,
            timing=timing,
            log=log if log is not None else _stderr_line,
            check_off_loop=True,
            journal=journal if journal is not None or can_log is None else can_log.event,
            commands_per_cycle=config.commands.max_per_cycle,
            can_log=can_log,
        )
        report = setup_realtime(config.controller.realtime)
        # everything is built: freeze the heap now, before the first deadline (a
        # collection of this process's heap takes tens of ms: never inside the loop)
        freeze_gc()
        if on_start is not None:
            on_start()
        loop_start = time.perf_counter()
        snapshot = loop.run(duration_s, stop)
        # over the loop's own time: the frames were read and sent by its cycles
        result.bus_load = _bus_load(config, controller, time.perf_counter() - loop_start)
        result.valve_balance = _valve_balance(controller)
    finally:
        if node is not None:
            for _ in range(max(1, null_frames_at_stop)):
                try:
                    node.deactivate()
                except Exception:  # a dead bus: the valve nodes' own timeout nulls them
                    break
                time.sleep(period)
            node.close()
        if report is not None:
            restore(report)
    result.wall_s = time.perf_counter() - start
    result.simulated_s = result.wall_s
    result.faults = tuple(str(f) for f in controller.fault_history)
    result.final_mode = controller.mode.value
    result.counters = controller_counters(controller)
    return result, snapshot, report


def journal_header(config: RigConfig, run: str, **fields: Any) -> dict[str, Any]:
    """The first line of a CAN log's replay journal (`rig.canlog`): what the controller
    was, so that a replay builds the same one. run: "sim", "hw" or "lockstep" (whose
    cycle times are k * period_s; the wall-clock loop's are k / rate_hz). config_hash:
    `rig.config.config_hash`, as the run's flight records carry it."""
    import datetime

    from rig.config import config_hash, config_to_mapping

    return {
        "run": run,
        "started_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "rate_hz": config.controller.rate_hz,
        "t_of_k": "k * period_s" if run == "lockstep" else "k / rate_hz",
        **fields,
        "config_hash": config_hash(config),
        "config": config_to_mapping(config),
    }


def _stderr_line(line: str) -> None:
    print("\n" + line, file=sys.stderr, flush=True)


def _status_line(record: Any, timing: Any) -> str:
    err = math.hypot(record.q_est[0] - record.q_ref[0], record.q_est[1] - record.q_ref[1])
    alpha, beta = (math.degrees(x) for x in record.q_est)
    return (
        f"t {record.t_s:7.2f} s  {record.mode.value:<8} {record.segment[:24]:<24}"
        f" alpha {alpha:+7.3f} beta {beta:+7.3f} deg"
        f"  err {err * 1e3:6.2f} mrad  spool {record.spool[0]:+.3f} {record.spool[1]:+.3f}"
        f"  misses {timing.misses}"
    )


def import_controller() -> None:
    """Imports what the real-time run needs, ahead of it: 1-2 s on a 2-core host (filterpy
    alone pulls in scipy.stats), spent while `rigctl run --sim`'s simulator starts in its
    own process instead of after it."""
    import zenoh  # noqa: F401

    import controller.node
    import controller.os_realtime
    import controller.rate_loop
    import controller.recorder
    import controller.service
    import controller.zenoh_service  # noqa: F401


class BusOpenError(Exception):
    """The CAN bus did not open: the interface's reason, then what python-can logged
    while it tried (often the real reason: "Kvaser canlib is unavailable." before a
    NameError), on one line."""


@contextlib.contextmanager
def _python_can_records() -> Iterator[list[Any]]:
    """python-can's log records (logger `can` and below) while the block runs, kept
    instead of printed: an interface's driver probe logs at WARNING as it is imported
    (`can.pcan: uptime library not available ...`), which is the operator's business
    only in the project's own words, once."""
    import logging

    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    logger = logging.getLogger("can")
    keep = Keep(logging.WARNING)
    saved = logger.propagate
    logger.addHandler(keep)
    logger.propagate = False
    try:
        yield records
    finally:
        logger.removeHandler(keep)
        logger.propagate = saved


def _distinct_messages(records: list[Any]) -> list[str]:
    said: dict[str, None] = {}
    for record in records:
        with contextlib.suppress(Exception):
            said[record.getMessage().strip()] = None
    return [text for text in said if text]


def open_hardware_bus(channel: str, say: Callable[[str], None] | None = None) -> Any:
    """A python-can bus from `can0`, `socketcand://HOST:PORT/CHANNEL` or `INTERFACE:CHANNEL`.

    socketcand:// URLs open the project's own client, `rig.socketcand.SocketcandBus`,
    constructed directly (not by its python-can entry point, which an old install may
    lack): python-can's own `socketcand` client is never used, since one malformed line
    poisons its receive buffer for good (issue 11). Raises BusOpenError with the
    interface's own reason and what python-can logged meanwhile if it cannot; when it
    opens, each distinct message python-can logged meanwhile goes to `say` once
    (`python-can: ...`), or nowhere without `say`.
    """
    with _python_can_records() as records:
        try:
            bus = _open_bus(channel)
        except Exception as exc:  # python-can raises many kinds; one line for the operator
            reason = str(exc).strip() or type(exc).__name__
            logged = _distinct_messages(records)
            if logged:
                reason += f" (python-can said: {'; '.join(logged)})"
            raise BusOpenError(reason) from exc
    if say is not None:
        for text in _distinct_messages(records):
            say(f"python-can: {text}")
    return bus


def _open_bus(channel: str) -> Any:
    import can

    if channel.startswith("socketcand://"):
        rest = channel.removeprefix("socketcand://")
        hostport, _, name = rest.partition("/")
        host, _, port = hostport.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"expected socketcand://HOST:PORT/CHANNEL, got {channel!r}")
        from rig.socketcand import SocketcandBus

        return SocketcandBus(channel=name or "can0", host=host.strip("[]"), port=int(port))
    interface, sep, name = channel.partition(":")
    if not sep:
        interface, name = "socketcan", channel
    if interface == "udp_multicast":
        raise ValueError("the udp_multicast interface is not allowed (loopback-only rule)")
    return can.Bus(interface=interface, channel=name)


# --- the simulator as a child process -------------------------------------------------


class StopFlag:
    """What a signal handler sets and the loops poll (`is_set`, as on threading.Event).

    threading.Event.set takes a lock; a handler that interrupts another handler (two
    signals at once: the kernel's parent-death SIGTERM and the lifeline's, or Ctrl-C
    and a SIGTERM) would wait for it forever, in the thread that holds it. Setting an
    attribute takes no lock. Nothing may `wait` on this: the loops poll it.
    """

    __slots__ = ("_set", "at_s")

    def __init__(self) -> None:
        self._set = False
        self.at_s: float | None = None
        """When it was first set (time.monotonic): the teardown's deadline counts from it."""

    def set(self) -> None:
        if self.at_s is None:
            self.at_s = time.monotonic()
        self._set = True

    def is_set(self) -> bool:
        return self._set


class StartupInterrupted(BaseException):
    """A SIGINT or SIGTERM before the loop ran: the start is abandoned, everything opened
    so far is closed (not an Exception: no `except Exception` on the way may swallow it)."""


class SimulatorStartError(Exception):
    """`rigctl sim` did not come up; the message says what it printed or why."""


SIMULATOR_START_TIMEOUT_S = 180.0
"""Its first start compiles the plant's physics (numba: ~10 s alone, a minute on a busy
2-core host); later starts load the cache in about a second."""

PR_SET_PDEATHSIG = 1  # linux/prctl.h


class SimulatorProcess:
    """`rigctl sim --listen 127.0.0.1:0` as a child that cannot outlive this process.

    The child runs `exit_with_parent` on the read end of a pipe whose write end only
    this process holds (`--parent-fd`, passed with pass_fds): it ends on SIGTERM from
    the kernel when this process dies (PR_SET_PDEATHSIG), or on the pipe's EOF, however
    this process ends (a crash, SIGKILL, os._exit). Its own session: the terminal's
    Ctrl-C is the controller's to handle (nulls first); the simulator is stopped after.
    Its stdout is a pipe read here: the first line gives the port, the last one its
    summary. Create it, register `stop` for the way out, then `start`: a crash between
    the two still stops it. Start it from the thread that lives as long as the run (the
    kernel's parent-death signal follows the thread that forked).
    """

    def __init__(self, command: Sequence[str]) -> None:
        self.command = list(command)
        self.process: Any = None  # the subprocess.Popen, once started
        self.banner = ""  # its first line
        self._lifeline: int | None = None  # the pipe's write end
        self._output = b""
        self._terminated = False

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def spawn(self) -> None:
        """Starts the process; `wait_ready` then waits for it to listen. (In between,
        this process may do its own start-up while the simulator does its own.)"""
        import os
        import subprocess

        read_end, self._lifeline = os.pipe()  # both not inherited: only read_end is passed
        try:
            self.process = subprocess.Popen(
                [*self.command, "--parent-fd", str(read_end)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                bufsize=0,  # read with os.read after select: no buffer of Python's between
                pass_fds=(read_end,),
                start_new_session=True,
            )
        finally:
            os.close(read_end)

    def wait_ready(
        self,
        timeout_s: float = SIMULATOR_START_TIMEOUT_S,
        on_line: Callable[[str], None] | None = None,
    ) -> int:
        """Waits for its `listening on` line, handing every line before it (what the
        simulator says while it starts, e.g. that it compiles) to `on_line`; the port it
        listens on. Raises SimulatorStartError (it is then stopped)."""
        import re

        deadline = time.monotonic() + timeout_s
        said = ""
        while True:
            line = self._read_line(deadline)
            found = re.search(r"listening on \S+:(\d+) ", line)
            if found is not None or not line.strip():
                break
            said = line.strip()
            if on_line is not None:
                on_line(line.rstrip())
        self.banner = line.strip()
        if found is None:
            self.stop(1.0)
            last = f"its last line {said!r}" if said else "nothing"
            raise SimulatorStartError(
                f"it printed {last} and did not listen (exit status {self.process.poll()})"
            )
        return int(found.group(1))

    def start(
        self,
        timeout_s: float = SIMULATOR_START_TIMEOUT_S,
        on_line: Callable[[str], None] | None = None,
    ) -> int:
        """`spawn`, then `wait_ready`: the port it listens on."""
        self.spawn()
        return self.wait_ready(timeout_s, on_line)

    def terminate(self) -> None:
        """SIGTERM, once: it stops serving within a period and prints its summary."""
        import signal

        if self.process is not None and not self._terminated and self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGTERM)
        self._terminated = True

    def kill(self) -> None:
        if self.process is not None:
            with contextlib.suppress(ProcessLookupError):
                self.process.kill()

    def stop(self, timeout_s: float) -> str | None:
        """SIGTERM (if not sent yet), its output until it exits or `timeout_s` passes
        (then SIGKILL), the pipe closed; its last line (None if it said nothing more)."""
        import os
        import subprocess

        deadline = time.monotonic() + timeout_s
        rest = ""
        if self.process is not None:
            self.terminate()
            rest = self._read_rest(deadline)
            try:
                self.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.process.wait(1.0)  # SIGKILL cannot be refused: a matter of ms
            if self.process.stdout is not None:
                self.process.stdout.close()
        if self._lifeline is not None:
            with contextlib.suppress(OSError):
                os.close(self._lifeline)
            self._lifeline = None
        final = [line for line in rest.splitlines() if line.strip()]
        return final[-1] if final else None

    def _read_line(self, deadline: float) -> str:
        while b"\n" not in self._output and self._read_some(deadline):
            pass
        line, _, self._output = self._output.partition(b"\n")
        return line.decode(errors="replace")

    def _read_rest(self, deadline: float) -> str:
        while self._read_some(deadline):
            pass
        rest, self._output = self._output, b""
        return rest.decode(errors="replace")

    def _read_some(self, deadline: float) -> bool:
        """Reads what its stdout has, waiting until `deadline`; False at EOF or then."""
        import os
        import select

        stdout = self.process.stdout if self.process is not None else None
        if stdout is None or stdout.closed:
            return False
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([stdout], [], [], remaining)[0]:
            return False
        chunk = os.read(stdout.fileno(), 1 << 16)
        self._output += chunk
        return bool(chunk)


def exit_with_parent(parent_fd: int) -> None:
    """The child's side of SimulatorProcess: SIGTERM to this process when its parent dies.

    Two ways, each closing the other's gap: the kernel's parent-death signal
    (PR_SET_PDEATHSIG, no thread, delivered even while this process compiles) is set
    only once this process runs Python code, so a parent that died before is missed by
    it; the pipe then is at EOF already, which a thread blocked in read() sees (it
    holds no GIL while blocked, so it costs the serving loop nothing until it wakes).
    The pipe also covers a kernel without prctl.
    """
    import ctypes
    import os
    import signal
    import threading

    with contextlib.suppress(OSError, AttributeError, TypeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    def watch() -> None:
        while True:
            try:
                if not os.read(parent_fd, 256):
                    break
            except OSError:
                break
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-lifeline", daemon=True).start()


# The teardown after the loop, step by step in reverse order of opening, each bounded:
# every bound is far above what its step takes when all is well, and waiting longer
# would not unstick what is stuck (a stuck disk, a peer, the simulator). After a signal
# the bounds would add up to 1.65 s if everything were stuck, so they share one
# deadline too, STOP_BUDGET_S after the signal: each step gets the lesser of its own
# bound and what is left (`step_bound`), and a step left with nothing is abandoned to
# the process's exit. The loop's own nulls (5 periods) come out of the same budget.
STOP_BUDGET_S = 0.9
"""From the signal (StopFlag.at_s) to the end of the teardown and the summary: "SIGINT
ends the run within a second" (issue 11), with 0.1 s left for the interpreter's exit."""
SIMULATOR_STOP_S = 0.5
"""From its SIGTERM (sent first): its loop sees the stop within a 1 ms period, then it
prints one line and exits (~0.1-0.3 s, most of it the interpreter's exit); then SIGKILL."""
CAN_LOG_CLOSE_S = 0.2
"""After a signal: its thread writes the frames still queued (milliseconds: the queue is
drained as the run goes) and the log's last lines; longer means the disk is stuck. Cut
short, the journal lacks its closing line, which says truly that the log did not end
cleanly."""
FLIGHT_RECORD_AFTER_SIGNAL_S = 0.4
"""After a signal, a flight record still being written (a fault just before it): 5000
rows take ~0.15 s paced for the loop, less with the loop gone. Cut short, its `.part`
file holds what was written."""
EVIDENCE_AFTER_END_S = 5.0
"""The CAN log's and a flight record's bound after the run's own end (--duration):
nobody asked for a prompt exit, and they are the run's evidence."""
ZENOH_CLOSE_S = 0.2
"""Undeclaring and closing a session on loopback takes ~10 ms; longer means a peer or
Zenoh's runtime is stuck, and the OS closes the sockets at exit anyway."""
BUS_CLOSE_S = 0.1
"""Closing the bus's socket: microseconds."""
SUMMARY_PATIENCE_S = 0.25
"""How long the summary may wait for a slow reader (a stuck one then costs the summary,
counted, not the exit)."""


def step_bound(bound_s: float, stopped_at_s: float | None, now_s: float) -> float:
    """A teardown step's time limit, s: its own bound, or what is left of STOP_BUDGET_S
    since the stop began (stopped_at_s, time.monotonic; None: the run ended by itself,
    and nobody is waiting for a prompt exit), whichever is less; never negative."""
    if stopped_at_s is None:
        return bound_s
    return max(0.0, min(bound_s, stopped_at_s + STOP_BUDGET_S - now_s))


def bounded(what: str, seconds: float, call: Callable[[], object]) -> str | None:
    """Runs `call` in a daemon thread and waits for it at most `seconds` (after the loop:
    nothing real-time is left to disturb). None when it returned; else what happened
    (it raised, or it is still running and is left to the process's exit, or, with no
    time left, it was not started)."""
    import threading

    outcome: list[str | None] = []

    def run() -> None:
        try:
            call()
            outcome.append(None)
        except BaseException as exc:
            outcome.append(f"{what} failed: {type(exc).__name__}: {exc}")

    if seconds <= 0:  # (a thread started now would be cut off at an arbitrary point)
        return f"{what} skipped: the stop's {STOP_BUDGET_S:g} s were spent (left to the exit)"
    thread = threading.Thread(target=run, name=f"teardown: {what}", daemon=True)
    thread.start()
    thread.join(seconds)
    if not outcome:
        return f"{what} did not finish within {seconds:g} s (left to the process's exit)"
    return outcome[0]
