"""Drift at hold: over a stated hold, the drift rate, the peak-to-peak and the RMS about it.

Method: a least-squares straight line (numpy.linalg.lstsq onto a constant and the time
from the hold's middle) through the measured angle over the hold. Its slope is the drift
rate, the estimator of a linear drift that white noise does not bias; its standard error
from the residual, s·√(1/Σ(t - t̄)²) with s² = Σe²/(N - 2), is stated beside it
(`drift_std_error_rad_s`), as the stepped sine's bound is. The residual's RMS is the
noise about the trend (sensor noise, quantization, limit cycling of the loop); the
peak-to-peak is the raw span of the samples over the hold, trend and noise together,
what a dial would show. A drift that moves the angle less than one 96 µrad count over
the hold, with noise well under a count, sits on the quantizer's staircase: its slope
is then the quantizer's, not the platform's, and is read as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rig.analysis.samples import checked_samples, checked_time

MIN_SAMPLES = 3
"""A line has two parameters; one more to judge it by."""


@dataclass(frozen=True, slots=True)
class DriftFigures:
    """The measured angle over one hold (the module's docstring defines each)."""

    start_s: float
    hold_s: float  # the stated hold
    samples: int
    mean_rad: float
    drift_rate_rad_s: float
    drift_std_error_rad_s: float  # 1-sigma, from the residual (white noise assumed)
    peak_to_peak_rad: float
    rms_about_trend_rad: float

    @property
    def drift_rate_deg_s(self) -> float:
        return math.degrees(self.drift_rate_rad_s)


def drift_at_hold(
    t_s: ArrayLike, measured_rad: ArrayLike, *, start_s: float, hold_s: float
) -> DriftFigures:
    """The drift figures of `measured_rad` over the hold of `hold_s` seconds from
    `start_s` (samples with start_s <= t <= start_s + hold_s). ValueError, naming what
    was wrong, for mismatched lengths, non-finite samples, a hold that is not positive,
    a hold the record does not cover, or fewer than 3 samples in it."""
    t = checked_time("t_s", t_s)
    y = checked_samples("measured_rad", measured_rad, length=t.size)
    if not (math.isfinite(hold_s) and hold_s > 0.0):
        raise ValueError(f"hold_s: expected a positive time, got {hold_s!r}")
    if not math.isfinite(start_s):
        raise ValueError(f"start_s: expected a finite time, got {start_s!r}")
    end_s = start_s + hold_s
    slack = 0.5 * float(np.median(np.diff(t)))  # a hold may end on the last sample, rounded
    if start_s < t[0] - slack or end_s > t[-1] + slack:
        raise ValueError(
            f"hold_s: the hold {start_s:.6g} s to {end_s:.6g} s is not within the record "
            f"({t[0]:.6g} s to {t[-1]:.6g} s)"
        )
    held = (t >= start_s - slack) & (t <= end_s + slack)
    count = int(np.count_nonzero(held))
    if count < MIN_SAMPLES:
        raise ValueError(f"too few samples: {count} in the hold, at least {MIN_SAMPLES} needed")
    th, yh = t[held], y[held]
    centred = th - th.mean()
    design = np.column_stack((np.ones_like(th), centred))
    params, _, _, _ = np.linalg.lstsq(design, yh, rcond=None)
    residual = yh - design @ params
    spread = float(centred @ centred)
    variance = float(residual @ residual) / (count - 2)
    return DriftFigures(
        start_s=float(start_s),
        hold_s=float(hold_s),
        samples=count,
        mean_rad=float(params[0]),
        drift_rate_rad_s=float(params[1]),
        drift_std_error_rad_s=math.sqrt(variance / spread) if spread > 0.0 else math.inf,
        peak_to_peak_rad=float(np.ptp(yh)),
        rms_about_trend_rad=float(np.sqrt(np.mean(residual**2))),
    )
