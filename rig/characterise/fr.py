"""A frequency-response test's analysis: per amplitude and frequency the gain, phase and
confidence of the measured angle against the reference, and per amplitude the -3 dB
bandwidth and the -90° frequency (`analyse_fr`).

What is measured against what: on the tested axis, `q_meas` (the angle the transducer
reported in that cycle) against `q_ref` (the reference the controller followed in that
cycle). During a `sine` segment the reference is the sine's formula itself, sampled at
the cycle's time (the trajectory generator asks ruckig nothing there), so the gain and
phase are those of the whole loop, transducer and its latency included, against the
commanded sine. During a `sweep` segment it is the chirp's formula likewise.

Stepped: `rig.analysis.sine_response` (least squares at the known frequency) over the
last `measure_cycles` whole cycles of each `sine` segment (what comes before them, the
`settle_cycles` and the fraction of a loop period between the sine's start and the
segment's first sample, left out: the approach ends between two cycles); its
confidence is its power fraction (a conservative coherence) and 3-sigma bounds on gain
and phase. Swept: `rig.analysis.swept_response` (scipy.signal Welch H1 and coherence)
over each `sweep` segment, within the swept band. Samples with no valid measurement
(NaN) are left out of a stepped fit (the least squares needs no uniform time base);
a swept record fills them by linear interpolation, counted in `filled`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rig.analysis import (
    FrequencyResponse,
    bandwidth_hz,
    phase_crossing_hz,
    sine_response,
    stepped_curve,
    swept_response,
    tiled_segment_s,
)
from rig.characterise.plan import Excitation, FrPlan
from rig.characterise.samples import Samples, segment_runs

MEASURED = "q_meas (the transducer's angle) against q_ref (the reference: the formula)"
"""What the gain and phase are of, as the outputs say it."""


class AnalysisError(ValueError):
    """The samples do not hold the test the plan describes (the message says how)."""


@dataclass(frozen=True, slots=True)
class FrPoint:
    """One point of a frequency response: the row of fr.csv and of fr.json's points.

    coherence: stepped, the fit's power fraction; swept, the magnitude-squared
    coherence. gain_error_db / phase_error_deg: stepped, the 3-sigma bounds; swept,
    NaN (read the coherence). spool_peak: stepped, the largest |spool command| of the
    two valves over the cycles measured (a fraction of full opening: 1 is a valve at
    its limit, saturated); swept, NaN (a sweep's bins share its samples)."""

    amplitude_mrad: float
    excitation: str
    frequency_hz: float
    gain_db: float
    phase_deg: float
    coherence: float
    gain_error_db: float
    phase_error_deg: float
    cycles: int
    samples: int
    measured_amplitude_mrad: float
    spool_peak: float


@dataclass(frozen=True, slots=True)
class FrSummary:
    """Per amplitude: the -3 dB bandwidth and the -90° frequency (None: not reached
    below the highest frequency measured, or `note` says why not)."""

    amplitude_mrad: float
    excitation: str
    low_frequency_gain_db: float
    bandwidth_hz: float | None
    minus90_hz: float | None
    lowest_hz: float
    highest_hz: float
    min_coherence: float
    note: str


@dataclass(frozen=True)
class FrResult:
    plan: FrPlan
    points: tuple[FrPoint, ...]
    summaries: tuple[FrSummary, ...]
    curves: tuple[FrequencyResponse, ...]  # one per amplitude, as the summaries
    filled: int = 0  # swept: NaN samples interpolated


def _runs(plan: FrPlan, samples: Samples) -> list[tuple[int, int]]:
    runs = segment_runs(samples.segment, plan.segment_phase)
    expected = len(plan.measurements())
    if len(runs) != expected:
        raise AnalysisError(
            f"the samples hold {len(runs)} '{plan.segment_phase}' segments, the test"
            f" {expected} ({len(plan.amplitudes_rad)} amplitudes"
            + (
                f" x {len(plan.frequencies_hz)} frequencies)"
                if plan.excitation is Excitation.STEPPED
                else ")"
            )
            + ": a run cut short, or a recording of another test"
        )
    return runs


def _summary(plan: FrPlan, amplitude: float, curve: FrequencyResponse) -> FrSummary:
    f, g, p = curve.frequencies_hz, curve.gain_db, curve.phase_deg
    bandwidth = minus90 = None
    notes = []
    if f.size >= 2:
        try:
            bandwidth = bandwidth_hz(f, g)
        except ValueError as exc:
            notes.append(f"bandwidth: {exc}")
        try:
            minus90 = phase_crossing_hz(f, p)
        except ValueError as exc:
            notes.append(f"-90 deg: {exc}")
        if bandwidth is None and not notes:
            notes.append(f"gain not 3 dB down by {f[-1]:g} Hz: bandwidth above it")
        if minus90 is None and not any(n.startswith("-90") for n in notes):
            notes.append(f"phase not at -90 deg by {f[-1]:g} Hz")
    else:
        notes.append("one frequency: no bandwidth or -90 deg frequency")
    return FrSummary(
        amplitude_mrad=amplitude * 1e3,
        excitation=plan.excitation.value,
        low_frequency_gain_db=float(g[0]),
        bandwidth_hz=bandwidth,
        minus90_hz=minus90,
        lowest_hz=float(f[0]),
        highest_hz=float(f[-1]),
        min_coherence=float(np.min(curve.coherence)),
        note="; ".join(notes),
    )


def analyse_fr(plan: FrPlan, samples: Samples, *, segment_s: float | None = None) -> FrResult:
    """The test's figures from its samples (the module docstring says what against
    what). segment_s: the swept analysis's Welch segment (None: `default_segment_s`).
    AnalysisError when the samples do not hold the plan's segments; ValueError from
    the analysis naming what was wrong (too few cycles, samples per cycle)."""
    axis = plan.axis.index
    runs = _runs(plan, samples)
    points: list[FrPoint] = []
    curves: list[FrequencyResponse] = []
    summaries: list[FrSummary] = []
    filled = 0
    if plan.excitation is Excitation.STEPPED:
        for amplitude in plan.amplitudes_rad:
            responses = []
            for f in plan.frequencies_hz:
                start, stop = runs[len(points)]
                t = samples.t[start:stop]
                ref = samples.q_ref[start:stop, axis]
                meas = samples.q_meas[start:stop, axis]
                # the last measure_cycles whole cycles of the segment: its first sample
                # comes up to one period of the loop after the sine began (the approach
                # ends between cycles), so it holds a hair less than its whole cycles,
                # and the cycles skipped are settle_cycles and that fraction
                step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
                count = math.ceil(plan.measure_cycles / f / step - 1e-6)
                ok = np.isfinite(meas) & np.isfinite(ref)
                ok[: max(t.size - count, 0)] = False
                r = sine_response(
                    t[ok], ref[ok], meas[ok], frequency_hz=f,
                    settle_cycles=0, measure_cycles=plan.measure_cycles,
                )  # fmt: skip
                responses.append(r)
                # over the cycles measured, as the fit: where the amplitude dependence
                # of a saturating valve is read (both valves: either may be the axis's)
                measured = samples.spool[start:stop][max(t.size - count, 0) :]
                spool_peak = float(np.nanmax(np.abs(measured))) if measured.size else math.nan
                points.append(
                    FrPoint(
                        amplitude * 1e3, plan.excitation.value, f, r.gain_db, r.phase_deg,
                        r.power_fraction, r.gain_error_db, r.phase_error_deg, r.cycles,
                        r.samples, r.measured_amplitude * 1e3, spool_peak,
                    )
                )  # fmt: skip
            curve = stepped_curve(responses)
            # the points as the curve has them: its phase unwrapped along frequency
            order = np.argsort(plan.frequencies_hz)
            base = len(points) - len(responses)
            for k, i in enumerate(order):
                points[base + int(i)] = replace(
                    points[base + int(i)], phase_deg=float(curve.phase_deg[k])
                )
            curves.append(curve)
            summaries.append(_summary(plan, amplitude, curve))
    else:
        segment = default_segment_s(plan) if segment_s is None else segment_s
        for amplitude, (start, stop) in zip(plan.amplitudes_rad, runs, strict=True):
            t = samples.t[start:stop]
            ref = samples.q_ref[start:stop, axis]
            meas = samples.q_meas[start:stop, axis]
            bad = ~np.isfinite(meas)
            filled += int(np.count_nonzero(bad))
            if bad.any():
                meas = meas.copy()
                meas[bad] = np.interp(t[bad], t[~bad], meas[~bad])
            used = tiled_segment_s(segment, t)
            curve = swept_response(
                t, ref, meas, segment_s=used, band_hz=(plan.start_hz, plan.end_hz)
            )
            curves.append(curve)
            for k in range(curve.frequencies_hz.size):
                points.append(
                    FrPoint(
                        amplitude * 1e3, plan.excitation.value, float(curve.frequencies_hz[k]),
                        float(curve.gain_db[k]), float(curve.phase_deg[k]),
                        float(curve.coherence[k]), math.nan, math.nan, 0, int(t.size),
                        math.nan, math.nan,
                    )
                )  # fmt: skip
            # the figures where the coherence says the curve is read (the band's edges,
            # excited by a part of a segment only, are not)
            trusted = curve.above(SWEPT_MIN_COHERENCE)
            summaries.append(
                _summary(plan, amplitude, trusted if trusted.frequencies_hz.size else curve)
            )
    return FrResult(plan, tuple(points), tuple(summaries), tuple(curves), filled)


SWEPT_MIN_COHERENCE = 0.9
"""A swept curve's bandwidth and -90° frequency are read from its points of at least
this coherence (the Bode figure draws those)."""


def default_segment_s(plan: FrPlan) -> float:
    """The swept analysis's Welch segment: eight of the slowest period (a resolution of
    F0/8), but at most a quarter of the sweep, so that Welch averages several."""
    return min(8.0 / plan.start_hz, plan.duration_s / 4.0)


def compare(
    stepped: FrequencyResponse,
    swept: FrequencyResponse,
    *,
    min_coherence: float = 0.9,
    smoothing_octaves: float = 1.0 / 12.0,
) -> list[tuple[float, float, float, float]]:
    """(frequency, gain difference dB, phase difference deg, swept coherence there):
    swept minus stepped at each stepped frequency inside the swept band where the
    swept curve's coherence is at least `min_coherence`.

    The swept curve is read there as the mean of its bins within `smoothing_octaves`
    about the frequency (a fractional-octave smoothing, 1/12 by default: ~6 % of the
    frequency; the lowest coherence among those bins is the one returned and judged),
    or, where no bin falls within, interpolated in log frequency between the two that
    bracket it. A Welch estimate's bins scatter as sqrt((1 - coherence) / (2 ·
    coherence · segments)) in relative magnitude: with a few segments, a coherence of
    0.99 still leaves ~0.3 dB from bin to bin, which the smoothing averages down."""
    out = []
    fs = swept.frequencies_hz
    logf = np.log10(fs)
    half = 2.0 ** (0.5 * smoothing_octaves)
    for f, g, p in zip(stepped.frequencies_hz, stepped.gain_db, stepped.phase_deg, strict=True):
        if not fs[0] <= f <= fs[-1]:
            continue
        near = (fs >= f / half) & (fs <= f * half)
        if np.any(near):
            coherence = float(np.min(swept.coherence[near]))
            gs = float(np.mean(swept.gain_db[near]))
            ps = float(np.mean(swept.phase_deg[near]))
        else:
            x = math.log10(f)
            coherence = float(np.interp(x, logf, swept.coherence))
            gs = float(np.interp(x, logf, swept.gain_db))
            ps = float(np.interp(x, logf, swept.phase_deg))
        if coherence < min_coherence:
            continue
        out.append((float(f), gs - float(g), ps - float(p), coherence))
    return out
