"""rig.analysis against known answers (issue 17's first Must-show).

- a synthetic signal with a stated gain and phase per frequency, seeded noise, an
  offset, a drift and a harmonic: the stepped-sine analysis finds them within 0.05 dB
  and 0.5°, and within the error bound it states;
- a linear second-order system (natural frequency FN_HZ, damping ZETA), simulated by
  its exact first-order-hold discretisation (held to scipy.signal.lsim), driven by
  stepped sines and by a logarithmic chirp: the measured response is its analytic
  H(jω) = ωn² / (ωn² - ω² + 2jζωnω) within 0.2 dB and 2° up to FN_HZ (the chirp where
  the coherence is high), and its -3 dB and -90° frequencies are the analytic ones
  (for a second-order system the phase is -90° exactly at ωn);
- step figures against the analytic second-order step response
  1 - e^{-ζωn t}·sin(ωd t + acos ζ)/sqrt(1 - ζ²): overshoot e^{-ζπ/sqrt(1-ζ²)}, and rise
  and settling times solved on that expression (brentq), not on samples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from rig.analysis import (
    bandwidth_hz,
    peak_abs,
    phase_crossing_hz,
    sine_response,
    step_figures,
    stepped_curve,
    swept_response,
)
from rig.analysis.stepped_sine import fit_sine

RATE_HZ = 1000.0  # the rig's loop rate (config/rig.toml, [loop] rate_hz)
FN_HZ = 8.0
ZETA = 0.5
WN = 2.0 * math.pi * FN_HZ
NOISE = 0.01  # measurement noise RMS, relative to a unit reference amplitude


def analytic(frequency_hz) -> np.ndarray:
    s = 2j * math.pi * np.asarray(frequency_hz, dtype=float)
    return WN**2 / (s**2 + 2.0 * ZETA * WN * s + WN**2)


def gain_db(h) -> np.ndarray:
    return 20.0 * np.log10(np.abs(h))


def phase_deg(h) -> np.ndarray:
    return np.degrees(np.angle(h))


_DISCRETE = scipy.signal.cont2discrete(
    ([WN**2], [1.0, 2.0 * ZETA * WN, WN**2]), 1.0 / RATE_HZ, "foh"
)


def simulate(u: np.ndarray) -> np.ndarray:
    """The second-order system from rest, its input linear between samples (what lsim
    assumes): exact, and in C (lfilter) rather than lsim's Python loop."""
    numerator, denominator, _ = _DISCRETE
    return scipy.signal.lfilter(np.ravel(numerator), denominator, u)


def test_the_discretisation_is_lsim():
    t = np.arange(2000) / RATE_HZ
    u = scipy.signal.chirp(t, f0=1.0, t1=2.0, f1=20.0, phi=-90.0)  # from 0: both from rest
    system = scipy.signal.lti([WN**2], [1.0, 2.0 * ZETA * WN, WN**2])
    _, expected, _ = scipy.signal.lsim(system, u, t)
    assert np.max(np.abs(simulate(u) - expected)) < 1e-9


# --- stepped sine on a synthetic signal ----------------------------------------------

SYNTHETIC = [  # (frequency Hz, gain dB, phase deg): a stated answer per frequency
    (0.5, 0.0, -2.0), (1.0, -0.5, -10.0), (3.0, 1.5, -45.0), (10.0, -3.0, -120.0),
    (25.0, -9.0, -170.0), (40.0, -14.0, 150.0),
]  # fmt: skip


def test_stepped_sine_finds_a_stated_gain_and_phase():
    """Within 0.05 dB and 0.5°, though the measured signal carries seeded white noise
    (1 % of its own amplitude, 40 dB below it), a DC offset, a linear drift, a third
    harmonic of a tenth of it and a settling transient, measured over 6 cycles or 2 s,
    whichever is longer; and the error is inside the bound the analysis states."""
    rng = np.random.default_rng(17)
    worst_db = worst_deg = 0.0
    for frequency, gain, phase in SYNTHETIC:
        measuring = max(6, round(2.0 * frequency))
        t = np.arange(round((3 + measuring) / frequency * RATE_HZ)) / RATE_HZ
        amplitude = 0.002  # 2 mrad
        omega = 2.0 * math.pi * frequency
        reference = 0.01 + amplitude * np.sin(omega * t + 0.3)
        out = amplitude * 10.0 ** (gain / 20.0)
        measured = out * np.sin(omega * t + 0.3 + math.radians(phase))
        measured += -0.004 + 0.0005 * t  # offset and drift
        measured += 0.1 * out * np.sin(3.0 * omega * t)  # a harmonic
        measured += 0.5 * amplitude * np.exp(-t * frequency * 2.0)  # settles in the first cycles
        measured += rng.normal(0.0, NOISE * out, t.size)
        found = sine_response(t, reference, measured, frequency_hz=frequency, settle_cycles=3)
        error_db = found.gain_db - gain
        error_deg = (found.phase_deg - phase + 180.0) % 360.0 - 180.0
        assert abs(error_db) < 0.05 and abs(error_deg) < 0.5, (frequency, error_db, error_deg)
        assert abs(error_db) <= found.gain_error_db, (frequency, error_db, found)
        assert abs(error_deg) <= found.phase_error_deg, (frequency, error_deg, found)
        assert found.cycles == measuring
        assert found.reference_amplitude == pytest.approx(amplitude, rel=1e-3)
        assert 0.98 < found.power_fraction < 1.0
        assert found.residual_rms == pytest.approx(
            math.hypot(NOISE * out, 0.1 * out / math.sqrt(2.0)), rel=0.05
        )
        assert -180.0 < found.phase_deg <= 180.0
        worst_db, worst_deg = max(worst_db, abs(error_db)), max(worst_deg, abs(error_deg))
    print(f"synthetic stepped sine: worst {worst_db:.4f} dB, {worst_deg:.3f} deg")


def test_the_fit_takes_out_an_offset_and_a_drift():
    """Over 2.5 cycles (not whole: the regressors are not orthogonal there) the fit
    still finds the phasor, the offset at the window's middle and the drift exactly."""
    t = np.arange(500) / RATE_HZ
    values = 0.3 * np.cos(2.0 * math.pi * 5.0 * t - 0.4) + 1.5 + 0.8 * (t - t[-1] / 2.0)
    fit = fit_sine(t, values, 5.0)
    assert fit.phasor == pytest.approx(0.3 * np.exp(-0.4j), abs=1e-12)
    assert (fit.offset, fit.drift_per_s) == (pytest.approx(1.5), pytest.approx(0.8))
    assert fit.residual_rms < 1e-12


def test_the_stated_bound_is_three_standard_errors():
    """The bound is calibrated, neither loose nor tight: over 200 seeded records of a
    10 Hz sine in white noise (SNR ~11 dB), the gain and the phase fall outside their
    3-sigma bounds about as often as a Gaussian does (0.27 %: here at most 2 %), and
    the median error is about 0.674/3 of the bound (a Gaussian's median |x| is 0.674σ)."""
    rng = np.random.default_rng(23)
    t = np.arange(1000) / RATE_HZ
    omega = 2.0 * math.pi * 10.0
    reference = np.sin(omega * t)
    clean = 0.7 * np.sin(omega * t - math.radians(60.0))
    outside = 0
    ratios = []
    for _ in range(200):
        measured = clean + rng.normal(0.0, 0.2, t.size)
        found = sine_response(t, reference, measured, frequency_hz=10.0, settle_cycles=0)
        error_db = abs(found.gain_db - 20.0 * math.log10(0.7))
        error_deg = abs(found.phase_deg + 60.0)
        outside += (error_db > found.gain_error_db) + (error_deg > found.phase_error_deg)
        ratios += [error_db / found.gain_error_db, error_deg / found.phase_error_deg]
    assert outside <= 8  # of 400 figures
    assert 0.674 / 3.0 * 0.8 < np.median(ratios) < 0.674 / 3.0 * 1.2


def test_the_confidence_falls_with_the_noise():
    """More noise: a smaller power fraction, a larger residual and wider bounds."""
    t = np.arange(4000) / RATE_HZ
    reference = np.sin(2.0 * math.pi * 2.0 * t)
    rng = np.random.default_rng(3)
    found = [
        sine_response(
            t, reference, 0.5 * reference + rng.normal(0.0, noise, t.size),
            frequency_hz=2.0, settle_cycles=0,
        )
        for noise in (0.001, 0.01, 0.1)
    ]  # fmt: skip
    fractions = [f.power_fraction for f in found]
    assert fractions == sorted(fractions, reverse=True)
    assert [f.residual_rms for f in found] == sorted(f.residual_rms for f in found)
    assert [f.gain_error_db for f in found] == sorted(f.gain_error_db for f in found)
    assert [f.phase_error_deg for f in found] == sorted(f.phase_error_deg for f in found)
    # fundamental power 0.125 against noise power 0.01: 0.125 / 0.135
    assert fractions[2] == pytest.approx(0.125 / 0.135, abs=0.01)


def test_a_lag_past_180_degrees_stays_negative_along_a_series():
    """A pure delay of 20 ms: -360·f·τ degrees, unwrapped along the series to -288°."""
    delay_s = 0.02
    responses = []
    for frequency in (1.0, 5.0, 10.0, 20.0, 30.0, 40.0):
        t = np.arange(round(5 / frequency * RATE_HZ)) / RATE_HZ
        omega = 2.0 * math.pi * frequency
        responses.append(
            sine_response(
                t, np.sin(omega * t), np.sin(omega * (t - delay_s)),
                frequency_hz=frequency, settle_cycles=1,
            )
        )  # fmt: skip
    curve = stepped_curve(responses[::-1])
    expected = -360.0 * curve.frequencies_hz * delay_s
    assert np.max(np.abs(curve.phase_deg - expected)) < 1e-6
    assert responses[-1].phase_deg == pytest.approx(-288.0 + 360.0)  # one point alone wraps
    assert phase_crossing_hz(curve.frequencies_hz, curve.phase_deg) == pytest.approx(
        12.5, rel=0.05
    )  # -90° at f = 1/(4τ), interpolated in log f between 10 and 20 Hz
    assert phase_crossing_hz(
        curve.frequencies_hz, curve.phase_deg, crossing_deg=-216.0
    ) == pytest.approx(30.0)  # on a grid point


# --- the second-order system ---------------------------------------------------------

STEPPED_HZ = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 14.0, 16.0)


def analytic_bandwidth_hz(low_gain_db: float) -> float:
    """Where the analytic gain falls 3 dB below `low_gain_db`, past the resonance."""
    peak_hz = FN_HZ * math.sqrt(1.0 - 2.0 * ZETA**2)
    level = low_gain_db - 3.0
    return scipy.optimize.brentq(lambda f: gain_db(analytic(f)) - level, peak_hz, 10 * FN_HZ)


def closed_form_bandwidth_hz() -> float:
    """The textbook -3 dB bandwidth (against the DC gain) of a second-order system."""
    return FN_HZ * math.sqrt(1.0 - 2.0 * ZETA**2 + math.sqrt(4.0 * ZETA**4 - 4.0 * ZETA**2 + 2.0))


@pytest.fixture(scope="module")
def stepped():
    """Each frequency from rest: 2 mrad, settling at least 0.4 s (16 time constants
    1/(ζωn)) and 2 cycles, measuring 4 cycles, with 1 % seeded noise."""
    rng = np.random.default_rng(11)
    amplitude = 0.002
    responses = []
    for frequency in STEPPED_HZ:
        settle = max(2, math.ceil(0.4 * frequency))
        t = np.arange(round((settle + 4) / frequency * RATE_HZ)) / RATE_HZ
        reference = amplitude * np.sin(2.0 * math.pi * frequency * t)
        measured = simulate(reference) + rng.normal(0.0, NOISE * amplitude, t.size)
        responses.append(
            sine_response(t, reference, measured, frequency_hz=frequency, settle_cycles=settle)
        )
    return stepped_curve(responses)


def test_stepped_sines_on_a_second_order_system_give_its_analytic_response(stepped):
    upto = stepped.frequencies_hz <= FN_HZ
    h = analytic(stepped.frequencies_hz)
    error_db = stepped.gain_db - gain_db(h)
    error_deg = stepped.phase_deg - phase_deg(h)
    assert np.max(np.abs(error_db[upto])) < 0.2, error_db
    assert np.max(np.abs(error_deg[upto])) < 2.0, error_deg
    assert np.all(stepped.coherence > 0.99)
    # past -90° above FN_HZ toward -180° (at 2·fn: -180° + atan(2/3)), never a lead
    assert stepped.phase_deg[-1] == pytest.approx(
        -180.0 + math.degrees(math.atan(2.0 / 3.0)), abs=1.0
    )
    print(
        f"2nd order, stepped: worst {np.max(np.abs(error_db[upto])):.4f} dB, "
        f"{np.max(np.abs(error_deg[upto])):.3f} deg up to {FN_HZ:g} Hz"
    )


def test_stepped_figures_are_the_analytic_ones(stepped):
    """-90° at ωn; -3 dB against the lowest point's gain and against 0 dB (DC) within
    the 1 Hz grid's interpolation (1 %; the log-f interpolation of the phase through
    -90° at a grid point is closer: 0.5 %)."""
    f90 = phase_crossing_hz(stepped.frequencies_hz, stepped.phase_deg)
    assert f90 == pytest.approx(FN_HZ, rel=0.005)
    bw = bandwidth_hz(stepped.frequencies_hz, stepped.gain_db)
    assert bw == pytest.approx(analytic_bandwidth_hz(float(gain_db(analytic(1.0)))), rel=0.01)
    bw_dc = bandwidth_hz(stepped.frequencies_hz, stepped.gain_db, low_frequency_gain_db=0.0)
    assert bw_dc == pytest.approx(closed_form_bandwidth_hz(), rel=0.01)
    print(
        f"2nd order, stepped: -90 deg at {f90:.4f} Hz (analytic {FN_HZ:g}), -3 dB at "
        f"{bw_dc:.4f} Hz (analytic {closed_form_bandwidth_hz():.4f})"
    )


@pytest.fixture(scope="module")
def swept():
    """A 60 s logarithmic chirp 0.5-20 Hz of 2 mrad, 1 % seeded noise; 8 s segments."""
    t = np.arange(round(60.0 * RATE_HZ)) / RATE_HZ
    reference = 0.002 * scipy.signal.chirp(
        t, f0=0.5, t1=60.0, f1=20.0, method="logarithmic", phi=-90.0
    )  # from 0, as the stepped sines start
    rng = np.random.default_rng(5)
    measured = simulate(reference) + rng.normal(0.0, NOISE * 0.002, t.size)
    return swept_response(t, reference, measured, segment_s=8.0, band_hz=(0.5, 20.0))


def test_a_chirp_on_a_second_order_system_gives_its_analytic_response(swept):
    coherent = swept.above(0.99)
    upto = (coherent.frequencies_hz >= 1.0) & (coherent.frequencies_hz <= FN_HZ)
    assert np.count_nonzero(upto) > 50  # 0.125 Hz bins: nearly all of 1-8 Hz is coherent
    h = analytic(coherent.frequencies_hz[upto])
    error_db = coherent.gain_db[upto] - gain_db(h)
    error_deg = coherent.phase_deg[upto] - phase_deg(h)
    assert np.max(np.abs(error_db)) < 0.2, error_db
    assert np.max(np.abs(error_deg)) < 2.0, error_deg
    f90 = phase_crossing_hz(swept.frequencies_hz, swept.phase_deg)
    assert f90 == pytest.approx(FN_HZ, rel=0.01)
    bw_dc = bandwidth_hz(swept.frequencies_hz, swept.gain_db, low_frequency_gain_db=0.0)
    assert bw_dc == pytest.approx(closed_form_bandwidth_hz(), rel=0.01)
    print(
        f"2nd order, chirp: worst {np.max(np.abs(error_db)):.4f} dB, "
        f"{np.max(np.abs(error_deg)):.3f} deg over 1-{FN_HZ:g} Hz (coherence >= 0.99); "
        f"-90 deg at {f90:.4f} Hz, -3 dB at {bw_dc:.4f} Hz"
    )


def test_the_coherence_is_scipys(swept):
    """The coherence computed from the H1 spectra is scipy.signal.coherence's for the
    same segments (Hann, 50 % overlap, linear detrend)."""
    t = np.arange(round(20.0 * RATE_HZ)) / RATE_HZ
    rng = np.random.default_rng(8)
    reference = scipy.signal.chirp(t, f0=1.0, t1=20.0, f1=30.0)
    measured = simulate(reference) + rng.normal(0.0, 0.2, t.size)
    found = swept_response(t, reference, measured, segment_s=2.0, excitation_floor_db=-np.inf)
    frequencies, expected = scipy.signal.coherence(
        reference, measured, fs=RATE_HZ, window="hann", nperseg=2000, noverlap=1000,
        detrend="linear",
    )  # fmt: skip
    assert np.array_equal(found.frequencies_hz, frequencies[1:])
    assert np.allclose(found.coherence, expected[1:], rtol=1e-9, atol=1e-12)
    assert found.coherence.min() < 0.5 < found.coherence.max()  # the noise shows


def test_stepped_and_swept_agree(stepped, swept):
    """The two methods on the same system, where the chirp is coherent: within 0.2 dB
    and 2° (issue 17 asks 0.5 dB and 5° of the rig's plant)."""
    at = np.interp(stepped.frequencies_hz, swept.frequencies_hz, swept.gain_db)
    assert np.max(np.abs(at - stepped.gain_db)[stepped.frequencies_hz <= 16.0]) < 0.2
    at = np.interp(stepped.frequencies_hz, swept.frequencies_hz, swept.phase_deg)
    assert np.max(np.abs(at - stepped.phase_deg)[stepped.frequencies_hz <= 16.0]) < 2.0


# --- step response ---------------------------------------------------------------------


def analytic_step(t: np.ndarray) -> np.ndarray:
    wd = WN * math.sqrt(1.0 - ZETA**2)
    response = 1.0 - np.exp(-ZETA * WN * t) * np.sin(wd * t + math.acos(ZETA)) / math.sqrt(
        1.0 - ZETA**2
    )
    return np.where(t >= 0.0, response, 0.0)


def test_step_figures_are_the_analytic_ones():
    """A 5 mrad step at t = 0 from -2 mrad, the analytic response sampled at 1 kHz."""
    start, size = -0.002, 0.005
    t = np.arange(-100, 1500) / RATE_HZ
    reference = np.where(t >= 0.0, start + size, start)
    measured = start + size * analytic_step(t)
    found = step_figures(
        t, reference, measured, step_size=size, settling_band_fraction=0.02,
        steady_window_s=0.2,
    )  # fmt: skip
    unit = analytic_step
    peak_s = math.pi / (WN * math.sqrt(1.0 - ZETA**2))
    t10 = scipy.optimize.brentq(lambda x: unit(np.array(x)) - 0.1, 0.0, peak_s)
    t90 = scipy.optimize.brentq(lambda x: unit(np.array(x)) - 0.9, 0.0, peak_s)
    # the last crossing of the 2 % band: no later than where the envelope
    # e^{-ζωn t}/sqrt(1-ζ²) itself falls inside it, found on a fine grid, then solved
    envelope_s = -math.log(0.02 * math.sqrt(1.0 - ZETA**2)) / (ZETA * WN)
    grid = np.linspace(0.0, envelope_s, 200001)
    outside = np.flatnonzero(np.abs(unit(grid) - 1.0) > 0.02)[-1]
    settle_s = scipy.optimize.brentq(
        lambda x: abs(unit(np.array(x)) - 1.0) - 0.02, grid[outside], grid[outside + 1]
    )
    overshoot = 100.0 * math.exp(-ZETA * math.pi / math.sqrt(1.0 - ZETA**2))
    assert found.step_time_s == 0.0
    assert found.overshoot_percent == pytest.approx(overshoot, abs=0.01)
    assert found.rise_time_s == pytest.approx(t90 - t10, abs=1e-4)
    assert found.settling_time_s == pytest.approx(settle_s, abs=1e-3)
    assert abs(found.steady_state_error) < 1e-9
    print(
        f"2nd order step: overshoot {found.overshoot_percent:.4f} % (analytic {overshoot:.4f}), "
        f"rise {found.rise_time_s * 1e3:.3f} ms ({(t90 - t10) * 1e3:.3f}), settling "
        f"{found.settling_time_s * 1e3:.3f} ms ({settle_s * 1e3:.3f})"
    )
    peak = peak_abs(t, measured - start)
    assert peak.time_s == pytest.approx(peak_s, abs=1.0 / RATE_HZ)
    assert peak.value == pytest.approx(size * (1.0 + overshoot / 100.0), rel=1e-4)


def test_a_negative_step_short_of_its_target():
    """A step down that ends 5 % short: overshoot 0, the shortfall is the steady-state
    error, rise time between 10 % and 90 % of the commanded step (a first-order lag
    0.95·(1 - e^{-t/τ}): 10 % at τ·ln(0.95/0.85), 90 % at τ·ln(0.95/0.05)), settling
    None (never in the 2 % band)."""
    tau = 0.05
    t = np.arange(0, 1000) / RATE_HZ
    reference = np.where(t >= 0.1, -1.0, 0.0)
    measured = -0.95 * (1.0 - np.exp(-np.clip(t - 0.1, 0.0, None) / tau))
    found = step_figures(t, reference, measured, step_size=-1.0, steady_window_s=0.1)
    assert found.step_time_s == pytest.approx(0.1)
    assert found.overshoot_percent == 0.0
    assert found.rise_time_s == pytest.approx(tau * math.log(0.85 / 0.05), rel=1e-3)
    assert found.settling_time_s is None
    assert found.steady_state_error == pytest.approx(-0.05, abs=1e-4)
    assert peak_abs(t, measured).value == pytest.approx(-0.95, rel=1e-3)


def test_a_jerk_limited_step_is_timed_from_its_command():
    """A smooth reference (a raised cosine over 50 ms) followed exactly: no overshoot,
    settled when the reference is, the rise between its own 10 % and 90 % times."""
    t = np.arange(0, 500) / RATE_HZ
    ramp = np.clip((t - 0.1) / 0.05, 0.0, 1.0)
    reference = 0.5 - 0.5 * np.cos(math.pi * ramp)
    found = step_figures(t, reference, reference, step_size=1.0, steady_window_s=0.1)
    assert found.step_time_s == pytest.approx(0.101)  # the first sample that moved
    rise = 0.05 * (math.acos(-0.8) - math.acos(0.8)) / math.pi
    assert found.rise_time_s == pytest.approx(rise, abs=2e-4)
    assert found.overshoot_percent == 0.0
    assert found.settling_time_s == pytest.approx(
        0.05 * math.acos(-0.96) / math.pi - 0.001, abs=2e-4
    )
