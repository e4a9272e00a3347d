"""Hysteresis from a triangle (or a slow sine): the loop of the measured angle against
the reference, its width, the dead band it shows and its gain.

Method: the samples are split into the up and the down strokes by the sign of the
reference's step (the reference is the commanded trajectory, free of noise; samples
where it stands still, a hold at a corner, belong to neither). The reference range both
strokes cover is cut into `levels` equal bins, and each stroke's branch is the mean of
the measured angle in each bin (over every cycle in the record), moved to the bin's
centre along the loop's gain (numpy.bincount; the mean is what beats the noise down:
σ/√n per bin). Figures:

- `width_rad`: the largest difference down - up between the branches at equal
  reference over the levels, taken in magnitude (for a loop that lags, the down branch
  lies above the up one). Each bin's difference carries the noise σ·√(2/n): with a
  few hundred samples per bin that bias of the maximum is a few % of σ;
- `gain`: the slope of the loop's mid-line, (up + down)/2, against the reference
  (numpy.polyfit, degree 1) over the middle half of the levels, where the strokes are
  steady (near a reversal the branches close in, and a lag's mid-line bends);
- `dead_band_rad`: the reference travel lost at a reversal, the loop's horizontal
  width: the mean width over the middle half of the levels divided by the gain. For a
  backlash (play) it is the play itself; a lag shows one too (its width over its slope),
  so read it beside the loop's shape, which the branches give.

A first-order lag τ driven by a triangle of rate ±v and amplitude A (in its periodic
state) has the loop width 2vτ(1 - sech(A/(vτ))) at its centre, its largest
(tests/test_analysis_hysteresis.py derives it and holds the analysis to it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.analysis.samples import checked_samples, checked_time

MIN_LEVELS = 4
MIN_PER_LEVEL = 2
"""Each stroke needs this many samples in every bin, or its mean there is not one."""


def _frozen(array: NDArray) -> NDArray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Hysteresis:
    """The loop: each branch at the `levels_rad` (bin centres, the reference's), and its
    figures (the module's docstring defines each). The arrays are read-only."""

    levels_rad: NDArray
    up_rad: NDArray  # the up stroke's mean measured angle at each level
    down_rad: NDArray
    width_rad: float
    width_at_rad: float  # the level where the width is largest
    dead_band_rad: float
    gain: float
    up_samples: int
    down_samples: int

    def __post_init__(self) -> None:
        for name in ("levels_rad", "up_rad", "down_rad"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))


def _branch(
    edges: NDArray, r: NDArray, y: NDArray, gain: float, stroke: str
) -> tuple[NDArray, NDArray]:
    """The mean of y in each bin, moved to the bin's centre along `gain`, and the
    count of samples per bin."""
    inside = (r >= edges[0]) & (r <= edges[-1])
    r, y = r[inside], y[inside]
    index = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, edges.size - 2)
    levels = edges.size - 1
    count = np.bincount(index, minlength=levels)
    if np.any(count < MIN_PER_LEVEL):
        empty = int(np.flatnonzero(count < MIN_PER_LEVEL)[0])
        raise ValueError(
            f"levels: {levels} levels leave the {stroke} stroke {int(count[empty])} samples "
            f"at level {empty} ({edges[empty]:.6g} to {edges[empty + 1]:.6g} rad), at least "
            f"{MIN_PER_LEVEL} needed; use fewer levels or a slower triangle"
        )
    centres = 0.5 * (edges[:-1] + edges[1:])
    mean_r = np.bincount(index, weights=r, minlength=levels) / count
    mean_y = np.bincount(index, weights=y, minlength=levels) / count
    return mean_y + gain * (centres - mean_r), count


def hysteresis(
    t_s: ArrayLike, reference_rad: ArrayLike, measured_rad: ArrayLike, *, levels: int = 40
) -> Hysteresis:
    """The loop of `measured_rad` against `reference_rad` (a triangle or a slow sine,
    at times `t_s`, s) on `levels` bins of the reference range both strokes cover.
    Pass the strokes only (leave out the approach and any transient). ValueError,
    naming what was wrong, for mismatched lengths, non-finite samples, a reference
    with no up or no down stroke, too few levels, or a level a stroke leaves empty."""
    t = checked_time("t_s", t_s)
    r = checked_samples("reference_rad", reference_rad, length=t.size)
    y = checked_samples("measured_rad", measured_rad, length=t.size)
    if isinstance(levels, bool) or not isinstance(levels, int | np.integer) or levels < MIN_LEVELS:
        raise ValueError(
            f"levels: expected a whole number of at least {MIN_LEVELS}, got {levels!r}"
        )
    # a sample belongs to the stroke of the reference's step into it (the first to the
    # stroke of the step out of it)
    step = np.diff(r)
    step = np.concatenate((step[:1], step))
    scale = max(float(np.ptp(r)), 1e-300)
    up = step > 1e-12 * scale
    down = step < -1e-12 * scale
    if not np.any(up) or not np.any(down):
        raise ValueError(
            "reference_rad: expected both an up and a down stroke (a triangle or a sine), "
            f"found {int(np.count_nonzero(up))} samples rising and "
            f"{int(np.count_nonzero(down))} falling"
        )
    low = max(float(r[up].min()), float(r[down].min()))
    high = min(float(r[up].max()), float(r[down].max()))
    if not low < high:
        raise ValueError("reference_rad: the up and the down strokes cover no common range")
    # the loop's overall slope first, to move each bin's mean to its centre
    slope = float(np.polyfit(r[up | down], y[up | down], 1)[0])
    edges = np.linspace(low, high, levels + 1)
    up_branch, up_count = _branch(edges, r[up], y[up], slope, "up")
    down_branch, down_count = _branch(edges, r[down], y[down], slope, "down")
    centres = 0.5 * (edges[:-1] + edges[1:])
    middle = slice(levels // 4, levels - levels // 4)
    gain = float(np.polyfit(centres[middle], 0.5 * (up_branch + down_branch)[middle], 1)[0])
    difference = down_branch - up_branch
    widest = int(np.argmax(np.abs(difference)))
    mean_width = float(np.mean(np.abs(difference[middle])))
    return Hysteresis(
        levels_rad=centres,
        up_rad=up_branch,
        down_rad=down_branch,
        width_rad=float(abs(difference[widest])),
        width_at_rad=float(centres[widest]),
        dead_band_rad=mean_width / abs(gain) if gain != 0.0 else math.inf,
        gain=gain,
        up_samples=int(up_count.sum()),
        down_samples=int(down_count.sum()),
    )
