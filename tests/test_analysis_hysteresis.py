"""Hysteresis against known answers: a backlash of stated play, and a first-order lag.

The lag's loop, derived. A lag τ (τẏ + y = r) driven by a triangle of rate ±v between
-A and A (half period h = 2A/v), in its periodic state. On the up stroke, s seconds
after the lower reversal, r = -A + vs and the following error e = r - y obeys
ė = v - e/τ, so e(s) = vτ + (e₀ - vτ)e^{-s/τ}. By symmetry the down stroke is the up
stroke mirrored, so the error at the end of a stroke is -e₀:
-e₀ = vτ + (e₀ - vτ)e^{-h/τ}, e₀ = -vτ·tanh(h/2τ), and e(s) = vτ(1 - k·e^{-s/τ}) with
k = 1 + tanh(h/2τ) = 2/(1 + e^{-h/τ}). At reference r the up branch is r - e(u) with
u = (A + r)/v, the down branch r + e(h - u), so the loop's width is
    w(r) = e(u) + e(h - u) = vτ(2 - k(e^{-u/τ} + e^{-(h-u)/τ})),
largest at r = 0 (the sum of the exponentials is least there):
    w_max = 2vτ(1 - sech(A/(vτ))),
2vτ for a triangle long against τ. The mid-line (up + down)/2 is
r - vτ·k·e^{-A/(vτ)}·sinh(r/(vτ)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from rig.analysis import hysteresis

RATE_HZ = 1000.0
COUNT_RAD = 2.0 * math.pi / 65536.0  # one count of the angle transducer (96 µrad)


def quantized(angle_rad: np.ndarray) -> np.ndarray:
    return COUNT_RAD * np.round(angle_rad / COUNT_RAD)


def triangle(t: np.ndarray, rate_rad_s: float, amplitude_rad: float) -> np.ndarray:
    """From -amplitude up at ±rate (corners on samples when the stroke is whole ms)."""
    stroke_s = 2.0 * amplitude_rad / rate_rad_s
    phase = np.mod(t / stroke_s, 2.0)
    return -amplitude_rad + 2.0 * amplitude_rad * np.where(phase <= 1.0, phase, 2.0 - phase)


def backlash(reference: np.ndarray, play_rad: float) -> np.ndarray:
    """A play of total width `play_rad`: the output is pushed along once the input is
    half the play from it, and stays while the input crosses the gap (from centred)."""
    half = 0.5 * play_rad
    out = np.empty_like(reference)
    y = float(reference[0])
    for i, r in enumerate(reference):
        y = min(max(y, r - half), r + half)
        out[i] = y
    return out


@pytest.mark.parametrize("shape", ["triangle", "sine"])
def test_a_backlash_of_stated_play_is_recovered(shape):
    """A 1 mrad play behind a gain of 0.98, ±10 mrad at 20 mrad/s (or a sine of the same
    amplitude and period), 3 cycles after the first half, 20 µrad RMS noise and 96 µrad
    quantization: the width (0.98 mrad) within 3 % (the largest of 40 noisy
    differences reads high: 2.1 % at worst over 50 seeds), the dead band (1 mrad, a
    mean) within 1 %, the gain within 0.5 %."""
    play, gain, amplitude = 0.001, 0.98, 0.01
    period_s = 4.0 * amplitude / 0.02
    t = np.arange(round(3.5 * period_s * RATE_HZ)) / RATE_HZ
    if shape == "triangle":
        reference = triangle(t, 0.02, amplitude)
    else:
        reference = -amplitude * np.cos(2.0 * math.pi * t / period_s)
    rng = np.random.default_rng(43)
    measured = quantized(gain * backlash(reference, play) + rng.normal(0.0, 20e-6, t.size))
    keep = t >= 0.5 * period_s  # from the first top: the play is taken up
    found = hysteresis(t[keep], reference[keep], measured[keep], levels=40)
    assert found.width_rad == pytest.approx(gain * play, rel=0.03)
    assert found.dead_band_rad == pytest.approx(play, rel=0.01)
    assert found.gain == pytest.approx(gain, rel=0.005)
    assert found.levels_rad.size == 40
    assert abs(found.width_at_rad) < amplitude - play  # on the loop's flat middle
    assert np.all(found.down_rad[10:30] > found.up_rad[10:30])  # a lag: down above up
    print(
        f"backlash ({shape}): width {found.width_rad * 1e6:.2f} µrad against {gain * play * 1e6:.0f}, "
        f"dead band {found.dead_band_rad * 1e6:.2f} against {play * 1e6:.0f}, gain {found.gain:.5f}"
    )


def test_a_first_order_lags_loop_is_its_analytic_one():
    """τ = 0.1 s, v = 50 mrad/s, A = 7.5 mrad (A/(vτ) = 1.5: the sech term is 43 % of
    the width), simulated exactly (first-order hold, the triangle linear between
    samples), 2 s to settle (20 τ) then 3 cycles, 5 µrad RMS noise: the width
    2vτ(1 - sech(A/(vτ))) within 0.5 %, the width at every level within 2 % of its
    peak, the gain that of the analytic mid-line over the middle half within 0.5 %."""
    tau, rate, amplitude = 0.1, 0.05, 0.0075
    period_s = 4.0 * amplitude / rate
    t = np.arange(round((2.0 + 3.0 * period_s) * RATE_HZ) + 1) / RATE_HZ
    reference = triangle(t, rate, amplitude)
    numerator, denominator, _ = scipy.signal.cont2discrete(
        ([1.0], [tau, 1.0]), 1.0 / RATE_HZ, "foh"
    )
    rng = np.random.default_rng(47)
    measured = scipy.signal.lfilter(np.ravel(numerator), denominator, reference)
    measured += rng.normal(0.0, 5e-6, t.size)
    keep = t >= 2.0
    found = hysteresis(t[keep], reference[keep], measured[keep], levels=30)
    vt = rate * tau
    expected = 2.0 * vt * (1.0 - 1.0 / math.cosh(amplitude / vt))
    assert found.width_rad == pytest.approx(expected, rel=0.005)
    assert abs(found.width_at_rad) < 0.1 * amplitude
    half = 2.0 * amplitude / rate
    k = 2.0 / (1.0 + math.exp(-half / tau))
    u = (amplitude + found.levels_rad) / rate
    width = vt * (2.0 - k * (np.exp(-u / tau) + np.exp(-(half - u) / tau)))
    assert np.max(np.abs(found.down_rad - found.up_rad - width)) < 0.02 * expected
    middle = slice(30 // 4, 30 - 30 // 4)
    r = found.levels_rad[middle]
    midline = r - vt * k * math.exp(-amplitude / vt) * np.sinh(r / vt)
    assert found.gain == pytest.approx(np.polyfit(r, midline, 1)[0], rel=0.005)
    print(
        f"first-order lag: width {found.width_rad * 1e6:.3f} µrad against "
        f"{expected * 1e6:.3f} ({(found.width_rad / expected - 1) * 100:+.3f} %), gain "
        f"{found.gain:.5f}"
    )
