"""`rigctl bench model`: what the rig model costs per call on this machine.

Timing is printed, never asserted: the machines are shared. Each figure is the mean
over a batch of calls (one perf_counter pair per batch, so the clock's own cost is
spread thin); percentiles are over the batches. The baseline, a Python function of
the same arity that does nothing, is measured in the same run, so the figures can be
read against the interpreter's call overhead at that moment.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

from rig.dynamics import forward_dynamics, inverse_dynamics
from rig.kinematics import actuator_geometry, in_workspace
from rig.model import RigModel


@dataclass(frozen=True)
class BenchFigures:
    name: str
    p50_us: float
    p99_us: float
    min_us: float
    max_us: float


def _states(model: RigModel, count: int, seed: int) -> list[tuple[float, ...]]:
    rng = random.Random(seed)
    states: list[tuple[float, ...]] = []
    while len(states) < count:
        alpha, beta = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
        if in_workspace(model, alpha, beta):
            rates = [rng.uniform(-2.0, 2.0) for _ in range(4)]
            states.append((alpha, beta, *rates))
    return states


def _measure(
    name: str, call: Callable[[tuple[float, ...]], object], states: list, batches: int
) -> BenchFigures:
    per_call = []
    for _ in range(batches):
        start = time.perf_counter_ns()
        for s in states:
            call(s)
        per_call.append((time.perf_counter_ns() - start) / len(states) / 1e3)
    per_call.sort()

    def pct(q: float) -> float:
        return per_call[min(len(per_call) - 1, math.ceil(q * len(per_call)) - 1)]

    return BenchFigures(name, pct(0.50), pct(0.99), per_call[0], per_call[-1])


def bench_model(
    model: RigModel, calls_per_batch: int = 1000, batches: int = 200
) -> list[BenchFigures]:
    """Cost per call of the per-cycle model functions, in microseconds."""
    states = _states(model, calls_per_batch, seed=1)
    forces = [(20.0 * s[2], -15.0 * s[3]) for s in states]
    accels = [forward_dynamics(model, *s[:4], *f) for s, f in zip(states, forces, strict=True)]
    inputs = [(s[:4], f, a) for s, f, a in zip(states, forces, accels, strict=True)]

    def nothing(*args: float) -> None:
        return None

    cases: list[tuple[str, Callable]] = [
        ("baseline: empty call, 7 float args", lambda x: nothing(*x[0], *x[1], 0.0)),
        ("actuator_geometry", lambda x: actuator_geometry(model, x[0][0], x[0][1])),
        ("forward_dynamics", lambda x: forward_dynamics(model, *x[0], *x[1])),
        ("inverse_dynamics", lambda x: inverse_dynamics(model, *x[0], *x[2])),
        (
            "forward + inverse",
            lambda x: (
                forward_dynamics(model, *x[0], *x[1]),
                inverse_dynamics(model, *x[0], *x[2]),
            ),
        ),
    ]
    # one warm-up pass so the first case does not pay for cold caches
    for _, call in cases:
        for x in inputs[:100]:
            call(x)
    return [_measure(name, call, inputs, batches) for name, call in cases]
