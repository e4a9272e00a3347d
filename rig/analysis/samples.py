"""The checks every analysis applies to its input arrays, one place for their messages.

A recording handed to an analysis is checked before any arithmetic: one-dimensional,
the same length as its time base, every sample finite, time strictly increasing. Each
failure is a ValueError that names the array and what was wrong with it, so that a
frequency-response or step test on a broken recording says why it gave no figure
instead of returning NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def checked_samples(
    name: str, values: ArrayLike, *, length: int | None = None, base: str = "the time base"
) -> NDArray:
    """`values` as a 1-D float array, or ValueError naming `name` and the fault.

    `length`, when given, is the length it must have: that of `base` (its time base, or
    the frequencies of a curve).
    """
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of samples, got shape {array.shape}")
    if length is not None and array.size != length:
        raise ValueError(
            f"{name}: {array.size} samples, but {base} has {length} (mismatched lengths)"
        )
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(
            f"{name}: {bad.size} non-finite samples (NaN or inf), the first at index {bad[0]}"
        )
    return array


def checked_time(name: str, t_s: ArrayLike, *, at_least: int = 2) -> NDArray:
    """A time base (s): 1-D, finite, strictly increasing, at least `at_least` samples."""
    t = checked_samples(name, t_s)
    if t.size < at_least:
        raise ValueError(f"{name}: {t.size} samples, at least {at_least} needed")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        index = int(np.flatnonzero(steps <= 0.0)[0])
        raise ValueError(
            f"{name}: time must increase strictly; sample {index + 1} ({t[index + 1]!r} s) "
            f"does not follow sample {index} ({t[index]!r} s)"
        )
    return t


def uniform_rate_hz(name: str, t_s: NDArray, *, jitter_fraction: float = 0.01) -> float:
    """The sample rate (Hz) of a uniformly sampled time base, or ValueError.

    Spectral estimates (Welch averaging) need uniform samples; a time base whose
    intervals stray from their mean by more than `jitter_fraction` of it is refused
    (resample it first) rather than analysed as if uniform.
    """
    steps = np.diff(t_s)
    mean_s = float(steps.mean())
    worst = float(np.max(np.abs(steps - mean_s)))
    if worst > jitter_fraction * mean_s:
        raise ValueError(
            f"{name}: not uniformly sampled (an interval strays {worst:.3g} s from the mean "
            f"{mean_s:.3g} s, more than {jitter_fraction:.0%}); resample it first"
        )
    return 1.0 / mean_s
