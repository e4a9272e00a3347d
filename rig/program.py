"""The program items: what an operator asks the rig's reference to do, defined once.

A program is a sequence of items, each one of:

- `Target`: go to (alpha, beta) and arrive at rest, then stay there `dwell_s`.
- `ConeSweep`: the platform axis sweeps a cone of half-angle theta for `turns` turns
  at an azimuth rate, then comes to rest at the last point.
- `Sine`: a sine on alpha, beta or both (one frequency, whole cycles, an amplitude,
  offset and phase per axis), approached from wherever the platform is, then brought
  to rest at its end point.
- `SteppedSine`: a series of Sines, one per frequency (settling + measuring cycles
  each), run as exactly those Sine items in order.
- `SweptSine`: a chirp from a start to an end frequency over a duration, linear or
  logarithmic, on alpha, beta or both.
- `Triangle`: strokes at a constant rate between offset +- amplitude, with
  jerk-limited turnarounds, for hysteresis and slew.
- `Hold`: go to (alpha, beta), arrive at rest and hold there `duration_s` (a Target
  with a dwell, under its own segment names: a drift test reads its `hold`).

Everyone speaks these types: the command parser builds them (`rig.telemetry.
parse_program`, the Zenoh command JSON and the program files), the trajectory generator
runs them (`controller.trajectory`), the checker's process moves them as rows of
floats (`item_row` / `item_from_row`). What an item says about itself is here: its
derived quantities (a cone's duration and last azimuth) and whether its fields are in
its domain (`not_finite`, `out_of_domain`). What it needs of the rig (the workspace,
the limits, the forces) is the generator's acceptance check. SI units, in the field
names.

One thing at this size: the items' one definition, each a frozen dataclass with its
formula and its own field checks, and their row form (`item_row`, `item_from_row`),
which must name every kind.
"""

from __future__ import annotations

import enum
import math
import numbers
from dataclasses import dataclass


def _is_finite_number(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True, slots=True)
class Target:
    """Go to (alpha_rad, beta_rad), rad, arriving at rest; then stay there dwell_s, s."""

    alpha_rad: float
    beta_rad: float
    dwell_s: float = 0.0

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        if all(_is_finite_number(x) for x in (self.alpha_rad, self.beta_rad, self.dwell_s)):
            return None
        return (
            f"alpha = {self.alpha_rad!r}, beta = {self.beta_rad!r},"
            f" dwell = {self.dwell_s!r} s: expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a target, else why not."""
        if self.dwell_s < 0.0:
            return f"dwell {self.dwell_s} s is negative"
        return None


@dataclass(frozen=True, slots=True)
class ConeSweep:
    """Sweep the platform axis around a cone of half-angle theta_rad (rad, 0 < theta < pi/2).

    The azimuth phi (rad, from -y towards +x, `rig.kinematics.cone_motion`) starts at
    phi_start_rad and advances at phi_rate_rad_s (rad/s, either sign, not 0) for `turns`
    turns (> 0, fractions allowed); then the reference comes to rest at the last point.
    """

    theta_rad: float
    phi_rate_rad_s: float
    turns: float
    phi_start_rad: float = 0.0

    @property
    def sweep_duration_s(self) -> float:
        """Time on the cone, s: turns * 2 pi / |phi_rate|."""
        return 2.0 * math.pi * self.turns / abs(self.phi_rate_rad_s)

    @property
    def phi_end_rad(self) -> float:
        """Azimuth of the last point, rad."""
        return self.phi_start_rad + math.copysign(2.0 * math.pi * self.turns, self.phi_rate_rad_s)

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        values = (self.theta_rad, self.phi_rate_rad_s, self.turns, self.phi_start_rad)
        if all(_is_finite_number(x) for x in values):
            return None
        return (
            f"theta = {self.theta_rad!r}, phi_rate = {self.phi_rate_rad_s!r},"
            f" turns = {self.turns!r}, phi_start = {self.phi_start_rad!r}:"
            " expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a cone sweep, else why not."""
        if not 0.0 < self.theta_rad < 0.5 * math.pi:
            return f"theta {self.theta_rad} rad is not in (0, pi/2)"
        if self.phi_rate_rad_s == 0.0:
            return "phi_rate is 0"
        if self.turns <= 0.0:
            return f"turns {self.turns} is not positive"
        return None


@dataclass(frozen=True, slots=True)
class Sine:
    """A sine on each axis: q(s) = offset + amplitude * sin(2 pi f s + phase), rad, for
    s in [0, cycles / f] (s: seconds on the sine), the same frequency_hz f (Hz, > 0) and
    whole `cycles` (an integer >= 1) on both axes; an amplitude 0 leaves that axis at its
    offset. Amplitudes (rad) are >= 0 and not both 0 (a lag is a phase, rad). It ends
    where it began, at offset + amplitude * sin(phase) per axis, moving; then the
    reference comes to rest at that point.
    """

    alpha_amplitude_rad: float
    beta_amplitude_rad: float
    frequency_hz: float
    cycles: int
    alpha_offset_rad: float = 0.0
    beta_offset_rad: float = 0.0
    alpha_phase_rad: float = 0.0
    beta_phase_rad: float = 0.0

    @property
    def duration_s(self) -> float:
        """Time on the sine, s: cycles / frequency."""
        return self.cycles / self.frequency_hz

    @property
    def omega_rad_s(self) -> float:
        """The angular frequency 2 pi f, rad/s."""
        return 2.0 * math.pi * self.frequency_hz

    def state_at(self, s: float) -> tuple[float, float, float, float, float, float]:
        """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) at s seconds on the
        sine (rad, rad/s, rad/s^2): the formula, nothing else."""
        w = 2.0 * math.pi * self.frequency_hz
        xa = w * s + self.alpha_phase_rad
        xb = w * s + self.beta_phase_rad
        aa, ab = self.alpha_amplitude_rad, self.beta_amplitude_rad
        sa, sb = math.sin(xa), math.sin(xb)
        return (
            self.alpha_offset_rad + aa * sa,
            self.beta_offset_rad + ab * sb,
            aa * w * math.cos(xa),
            ab * w * math.cos(xb),
            -aa * w * w * sa,
            -ab * w * w * sb,
        )

    @property
    def end_point(self) -> tuple[float, float]:
        """(alpha, beta), rad, where the sine begins and (whole cycles) ends."""
        return (
            self.alpha_offset_rad + self.alpha_amplitude_rad * math.sin(self.alpha_phase_rad),
            self.beta_offset_rad + self.beta_amplitude_rad * math.sin(self.beta_phase_rad),
        )

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        values = (
            self.alpha_amplitude_rad, self.beta_amplitude_rad, self.frequency_hz,
            self.cycles, self.alpha_offset_rad, self.beta_offset_rad,
            self.alpha_phase_rad, self.beta_phase_rad,
        )  # fmt: skip
        if all(_is_finite_number(x) for x in values):
            return None
        return (
            f"amplitude = ({self.alpha_amplitude_rad!r}, {self.beta_amplitude_rad!r}),"
            f" frequency = {self.frequency_hz!r} Hz, cycles = {self.cycles!r},"
            f" offset = ({self.alpha_offset_rad!r}, {self.beta_offset_rad!r}),"
            f" phase = ({self.alpha_phase_rad!r}, {self.beta_phase_rad!r}):"
            " expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a sine, else why not."""
        if self.alpha_amplitude_rad < 0.0 or self.beta_amplitude_rad < 0.0:
            return (
                f"amplitude ({self.alpha_amplitude_rad}, {self.beta_amplitude_rad}) rad:"
                " negative (a sign is a phase of pi)"
            )
        if self.alpha_amplitude_rad == 0.0 and self.beta_amplitude_rad == 0.0:
            return "amplitude is 0 on both axes"
        if self.frequency_hz <= 0.0:
            return f"frequency {self.frequency_hz} Hz is not positive"
        if self.cycles != int(self.cycles) or self.cycles < 1:
            return f"cycles {self.cycles} is not a whole number >= 1"
        return None


@dataclass(frozen=True, slots=True)
class Hold:
    """Go to (alpha_rad, beta_rad), rad, arriving at rest, and hold there duration_s
    (s, > 0): a drift test's item. It is a `Target` with a dwell in all but its
    segments' names (`hold_approach`, `hold`), and runs and is checked as that Target
    (`as_target`)."""

    alpha_rad: float
    beta_rad: float
    duration_s: float

    def as_target(self) -> Target:
        """The Target it runs as: the same point, dwell_s = duration_s."""
        return Target(self.alpha_rad, self.beta_rad, self.duration_s)

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        if all(_is_finite_number(x) for x in (self.alpha_rad, self.beta_rad, self.duration_s)):
            return None
        return (
            f"alpha = {self.alpha_rad!r}, beta = {self.beta_rad!r},"
            f" duration = {self.duration_s!r} s: expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a hold, else why not."""
        if self.duration_s <= 0.0:
            return f"duration {self.duration_s} s is not positive"
        return None


@dataclass(frozen=True, slots=True)
class SteppedSine:
    """A stepped-sine series: one `Sine` per frequency (`sines`), in the order given
    (any order; a frequency may repeat), each of settling_cycles (an integer >= 0) +
    measuring_cycles (an integer >= 1) whole cycles, the same amplitude, offset and
    phase per axis as a Sine's. It runs and is checked as exactly those Sine items in
    order, each approached from rest at the previous one's end point and stopped there
    (segments sine_approach, sine, sine_stop each): the n-th `sine` segment is the
    n-th frequency, and the references are the program of its sines', bit for bit.
    """

    alpha_amplitude_rad: float
    beta_amplitude_rad: float
    frequencies_hz: tuple[float, ...]
    settling_cycles: int
    measuring_cycles: int
    alpha_offset_rad: float = 0.0
    beta_offset_rad: float = 0.0
    alpha_phase_rad: float = 0.0
    beta_phase_rad: float = 0.0

    def sines(self) -> tuple[Sine, ...]:
        """Its Sine items, one per frequency, in order."""
        cycles = self.settling_cycles + self.measuring_cycles
        shape = (self.alpha_offset_rad, self.beta_offset_rad,
                 self.alpha_phase_rad, self.beta_phase_rad)  # fmt: skip
        amplitudes = (self.alpha_amplitude_rad, self.beta_amplitude_rad)
        return tuple(Sine(*amplitudes, f, cycles, *shape) for f in self.frequencies_hz)

    @property
    def end_point(self) -> tuple[float, float]:
        """(alpha, beta), rad, where each of its sines begins and ends."""
        return Sine(self.alpha_amplitude_rad, self.beta_amplitude_rad, 1.0, 1,
                    self.alpha_offset_rad, self.beta_offset_rad,
                    self.alpha_phase_rad, self.beta_phase_rad).end_point  # fmt: skip

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not) and the frequencies
        a tuple of them, else what is not."""
        values = (
            self.alpha_amplitude_rad, self.beta_amplitude_rad, self.settling_cycles,
            self.measuring_cycles, self.alpha_offset_rad, self.beta_offset_rad,
            self.alpha_phase_rad, self.beta_phase_rad,
        )  # fmt: skip
        freqs = self.frequencies_hz
        if (
            all(_is_finite_number(x) for x in values)
            and isinstance(freqs, tuple)
            and all(_is_finite_number(f) for f in freqs)
        ):
            return None
        return (
            f"amplitude = ({self.alpha_amplitude_rad!r}, {self.beta_amplitude_rad!r}),"
            f" frequencies = {freqs!r} Hz, settling_cycles = {self.settling_cycles!r},"
            f" measuring_cycles = {self.measuring_cycles!r},"
            f" offset = ({self.alpha_offset_rad!r}, {self.beta_offset_rad!r}),"
            f" phase = ({self.alpha_phase_rad!r}, {self.beta_phase_rad!r}):"
            " expected finite numbers (the frequencies a tuple of them)"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a stepped sine, else why not."""
        if not self.frequencies_hz:
            return "no frequencies"
        if self.settling_cycles != int(self.settling_cycles) or self.settling_cycles < 0:
            return f"settling_cycles {self.settling_cycles} is not a whole number >= 0"
        if self.measuring_cycles != int(self.measuring_cycles) or self.measuring_cycles < 1:
            return f"measuring_cycles {self.measuring_cycles} is not a whole number >= 1"
        for k, sine in enumerate(self.sines()):
            problem = sine.out_of_domain()
            if problem is not None:
                return f"frequency {k} ({sine.frequency_hz} Hz): {problem}"
        return None


class SweepSpacing(enum.Enum):
    """How a swept sine's frequency moves from its start to its end."""

    LINEAR = "linear"  # f(s) = f0 + (f1 - f0) s / T
    LOGARITHMIC = "logarithmic"  # f(s) = f0 (f1 / f0)^(s / T): equal time per octave


@dataclass(frozen=True, slots=True)
class SweptSine:
    """A swept sine (a chirp) on each axis: q(s) = offset + amplitude * sin(phase +
    theta(s)), theta(s) = 2 pi int_0^s f(u) du, rad, for s in [0, duration_s], the
    frequency f (Hz) moving from start_frequency_hz to end_frequency_hz (each > 0;
    either way, or equal) linearly or exponentially in s (`spacing`), the same on
    both axes. Amplitudes as a Sine's (>= 0, not both 0). It is approached as a sine
    is, arriving with its start state, and after duration_s brought to rest at its
    end point, state_at(duration_s)'s position.
    """

    alpha_amplitude_rad: float
    beta_amplitude_rad: float
    start_frequency_hz: float
    end_frequency_hz: float
    duration_s: float
    spacing: SweepSpacing = SweepSpacing.LINEAR
    alpha_offset_rad: float = 0.0
    beta_offset_rad: float = 0.0
    alpha_phase_rad: float = 0.0
    beta_phase_rad: float = 0.0

    @property
    def rate(self) -> float:
        """df/ds, Hz/s (linear), or d ln f / ds, 1/s (logarithmic)."""
        f0, f1, t = self.start_frequency_hz, self.end_frequency_hz, self.duration_s
        if self.spacing is SweepSpacing.LINEAR:
            return (f1 - f0) / t
        return math.log(f1 / f0) / t

    def frequency_at(self, s: float) -> float:
        """The instantaneous frequency at s seconds on the sweep, Hz."""
        if self.spacing is SweepSpacing.LINEAR:
            return self.start_frequency_hz + self.rate * s
        return self.start_frequency_hz * math.exp(self.rate * s)

    def sweep_phase_at(self, s: float) -> float:
        """theta(s) = 2 pi int_0^s f(u) du, rad (the axes' phases not included)."""
        f0, c = self.start_frequency_hz, self.rate
        if self.spacing is SweepSpacing.LINEAR:
            return 2.0 * math.pi * (f0 * s + 0.5 * c * s * s)
        if c == 0.0:
            return 2.0 * math.pi * f0 * s
        return 2.0 * math.pi * f0 * math.expm1(c * s) / c

    def derivatives_at(self, s: float) -> tuple[float, float, float]:
        """(theta', theta'', theta''') at s: 2 pi (f, df/ds, d2f/ds2), rad/s^1..3, the
        chirp-rate terms of the velocity, acceleration and jerk."""
        f, c = self.frequency_at(s), self.rate
        w = 2.0 * math.pi
        if self.spacing is SweepSpacing.LINEAR:
            return w * f, w * c, 0.0
        return w * f, w * c * f, w * c * c * f

    def state_at(self, s: float) -> tuple[float, float, float, float, float, float]:
        """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) at s seconds on the
        sweep (rad, rad/s, rad/s^2): offset + A sin x, A theta' cos x and A (theta''
        cos x - theta'^2 sin x), x = phase + theta(s): the formula, nothing else."""
        th = self.sweep_phase_at(s)
        d1, d2, _ = self.derivatives_at(s)
        xa = self.alpha_phase_rad + th
        xb = self.beta_phase_rad + th
        aa, ab = self.alpha_amplitude_rad, self.beta_amplitude_rad
        sa, sb, ca, cb = math.sin(xa), math.sin(xb), math.cos(xa), math.cos(xb)
        return (
            self.alpha_offset_rad + aa * sa,
            self.beta_offset_rad + ab * sb,
            aa * d1 * ca,
            ab * d1 * cb,
            aa * (d2 * ca - d1 * d1 * sa),
            ab * (d2 * cb - d1 * d1 * sb),
        )

    def peaks_at(self, s: float) -> tuple[float, float, float]:
        """The peak |velocity|, |acceleration| and |jerk| over the phase at s, per unit
        amplitude: theta', sqrt(theta'^4 + theta''^2) and sqrt((theta''' - theta'^3)^2
        + 9 theta'^2 theta''^2) (the jerk is (theta''' - theta'^3) cos x - 3 theta'
        theta'' sin x)."""
        d1, d2, d3 = self.derivatives_at(s)
        return (
            d1,
            math.hypot(d1 * d1, d2),
            math.hypot(d3 - d1 * d1 * d1, 3.0 * d1 * d2),
        )

    @property
    def end_point(self) -> tuple[float, float]:
        """(alpha, beta), rad, at the sweep's end, where it comes to rest."""
        q = self.state_at(self.duration_s)
        return (q[0], q[1])

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not) and spacing a
        SweepSpacing, else what is not."""
        values = (
            self.alpha_amplitude_rad, self.beta_amplitude_rad, self.start_frequency_hz,
            self.end_frequency_hz, self.duration_s, self.alpha_offset_rad,
            self.beta_offset_rad, self.alpha_phase_rad, self.beta_phase_rad,
        )  # fmt: skip
        if all(_is_finite_number(x) for x in values) and isinstance(self.spacing, SweepSpacing):
            return None
        return (
            f"amplitude = ({self.alpha_amplitude_rad!r}, {self.beta_amplitude_rad!r}),"
            f" frequency = {self.start_frequency_hz!r} to {self.end_frequency_hz!r} Hz,"
            f" duration = {self.duration_s!r} s, spacing = {self.spacing!r},"
            f" offset = ({self.alpha_offset_rad!r}, {self.beta_offset_rad!r}),"
            f" phase = ({self.alpha_phase_rad!r}, {self.beta_phase_rad!r}):"
            " expected finite numbers and a SweepSpacing"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a swept sine, else why not."""
        if self.alpha_amplitude_rad < 0.0 or self.beta_amplitude_rad < 0.0:
            return (
                f"amplitude ({self.alpha_amplitude_rad}, {self.beta_amplitude_rad}) rad:"
                " negative (a sign is a phase of pi)"
            )
        if self.alpha_amplitude_rad == 0.0 and self.beta_amplitude_rad == 0.0:
            return "amplitude is 0 on both axes"
        if self.start_frequency_hz <= 0.0 or self.end_frequency_hz <= 0.0:
            return (
                f"frequency {self.start_frequency_hz} to {self.end_frequency_hz} Hz:"
                " not both positive"
            )
        if self.duration_s <= 0.0:
            return f"duration {self.duration_s} s is not positive"
        return None


@dataclass(frozen=True, slots=True)
class Triangle:
    """A triangle wave for hysteresis and slew: each axis strokes between offset -
    amplitude and offset + amplitude (rad, >= 0, not both 0), the two in proportion
    (a straight line, in phase), at a constant rate on each stroke: rate_rad_s (rad/s,
    > 0) on the axis of the larger amplitude, the other's in proportion; for `cycles`
    (an integer >= 1) whole periods. Its turnarounds are jerk-limited and analytic
    (`profile`: constant jerk, then constant acceleration if the limit is reached,
    then constant jerk back, symmetric about the apex at offset +- amplitude), at the
    turnaround acceleration and jerk the generator gives it from its limits. It
    starts and ends at the offset on an up-stroke, moving at the rate; it is approached
    with that state, as a sine is, and brought to rest at the offset at its end.
    """

    alpha_amplitude_rad: float
    beta_amplitude_rad: float
    rate_rad_s: float
    cycles: int
    alpha_offset_rad: float = 0.0
    beta_offset_rad: float = 0.0

    @property
    def end_point(self) -> tuple[float, float]:
        """(alpha, beta), rad: the offset, where it starts and ends."""
        return (self.alpha_offset_rad, self.beta_offset_rad)

    def profile(self, acceleration: float, jerk: float) -> TriangleProfile:
        """Its motion with turnarounds at this acceleration (rad/s^2) and jerk (rad/s^3),
        both on the axis of the larger amplitude (positive)."""
        v = self.rate_rad_s
        t1 = math.sqrt(2.0 * v / jerk)
        if jerk * t1 <= acceleration:  # the acceleration limit is not reached
            a, t2 = jerk * t1, 0.0
        else:
            a, t1 = acceleration, acceleration / jerk
            t2 = 2.0 * v / acceleration - t1
        # from the turnaround's start (+v, 0 acceleration) to its apex, at half of it
        x, _, _ = _turn(v, a, jerk, t1, t2, t1 + 0.5 * t2)
        big = max(self.alpha_amplitude_rad, self.beta_amplitude_rad)
        stroke_s = 2.0 * (big - x) / v
        turn_s = 2.0 * t1 + t2
        return TriangleProfile(
            self, acceleration, jerk, t1, t2, x, stroke_s, turn_s, 2.0 * (stroke_s + turn_s)
        )

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        values = (
            self.alpha_amplitude_rad, self.beta_amplitude_rad, self.rate_rad_s,
            self.cycles, self.alpha_offset_rad, self.beta_offset_rad,
        )  # fmt: skip
        if all(_is_finite_number(x) for x in values):
            return None
        return (
            f"amplitude = ({self.alpha_amplitude_rad!r}, {self.beta_amplitude_rad!r}),"
            f" rate = {self.rate_rad_s!r} rad/s, cycles = {self.cycles!r},"
            f" offset = ({self.alpha_offset_rad!r}, {self.beta_offset_rad!r}):"
            " expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a triangle, else why not."""
        if self.alpha_amplitude_rad < 0.0 or self.beta_amplitude_rad < 0.0:
            return (
                f"amplitude ({self.alpha_amplitude_rad}, {self.beta_amplitude_rad}) rad: negative"
            )
        if self.alpha_amplitude_rad == 0.0 and self.beta_amplitude_rad == 0.0:
            return "amplitude is 0 on both axes"
        if self.rate_rad_s <= 0.0:
            return f"rate {self.rate_rad_s} rad/s is not positive"
        if self.cycles != int(self.cycles) or self.cycles < 1:
            return f"cycles {self.cycles} is not a whole number >= 1"
        return None


def _turn(v: float, a: float, j: float, t1: float, t2: float, tau: float):
    """A top turnaround's (x, v, acc) tau after its start, from (0, +v, 0): jerk -j for
    t1, none for t2 (at -a), +j for t1, ending at (0, -v, 0)."""
    if tau <= t1:
        return v * tau - j * tau**3 / 6.0, v - 0.5 * j * tau * tau, -j * tau
    x1, v1 = v * t1 - j * t1**3 / 6.0, v - 0.5 * j * t1 * t1
    if tau <= t1 + t2:
        u = tau - t1
        return x1 + v1 * u - 0.5 * a * u * u, v1 - a * u, -a
    u = 2.0 * t1 + t2 - tau  # the rest is the start's mirror, run backwards
    return v * u - j * u**3 / 6.0, -(v - 0.5 * j * u * u), -j * u


@dataclass(frozen=True, slots=True)
class TriangleProfile:
    """A `Triangle`'s motion at a turnaround acceleration and jerk (`Triangle.profile`),
    on the axis of the larger amplitude (the other in proportion). Per period, from the
    offset moving up: half an up-stroke, the top turnaround, a down-stroke, the bottom
    turnaround, half an up-stroke. overshoot_rad: how far past a turnaround's start its
    apex lies (the strokes run at the rate between offset +- (amplitude - it));
    stroke_s, turn_s, period_s: the durations, s.
    """

    item: Triangle
    acceleration: float
    jerk: float
    t1_s: float
    t2_s: float
    overshoot_rad: float
    stroke_s: float
    turn_s: float
    period_s: float

    @property
    def duration_s(self) -> float:
        """Time on the triangle, s: cycles periods."""
        return self.item.cycles * self.period_s

    @property
    def end_point(self) -> tuple[float, float]:
        return self.item.end_point

    def state_at(self, s: float) -> tuple[float, float, float, float, float, float]:
        """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) at s seconds on the
        triangle (rad, rad/s, rad/s^2): the piecewise formula, nothing else."""
        item = self.item
        v = item.rate_rad_s
        big = max(item.alpha_amplitude_rad, item.beta_amplitude_rad)
        edge = big - self.overshoot_rad  # where the strokes end
        half, turn = 0.5 * self.stroke_s, self.turn_s
        r = s - math.floor(s / self.period_s) * self.period_s
        if r < half:
            x, xd, xdd = v * r, v, 0.0
        elif r < half + turn:
            x, xd, xdd = _turn(v, self.acceleration, self.jerk, self.t1_s, self.t2_s, r - half)
            x += edge
        elif r < half + turn + self.stroke_s:
            x, xd, xdd = edge - v * (r - half - turn), -v, 0.0
        elif r < half + 2.0 * turn + self.stroke_s:
            u = r - half - turn - self.stroke_s
            x, xd, xdd = _turn(v, self.acceleration, self.jerk, self.t1_s, self.t2_s, u)
            x, xd, xdd = -edge - x, -xd, -xdd
        else:
            x, xd, xdd = -edge + v * (r - half - 2.0 * turn - self.stroke_s), v, 0.0
        ka, kb = item.alpha_amplitude_rad / big, item.beta_amplitude_rad / big
        return (
            item.alpha_offset_rad + ka * x,
            item.beta_offset_rad + kb * x,
            ka * xd,
            kb * xd,
            ka * xdd,
            kb * xdd,
        )


ProgramItem = Target | ConeSweep | Sine | Hold | SteppedSine | SweptSine | Triangle


def item_row(item: ProgramItem) -> tuple[float, ...]:
    """A program item as plain floats, what crosses a process boundary cheaply:
    (0, alpha, beta, dwell) for a Target, (1, theta, phi_rate, turns, phi_start) for a
    ConeSweep, (2, its eight fields in order) for a Sine, (3, amplitudes, settling and
    measuring cycles, offsets, phases, then the frequencies: as many as the row is
    longer than 9) for a SteppedSine, (4, amplitudes, start and end frequency,
    duration, spacing 0 linear / 1 logarithmic, offsets, phases) for a SweptSine, (5,
    amplitudes, rate, cycles, offsets) for a Triangle, (6,
    alpha, beta, duration) for a Hold
    (`item_from_row` gives it back). Raises TypeError for anything else."""
    if isinstance(item, Target):
        return (0.0, item.alpha_rad, item.beta_rad, item.dwell_s)
    if isinstance(item, ConeSweep):
        return (1.0, item.theta_rad, item.phi_rate_rad_s, item.turns, item.phi_start_rad)
    if isinstance(item, Sine):
        return (
            2.0, item.alpha_amplitude_rad, item.beta_amplitude_rad, item.frequency_hz,
            float(item.cycles), item.alpha_offset_rad, item.beta_offset_rad,
            item.alpha_phase_rad, item.beta_phase_rad,
        )  # fmt: skip
    if isinstance(item, Hold):
        return (6.0, item.alpha_rad, item.beta_rad, item.duration_s)
    if isinstance(item, SweptSine):
        return (
            4.0, item.alpha_amplitude_rad, item.beta_amplitude_rad, item.start_frequency_hz,
            item.end_frequency_hz, item.duration_s,
            0.0 if item.spacing is SweepSpacing.LINEAR else 1.0,
            item.alpha_offset_rad, item.beta_offset_rad,
            item.alpha_phase_rad, item.beta_phase_rad,
        )  # fmt: skip
    if isinstance(item, Triangle):
        return (
            5.0, item.alpha_amplitude_rad, item.beta_amplitude_rad, item.rate_rad_s,
            float(item.cycles), item.alpha_offset_rad, item.beta_offset_rad,
        )  # fmt: skip
    if isinstance(item, SteppedSine):
        return (
            3.0, item.alpha_amplitude_rad, item.beta_amplitude_rad,
            float(item.settling_cycles), float(item.measuring_cycles),
            item.alpha_offset_rad, item.beta_offset_rad,
            item.alpha_phase_rad, item.beta_phase_rad, *item.frequencies_hz,
        )  # fmt: skip
    raise TypeError(f"not a program item: {item!r}")


def item_from_row(row: tuple[float, ...]) -> ProgramItem:
    """The program item of `item_row`'s row."""
    if row[0] == 0.0:
        return Target(row[1], row[2], row[3])
    if row[0] == 2.0:
        cycles = int(row[4]) if row[4] == int(row[4]) else row[4]  # (a bad one stays bad)
        return Sine(row[1], row[2], row[3], cycles, row[5], row[6], row[7], row[8])
    if row[0] == 6.0:
        return Hold(row[1], row[2], row[3])
    if row[0] == 4.0:
        spacing = SweepSpacing.LINEAR if row[6] == 0.0 else SweepSpacing.LOGARITHMIC
        return SweptSine(*row[1:6], spacing, *row[7:11])
    if row[0] == 5.0:
        cycles = int(row[4]) if row[4] == int(row[4]) else row[4]
        return Triangle(row[1], row[2], row[3], cycles, row[5], row[6])
    if row[0] == 3.0:
        settling, measuring = (int(x) if x == int(x) else x for x in row[3:5])
        return SteppedSine(row[1], row[2], tuple(row[9:]), settling, measuring, *row[5:9])
    return ConeSweep(row[1], row[2], row[3], row[4])


def item_kind(item: ProgramItem) -> str:
    """ "target", "cone_sweep", "sine", "hold", ...: how messages name an item's kind."""
    return _KINDS.get(type(item), "target")


_KINDS = {
    ConeSweep: "cone_sweep", Sine: "sine", Hold: "hold", SteppedSine: "stepped_sine",
    SweptSine: "swept_sine", Triangle: "triangle",
}  # fmt: skip
