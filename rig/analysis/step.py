"""Step-response figures: rise time, overshoot, settling time, steady-state error; peaks.

Every figure is reckoned against the commanded step, not against where the response
happened to end: the start level is the reference before the step, the target its
value after (the start plus the stated step size), and the step begins at the first
sample where the reference has left its start level, so a jerk-limited step (what the rig's
trajectory makes of a step command) is timed from the moment it was commanded.
Acceptance limits are written against the command; a response that ends short of
it shows that as its steady-state error, not as a smaller overshoot. (For a response
that ends on its target the figures are the textbook ones, MATLAB's stepinfo among
them.) Crossing times are interpolated linearly between samples.

- rise time: from the first time the response reaches 10 % of the step to the first
  time it reaches 90 % (None if it never does);
- overshoot: the largest excursion beyond the target in the step's direction, in % of
  the step size (0 when it never passes the target);
- settling time: from the step's start to the last time the response is outside the
  band ±band_fraction·|step| about the target (None if it is still outside at the end
  of the record, 0 if it never left the band);
- steady-state error: target minus the mean response over the last
  `steady_window_s` of the record, in the signal's unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.analysis.samples import checked_samples, checked_time

REFERENCE_TOLERANCE = 0.01
"""How far (a fraction of the step) the reference's end may be from start + step_size."""


@dataclass(frozen=True, slots=True)
class StepFigures:
    """The figures of one step (the module's docstring defines each)."""

    step_size: float  # signed, the signal's unit (e.g. rad)
    step_time_s: float  # when the reference left its start level
    rise_time_s: float | None
    overshoot_percent: float
    settling_time_s: float | None
    settling_band_fraction: float
    steady_state_error: float  # target minus the final mean, the signal's unit


@dataclass(frozen=True, slots=True)
class Peak:
    """A signal's largest magnitude: `value` is signed (the sample itself), at `time_s`."""

    value: float
    time_s: float


def _crossing_time(t: NDArray, e: NDArray, i: int, level: float) -> float:
    """The time between samples i-1 and i where e passes `level` (linear)."""
    if i == 0:
        return float(t[0])
    fraction = (level - e[i - 1]) / (e[i] - e[i - 1])
    return float(t[i - 1] + fraction * (t[i] - t[i - 1]))


def _first_reaching(t: NDArray, e: NDArray, level: float) -> float | None:
    reached = np.flatnonzero(e >= level)
    return None if reached.size == 0 else _crossing_time(t, e, int(reached[0]), level)


def step_figures(
    t_s: ArrayLike,
    reference: ArrayLike,
    measured: ArrayLike,
    *,
    step_size: float,
    settling_band_fraction: float = 0.02,
    steady_window_s: float,
) -> StepFigures:
    """The figures of the step of `step_size` (signed, the signals' unit) in `reference`,
    as `measured` answers it. ValueError, naming what was wrong, for mismatched
    lengths, non-finite samples, a reference that does not step by `step_size`, or a
    steady window longer than the record after the step."""
    t = checked_time("t_s", t_s, at_least=3)
    r = checked_samples("reference", reference, length=t.size)
    y = checked_samples("measured", measured, length=t.size)
    if not (math.isfinite(step_size) and step_size != 0.0):
        raise ValueError(f"step_size: expected a non-zero finite step, got {step_size!r}")
    if not (math.isfinite(settling_band_fraction) and 0.0 < settling_band_fraction < 1.0):
        raise ValueError(
            f"settling_band_fraction: expected a fraction in (0, 1), got {settling_band_fraction!r}"
        )
    start = float(r[0])
    target = start + step_size
    if abs(r[-1] - target) > REFERENCE_TOLERANCE * abs(step_size):
        raise ValueError(
            f"reference: ends at {r[-1]:.6g}, not the start {start:.6g} plus the step size "
            f"{step_size:.6g} (= {target:.6g})"
        )
    size = abs(step_size)
    moved = np.flatnonzero(np.abs(r - start) > 1e-9 * size)
    step_index = int(moved[0])  # r ends at the target, so it moved
    step_time = float(t[step_index])
    after = slice(step_index, None)
    ta = t[after]
    # progress toward the target in units of the step: 0 at the start, 1 on the target
    progress = (y[after] - start) / step_size
    t10 = _first_reaching(ta, progress, 0.1)
    t90 = _first_reaching(ta, progress, 0.9)
    rise = None if t10 is None or t90 is None else t90 - t10
    overshoot = max(0.0, float(np.max(progress)) - 1.0) * 100.0
    outside = np.flatnonzero(np.abs(progress - 1.0) > settling_band_fraction)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == progress.size - 1:
        settling = None
    else:
        last = int(outside[-1])
        # where |progress - 1| comes back to the band between samples last and last+1
        edge = 1.0 + math.copysign(settling_band_fraction, progress[last] - 1.0)
        e = progress[last : last + 2]
        fraction = (edge - e[0]) / (e[1] - e[0])
        settling = float(ta[last] + fraction * (ta[last + 1] - ta[last])) - step_time
    if not (math.isfinite(steady_window_s) and steady_window_s > 0.0):
        raise ValueError(f"steady_window_s: expected a positive time, got {steady_window_s!r}")
    if steady_window_s > t[-1] - step_time:
        raise ValueError(
            f"steady_window_s: {steady_window_s:g} s is longer than the record after the "
            f"step ({t[-1] - step_time:.6g} s)"
        )
    final = y[t >= t[-1] - steady_window_s]
    return StepFigures(
        step_size=float(step_size),
        step_time_s=step_time,
        rise_time_s=rise,
        overshoot_percent=overshoot,
        settling_time_s=settling,
        settling_band_fraction=float(settling_band_fraction),
        steady_state_error=float(target - final.mean()),
    )


def peak_abs(t_s: ArrayLike, values: ArrayLike) -> Peak:
    """The sample of largest magnitude and its time: the force and spool peaks of a
    step (the first such sample if several tie)."""
    t = checked_time("t_s", t_s, at_least=1)
    v = checked_samples("values", values, length=t.size)
    i = int(np.argmax(np.abs(v)))
    return Peak(value=float(v[i]), time_s=float(t[i]))
