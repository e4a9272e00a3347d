"""A frequency-response curve and the figures read from it: -3 dB bandwidth, -90° frequency.

A curve is gain (dB) and phase (degrees, measured minus reference, unwrapped along
frequency so that a growing lag stays negative past -180°) on increasing frequencies,
with a coherence per point. Its figures are interpolated between the two points that
bracket the crossing, linearly against log10(frequency): Bode curves are near-straight
on a log-frequency axis (a first-order roll-off is a straight line there at high
frequency), so a coarse stepped-sine grid reads closer to the truth than interpolating
in linear frequency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.analysis.samples import checked_samples
from rig.analysis.stepped_sine import SineResponse


def _frozen(array: NDArray) -> NDArray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """Gain and phase against frequency, one coherence per point.

    `coherence`: the magnitude-squared coherence of a swept-sine estimate, or for a
    stepped-sine series each point's power fraction (`SineResponse.power_fraction`,
    the same signal-to-total ratio taken over the whole band, so no larger). The arrays
    are read-only.
    """

    frequencies_hz: NDArray
    gain_db: NDArray
    phase_deg: NDArray
    coherence: NDArray

    def __post_init__(self) -> None:
        frequencies = _frozen(self.frequencies_hz)
        for name in ("frequencies_hz", "gain_db", "phase_deg", "coherence"):
            value = _frozen(getattr(self, name))
            if value.shape != frequencies.shape:
                raise ValueError(
                    f"{name}: shape {value.shape}, but frequencies_hz has {frequencies.shape}"
                )
            object.__setattr__(self, name, value)

    def above(self, coherence: float) -> FrequencyResponse:
        """The points whose coherence is at least `coherence`."""
        keep = self.coherence >= coherence
        return FrequencyResponse(
            self.frequencies_hz[keep], self.gain_db[keep], self.phase_deg[keep],
            self.coherence[keep],
        )  # fmt: skip


def unwrap_phase_deg(phase_deg: ArrayLike) -> NDArray:
    """Phase (degrees) along increasing frequency made continuous (numpy.unwrap, period
    360): each step between neighbours taken as the one within ±180°, the first point
    kept in (-180, 180]. Right while the true phase moves less than 180° between
    neighbouring points: a stepped-sine grid must be that dense."""
    phase = checked_samples("phase_deg", phase_deg)
    if phase.size == 0:
        return phase
    unwrapped = np.unwrap(phase, period=360.0)
    first = unwrapped[0]
    shift = 360.0 * math.floor((180.0 - first) / 360.0)  # first + shift in (-180, 180]
    return unwrapped + shift


def stepped_curve(responses: Sequence[SineResponse]) -> FrequencyResponse:
    """A stepped-sine series as a curve: sorted by frequency, phase unwrapped along it."""
    if not responses:
        raise ValueError("responses: an empty series, at least one frequency needed")
    ordered = sorted(responses, key=lambda r: r.frequency_hz)
    frequencies = np.array([r.frequency_hz for r in ordered])
    if np.any(np.diff(frequencies) <= 0.0):
        raise ValueError(f"responses: a frequency appears twice in {frequencies.tolist()}")
    return FrequencyResponse(
        frequencies_hz=frequencies,
        gain_db=np.array([r.gain_db for r in ordered]),
        phase_deg=unwrap_phase_deg([r.phase_deg for r in ordered]),
        coherence=np.array([r.power_fraction for r in ordered]),
    )


def _checked_curve(frequencies_hz: ArrayLike, values: ArrayLike, name: str):
    f = checked_samples("frequencies_hz", frequencies_hz)
    v = checked_samples(name, values, length=f.size, base="frequencies_hz")
    if f.size < 2:
        raise ValueError(f"frequencies_hz: {f.size} points, at least 2 needed to interpolate")
    if f[0] <= 0.0 or np.any(np.diff(f) <= 0.0):
        raise ValueError("frequencies_hz: expected positive, strictly increasing frequencies")
    return f, v


def _first_crossing_below(f: NDArray, v: NDArray, level: float) -> float | None:
    """The first frequency where v falls to `level` from above, interpolated in log f."""
    below = np.flatnonzero(v <= level)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return None  # handled by the callers, which name their own fault
    fraction = (v[i - 1] - level) / (v[i - 1] - v[i])
    log_f = math.log10(f[i - 1]) + fraction * (math.log10(f[i]) - math.log10(f[i - 1]))
    return 10.0**log_f


def bandwidth_hz(
    frequencies_hz: ArrayLike,
    gain_db: ArrayLike,
    *,
    drop_db: float = 3.0,
    low_frequency_gain_db: float | None = None,
) -> float | None:
    """The first frequency (Hz) where the gain falls `drop_db` below the low-frequency
    gain (None: the curve's gain at its lowest frequency), interpolated in log frequency;
    None if the curve never falls that far. A resonant peak on the way is passed over:
    the figure is where the gain first drops through the level from above."""
    f, g = _checked_curve(frequencies_hz, gain_db, "gain_db")
    reference = float(g[0]) if low_frequency_gain_db is None else float(low_frequency_gain_db)
    level = reference - drop_db
    if g[0] <= level:
        raise ValueError(
            f"gain_db: {g[0]:.3g} dB at the lowest frequency ({f[0]:g} Hz) is already "
            f"{drop_db:g} dB below the low-frequency gain {reference:.3g} dB"
        )
    return _first_crossing_below(f, g, level)


def phase_crossing_hz(
    frequencies_hz: ArrayLike, phase_deg: ArrayLike, *, crossing_deg: float = -90.0
) -> float | None:
    """The first frequency (Hz) where the phase, unwrapped along frequency, falls to
    `crossing_deg` (the -90° frequency by default), interpolated in log frequency; None
    if it never does."""
    f, phase = _checked_curve(frequencies_hz, phase_deg, "phase_deg")
    unwrapped = unwrap_phase_deg(phase)
    if unwrapped[0] <= crossing_deg:
        raise ValueError(
            f"phase_deg: {unwrapped[0]:.3g}° at the lowest frequency ({f[0]:g} Hz) is "
            f"already at or past {crossing_deg:g}°"
        )
    return _first_crossing_below(f, unwrapped, crossing_deg)
