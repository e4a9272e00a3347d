"""Oscillation detector: a band-limited oscillation of one axis's tracking error.

A limit cycle of the loop (the ~50 Hz oil-column mode left undamped, README "Known
limits") grows until the estimator's gate rejects the samples and the estimate goes
invalid: ESTIMATE_INVALID then nulls the spools with nothing said of why. The safety
layer (`controller.safety`, OSCILLATION) feeds each axis's tracking error through one
`OscillationDetector` to name it, and stop, first.

What counts
-----------

The error x is band-passed (`bandpass`: second-order Butterworth, -3 dB at the band's
edges, no gain at DC, so a constant or slow error is not seen; the filter starts at rest
on the first sample). Its output is cut into lobes: a lobe begins where the output
passes +-h (h = half the amplitude threshold, the hysteresis that keeps noise from
making lobes; interpolated between samples) and ends where the next lobe, of the other
sign, begins: for a sine, half a period. A lobe counts as a half-wave of an oscillation
when

- it lasts between the band's half periods, 0.5 / high and 0.5 / low, widened by
  `_BAND_TOLERANCE` (5 %) either way;
- its peak (parabolic between samples: `parabolic_peak`), divided by the band-pass's
  gain at the lobe's own frequency, is at least the amplitude threshold (so the
  threshold is on the error's amplitude, -3 dB at the edges included);
- it lasts within 2:1 of the half-wave before it (a transient's lobe next to ringing
  starts a new run);
- its peak is at least `_SUSTAIN` (0.6) of the peak one period before it: a limit
  cycle keeps its amplitude or grows, a ring decays (0.6 a period is a damping ratio of
  0.081; at 0.7 the noise on a steady 180 Hz sine at 1.4 times the threshold broke its
  run now and then: tests/test_oscillation.py).

`oscillating` is a run of at least `MIN_HALF_WAVES` (3) half-waves in a row spanning at
least the time threshold: a step gives one lobe and a spike two, so neither trips at any
size. The amplitude reported is the mean of the last two peaks (an offset left in the
filter's output cancels) over the gain, the frequency 1 / (the last two half-waves).
A lobe that outlasts the band's longest half-wave ends the run at once (the
oscillation has stopped). The check runs when a lobe ends, so a steady oscillation
trips one half-wave at most after the time threshold (after `MIN_HALF_WAVES`
half-waves when those take longer: below 30 Hz at 50 ms), plus the next lobe's rise to
h and the sample it is seen at.

Measured (band 25-200 Hz, 0.3 mrad, 50 ms, 1 kHz)
--------------------------------------------------

The figures below were taken with the band's floor at 25 Hz; it ships at 35 Hz since
(config/rig.toml says why), and tests/test_oscillation.py holds the same properties at
whatever band the config ships.


- Pure sines of 0.42 and 1.2 mrad from 26 to 198 Hz, 16 phases each: amplitude within
  3.2 %, frequency within 1.9 % (the worst at 5-6 samples a period). With the rig's
  0.06 mrad noise, tripped 52-58 ms after the onset at 48 Hz (1.2 mrad). Not tripped,
  at 0.6 and 6 mrad: 0.5-22 Hz and 224-360 Hz (the band widened by 5 % ends at 23.8
  and 210 Hz). The edges are soft: a 0.4 mrad sine at 24 or 200 Hz trips or not as
  the noise takes it.
- Noise, white: the rig's 0.06 mrad std, 100 s, peaks at 0.16 mrad after the filter
  (the threshold is 0.3): no trip; 0.1 mrad std neither; 0.15 mrad std (2.5 times the
  rig's) does trip.
- Slow tracking errors: 5 mrad at 0.5, 1 and 8 Hz, 3 mrad at 5 Hz: no trip (the 8 Hz
  one passes the filter at 1.5 mrad, its half-waves are too long).
- Steps of 1.5-10 mrad, spikes of 3 and 10 mrad: no trip.
- A decaying ring does not trip unless it decays by less than 0.6 a period (a damping
  ratio below 0.081) and stays above the threshold for the time: a 3 mrad ring at a
  damping ratio of 0.12 does not at 35, 48 and 90 Hz, but does at 27 Hz, where the
  band-pass's own response near its floor stretches it.
- Closed loop (lockstep, the law before issue 12's, computed torque with kp 900, kd 60,
  which limit-cycles at the hold at (3 deg, -2 deg)): seal friction x0.5 and x0.1
  after a 1.2 mrad sensor step, x0.01 from noise alone, and the nominal plant after a
  1.5 mrad and a 3 mrad step all end in OSCILLATION (0.5-1.2 mrad at 47-49 Hz), and in
  nothing else; without the check the first four end in ESTIMATE_INVALID, 113-602 ms
  after OSCILLATION latches with it. The stop is over and the spools null 14-21 ms
  after the latch.

Per sample: the band-pass (4 multiplications), the lobe's peak and two crossing tests;
a complex gain when a lobe ends (every 10 ms at 50 Hz). Nothing is allocated.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = [
    "MIN_HALF_WAVES",
    "Biquad",
    "OscillationDetector",
    "bandpass",
    "gain",
    "parabolic_peak",
]

MIN_HALF_WAVES = 3
"""An oscillation is at least this many alternating half-waves in a row: a step through
the band-pass gives one lobe, a spike two (module docstring)."""

_HYSTERESIS = 0.5  # of the amplitude: a lobe counts once the signal passes +-this
# consecutive half-waves of an oscillation last within this factor of each other (an
# offset of half the amplitude in the band-pass's output makes them 2:1)
_REGULARITY = 2.0
# a half-wave is in the band when it lasts between the band's half periods, widened by
# this factor either way (its ends are interpolated between samples: module docstring)
_BAND_TOLERANCE = 1.05
# a limit cycle keeps its amplitude (or grows); a ring decays: a half-wave whose peak is
# below this share of the peak one period before it (same sign, so an offset in the
# band-pass's output cancels) is a ring's, and the run starts again from it. 0.6 a
# period is a damping ratio of 0.081
_SUSTAIN = 0.6


class Biquad(NamedTuple):
    """One second-order section y = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) x."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


def bandpass(low_hz: float, high_hz: float, rate_hz: float) -> Biquad:
    """The second-order Butterworth band-pass with -3 dB edges at `low_hz`, `high_hz`
    (0 < low < high < rate / 2), by the bilinear transform with both edges prewarped:
    the analog B s / (s^2 + B s + W0^2), B = W2 - W1, W0^2 = W1 W2; gain 1 where the
    analog W0 maps to (what scipy.signal.butter(1, (low, high), "bandpass", fs=rate)
    gives). Raises ValueError naming the band when it is not inside (0, rate / 2)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0.0 and 0.0 < low_hz < high_hz < rate_hz / 2.0):
        raise ValueError(
            f"band ({low_hz!r}, {high_hz!r}) Hz at {rate_hz!r} Hz: expected 0 < low < high"
            " < the Nyquist rate (rate / 2)"
        )
    k = 2.0 * rate_hz
    w1 = k * math.tan(math.pi * low_hz / rate_hz)
    w2 = k * math.tan(math.pi * high_hz / rate_hz)
    bw, w0_sq = w2 - w1, w1 * w2
    a0 = k * k + bw * k + w0_sq
    return Biquad(
        bw * k / a0, 0.0, -bw * k / a0, 2.0 * (w0_sq - k * k) / a0, (k * k - bw * k + w0_sq) / a0
    )


def gain(section: Biquad, frequency_hz: float, rate_hz: float) -> float:
    """|H(e^jw)| of `section` at `frequency_hz`."""
    w = 2.0 * math.pi * frequency_hz / rate_hz
    z1 = complex(math.cos(w), -math.sin(w))  # z^-1
    z2 = z1 * z1
    s = section
    return abs((s.b0 + s.b1 * z1 + s.b2 * z2) / (1.0 + s.a1 * z1 + s.a2 * z2))


def parabolic_peak(before: float, at: float, after: float) -> float:
    """The vertex of the parabola through three equally spaced samples whose middle one
    is the largest in magnitude: a sampled sine's peak to within 0.03 % at 20 samples a
    period, 0.4 % at 10, 2.6 % at 6 (the largest sample alone is up to 1.2 %, 4.9 % and
    13 % low there)."""
    curvature = before - 2.0 * at + after
    if curvature == 0.0:
        return abs(at)
    return abs(at - (before - after) * (before - after) / (8.0 * curvature))


class OscillationDetector:
    """One axis's tracking error: feed `update(t_s, x)` once a cycle; `oscillating`
    says whether the last half-waves are an oscillation in the band (module docstring),
    `amplitude_rad`, `frequency_hz` and `duration_s` what the last counted ones were.

    The state is explicit and the time comes in the inputs: no clock is read. Per
    sample: the band-pass (4 multiplications), the lobe's peak and two tests for a
    crossing; a little more when a half-wave ends (every 10 ms at 50 Hz). Nothing is
    allocated.
    """

    __slots__ = (
        "_a1",
        "_a2",
        "_b0",
        "_half_max_s",
        "_half_min_s",
        "_halves",
        "_hysteresis",
        "_lobe_start",
        "_offset",
        "_peak",
        "_prev_lasted",
        "_prev_peak",
        "_prev_prev_peak",
        "_rate_hz",
        "_run_start",
        "_section",
        "_sign",
        "_t1",
        "_time_s",
        "_y1",
        "_y2",
        "_z1",
        "_z2",
        "amplitude_rad",
        "amplitude_threshold_rad",
        "band_hz",
        "duration_s",
        "frequency_hz",
        "oscillating",
        "time_threshold_s",
    )

    def __init__(
        self, band_hz: tuple[float, float], amplitude_rad: float, time_s: float, rate_hz: float
    ) -> None:
        """`band_hz` (low, high) inside (0, rate_hz / 2); an oscillation of at least
        `amplitude_rad` (its amplitude, not its peak-to-peak) for at least `time_s` at
        the sample rate `rate_hz`. Raises ValueError naming a value that is not usable."""
        if not (math.isfinite(amplitude_rad) and amplitude_rad > 0.0):
            raise ValueError(f"amplitude {amplitude_rad!r} rad: expected a positive number")
        if not (math.isfinite(time_s) and time_s > 0.0):
            raise ValueError(f"time {time_s!r} s: expected a positive number")
        low, high = band_hz
        section = bandpass(low, high, rate_hz)
        self._section = section
        # b1 = 0 and b2 = -b0 for this band-pass: the update below uses that
        self._b0, self._a1, self._a2 = section.b0, section.a1, section.a2
        self._rate_hz = float(rate_hz)
        self.band_hz = (float(low), float(high))
        self.amplitude_threshold_rad = float(amplitude_rad)
        self.time_threshold_s = float(time_s)
        self._hysteresis = _HYSTERESIS * amplitude_rad
        self._time_s = time_s - 1e-9  # k / rate_hz carries rounding
        self._half_min_s = 0.5 / high / _BAND_TOLERANCE
        self._half_max_s = 0.5 / low * _BAND_TOLERANCE
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next sample starts the filter at rest on it."""
        self._offset = math.nan
        self._z1 = self._z2 = 0.0
        self._y1 = self._y2 = 0.0
        self._t1 = math.nan  # the time of the last sample, s
        self._sign = 0  # of the lobe in progress; 0: none yet
        self._lobe_start = math.nan  # its start: where it crossed the threshold, s
        self._peak = 0.0  # its largest |y| so far
        self._prev_peak = 0.0  # the peak of the half-wave before it
        self._prev_prev_peak = 0.0  # and of the one before that (same sign as this one)
        self._prev_lasted = 0.0  # and how long that one lasted, s
        self._run_start = 0.0  # the start of the run of counted half-waves, s
        self._halves = 0  # half-waves in that run
        self.oscillating = False
        self.amplitude_rad = 0.0
        self.frequency_hz = 0.0
        self.duration_s = 0.0

    def update(self, t_s: float, x: float) -> bool:
        """One sample `x` (rad) taken at `t_s` (s, increasing); returns `oscillating`.
        A sample that is not finite is skipped (the filter holds: the other checks
        name such a value)."""
        if not -1e9 < x < 1e9:  # NaN, inf
            return self.oscillating
        offset = self._offset
        if offset != offset:  # first sample: the filter starts at rest on it
            offset = self._offset = x
            self._t1 = t_s
        u = x - offset  # the band-pass has no gain at DC: this is its steady state
        b0 = self._b0
        y = b0 * u + self._z1
        self._z1 = self._z2 - self._a1 * y
        self._z2 = -b0 * u - self._a2 * y
        y1 = self._y1
        y2 = self._y2
        ay = -y if y < 0.0 else y
        ay1 = -y1 if y1 < 0.0 else y1
        if ay1 > ay and ay1 >= (-y2 if y2 < 0.0 else y2):
            # the last sample was a peak of |y|: refine it between its neighbours
            peak = parabolic_peak(y2, y1, y)
            if peak > self._peak:
                self._peak = peak
        elif ay > self._peak:
            self._peak = ay
        h = self._hysteresis
        sign = self._sign
        if (y > h and sign <= 0) or (y < -h and sign >= 0):
            # a lobe of the other sign: it began, and the one in progress ended, where
            # y crossed the threshold, between the last two samples
            threshold = h if y > 0.0 else -h
            start = t_s - (t_s - self._t1) * (y - threshold) / (y - y1)
            if sign != 0:
                self._end_half_wave(start)
            self._sign = 1 if y > 0.0 else -1
            self._lobe_start = start
            self._peak = ay
        elif self._halves and t_s - self._lobe_start > self._half_max_s:
            # the lobe in progress outlasts the band's half-wave: the oscillation has
            # stopped (that lobe will not count when it ends)
            self._halves = 0
            self.oscillating = False
        self._y2 = y1
        self._y1 = y
        self._t1 = t_s
        return self.oscillating

    def _end_half_wave(self, t_end: float) -> None:
        """The lobe in progress ended at `t_end`: count it as a half-wave, or end the run."""
        lasted = t_end - self._lobe_start
        peak = self._peak
        previous = self._prev_lasted
        self._prev_lasted = lasted
        in_band = self._half_min_s <= lasted <= self._half_max_s
        # the band-pass's gain at the half-wave's own frequency: the error's amplitude
        amplitude = peak / gain(self._section, 0.5 / lasted, self._rate_hz) if in_band else 0.0
        if amplitude < self.amplitude_threshold_rad:
            self._halves = 0
            self.oscillating = False
            self._prev_prev_peak = self._prev_peak
            self._prev_peak = peak
            return
        decaying = self._halves >= 2 and peak < _SUSTAIN * self._prev_prev_peak
        if (
            self._halves == 0
            or not previous <= _REGULARITY * lasted <= _REGULARITY**2 * previous
            or decaying
        ):
            # the first, or one out of step with the one before it (a transient's lobe
            # next to ringing), or a decaying ring's: the run starts again here
            self._run_start = self._lobe_start
            self._halves = 0
            self.oscillating = False
        self._halves += 1
        if self._halves > 1:
            # over the last period: its two peaks (an offset left in the band-pass's
            # output cancels) and its two half-waves
            frequency = 1.0 / (lasted + previous)
            self.amplitude_rad = (
                0.5 * (peak + self._prev_peak) / gain(self._section, frequency, self._rate_hz)
            )
            self.frequency_hz = frequency
        else:
            self.amplitude_rad = amplitude
            self.frequency_hz = 0.5 / lasted
        span = t_end - self._run_start
        self.duration_s = span
        self.oscillating = self._halves >= MIN_HALF_WAVES and span >= self._time_s
        self._prev_prev_peak = self._prev_peak
        self._prev_peak = peak
