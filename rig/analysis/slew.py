"""Slew rate: the peak rate of the measured angle over a record, beside the reference's,
and its median over the strokes' constant-rate parts.

Method: a Savitzky-Golay first derivative (scipy.signal.savgol_filter, deriv=1,
polyorder=1) over a centred window of `window_s`: at every sample, the least-squares
slope of a straight line through the samples within ±window_s/2 of it. A raw first
difference divides the angle's noise by one sample interval: at 1 kHz, 96 µrad
quantization alone (σ = 96/√12 ≈ 28 µrad) gives a rate noise of √2·28 µrad·1000/s
≈ 0.04 rad/s per sample, and the peak of such a record is mostly noise. The
least-squares slope over N samples of interval Δt has the standard error
σ·√(12 / (N(N² - 1)))/Δt for white angle noise σ (`noise_gain_per_s` is that factor),
≈ 0.036·σ/Δt at N = 21 (a 20 ms window), and it is unbiased on a straight stroke: a
ramp's rate is recovered exactly, noise aside. The window rounds a triangle's
corners (within window_s/2 of a reversal the slope is lower), so it must be shorter
than a stroke; the reference goes through the same filter, so the two peaks are
compared like with like. The quantization of a stroke moving a count or more per
window behaves as that white noise; a creep slower than that is a drift, not a slew
(`rig.analysis.drift`).

Peaks are read per direction (an actuator's extending and retracting rates differ:
the piston's two areas), and of either sign as `peak`.

The peak of a noisy slope is biased up: it is the largest of many windows, each off by
its standard error (at 1 kHz, a 20 ms window and ~30 µrad of angle noise, ~1 mrad/s
each; the largest of a stroke's few hundred, ~3 of them). What a minimum-rate limit
asks, the rate the platform holds on a stroke, is the median (`stroke`): of the
measured slope over the samples where the reference's own slope is at its stroke rate
(within `STROKE_TOLERANCE` of its peak in that direction: the window wholly on a
constant-rate stroke, turnarounds and their window's reach left out). The median is
unbiased by white noise and holds against the lag after each reversal (the measured
angle turns later than the reference: a few samples of each stroke, not half of it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from rig.analysis.samples import checked_samples, checked_time, uniform_rate_hz

MIN_WINDOW_SAMPLES = 3
"""A slope needs two samples; three is the shortest centred window."""


@dataclass(frozen=True, slots=True)
class Rate:
    """One signal's rates (rad/s; deg/s beside): the largest rising and falling ones
    (`rising_rad_s` >= 0 >= `falling_rad_s`; 0 when it never moves that way) and their
    times, and `peak_rad_s`, the larger in magnitude (signed)."""

    rising_rad_s: float
    rising_time_s: float
    falling_rad_s: float
    falling_time_s: float

    @property
    def peak_rad_s(self) -> float:
        return self.rising_rad_s if self.rising_rad_s >= -self.falling_rad_s else self.falling_rad_s

    @property
    def peak_deg_s(self) -> float:
        return math.degrees(self.peak_rad_s)

    @property
    def rising_deg_s(self) -> float:
        return math.degrees(self.rising_rad_s)

    @property
    def falling_deg_s(self) -> float:
        return math.degrees(self.falling_rad_s)


STROKE_TOLERANCE = 1e-3
"""A sample is on a constant-rate stroke where the reference's slope is within this
fraction of its peak in that direction."""


@dataclass(frozen=True, slots=True)
class StrokeRate:
    """The median rate (rad/s) of a signal over the strokes' constant-rate parts, each
    direction (`rising_rad_s` >= 0 >= `falling_rad_s`; NaN when no sample is on a stroke
    that way), and the samples each median is of."""

    rising_rad_s: float
    falling_rad_s: float
    rising_samples: int
    falling_samples: int


@dataclass(frozen=True, slots=True)
class SlewRate:
    """The measured angle's rates and the reference's, through the same derivative; and
    the medians over the constant-rate strokes (`measured_stroke`, `reference_stroke`)."""

    measured: Rate
    reference: Rate
    window_s: float  # the derivative's window as used (an odd number of samples)
    window_samples: int
    noise_gain_per_s: float  # the rate's standard error (rad/s) per rad of white angle noise
    measured_stroke: StrokeRate
    reference_stroke: StrokeRate


def rate_rad_s(t_s: NDArray, angle_rad: NDArray, window_samples: int) -> NDArray:
    """The least-squares slope (rad/s) over a centred window of `window_samples` (odd)
    at every sample; at the ends, the slope of the first or last whole window."""
    step_s = float(t_s[-1] - t_s[0]) / (t_s.size - 1)
    return scipy.signal.savgol_filter(
        angle_rad, window_samples, polyorder=1, deriv=1, delta=step_s, mode="interp"
    )


def _rate(t: NDArray, rate: NDArray) -> Rate:
    high, low = int(np.argmax(rate)), int(np.argmin(rate))
    return Rate(
        rising_rad_s=max(float(rate[high]), 0.0),
        rising_time_s=float(t[high]),
        falling_rad_s=min(float(rate[low]), 0.0),
        falling_time_s=float(t[low]),
    )


def _stroke(rate: NDArray, on_rising: NDArray, on_falling: NDArray) -> StrokeRate:
    def median(on: NDArray) -> float:
        return float(np.median(rate[on])) if np.any(on) else math.nan

    return StrokeRate(
        median(on_rising), median(on_falling),
        int(np.count_nonzero(on_rising)), int(np.count_nonzero(on_falling)),
    )  # fmt: skip


def slew_rate(
    t_s: ArrayLike,
    reference_rad: ArrayLike,
    measured_rad: ArrayLike,
    *,
    window_s: float,
    start_s: float | None = None,
    end_s: float | None = None,
) -> SlewRate:
    """The peak rates of `measured_rad` and `reference_rad` (uniformly sampled at `t_s`,
    s), each the least-squares slope over a centred `window_s` (rounded to an odd number
    of samples, at least 3), read between `start_s` and `end_s` (None: the record's
    ends; the slope is taken on the whole record, so a window near those bounds still
    sees its neighbours). ValueError, naming what was wrong, for mismatched lengths,
    non-finite samples, a time base that is not uniform, a window shorter than 3
    samples or longer than the record, or bounds outside it."""
    t = checked_time("t_s", t_s, at_least=MIN_WINDOW_SAMPLES)
    x = checked_samples("reference_rad", reference_rad, length=t.size)
    y = checked_samples("measured_rad", measured_rad, length=t.size)
    rate_hz = uniform_rate_hz("t_s", t)
    if not (math.isfinite(window_s) and window_s > 0.0):
        raise ValueError(f"window_s: expected a positive time, got {window_s!r}")
    samples = 2 * round(0.5 * window_s * rate_hz) + 1  # odd, centred
    if samples < MIN_WINDOW_SAMPLES:
        raise ValueError(
            f"window_s: {window_s:g} s is {window_s * rate_hz:.3g} samples at {rate_hz:.6g} Hz, "
            f"at least {MIN_WINDOW_SAMPLES} needed"
        )
    if samples > t.size:
        raise ValueError(
            f"window_s: {window_s:g} s ({samples} samples) is longer than the record "
            f"({t.size} samples)"
        )
    start = t[0] if start_s is None else start_s
    end = t[-1] if end_s is None else end_s
    read = (t >= start) & (t <= end)
    if not (math.isfinite(start) and math.isfinite(end) and start < end) or not np.any(read):
        raise ValueError(
            f"start_s, end_s: ({start_s!r}, {end_s!r}) select no samples of the record "
            f"({t[0]:.6g} s to {t[-1]:.6g} s)"
        )
    step_s = 1.0 / rate_hz
    measured_rate = rate_rad_s(t, y, samples)[read]
    reference_rate = rate_rad_s(t, x, samples)[read]
    reference = _rate(t[read], reference_rate)
    # on a stroke: the reference's slope at its peak that way; a direction it never
    # moves (its peak there 0, or a rounding's 1e-15 beside the other's) has none
    up, down = reference.rising_rad_s, reference.falling_rad_s
    floor = 1e-9 * max(up, -down)
    rising = (up > floor) & (np.abs(reference_rate - up) <= STROKE_TOLERANCE * up)
    falling = (-down > floor) & (np.abs(reference_rate - down) <= STROKE_TOLERANCE * -down)
    return SlewRate(
        measured=_rate(t[read], measured_rate),
        reference=reference,
        window_s=(samples - 1) * step_s,
        window_samples=samples,
        noise_gain_per_s=math.sqrt(12.0 / (samples * (samples**2 - 1))) / step_s,
        measured_stroke=_stroke(measured_rate, rising, falling),
        reference_stroke=_stroke(reference_rate, rising, falling),
    )
