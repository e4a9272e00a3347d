"""A triangle test's analysis: the slew rate each way (`analyse_slew`: the peak of the
measured slope and its median over the constant-rate strokes, beside the reference's)
and the hysteresis loop (`analyse_hysteresis`: its width, dead band and gain), through
`rig.analysis.slew_rate` and `rig.analysis.hysteresis`; `analyse_triangle`, both.

What against what: on the tested axis, `q_meas` against `q_ref`, over the program's
`<item> triangle` segment (not its approach or its stop). The slope is the least-squares
one over the plan's `window_s`. The hysteresis loop is read over the cycles after the
first when there are two or more (the first holds the transient after the approach):
whole periods of the formula, the segment's span over its cycles. Samples with no valid
measurement (NaN) are left out of the loop; the slope needs a uniform time base, so for
it they are filled by linear interpolation (as a swept response's are), as is a cycle
missing from the record, counted in `filled` (live, a transducer frame late over a
loaded host leaves a few; lockstep none).

Which rate a limit is held to: the peak is the largest of a stroke's few hundred noisy
slopes, biased up by a few of their standard errors (`rig.analysis.slew`); the median
over the strokes is the rate the platform holds, what a minimum-rate limit asks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.analysis import Hysteresis, SlewRate, hysteresis, slew_rate
from rig.characterise.fr import AnalysisError
from rig.characterise.plan import TrianglePlan
from rig.characterise.samples import Samples, item_of, segment_runs

MEASURED = "q_meas (the transducer's angle) against q_ref (the triangle's formula)"
MRAD = 1e-3


@dataclass(frozen=True, slots=True)
class SlewRow:
    """One direction of the slew (rad/s, as magnitudes): the measured slope's peak and
    its median over the constant-rate strokes (`stroke_rad_s`, of `stroke_samples`
    samples), beside the reference's peak."""

    direction: str  # rising or falling
    measured_rad_s: float
    reference_rad_s: float
    stroke_rad_s: float
    stroke_samples: int


@dataclass(frozen=True, slots=True)
class HysteresisRow:
    width_mrad: float
    width_at_mrad: float
    dead_band_mrad: float
    gain: float


@dataclass(frozen=True)
class SlewResult:
    plan: TrianglePlan
    rows: tuple[SlewRow, ...]  # rising, falling
    figures: SlewRate
    window: tuple[int, int]  # the triangle segment's [start, stop) in the samples
    filled: int = 0  # samples interpolated onto the uniform time base


@dataclass(frozen=True)
class HysteresisResult:
    plan: TrianglePlan
    row: HysteresisRow
    loop: Hysteresis
    signals: tuple[np.ndarray, np.ndarray, np.ndarray]  # (t, q_ref, q_meas) of the loop


@dataclass(frozen=True)
class TriangleResult:
    plan: TrianglePlan
    slew: SlewResult
    hysteresis: HysteresisResult | None
    note: str  # why there is no hysteresis loop ("" when there is)


def item_segment(samples: Samples, phase: str) -> tuple[int, int]:
    """The one run of the program's `<item> phase` segment (not the rest after it, a
    bare `hold`); AnalysisError when there is not exactly one."""
    runs = [
        r
        for r in segment_runs(samples.segment, phase)
        if item_of(samples.segment[r[0]]) is not None
    ]
    if len(runs) != 1:
        raise AnalysisError(f"{len(runs)} {phase} segments in the run, 1 planned")
    return runs[0]


def axis_signals(samples: Samples, start: int, stop: int, axis: int):
    """(t, q_ref, q_meas) on `axis` over [start, stop), the samples without a valid
    measurement left out."""
    t = samples.t[start:stop]
    ref = samples.q_ref[start:stop, axis]
    meas = samples.q_meas[start:stop, axis]
    valid = np.isfinite(meas)
    return t[valid], ref[valid], meas[valid]


def uniform_signals(samples: Samples, start: int, stop: int, axis: int):
    """(t, q_ref, q_meas, filled) on `axis` over [start, stop) on a uniform time base:
    as recorded when every cycle is there with a valid measurement, else on the grid of
    the median step, the missing and the invalid samples linearly interpolated
    (`filled`: how many)."""
    t = samples.t[start:stop]
    ref = samples.q_ref[start:stop, axis]
    meas = samples.q_meas[start:stop, axis]
    valid = np.isfinite(meas)
    if t.size < 2:
        return t[valid], ref[valid], meas[valid], 0
    step = float(np.median(np.diff(t)))
    count = round(float(t[-1] - t[0]) / step) + 1
    if count == t.size and valid.all():
        return t, ref, meas, 0
    if np.count_nonzero(valid) < 2:
        raise AnalysisError(f"{np.count_nonzero(valid)} valid measurements in the segment")
    grid = t[0] + step * np.arange(count)
    filled = count - int(np.count_nonzero(valid))
    return grid, np.interp(grid, t, ref), np.interp(grid, t[valid], meas[valid]), filled


def analyse_slew(plan: TrianglePlan, samples: Samples) -> SlewResult:
    start, stop = item_segment(samples, "triangle")
    t, ref, meas, filled = uniform_signals(samples, start, stop, plan.axis.index)
    s = slew_rate(t, ref, meas, window_s=plan.window_s)
    rows = (
        SlewRow(
            "rising", s.measured.rising_rad_s, s.reference.rising_rad_s,
            s.measured_stroke.rising_rad_s, s.measured_stroke.rising_samples,
        ),
        SlewRow(
            "falling", -s.measured.falling_rad_s, -s.reference.falling_rad_s,
            -s.measured_stroke.falling_rad_s, s.measured_stroke.falling_samples,
        ),
    )  # fmt: skip
    return SlewResult(plan, rows, s, (start, stop), filled)


def analyse_hysteresis(plan: TrianglePlan, samples: Samples) -> HysteresisResult:
    start, stop = item_segment(samples, "triangle")
    t, ref, meas = axis_signals(samples, start, stop, plan.axis.index)
    if plan.cycles >= 2:  # the first cycle left out: the transient after the approach
        period = (t[-1] - t[0]) / plan.cycles  # whole periods of the formula
        keep = t >= t[0] + period
        t, ref, meas = t[keep], ref[keep], meas[keep]
    h = hysteresis(t, ref, meas, levels=plan.levels)
    row = HysteresisRow(h.width_rad / MRAD, h.width_at_rad / MRAD, h.dead_band_rad / MRAD, h.gain)
    return HysteresisResult(plan, row, h, (t, ref, meas))


def analyse_triangle(plan: TrianglePlan, samples: Samples) -> TriangleResult:
    """Both: the slew rate and, where the triangle gives one, the hysteresis loop (a
    loop the samples do not make, too few per level, is a `note` instead)."""
    slew = analyse_slew(plan, samples)
    try:
        return TriangleResult(plan, slew, analyse_hysteresis(plan, samples), "")
    except ValueError as exc:
        return TriangleResult(plan, slew, None, f"no hysteresis loop: {exc}")
