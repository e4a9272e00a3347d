"""The response over a band, from a swept-sine (chirp) record: H1 estimate and coherence.

Method: Welch-averaged spectra from scipy.signal (`welch` for the two auto spectra,
`csd` for the cross spectrum), the H1
estimate H = P_xy / P_xx and the magnitude-squared coherence |P_xy|² / (P_xx·P_yy), what
scipy.signal.coherence returns for the same segments (tests/test_analysis_swept.py holds
the two equal; it is computed here from the spectra already in hand). scipy.signal is
the well-kept implementation of these estimators; nothing here is a hand-written
transform. H1 is the estimator that noise on the measured angle does not bias (it only
raises the variance and lowers the coherence); the reference is the commanded
trajectory, free of measurement noise.

Window and segments: Hann windows of `segment_s` seconds with 50 % overlap (Welch's
standard: Hann at half overlap weighs every sample about equally, and its side lobes
fall fast, so a strong low-frequency component does not leak into the quiet high
bins), each segment detrended linearly (an offset or a slow drift of the platform
leaves the estimate). The resolution is 1 / segment_s: choose segments several times
longer than the slowest period of interest, and short enough that the sweep gives
several segments. A chirp is not stationary; each frequency is excited in only some
segments, which the averaging weighs by their energy, so a point is as good as its
coherence says: read the curve where the coherence is high. Bins the reference hardly
excites (its spectrum `excitation_floor_db` below its peak) are left out: there H1 is
a ratio of window leakage, and a noise-free record (a simulation) shows a coherence of
1 in them all the same.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike

from rig.analysis.response import FrequencyResponse, unwrap_phase_deg
from rig.analysis.samples import checked_samples, checked_time, uniform_rate_hz

WINDOW = "hann"
OVERLAP_FRACTION = 0.5
MIN_SEGMENTS = 2
"""Fewer segments than this and there is no average: the coherence of one segment is 1
whatever the noise, so it would state a confidence it does not have."""


def tiled_segment_s(segment_s: float, t_s: ArrayLike) -> float:
    """The Welch segment nearest `segment_s` whose half-overlapping segments tile the
    record: scipy.signal drops a last segment the record does not fill, and of a chirp
    that is its top frequencies. An even number of samples (the overlap exactly half),
    at least two segments."""
    t = np.asarray(t_s, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t)))
    n = t.size
    wanted = max(segment_s * rate, 8.0)
    segments = max(round(2.0 * n / wanted) - 1, 2)
    samples = 2 * (n // (segments + 1))
    return samples / rate


def swept_response(
    t_s: ArrayLike,
    reference: ArrayLike,
    measured: ArrayLike,
    *,
    segment_s: float,
    band_hz: tuple[float, float] | None = None,
    excitation_floor_db: float = -60.0,
) -> FrequencyResponse:
    """H1 gain (dB), phase (degrees, measured minus reference, unwrapped over the band)
    and coherence of `measured` against `reference`, uniformly sampled at `t_s` (s).

    `segment_s` is the Welch segment's length (s): segments that do not tile the
    record leave its end out, a chirp's top frequencies (`tiled_segment_s` gives the
    nearest length that tiles it); `band_hz` (low, high) the points
    kept (None: every bin above DC), the phase unwrapped within it; bins where the
    reference's spectrum is more than -`excitation_floor_db` dB below its peak are left
    out (the module's docstring says why). ValueError, naming
    what was wrong, for mismatched lengths, non-finite samples, a time base that is not
    uniform, or a record shorter than two segments.
    """
    t = checked_time("t_s", t_s)
    x = checked_samples("reference", reference, length=t.size)
    y = checked_samples("measured", measured, length=t.size)
    rate_hz = uniform_rate_hz("t_s", t)
    if not (math.isfinite(segment_s) and segment_s > 0.0):
        raise ValueError(f"segment_s: expected a positive length, got {segment_s!r}")
    per_segment = round(segment_s * rate_hz)
    overlap = round(per_segment * OVERLAP_FRACTION)
    segments = (t.size - overlap) // max(per_segment - overlap, 1) if per_segment > 0 else 0
    if per_segment < 8 or segments < MIN_SEGMENTS:
        raise ValueError(
            f"segment_s: {segment_s:g} s segments give {segments} segment(s) of "
            f"{per_segment} samples in a {t.size / rate_hz:.3g} s record; at least "
            f"{MIN_SEGMENTS} segments of 8 samples needed"
        )
    spectra = dict(
        fs=rate_hz, window=WINDOW, nperseg=per_segment, noverlap=overlap, detrend="linear"
    )
    frequencies, pxx = scipy.signal.welch(x, **spectra)
    _, pyy = scipy.signal.welch(y, **spectra)
    _, pxy = scipy.signal.csd(x, y, **spectra)  # conj(X)·Y: the phase of y against x
    low, high = (0.0, math.inf) if band_hz is None else band_hz
    if not low < high:
        raise ValueError(f"band_hz: expected (low, high) with low < high, got {band_hz!r}")
    floor = float(np.max(pxx)) * 10.0 ** (excitation_floor_db / 10.0)
    keep = (frequencies > 0.0) & (frequencies >= low) & (frequencies <= high)
    keep &= (pxx > 0.0) & (pxx >= floor)
    if not np.any(keep):
        raise ValueError(f"band_hz: no frequency bin with excitation within {band_hz!r}")
    h1 = pxy[keep] / pxx[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        coherence = np.abs(pxy[keep]) ** 2 / (pxx[keep] * pyy[keep])
    coherence = np.nan_to_num(coherence, nan=0.0)
    with np.errstate(divide="ignore"):
        gain_db = 20.0 * np.log10(np.abs(h1))
    return FrequencyResponse(
        frequencies_hz=frequencies[keep],
        gain_db=gain_db,
        phase_deg=unwrap_phase_deg(np.degrees(np.angle(h1))),
        coherence=coherence,
    )
