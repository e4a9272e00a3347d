"""`rigctl bench cycle`: where one control cycle's time goes, per stage, in lockstep.

The controller runs the demo program against the seeded simulator on simulated time
(`rig.cli.lockstep.Lockstep`, the flight recorder on), and every stage's callable on
that live controller is wrapped in a `time.perf_counter_ns` timer installed on the
instance for this run only (the controller's code is not touched): the bus read (drain
and decode), each bus write (the SYNC; the valve commands), the estimator's cycle (and
the update and predict it calls), the trajectory's step, the control law, the safety
update, the flight recorder's `record` and the whole `Controller.cycle`. The control
law is the callable the Controller holds (`law_step`: compiled or the reference), timed
there and put back after. The telemetry encoding (`rig.telemetry.state_payload`) is
timed on each cycle's record, through the module as the service calls it.

The host's yardstick, measured in the same run and loop: filterpy's `KalmanFilter`
predict + update (4 states, 2 measurements, plain filterpy, the matrices of
`controller.kalman_model`) once per cycle on the cycle's measurement, so that a slower
table says which stage regressed, not merely that the host is slower today. A timer's
own cost (an empty call through it) is the table's last row: nested stages carry it
inside the stage around them.

The gc is frozen after the warm-up, as `rigctl run` freezes it before its first
deadline. Figures are printed, never asserted (tests check that every stage has some).

The rows and what each times are one table per loop (`LOCKSTEP_STAGES` here,
`REALTIME_STAGES` for `rigctl bench timing --stages`): a renamed method is one line.
A stage the code reaches through an attribute bound before the timers go on (a bound
method kept at construction) is not seen: its row shows 0 calls, which the tests catch.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

from rig.config import RigConfig

WARM_UP_S = 0.3
"""Simulated seconds run before the timers' samples count: first calls (ruckig's first
trajectories, numpy's first paths) are not the cycle's cost."""

YARDSTICK = "yardstick: filterpy KalmanFilter predict+update"
TIMER = "timer alone (an empty call, timed)"
NESTED = "a timer around a timed empty call"
"""Its p50 less the timer's is what one timer adds to the stage around it (a clock read,
the wrapper's call and the append: ~0.25-0.3 us on this VM, a little more with arguments
to pass, beside the ~0.1-0.15 us it adds to its own row); an instance given a timer also
loads its attributes slower (Python 3.11 turns its inline values into a dict: ~+25 ns a
load measured on this VM, for the process's life)."""
INSIDE = ("estimator: update", "estimator: predict")
"""Stages called inside the one above them (indented in the table); the estimator's
steady cycles (one pass in `Estimator.cycle`) call neither, so these count only the
cycles that take the whole way (start-up, dropouts, rejections, skipped deadlines)."""
REALTIME_INSIDE = (*INSIDE, "telemetry: state_payload")
"""In real time the state sample's encoding is inside Zenoh's publish_state too (in
lockstep the bench calls it itself, after the cycle)."""


@dataclass(frozen=True)
class Stage:
    """One row of a stage table: the method `method` of the object at `path`, timed.

    path: a root's name and attributes from it, dotted ("controller.io": the
    Controller's `io`; the roots are what the bench passes, e.g. "controller",
    "recorder", "node", "zenoh"), timed on that instance (a method, or a callable the
    instance holds: the Controller's `law_step`); or "module NAME" for a module
    function called through the module's globals (the state sample's encoding, as
    `controller.zenoh_service` calls `rig.telemetry.state_payload`), timed on the module."""

    row: str
    path: str
    method: str


_CONTROLLER_STAGES = (
    Stage("bus read (drain + decode)", "controller.io", "read"),
    Stage("bus write: SYNC", "controller.io", "send_sync"),
    Stage("bus write: valve commands", "controller.io", "send_commands"),
    Stage("estimator: cycle (update + predict)", "controller.estimator", "cycle"),
    Stage("estimator: update", "controller.estimator", "update"),
    Stage("estimator: predict", "controller.estimator", "predict"),
    Stage("trajectory: step", "controller.trajectory", "step"),
    Stage("control law", "controller", "law_step"),
    Stage("safety: update", "controller.safety", "update"),
)
"""The stages inside `Controller.cycle`, in both loops."""

LOCKSTEP_STAGES = (
    *_CONTROLLER_STAGES,
    # the bench encodes each cycle's record itself, as the service would
    Stage("telemetry: state_payload", "module rig.telemetry", "state_payload"),
    Stage("flight recorder: record", "recorder", "record"),
    Stage("Controller.cycle (whole)", "controller", "cycle"),
)
"""`rigctl bench cycle`'s rows (roots: controller, recorder), in the table's order."""

REALTIME_STAGES = (
    *_CONTROLLER_STAGES,
    Stage("Controller.cycle (whole)", "controller", "cycle"),
    Stage("Zenoh: publish_state", "zenoh", "publish_state"),
    Stage("telemetry: state_payload", "module rig.telemetry", "state_payload"),
    Stage("Zenoh: take_commands", "zenoh", "take_commands"),
    Stage("flight recorder: record", "recorder", "record"),
    Stage("ControllerNode.step (whole)", "node", "step"),
)
"""`rigctl bench timing --stages`'s rows (roots: node, controller, zenoh, recorder:
`ControllerNode.step` calls `Controller.cycle`, then Zenoh's publish_state (which
encodes the state sample) and take_commands, then the flight recorder)."""


@dataclass(frozen=True)
class StageFigures:
    """One stage's cost per call, microseconds, over `calls` calls."""

    stage: str
    calls: int
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float


@dataclass(frozen=True)
class CycleBench:
    """The figures of one run: per stage, in the order of the cycle."""

    simulated_s: float
    cycles: int
    stages: tuple[StageFigures, ...]
    faults: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON (NaN, a stage never called, becomes None)."""
        data = asdict(self)
        data["stages"] = [stage_dict(f) for f in self.stages]
        return data


def stage_dict(figures: StageFigures) -> dict[str, Any]:
    """One stage's figures as plain data for JSON (NaN, never called, becomes None)."""
    return {
        key: None if isinstance(value, float) and math.isnan(value) else value
        for key, value in asdict(figures).items()
    }


def _timed(fn: Callable[..., Any], samples: list[int]) -> Callable[..., Any]:
    """`fn`, appending each call's duration (ns) to `samples`."""
    clock = time.perf_counter_ns
    append = samples.append

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = clock()
        out = fn(*args, **kwargs)
        append(clock() - started)
        return out

    timed.bench_timer = True  # type: ignore[attr-defined]  (what _on_instance refuses)
    return timed


_ABSENT = object()


@contextmanager
def _on_instance(obj: object, name: str, samples: list[int]) -> Iterator[None]:
    """Times `obj.name()` through an attribute on the instance, removed afterwards (the
    class's method shows through again), or, for a callable the instance holds itself
    (the Controller's `law_step`), put back afterwards. A second timer is refused."""
    own = vars(obj).get(name, _ABSENT)
    if getattr(own, "bench_timer", False):
        raise RuntimeError(f"{type(obj).__name__}.{name} is already replaced by a timer")
    setattr(obj, name, _timed(getattr(obj, name), samples))
    try:
        yield
    finally:
        if own is _ABSENT:
            delattr(obj, name)
        else:
            setattr(obj, name, own)


@contextmanager
def _on_module(module: Any, name: str, samples: list[int]) -> Iterator[None]:
    """Times calls of the module function `module.name` made through the module (as
    `controller.zenoh_service` calls `telemetry.state_payload`); put back afterwards."""
    original = getattr(module, name)
    setattr(module, name, _timed(original, samples))
    try:
        yield
    finally:
        setattr(module, name, original)


def _resolve(path: str, roots: dict[str, Any]) -> tuple[Any, bool]:
    """The object at `path` (see `Stage`), and whether it is a module."""
    if path.startswith("module "):
        return importlib.import_module(path.removeprefix("module ")), True
    root, *attributes = path.split(".")
    obj = roots[root]
    for attribute in attributes:
        obj = getattr(obj, attribute)
    return obj, False


def install_timers(
    stack: contextlib.ExitStack,
    stages: tuple[Stage, ...],
    roots: dict[str, Any],
    samples: dict[str, list[int]],
) -> None:
    """Times every stage of `stages` on the live objects under `roots`, each call's ns
    appended to `samples[stage.row]`; the timers go when `stack` closes."""
    for stage in stages:
        obj, is_module = _resolve(stage.path, roots)
        timer = _on_module if is_module else _on_instance
        stack.enter_context(timer(obj, stage.method, samples[stage.row]))


def timer_figures(calls: int) -> tuple[StageFigures, StageFigures]:
    """The timers' own cost, `calls` (at least 1000) times each: an empty call through
    one (what it adds to its own row), and through one inside another (less the first:
    what it adds to the stage around it)."""
    timer: list[int] = []
    empty = _timed(lambda: None, timer)
    for _ in range(max(1000, calls)):
        empty()
    nested: list[int] = []
    outer = _timed(_timed(lambda: None, []), nested)
    for _ in range(max(1000, calls)):
        outer()
    return figures_of(TIMER, timer), figures_of(NESTED, nested)


def timer_line(stages: tuple[StageFigures, ...]) -> str:
    """What the timers add, from the table's two timer rows (p50s)."""
    alone = next(f for f in stages if f.stage == TIMER).p50_us
    nested = next(f for f in stages if f.stage == NESTED).p50_us
    return (
        f"each timer adds ~{alone:.2f} us a call to its own row and ~{nested - alone:.2f} us"
        " to each stage around it (the timer rows' p50s); an instance given one also loads"
        " its attributes slower for the run (Python 3.11 turns its inline values into a"
        " dict)"
    )


@contextmanager
def _gc_unfrozen_after() -> Iterator[None]:
    from controller.os_realtime import unfreeze_gc

    try:
        yield
    finally:
        unfreeze_gc()


def figures_of(stage: str, samples_ns: list[int]) -> StageFigures:
    """p50, p99, p99.9 (nearest rank) and max of `samples_ns`, in us (NaN: none)."""
    n = len(samples_ns)
    if n == 0:
        nan = math.nan
        return StageFigures(stage, 0, nan, nan, nan, nan)
    ordered = sorted(samples_ns)

    def rank(q: float) -> float:
        return ordered[min(n - 1, max(0, math.ceil(q * n) - 1))] * 1e-3

    return StageFigures(stage, n, rank(0.5), rank(0.99), rank(0.999), ordered[-1] * 1e-3)


def _yardstick_filter(config: RigConfig, period_s: float) -> Any:
    """filterpy's filter as the estimator's model defines it (4 states, 2 measurements)."""
    import numpy as np
    from filterpy.kalman import KalmanFilter

    from controller.kalman_model import (
        control_matrix,
        measurement_matrix,
        process_noise,
        transition,
    )

    est = config.controller.estimator
    kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
    kf.F = transition(period_s)
    kf.B = control_matrix(period_s)
    kf.Q = process_noise(period_s, est.acceleration_std_rad_s2)
    kf.H = measurement_matrix(True, True)
    kf.R = np.eye(2) * est.measurement_std_rad**2
    kf.P = np.eye(4) * 1e-4
    return kf


def bench_cycle(config: RigConfig, seconds: float, warm_up_s: float = WARM_UP_S) -> CycleBench:
    """Runs the demo program for `warm_up_s + seconds` simulated seconds in lockstep,
    timing each stage (see the module docstring) over the last `seconds`."""
    import numpy as np

    from controller.os_realtime import freeze_gc
    from controller.recorder import FlightRecorder
    from rig import telemetry
    from rig.cli.lockstep import Lockstep
    from rig.cli.run import demo_program

    period_s = 1.0 / config.controller.rate_hz
    # the demo takes ~7 s: repeated, it keeps moving for as long as asked
    program = demo_program() * max(1, math.ceil((warm_up_s + seconds) / 7.0))
    names = (*(stage.row for stage in LOCKSTEP_STAGES), YARDSTICK)
    samples: dict[str, list[int]] = {name: [] for name in names}
    kf = _yardstick_filter(config, period_s)
    u = np.zeros((2, 1))
    z = np.zeros((2, 1))
    clock = time.perf_counter_ns
    yard = samples[YARDSTICK]
    with contextlib.ExitStack() as stack:
        flight = stack.enter_context(tempfile.TemporaryDirectory(prefix="rig-bench-cycle-"))
        recorder = FlightRecorder(config.recorder.capacity_cycles, directory=flight)
        stack.callback(recorder.close, 5.0)
        lockstep = stack.enter_context(Lockstep(config, recorder=recorder, autostart=program))
        c = lockstep.controller
        stack.enter_context(_gc_unfrozen_after())
        install_timers(stack, LOCKSTEP_STAGES, {"controller": c, "recorder": recorder}, samples)
        warm_up = round(warm_up_s / period_s)
        timed = round(seconds / period_s)
        for k in range(warm_up + timed):
            if k == warm_up:
                for kept in samples.values():
                    kept.clear()
                freeze_gc()  # as `rigctl run` does before its first deadline
            record = lockstep.step()
            if record is None:  # the cycle raised: INTERNAL_ERROR latched
                continue
            # through the module, as the service calls it (and so through its timer)
            telemetry.state_payload(record, math.nan, math.nan)
            qm, qe = record.q_meas, record.q_est
            z[0, 0] = qm[0] if qm[0] is not None else qe[0]
            z[1, 0] = qm[1] if qm[1] is not None else qe[1]
            started = clock()
            kf.predict(u=u)
            kf.update(z)
            yard.append(clock() - started)
        faults = tuple(str(f) for f in c.fault_history)
    stages = tuple(figures_of(name, samples[name]) for name in names)
    return CycleBench(timed * period_s, timed, (*stages, *timer_figures(timed)), faults)


def yardstick_figures(config: RigConfig, calls: int) -> StageFigures:
    """The yardstick timed alone, `calls` times back to back (outside a loop: the real-time
    loop's cycles must not carry it), on measurements that wander as the rig's do.
    Back to back its caches stay warm: ~half what the same filter takes interleaved with
    the cycles (`bench_cycle`), so the two benches' ratios to it are not comparable."""
    import numpy as np

    period_s = 1.0 / config.controller.rate_hz
    kf = _yardstick_filter(config, period_s)
    u = np.zeros((2, 1))
    z = np.zeros((2, 1))
    clock = time.perf_counter_ns
    samples: list[int] = []
    for k in range(calls):
        z[0, 0] = 0.1 * math.sin(k * period_s)
        z[1, 0] = 0.1 * math.cos(k * period_s)
        started = clock()
        kf.predict(u=u)
        kf.update(z)
        samples.append(clock() - started)
    return figures_of(YARDSTICK, samples)


def print_stages(title: str, stages: tuple[StageFigures, ...], inside: tuple[str, ...]) -> None:
    """The per-stage table (rows in `inside` indented under the one above them)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for column in ("stage", "calls", "p50", "p99", "p99.9", "max"):
        table.add_column(column, justify="left" if column == "stage" else "right")
    for f in stages:
        if f.stage in (YARDSTICK, TIMER):  # (NESTED follows TIMER in its section)
            table.add_section()
        values = (f.p50_us, f.p99_us, f.p999_us, f.max_us)
        name = f"  {f.stage}" if f.stage in inside else f.stage
        # a stage no cycle called (the estimator's inner rows, when every cycle was steady)
        cells = ("-" if math.isnan(v) else f"{v:.1f}" for v in values)
        table.add_row(name, str(f.calls), *cells)
    Console().print(table)


def yardstick_line(stages: tuple[StageFigures, ...], whole_row: str) -> str | None:
    """The whole's p50 as a multiple of the yardstick's, or None without a yardstick."""
    whole = next(f for f in stages if f.stage == whole_row)
    yard = next(f for f in stages if f.stage == YARDSTICK)
    if not yard.p50_us > 0:
        return None
    return (
        f"{whole_row.removesuffix(' (whole)')} p50 {whole.p50_us:.1f} us ="
        f" {whole.p50_us / yard.p50_us:.2f}x the yardstick's p50 ({yard.p50_us:.1f} us)"
        " on this host"
    )


def print_cycle(bench: CycleBench) -> None:
    print_stages(
        f"one control cycle in lockstep, microseconds per call ({bench.simulated_s:g} s"
        f" simulated, {bench.cycles} cycles, the demo program)",
        bench.stages,
        INSIDE,
    )
    print(timer_line(bench.stages))
    line = yardstick_line(bench.stages, "Controller.cycle (whole)")
    if line is not None:
        print(line)
    for fault in bench.faults:
        print(f"fault during the run: {fault}")
