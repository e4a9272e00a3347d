"""rig.analysis refuses bad input with a ValueError that names what was wrong, and says
None where a figure is not reached (it does not guess one)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis import (
    FrequencyResponse,
    bandwidth_hz,
    drift_at_hold,
    hysteresis,
    peak_abs,
    phase_crossing_hz,
    sine_response,
    slew_rate,
    step_figures,
    stepped_curve,
    swept_response,
)

RATE_HZ = 1000.0
T = np.arange(2000) / RATE_HZ  # 2 s
SINE = np.sin(2.0 * math.pi * 5.0 * T)


def _with_nan(values: np.ndarray, index: int) -> np.ndarray:
    broken = values.copy()
    broken[index] = np.nan
    return broken


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(settle_cycles=2, measure_cycles=9), r"too few cycles: measure_cycles=9 after settle_cycles=2, but the record holds 10 cycles of 5 Hz"),
        (dict(settle_cycles=10), r"too few cycles: the record holds 10 cycles of 5 Hz, 10 to settle"),
        (dict(settle_cycles=-1), r"settle_cycles: -1 cycles, at least 0 needed"),
        (dict(settle_cycles=1.5), r"settle_cycles: expected a whole number of cycles, got 1.5"),
        (dict(settle_cycles=0, measure_cycles=0), r"measure_cycles: 0 cycles, at least 1 needed"),
        (dict(settle_cycles=0, frequency_hz=300.0), r"frequency_hz: 300 Hz has 3.33 samples per cycle at this rate, at least 4 needed"),
        (dict(settle_cycles=0, frequency_hz=-1.0), r"frequency_hz: expected a positive frequency, got -1.0"),
    ],
)  # fmt: skip
def test_a_stepped_sine_with_too_few_cycles_or_a_bad_parameter_is_refused(kwargs, message):
    kwargs = {"frequency_hz": 5.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        sine_response(T, SINE, SINE, **kwargs)


def test_all_whole_cycles_are_measured_by_default():
    found = sine_response(T, SINE, 0.5 * SINE, frequency_hz=5.0, settle_cycles=2)
    assert (found.cycles, found.samples) == (8, 1600)
    assert found.gain_db == pytest.approx(20.0 * math.log10(0.5))
    assert found.phase_deg == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((T, SINE[:-1], SINE), r"reference: 1999 samples, but the time base has 2000 \(mismatched lengths\)"),
        ((T, SINE, SINE[:10]), r"measured: 10 samples, but the time base has 2000 \(mismatched lengths\)"),
        ((T, SINE, _with_nan(SINE, 700)), r"measured: 1 non-finite samples \(NaN or inf\), the first at index 700"),
        ((_with_nan(T, 3), SINE, SINE), r"t_s: 1 non-finite samples \(NaN or inf\), the first at index 3"),
        ((T[::-1], SINE, SINE), r"t_s: time must increase strictly; sample 1"),
        ((T, np.stack([SINE, SINE]), SINE), r"reference: expected a 1-D array of samples, got shape \(2, 2000\)"),
        ((T, np.zeros_like(T), SINE), r"reference: no component at 5 Hz"),
    ],
)  # fmt: skip
def test_a_stepped_sine_on_broken_samples_is_refused(args, message):
    with pytest.raises(ValueError, match=message):
        sine_response(*args, frequency_hz=5.0, settle_cycles=0)


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((T, SINE, SINE[1:]), {}, r"measured: 1999 samples, but the time base has 2000"),
        ((T, SINE, np.full_like(T, np.inf)), {}, r"measured: 2000 non-finite samples"),
        ((T, SINE, SINE), {"segment_s": 1.5}, r"segment_s: 1.5 s segments give 1 segment\(s\) of 1500 samples in a 2 s record; at least 2 segments"),
        ((T, SINE, SINE), {"segment_s": 0.0}, r"segment_s: expected a positive length, got 0.0"),
        ((T, SINE, SINE), {}, None),
        ((np.r_[T[:1000], T[1000:] + 0.0005], SINE, SINE), {}, r"t_s: not uniformly sampled"),
        ((T, SINE, SINE), {"band_hz": (30.0, 10.0)}, r"band_hz: expected \(low, high\) with low < high"),
    ],
)  # fmt: skip
def test_a_sweep_on_broken_samples_is_refused(args, kwargs, message):
    kwargs = {"segment_s": 0.5, **kwargs}
    if message is None:  # the unbroken record, for contrast: analysed
        assert swept_response(*args, **kwargs).coherence.max() == pytest.approx(1.0)
        return
    with pytest.raises(ValueError, match=message):
        swept_response(*args, **kwargs)


def test_a_sweep_leaves_out_the_bins_its_reference_does_not_excite():
    """A noise-free 5 Hz sine against itself halved: coherence 1 in every bin (window
    leakage relates the two exactly), but only the bins near 5 Hz (within the Hann
    window's side lobes down to -60 dB, 2 Hz bins) are excited, and only they are kept,
    each with the true gain."""
    found = swept_response(T, SINE, 0.5 * SINE, segment_s=0.5)
    assert found.frequencies_hz.min() >= 2.0 and found.frequencies_hz.max() <= 20.0  # Hann's lobes
    assert np.allclose(found.gain_db, 20.0 * math.log10(0.5))
    everything = swept_response(T, SINE, 0.5 * SINE, segment_s=0.5, excitation_floor_db=-400.0)
    assert everything.frequencies_hz.max() == 500.0


def test_figures_not_reached_are_none():
    f = np.array([1.0, 2.0, 4.0, 8.0])
    assert bandwidth_hz(f, [0.0, -0.5, -1.0, -2.9]) is None
    assert phase_crossing_hz(f, [-5.0, -20.0, -60.0, -89.0]) is None
    # reached: interpolated in log f, halfway between 4 and 8 Hz on a log axis
    assert bandwidth_hz(f, [0.0, -0.5, -1.0, -5.0]) == pytest.approx(math.sqrt(32.0))
    assert phase_crossing_hz(f, [-5.0, -20.0, -60.0, -120.0]) == pytest.approx(math.sqrt(32.0))
    # a resonant peak first: the bandwidth is where the gain falls through the level
    assert bandwidth_hz(f, [0.0, 5.0, -3.0, -9.0]) == pytest.approx(4.0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: bandwidth_hz([1.0], [0.0]), r"frequencies_hz: 1 points, at least 2 needed"),
        (lambda: bandwidth_hz([1.0, 2.0], [0.0]), r"gain_db: 1 samples, but frequencies_hz has 2 \(mismatched lengths\)"),
        (lambda: bandwidth_hz([2.0, 1.0], [0.0, -1.0]), r"frequencies_hz: expected positive, strictly increasing"),
        (lambda: bandwidth_hz([1.0, 2.0], [0.0, np.nan]), r"gain_db: 1 non-finite samples"),
        (lambda: bandwidth_hz([1.0, 2.0], [-4.0, -5.0], low_frequency_gain_db=0.0), r"gain_db: -4 dB at the lowest frequency \(1 Hz\) is already 3 dB below the low-frequency gain 0 dB"),
        (lambda: phase_crossing_hz([1.0, 2.0], [-95.0, -100.0]), r"phase_deg: -95° at the lowest frequency \(1 Hz\) is already at or past -90°"),
        (lambda: stepped_curve([]), r"responses: an empty series"),
        (lambda: FrequencyResponse(np.ones(3), np.ones(2), np.ones(3), np.ones(3)), r"gain_db: shape \(2,\), but frequencies_hz has \(3,\)"),
    ],
)  # fmt: skip
def test_a_broken_curve_is_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_a_curve_is_read_only():
    curve = FrequencyResponse([1.0, 2.0], [0.0, -1.0], [0.0, -10.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="read-only"):
        curve.gain_db[0] = 5.0


STEP_T = np.arange(1000) / RATE_HZ
STEP_REF = np.where(STEP_T >= 0.1, 1.0, 0.0)


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((STEP_T, STEP_REF, STEP_REF), {"step_size": 2.0}, r"reference: ends at 1, not the start 0 plus the step size 2 \(= 2\)"),
        ((STEP_T, STEP_REF, STEP_REF), {"step_size": 0.0}, r"step_size: expected a non-zero finite step, got 0.0"),
        ((STEP_T, STEP_REF, STEP_REF[:5]), {}, r"measured: 5 samples, but the time base has 1000"),
        ((STEP_T, _with_nan(STEP_REF, 9), STEP_REF), {}, r"reference: 1 non-finite samples \(NaN or inf\), the first at index 9"),
        ((STEP_T, STEP_REF, STEP_REF), {"steady_window_s": 2.0}, r"steady_window_s: 2 s is longer than the record after the step \(0.899 s\)"),
        ((STEP_T, STEP_REF, STEP_REF), {"settling_band_fraction": 2.0}, r"settling_band_fraction: expected a fraction in \(0, 1\), got 2.0"),
    ],
)  # fmt: skip
def test_a_broken_step_is_refused(args, kwargs, message):
    kwargs = {"step_size": 1.0, "steady_window_s": 0.1, **kwargs}
    with pytest.raises(ValueError, match=message):
        step_figures(*args, **kwargs)


def test_a_step_that_never_rises_has_no_rise_or_settling_time():
    found = step_figures(
        STEP_T, STEP_REF, np.zeros_like(STEP_T), step_size=1.0, steady_window_s=0.1
    )
    assert found.rise_time_s is None and found.settling_time_s is None
    assert found.overshoot_percent == 0.0 and found.steady_state_error == 1.0


def test_a_peak_is_signed_and_timed():
    assert peak_abs([0.0, 0.1, 0.2], [1.0, -3.0, 2.0]) == peak_abs(
        [0.0, 0.1, 0.2], [1.0, -3.0, 3.0]
    )
    found = peak_abs([0.0, 0.1, 0.2], [1.0, -3.0, 2.0])
    assert (found.value, found.time_s) == (-3.0, 0.1)
    with pytest.raises(ValueError, match=r"values: 2 samples, but the time base has 3"):
        peak_abs([0.0, 0.1, 0.2], [1.0, 2.0])


# --- slew rate, hysteresis, drift at hold ----------------------------------------------

RAMP = 0.1 * T
TRIANGLE = np.abs(np.mod(T, 1.0) - 0.5)  # down for 0.5 s, up for 0.5 s, twice


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((T, RAMP, RAMP[1:]), {}, r"measured_rad: 1999 samples, but the time base has 2000"),
        ((T, _with_nan(RAMP, 5), RAMP), {}, r"reference_rad: 1 non-finite samples \(NaN or inf\), the first at index 5"),
        ((np.r_[T[:1000], T[1000:] + 0.0005], RAMP, RAMP), {}, r"t_s: not uniformly sampled"),
        ((T, RAMP, RAMP), {"window_s": 0.001}, r"window_s: 0.001 s is 1 samples at 1000 Hz, at least 3 needed"),
        ((T, RAMP, RAMP), {"window_s": 3.0}, r"window_s: 3 s \(3001 samples\) is longer than the record \(2000 samples\)"),
        ((T, RAMP, RAMP), {"window_s": -1.0}, r"window_s: expected a positive time, got -1.0"),
        ((T, RAMP, RAMP), {"start_s": 5.0}, r"start_s, end_s: \(5.0, None\) select no samples of the record \(0 s to 1.999 s\)"),
        ((T, RAMP, RAMP), {"start_s": 1.0, "end_s": 0.5}, r"start_s, end_s: \(1.0, 0.5\) select no samples"),
    ],
)  # fmt: skip
def test_a_broken_slew_record_is_refused(args, kwargs, message):
    kwargs = {"window_s": 0.02, **kwargs}
    with pytest.raises(ValueError, match=message):
        slew_rate(*args, **kwargs)


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((T, TRIANGLE, TRIANGLE[:3]), {}, r"measured_rad: 3 samples, but the time base has 2000"),
        ((T, RAMP, RAMP), {}, r"reference_rad: expected both an up and a down stroke \(a triangle or a sine\), found 2000 samples rising and 0 falling"),
        ((T, np.zeros_like(T), RAMP), {}, r"found 0 samples rising and 0 falling"),
        ((T, TRIANGLE, TRIANGLE), {"levels": 3}, r"levels: expected a whole number of at least 4, got 3"),
        ((T, TRIANGLE, TRIANGLE), {"levels": 10.0}, r"levels: expected a whole number of at least 4, got 10.0"),
        ((T, TRIANGLE, TRIANGLE), {"levels": 2000}, r"levels: 2000 levels leave the (up|down) stroke [01] samples at level \d+ .* at least 2 needed; use fewer levels or a slower triangle"),
        ((T, TRIANGLE, _with_nan(TRIANGLE, 1500)), {}, r"measured_rad: 1 non-finite samples"),
    ],
)  # fmt: skip
def test_a_broken_hysteresis_record_is_refused(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        hysteresis(*args, **kwargs)


def test_a_loop_without_hysteresis_has_no_width():
    found = hysteresis(T, TRIANGLE, 2.0 * TRIANGLE - 0.1, levels=20)
    assert found.width_rad < 1e-12 and found.dead_band_rad < 1e-12
    assert found.gain == pytest.approx(2.0)
    # the two samples at the bottom (t = 0.5 s, 1.5 s) lie below the up stroke's lowest
    assert found.up_samples + found.down_samples == T.size - 2
    with pytest.raises(ValueError, match="read-only"):
        found.up_rad[0] = 1.0


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        ((T, RAMP[:-2]), {}, r"measured_rad: 1998 samples, but the time base has 2000"),
        ((T, _with_nan(RAMP, 0)), {}, r"measured_rad: 1 non-finite samples \(NaN or inf\), the first at index 0"),
        ((T, RAMP), {"hold_s": 0.0}, r"hold_s: expected a positive time, got 0.0"),
        ((T, RAMP), {"hold_s": 5.0}, r"hold_s: the hold 0.5 s to 5.5 s is not within the record \(0 s to 1.999 s\)"),
        ((T, RAMP), {"start_s": -1.0}, r"hold_s: the hold -1 s to 0 s is not within the record"),
        ((T, RAMP), {"start_s": math.nan}, r"start_s: expected a finite time, got nan"),
        ((T, RAMP), {"hold_s": 0.0011}, r"too few samples: 2 in the hold, at least 3 needed"),
    ],
)  # fmt: skip
def test_a_broken_hold_is_refused(args, kwargs, message):
    kwargs = {"start_s": 0.5, "hold_s": 1.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        drift_at_hold(*args, **kwargs)
