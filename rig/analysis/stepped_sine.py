"""The response at one known frequency, from a stepped-sine record: gain, phase, confidence.

Method: linear least squares (numpy.linalg.lstsq) of each signal over a whole number
of cycles onto cos(ωt), sin(ωt), a constant and a straight line in time. At a known
frequency this is the optimal estimator of the fundamental (IEEE 1057's three-parameter
sine fit, cos, sin and offset, with the drift as a fourth regressor): over whole cycles the
fundamental is orthogonal to the constant, to every harmonic and nearly to the drift,
so neither a DC offset, a slow drift nor the harmonics a saturating valve adds bias
the gain or the phase. A DFT bin (what a hand-written transform or scipy.signal would
give here) is the same estimate without the drift term, and leaks a drift into the
fundamental; the least-squares fit also yields its own residual, from which the
confidence below is derived. The cycles before `settle_cycles` (the approach and the
transient) are left out.

Confidence, from the residual e (the measured signal less its fit, N samples, four
parameters):
- `power_fraction`: the fundamental's power over the AC power of the measured signal
  (fundamental plus residual), in [0, 1]. For a linear plant with additive noise it
  is the magnitude-squared coherence SNR / (1 + SNR) taken over the whole band, so no
  larger than the coherence at the test frequency: a conservative coherence.
- `residual_rms`: the RMS of e, in the measured signal's unit.
- `gain_error_db`, `phase_error_deg`: a 3-sigma bound. Taking e as white noise of
  variance s² = Σe² / (N - 4), the least-squares covariance s² (AᵀA)⁻¹ gives the
  standard error of each phasor (its larger principal value: over whole cycles both
  are s·sqrt(2/N)); relative to the phasor's magnitude these are δ_ref and δ_meas, and
  H = Y/X has the relative error δ = sqrt(δ_ref² + δ_meas²) to first order. H then lies
  within a disc of radius 3δ|H| about the estimate, which bounds the gain within
  -20·log10(1 - 3δ) dB and the phase within asin(3δ). Residual that is not white
  (a narrowband disturbance near the test frequency) is not covered by this bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.analysis.samples import checked_samples, checked_time

COVERAGE = 3.0
"""The bounds' coverage factor: 3 standard errors (99.7 % for Gaussian noise)."""

MIN_SAMPLES_PER_CYCLE = 4
"""Fewer samples per cycle than this and the second harmonic folds near the fundamental
(at 3 per cycle it lands on it), and the fit has too few samples to judge itself."""

MIN_SAMPLES = 8
"""The fewest samples measured: four parameters, and four degrees of freedom left for
the residual the bound is reckoned from."""


@dataclass(frozen=True, slots=True)
class SineFit:
    """One signal's fit over the measuring window: x(t) ≈ Re(phasor·e^{jωt}) + offset +
    drift_per_s·(t - t_mid), with its residual and the phasor's standard error."""

    phasor: complex
    offset: float
    drift_per_s: float
    residual_rms: float
    phasor_std_error: float


@dataclass(frozen=True, slots=True)
class SineResponse:
    """The measured signal against the reference at `frequency_hz`.

    `phase_deg` is measured minus reference, wrapped to (-180, 180]: a lag is negative.
    (One frequency cannot tell a lag of 200° from a lead of 160°; a series of them is
    unwrapped along frequency by `rig.analysis.response.stepped_curve`.)
    """

    frequency_hz: float
    gain_db: float
    phase_deg: float
    reference_amplitude: float  # the reference's fundamental, its unit (e.g. rad)
    measured_amplitude: float  # the measured signal's fundamental, its unit
    power_fraction: float  # the fundamental's share of the measured AC power, [0, 1]
    residual_rms: float  # the measured signal's residual RMS, its unit
    gain_error_db: float  # 3-sigma bound on the gain's error (inf when not bounded)
    phase_error_deg: float  # 3-sigma bound on the phase's error (90 when not bounded)
    cycles: int  # whole cycles measured
    samples: int  # samples measured


def fit_sine(t_s: NDArray, values: NDArray, frequency_hz: float) -> SineFit:
    """Least-squares fit of `values` at times `t_s` (s) onto the fundamental at
    `frequency_hz`, a constant and a linear drift (the module's docstring says why)."""
    omega = 2.0 * math.pi * frequency_hz
    t_mid = 0.5 * (t_s[0] + t_s[-1])  # centred: the drift column stays apart from the offset
    phase = omega * t_s
    design = np.column_stack((np.cos(phase), np.sin(phase), np.ones_like(t_s), t_s - t_mid))
    params, _, _, _ = np.linalg.lstsq(design, values, rcond=None)
    residual = values - design @ params
    dof = max(t_s.size - design.shape[1], 1)
    variance = float(residual @ residual) / dof
    covariance = variance * np.linalg.inv(design.T @ design)[:2, :2]
    a, b = float(params[0]), float(params[1])
    # a·cos + b·sin = Re((a - jb)·e^{jωt})
    return SineFit(
        phasor=complex(a, -b),
        offset=float(params[2]),
        drift_per_s=float(params[3]),
        residual_rms=float(np.sqrt(np.mean(residual**2))),
        phasor_std_error=float(np.sqrt(np.max(np.linalg.eigvalsh(covariance)))),
    )


def _whole_cycles(name: str, value: object, *, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name}: expected a whole number of cycles, got {value!r}")
    if value < least:
        raise ValueError(f"{name}: {value} cycles, at least {least} needed")
    return int(value)


def sine_response(
    t_s: ArrayLike,
    reference: ArrayLike,
    measured: ArrayLike,
    *,
    frequency_hz: float,
    settle_cycles: int,
    measure_cycles: int | None = None,
) -> SineResponse:
    """Gain and phase of `measured` against `reference` at `frequency_hz` (Hz).

    The record starts at t_s[0]; the first `settle_cycles` cycles are skipped and the
    next `measure_cycles` are measured (None: as many whole cycles as the record
    holds). Each sample is taken to stand for the interval up to the next one, so N
    samples at rate fs span N/fs seconds. ValueError, naming what was wrong, for
    mismatched lengths, non-finite samples, a time base that does not increase, too
    few cycles or samples per cycle, or a reference with no fundamental.
    """
    t = checked_time("t_s", t_s)
    x = checked_samples("reference", reference, length=t.size)
    y = checked_samples("measured", measured, length=t.size)
    if not (math.isfinite(frequency_hz) and frequency_hz > 0.0):
        raise ValueError(f"frequency_hz: expected a positive frequency, got {frequency_hz!r}")
    settle = _whole_cycles("settle_cycles", settle_cycles, least=0)
    period_s = 1.0 / frequency_hz
    step_s = float(np.median(np.diff(t)))
    if period_s / step_s < MIN_SAMPLES_PER_CYCLE:
        raise ValueError(
            f"frequency_hz: {frequency_hz:g} Hz has {period_s / step_s:.3g} samples per cycle "
            f"at this rate, at least {MIN_SAMPLES_PER_CYCLE} needed"
        )
    span_s = t[-1] - t[0] + step_s
    available = math.floor(span_s / period_s + 1e-6) - settle
    if measure_cycles is None:
        if available < 1:
            raise ValueError(
                f"too few cycles: the record holds {span_s / period_s:.3g} cycles of "
                f"{frequency_hz:g} Hz, {settle} to settle and at least 1 to measure needed"
            )
        cycles = available
    else:
        cycles = _whole_cycles("measure_cycles", measure_cycles, least=1)
        if cycles > available:
            raise ValueError(
                f"too few cycles: measure_cycles={cycles} after settle_cycles={settle}, but "
                f"the record holds {span_s / period_s:.3g} cycles of {frequency_hz:g} Hz"
            )
    start_s = t[0] + settle * period_s
    end_s = start_s + cycles * period_s
    half_step = 0.5 * step_s  # sample times on the window's edges belong to one side only
    window = (t >= start_s - half_step) & (t < end_s - half_step)
    count = int(np.count_nonzero(window))
    if count < MIN_SAMPLES:
        raise ValueError(f"too few samples: {count} in the measured cycles, at least {MIN_SAMPLES}")
    tw = t[window]
    ref = fit_sine(tw, x[window], frequency_hz)
    meas = fit_sine(tw, y[window], frequency_hz)
    ref_amplitude = abs(ref.phasor)
    if ref_amplitude <= 1e-12 * max(1.0, float(np.max(np.abs(x[window])))):
        raise ValueError(f"reference: no component at {frequency_hz:g} Hz in the measured cycles")
    meas_amplitude = abs(meas.phasor)
    response = meas.phasor / ref.phasor
    phase_deg = math.degrees(math.atan2(response.imag, response.real))
    if phase_deg == -180.0:
        phase_deg = 180.0
    fundamental_power = 0.5 * meas_amplitude**2
    residual_power = meas.residual_rms**2
    total = fundamental_power + residual_power
    relative = math.hypot(
        ref.phasor_std_error / ref_amplitude,
        meas.phasor_std_error / meas_amplitude if meas_amplitude > 0.0 else math.inf,
    )
    radius = COVERAGE * relative
    return SineResponse(
        frequency_hz=float(frequency_hz),
        gain_db=20.0 * math.log10(meas_amplitude / ref_amplitude) if meas_amplitude else -math.inf,
        phase_deg=phase_deg,
        reference_amplitude=ref_amplitude,
        measured_amplitude=meas_amplitude,
        power_fraction=fundamental_power / total if total > 0.0 else 0.0,
        residual_rms=meas.residual_rms,
        gain_error_db=-20.0 * math.log10(1.0 - radius) if radius < 1.0 else math.inf,
        phase_error_deg=math.degrees(math.asin(radius)) if radius < 1.0 else 90.0,
        cycles=cycles,
        samples=count,
    )
