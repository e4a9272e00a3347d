"""A hold test's analysis (`analyse_hold`): per axis, the drift rate with its standard
error, the peak-to-peak and the RMS about the trend (`rig.analysis.drift_at_hold`),
over the program's `<item> hold` segment after its first `settle_s`.

What: `q_meas` on each axis (a hold has a point, not an axis); samples with no valid
measurement (NaN) are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.analysis import DriftFigures, drift_at_hold
from rig.characterise.plan import HoldPlan
from rig.characterise.samples import Samples
from rig.characterise.triangle import MRAD, axis_signals, item_segment

MEASURED = "q_meas (the transducer's angle) on each axis, over the hold after settle_s"


@dataclass(frozen=True, slots=True)
class DriftRow:
    axis: str
    mean_mrad: float
    drift_rate_mrad_s: float
    drift_std_error_mrad_s: float
    peak_to_peak_mrad: float
    rms_about_trend_mrad: float


@dataclass(frozen=True)
class HoldResult:
    plan: HoldPlan
    rows: tuple[DriftRow, ...]  # alpha, beta
    figures: tuple[DriftFigures, ...]
    window: tuple[int, int]  # the hold segment's [start, stop) in the samples


def analyse_hold(plan: HoldPlan, samples: Samples) -> HoldResult:
    start, stop = item_segment(samples, "hold")
    rows, figures = [], []
    for index, name in ((0, "alpha"), (1, "beta")):
        t, _, meas = axis_signals(samples, start, stop, index)
        begin = float(t[0]) + plan.settle_s
        d = drift_at_hold(t, meas, start_s=begin, hold_s=float(t[-1]) - begin)
        figures.append(d)
        rows.append(
            DriftRow(
                name, d.mean_rad / MRAD, d.drift_rate_rad_s / MRAD,
                d.drift_std_error_rad_s / MRAD, d.peak_to_peak_rad / MRAD,
                d.rms_about_trend_rad / MRAD,
            )
        )  # fmt: skip
    return HoldResult(plan, tuple(rows), tuple(figures), (start, stop))
