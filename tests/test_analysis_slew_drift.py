"""Slew rate and drift at hold against known answers (issue 17's acceptance figures).

Every record is sampled at the rig's 1 kHz, the measured angle carrying seeded white
noise and the angle transducer's quantization (16 bits over a turn: 2π/65536 ≈ 96 µrad,
config/rig.toml), as the rig's own records do.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis import drift_at_hold, slew_rate
from rig.analysis.slew import rate_rad_s

RATE_HZ = 1000.0
COUNT_RAD = 2.0 * math.pi / 65536.0  # one count of the angle transducer
NOISE_RAD = 50e-6  # white noise RMS on the measured angle


def quantized(angle_rad: np.ndarray) -> np.ndarray:
    return COUNT_RAD * np.round(angle_rad / COUNT_RAD)


def effective_noise_rad(noise_rad: float) -> float:
    """White noise and quantization together: σ² + q²/12 (the quantizer's error is
    uniform over a count while the angle moves a count or more per window)."""
    return math.sqrt(noise_rad**2 + COUNT_RAD**2 / 12.0)


def triangle(t: np.ndarray, rising_rad_s: float, falling_rad_s: float, amplitude_rad: float):
    """A triangle from -amplitude, up at `rising_rad_s` and down at `falling_rad_s`
    (negative), its corners on samples."""
    up_s = 2.0 * amplitude_rad / rising_rad_s
    down_s = 2.0 * amplitude_rad / -falling_rad_s
    corners = [0.0]
    while corners[-1] < t[-1]:
        corners += [corners[-1] + up_s, corners[-1] + up_s + down_s]
    levels = [-amplitude_rad if i % 2 == 0 else amplitude_rad for i in range(len(corners))]
    return np.interp(t, corners, levels)


# --- slew rate -----------------------------------------------------------------------


def test_a_triangles_rates_are_recovered_through_noise_and_quantization():
    """A triangle of ±0.1 rad rising at 0.5 rad/s and falling at 0.4 rad/s, 3 cycles,
    measured with 50 µrad RMS noise and 96 µrad quantization: both rates within 1 %
    (the 50 ms least-squares slope's standard error is 0.11 % here: the tolerance is
    the largest of ~60 independent windows, with room); the reference's rates exact."""
    t = np.arange(round(5.4 * RATE_HZ)) / RATE_HZ  # (0.4 s + 0.5 s) × 6: 3 cycles
    reference = triangle(t, 0.5, -0.4, 0.1)
    rng = np.random.default_rng(19)
    measured = quantized(reference + rng.normal(0.0, NOISE_RAD, t.size))
    found = slew_rate(t, reference, measured, window_s=0.05)
    assert found.window_samples == 51 and found.window_s == pytest.approx(0.05)
    assert found.reference.rising_rad_s == pytest.approx(0.5, abs=1e-9)
    assert found.reference.falling_rad_s == pytest.approx(-0.4, abs=1e-9)
    rising_error = found.measured.rising_rad_s / 0.5 - 1.0
    falling_error = found.measured.falling_rad_s / -0.4 - 1.0
    assert abs(rising_error) < 0.01 and abs(falling_error) < 0.01, (rising_error, falling_error)
    # and within 5 standard errors of the slope the module states
    bound = 5.0 * effective_noise_rad(NOISE_RAD) * found.noise_gain_per_s
    assert abs(found.measured.rising_rad_s - 0.5) < bound
    assert abs(found.measured.falling_rad_s + 0.4) < bound
    assert found.measured.peak_rad_s == found.measured.rising_rad_s
    assert found.measured.peak_deg_s == pytest.approx(math.degrees(0.5), rel=0.01)
    assert found.reference.falling_deg_s == pytest.approx(math.degrees(-0.4))
    # a raw first difference of the same record: its peak is mostly noise
    raw = np.max(np.diff(measured)) * RATE_HZ
    assert raw > 1.2 * 0.5
    print(
        f"slew: rising {rising_error * 100:+.3f} %, falling {falling_error * 100:+.3f} % "
        f"(50 ms window); a raw first difference peaks at {raw:.3f} rad/s against 0.5"
    )


def test_the_stated_noise_gain_is_the_slopes_standard_error():
    """On white noise alone the rate's RMS is σ·noise_gain_per_s (within 5 %: 10 s of
    samples), and a longer window lowers it as N^(-3/2)."""
    rng = np.random.default_rng(29)
    t = np.arange(round(10.0 * RATE_HZ)) / RATE_HZ
    noise = rng.normal(0.0, NOISE_RAD, t.size)
    for window_s, samples in ((0.01, 11), (0.05, 51)):
        found = slew_rate(t, np.zeros_like(t), noise, window_s=window_s)
        assert found.window_samples == samples
        rms = float(np.std(rate_rad_s(t, noise, samples)))
        assert rms == pytest.approx(NOISE_RAD * found.noise_gain_per_s, rel=0.05)
    assert found.reference.rising_rad_s == 0.0 and found.reference.falling_rad_s == 0.0


def test_a_ramp_read_within_a_window_of_the_record():
    """A hold, a ramp at 0.2 rad/s for 1 s, a hold: the rate read over the ramp alone
    (bounds inside the record) is the ramp's; its time is inside the ramp."""
    t = np.arange(3000) / RATE_HZ
    reference = 0.2 * np.clip(t - 1.0, 0.0, 1.0)
    rng = np.random.default_rng(31)
    measured = quantized(reference + rng.normal(0.0, NOISE_RAD, t.size))
    found = slew_rate(t, reference, measured, window_s=0.05, start_s=1.1, end_s=1.9)
    assert found.measured.rising_rad_s == pytest.approx(0.2, rel=0.01)
    assert 1.1 <= found.measured.rising_time_s <= 1.9
    assert found.reference.rising_rad_s == pytest.approx(0.2, abs=1e-9)
    assert found.reference.falling_rad_s == 0.0  # it never falls


def test_the_stroke_median_is_the_rate_held_where_the_peak_reads_high():
    """The triangle of the first test (±0.1 rad, 0.5 rad/s up, 0.4 rad/s down, 50 µrad
    noise and quantization): the median over the constant-rate strokes lies within one
    slope standard error of each rate, while the peak, the largest of the noisy slopes,
    lies above it by more than one; the reference's medians are its rates exactly, and
    the strokes' samples are the record's less a window about each corner."""
    t = np.arange(round(5.4 * RATE_HZ)) / RATE_HZ
    reference = triangle(t, 0.5, -0.4, 0.1)
    rng = np.random.default_rng(19)
    measured = quantized(reference + rng.normal(0.0, NOISE_RAD, t.size))
    found = slew_rate(t, reference, measured, window_s=0.05)
    se = effective_noise_rad(NOISE_RAD) * found.noise_gain_per_s
    stroke = found.measured_stroke
    assert abs(stroke.rising_rad_s - 0.5) < se and abs(stroke.falling_rad_s + 0.4) < se
    assert found.measured.rising_rad_s - 0.5 > se
    assert -0.4 - found.measured.falling_rad_s > se
    assert found.reference_stroke.rising_rad_s == pytest.approx(0.5, abs=1e-12)
    assert found.reference_stroke.falling_rad_s == pytest.approx(-0.4, abs=1e-12)
    # 12 corners inside (6 up-strokes of 400 samples, 6 down of 500): each stroke's
    # samples but the 25 either side of its ends (the window's reach) are on it
    corners = 11
    assert stroke.rising_samples + stroke.falling_samples == pytest.approx(
        t.size - corners * 50, abs=60
    )
    assert stroke.rising_samples == found.reference_stroke.rising_samples
    print(
        f"slew: peaks {found.measured.rising_rad_s:.5f} / {found.measured.falling_rad_s:.5f},"
        f" stroke medians {stroke.rising_rad_s:.5f} / {stroke.falling_rad_s:.5f} rad/s"
        f" (slope standard error {se:.5f})"
    )


def test_the_stroke_median_of_a_lagging_slower_follower_is_its_rate():
    """Noise-free: the measured angle 0.9 of the reference, 10 ms late. On the strokes
    its slope is 0.9 of the reference's but for the 10 ms after each reversal, where it
    is still turning: the median is 0.45 and -0.36 rad/s exactly. A ramp that never
    falls has no falling stroke: NaN, of 0 samples."""
    t = np.arange(round(5.4 * RATE_HZ)) / RATE_HZ
    reference = triangle(t, 0.5, -0.4, 0.1)
    measured = np.interp(t - 0.01, t, 0.9 * reference)
    found = slew_rate(t, reference, measured, window_s=0.02)
    assert found.measured_stroke.rising_rad_s == pytest.approx(0.45, abs=1e-9)
    assert found.measured_stroke.falling_rad_s == pytest.approx(-0.36, abs=1e-9)
    ramp = 0.2 * np.clip(t - 1.0, 0.0, 1.0)
    up = slew_rate(t, ramp, ramp, window_s=0.02)
    assert up.measured_stroke.rising_rad_s == pytest.approx(0.2, abs=1e-9)
    assert math.isnan(up.measured_stroke.falling_rad_s)
    assert up.measured_stroke.falling_samples == 0


# --- drift at hold -------------------------------------------------------------------


def test_a_stated_drift_is_recovered_within_its_stated_error():
    """10 s hold, 5 µrad/s drift, 20 µrad RMS noise (no quantization: the drift moves
    half a count over the hold): the slope within 3 of its standard errors, which is
    the analytic σ/√Σ(t - t̄)² within 5 %; the RMS about the trend is σ within 3 %."""
    noise = 20e-6
    t = np.arange(round(12.0 * RATE_HZ)) / RATE_HZ
    rng = np.random.default_rng(37)
    measured = 0.01 + 5e-6 * t + rng.normal(0.0, noise, t.size)
    found = drift_at_hold(t, measured, start_s=1.0, hold_s=10.0)
    assert found.samples == 10001
    held = t[(t >= 1.0) & (t <= 11.0)]
    analytic_error = noise / math.sqrt(float(np.sum((held - held.mean()) ** 2)))
    assert found.drift_std_error_rad_s == pytest.approx(analytic_error, rel=0.05)
    assert abs(found.drift_rate_rad_s - 5e-6) < 3.0 * found.drift_std_error_rad_s
    assert found.rms_about_trend_rad == pytest.approx(noise, rel=0.03)
    assert found.mean_rad == pytest.approx(0.01 + 5e-6 * 6.0, abs=3e-6)
    assert found.drift_rate_deg_s == pytest.approx(math.degrees(found.drift_rate_rad_s))
    print(
        f"drift: {found.drift_rate_rad_s * 1e6:.4f} µrad/s against 5 (±"
        f"{found.drift_std_error_rad_s * 1e6:.4f} 1-sigma)"
    )


def test_a_quantized_drift_of_several_counts():
    """50 µrad/s over 10 s (5.2 counts), 20 µrad RMS noise, quantized: the slope within
    1 % (the staircase of a few counts, weakly dithered, is the error here) and the
    RMS about the trend that of noise and quantization together within 10 %."""
    noise = 20e-6
    t = np.arange(round(10.0 * RATE_HZ) + 1) / RATE_HZ
    rng = np.random.default_rng(41)
    measured = quantized(0.02 + 50e-6 * t + rng.normal(0.0, noise, t.size))
    found = drift_at_hold(t, measured, start_s=0.0, hold_s=10.0)
    error = found.drift_rate_rad_s / 50e-6 - 1.0
    assert abs(error) < 0.01, error
    assert found.rms_about_trend_rad == pytest.approx(effective_noise_rad(noise), rel=0.1)
    print(f"drift, quantized: {error * 100:+.3f} % of 50 µrad/s")


def test_the_peak_to_peak_is_the_span_over_the_hold_only():
    """Noise-free: a 1 s approach, a hold drifting at 1 mrad/s for 2 s, then a move: the
    peak-to-peak over the stated hold is the drift times the hold, the RMS 0."""
    t = np.arange(4001) / RATE_HZ
    measured = np.where(t < 1.0, -0.5, 0.001 * (t - 1.0))
    measured = np.where(t > 3.0, 0.3, measured)
    found = drift_at_hold(t, measured, start_s=1.0, hold_s=2.0)
    assert found.peak_to_peak_rad == pytest.approx(0.002, abs=1e-12)
    assert found.drift_rate_rad_s == pytest.approx(0.001, rel=1e-9)
    assert found.rms_about_trend_rad < 1e-12
