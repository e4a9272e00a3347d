"""A run's shared parts: its result (`RunResult`, per-segment tracking, `print_summary`),
the demo program, the CAN log's journal header, and the real-time main (`run_realtime`:
the controller on the wall clock at its fixed rate, with the signal flags and the
teardown's bounds). The lockstep harness is `rig.cli.lockstep`, the simulator process
`rig.cli.sim_process`, opening the bus `rig.cli.bus_open`, the command `rig.cli.run_command`.

This module assembles controller and simulator; it imports them inside functions only
(the layout rule: rig/ is the ground floor).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TextIO

from rig.config import RigConfig

if TYPE_CHECKING:
    # for the checker only: rigctl's start-up (--help, the client commands) must not
    # import the controller, python-can or Zenoh, which this module imports where used
    import can

    from controller.node import ControllerNode
    from controller.os_realtime import RealtimeReport
    from controller.ports import FlightRecorderPort, TelemetryPort
    from controller.rate_loop import StopRequest
    from controller.service import Controller, CycleRecord
    from controller.timing import TimingSnapshot, TimingStats
    from rig.busload import BusLoad
    from rig.canlog import CanLogWriter
    from rig.journal import Event
    from rig.program import ProgramItem

ValveBalance = tuple[tuple[float, float], tuple[float, float]]
"""`Controller.valve_balance`: (flow-gain factors, nulls as fractions of spool travel)."""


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
    records: list[CycleRecord] = field(default_factory=list)
    truth: list[tuple[float, float]] = field(default_factory=list)
    faults: tuple[str, ...] = ()
    final_mode: str = ""
    error_source: str = "estimate"  # "truth" in lockstep: the simulator's true angles
    wall_s: float = 0.0
    simulated_s: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)  # estimator and bus counts
    bus_load: BusLoad | None = None  # the frames the controller read and sent
    valve_balance: ValveBalance | None = None  # the robust law's estimates
    log: list[str] = field(default_factory=list)  # the node's notices and fault lines
    can_log: CanLogWriter | None = None  # the CAN log of a --can-log run (closed)

    def add(self, record: CycleRecord, actual: tuple[float, float], keep: bool) -> None:
        self.cycles += 1
        if keep:
            self.records.append(record)
            self.truth.append(actual)
        if record.segment:
            stats = self.segments.get(record.segment)
            if stats is None:  # (not setdefault: that would build one every cycle)
                stats = self.segments[record.segment] = SegmentStats(record.segment)
            stats.add(math.hypot(actual[0] - record.q_ref[0], actual[1] - record.q_ref[1]))


def demo_program() -> list[ProgramItem]:
    """A few steps and a cone sweep: what `rigctl run --sim` does when told nothing."""
    # the vocabulary's, not controller.trajectory's (the same classes): built before the
    # simulator is spawned, it would hold the spawn back by that package's import
    from rig.program import ConeSweep, Target

    return [
        Target(math.radians(5.0), 0.0, 0.5),
        Target(0.0, math.radians(5.0), 0.5),
        Target(math.radians(-5.0), math.radians(-5.0), 0.5),
        Target(0.0, 0.0, 0.5),
        ConeSweep(math.radians(10.0), 2.0 * math.pi, 3.0),
        Target(0.0, 0.0, 0.5),
    ]


def print_summary(result: RunResult, timing: str | None = None, file: TextIO | None = None) -> None:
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


def valve_balance(controller: Controller) -> ValveBalance | None:
    """The robust law's valve estimates, or None for a law that makes none."""
    return controller.valve_balance if controller.uses_pressures else None


def bus_load(config: RigConfig, controller: Controller, duration_s: float) -> BusLoad:
    """The bus load over the run, from the frames the controller's BusIO counted (every
    frame on the bus: it reads all the others', and sends its own)."""
    from rig.protocol import message_name

    return controller.io.bus_load.report(duration_s, config.bus.bitrate_bit_s, message_name)


def run_realtime(
    config: RigConfig,
    bus: can.BusABC,
    program: Sequence[ProgramItem] | None,
    duration_s: float | None,
    stop: StopRequest,
    status: Callable[[str], None] | None = None,
    keep_records: bool = False,
    *,
    zenoh: TelemetryPort | None = None,
    recorder: FlightRecorderPort | None = None,
    log: Callable[[str], None] | None = None,
    null_frames_at_stop: int = 5,
    journal: Callable[[Event], None] | None = None,
    on_start: Callable[[], None] | None = None,
    can_log: CanLogWriter | None = None,
    on_node: Callable[[ControllerNode], None] | None = None,
) -> tuple[RunResult, TimingSnapshot, RealtimeReport]:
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
    on_node: called with the node once it is built, before the real-time setup, the
    heap's freeze and the first deadline (`rigctl bench timing --stages` puts its
    timers on the live instances there).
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
        assert node is not None  # (built before the loop runs)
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
    node: ControllerNode | None = None
    report: RealtimeReport | None = None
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
            can_log=can_log,
        )
        if on_node is not None:
            on_node(node)
        report = setup_realtime(config.controller.realtime)
        # everything is built: freeze the heap now, before the first deadline (a
        # collection of this process's heap takes tens of ms: never inside the loop)
        freeze_gc()
        if on_start is not None:
            on_start()
        loop_start = time.perf_counter()
        snapshot = loop.run(duration_s, stop)
        # over the loop's own time: the frames were read and sent by its cycles
        result.bus_load = bus_load(config, controller, time.perf_counter() - loop_start)
        result.valve_balance = valve_balance(controller)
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


def _status_line(record: CycleRecord, timing: TimingStats) -> str:
    err = math.hypot(record.q_est[0] - record.q_ref[0], record.q_est[1] - record.q_ref[1])
    alpha, beta = (math.degrees(x) for x in record.q_est)
    return (
        f"t {record.t_s:7.2f} s  {record.mode.value:<8} {record.segment[:24]:<24}"
        f" alpha {alpha:+7.3f} beta {beta:+7.3f} deg"
        f"  err {err * 1e3:6.2f} mrad  spool {record.spool[0]:+.3f} {record.spool[1]:+.3f}"
        f"  misses {timing.misses}"
    )


def import_controller(config: RigConfig, say: Callable[[str], None] | None = None) -> None:
    """Imports what the real-time run needs, ahead of it: ~0.4 s on a 2-core host (1-2 s
    while the estimator imported filterpy, which pulls in scipy.stats:
    `controller.kalman_matrix`), spent while `rigctl run --sim`'s simulator starts in its
    own process instead of after it; and the compiled control law, loaded or (the first
    time after a change of its code, a few seconds) compiled, which `say` is told."""
    import zenoh  # noqa: F401

    import controller.node
    import controller.os_realtime
    import controller.rate_loop
    import controller.recorder
    import controller.service
    import controller.zenoh_service  # noqa: F401
    from controller.compiled_law import prepare_if_used

    prepare_if_used(config.controller, say)


class StopFlag:
    """What a signal handler sets and the loops poll (`is_set`, as on threading.Event:
    a `controller.rate_loop.StopRequest`).

    threading.Event.set takes a lock; a handler that interrupts another handler (two
    signals at once: the kernel's parent-death SIGTERM and the lifeline's, or Ctrl-C
    and a SIGTERM) would wait for it forever, in the thread that holds it. Setting an
    attribute takes no lock. Nothing may `wait` on this: the loops poll it.
    """

    __slots__ = ("_set", "at_s", "by")

    def __init__(self) -> None:
        self._set = False
        self.at_s: float | None = None
        """When it was first set (time.monotonic): the teardown's deadline counts from it."""
        self.by: str | None = None
        """What first set it (a signal's name), for the line that says so."""

    def set(self, by: str | None = None) -> None:
        if self.at_s is None:
            self.at_s = time.monotonic()
            self.by = by
        self._set = True

    def is_set(self) -> bool:
        return self._set


class StartupInterrupted(BaseException):
    """A SIGINT or SIGTERM before the loop ran: the start is abandoned, everything opened
    so far is closed (not an Exception: no `except Exception` on the way may swallow it).

    The signal handler raises it where the signal finds the main thread. Where that is
    code whose exceptions Python cannot pass on (a weakref callback, as importlib's
    module locks' during an import, a `__del__`, a gc callback), Python reports it as
    "Exception ignored", with a traceback, and carries on: the start goes on with its
    stop flag set. `hush_lost_interrupts` keeps that report out of the output, and
    `raise_if_interrupted` at the start-up's next steps abandons the start there
    (seen: a Ctrl-C 0.3 s into `rigctl run --sim`, in CI, 2026-12-18)."""


RAISE_DEFERRED_IN = frozenset({"numba", "llvmlite"})
"""Packages a start-up's signal does not raise inside (`raise_now`): their Python code
frees and hands over native resources (LLVM's modules, passes, object caches), and an
exception landing halfway leaves them half-freed (seen in tracebacks: llvmlite's
`__del__`/`close`, its object cache's callback, during a SIGINT's StartupInterrupted;
and one start of 140 so interrupted ended in a segmentation fault, 2026-12-18)."""


def raise_now(frame: Any) -> bool:
    """Whether a signal handler may raise StartupInterrupted where `frame` (the one the
    signal interrupted) is: not inside `RAISE_DEFERRED_IN`'s code, at any depth. Where it
    may not, the stop flag alone is set, and the start-up's next `raise_if_interrupted`
    abandons the start instead (after the compile or load under way)."""
    while frame is not None:
        if str(frame.f_globals.get("__name__", "")).partition(".")[0] in RAISE_DEFERRED_IN:
            return False
        frame = frame.f_back
    return True


def on_startup_signal(stop: StopFlag, signum: int, frame: Any, starting: bool) -> None:
    """The first signal's rule of `rigctl run`'s and `rigctl sim`'s handlers: `stop` set,
    naming the signal; while `starting`, the start abandoned at once (StartupInterrupted)
    where `raise_now` allows, else at the start-up's next `raise_if_interrupted`."""
    import signal

    name = signal.Signals(signum).name
    stop.set(name)
    if starting and raise_now(frame):
        raise StartupInterrupted(name)


def raise_if_interrupted(stop: StopFlag) -> None:
    """A start-up's step: StartupInterrupted if a signal came before it (`stop` is set
    only by the signal handlers of `rigctl run` and `rigctl sim`)."""
    if stop.is_set():
        raise StartupInterrupted(stop.by or "a signal")


def hush_lost_interrupts() -> None:
    """sys.unraisablehook no longer reports a StartupInterrupted that Python could not
    raise on (see there); every other unraisable exception is reported as before."""
    previous = sys.unraisablehook
    if getattr(previous, "hushes_startup_interrupts", False):
        return

    def hook(unraisable: Any) -> None:
        if not isinstance(unraisable.exc_value, StartupInterrupted):
            previous(unraisable)

    hook.hushes_startup_interrupts = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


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
