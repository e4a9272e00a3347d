"""A program's acceptance checks (off the cycle's hot path): every target and program is
checked before it is accepted, and a refused one changes nothing.

Finite numbers in the item's domain (`rig.program`'s `not_finite`, `out_of_domain`);
the end point (and for a cone CONE_CHECK_POINTS points of it) inside the workspace
with `workspace_margin_m` (`rig.kinematics.workspace_violation`); the planned paths
sampled inside the workspace too (the move from the current reference state, which may
be moving, the approach to a cone and the stop after it); a cone's velocity,
acceleration and jerk inside the per-axis limits; and, with a `ForceCapacity`, the
force each actuator needs along every path within its share at the supply
(`ForceNeed`, held again every cycle by the generator). A refusal is a `Refusal`
naming the item, the point and the limit.

One thing at this size: the check of every item kind (a target, a cone, the sines,
the sweep, the triangle, the hold) is a method over the same planner, workspace band
and force sampling (`_check_path`, `_check_point`, `_path_need`, `_worst_need`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import ruckig

from controller.trajectory.forces import (
    CheckedProgram,
    ForceNeed,
    actuator_forces,
    cone_states,
    harder,
    remaining_needs,
)
from controller.trajectory.limits import AxisLimits, Envelope
from controller.trajectory.reference import Pair
from rig.axis import Axis  # not rig.protocol's: the checker's process never loads the DBC
from rig.kinematics import actuator_lengths, cone_motion, workspace_violation
from rig.program import (
    ConeSweep,
    Hold,
    ProgramItem,
    Sine,
    SteppedSine,
    SweepSpacing,
    SweptSine,
    Target,
    Triangle,
    TriangleProfile,
    item_kind,
)

CONE_CHECK_POINTS = 72  # points of a cone checked against the workspace and the limits
CONE_LIMIT_FRACTION = 0.98  # a cone may use this much of a limit (the samples miss peaks)
PATH_CHECK_MIN_POINTS = 32  # samples of a planned path checked against the workspace
PATH_CHECK_MAX_POINTS = 200
PATH_CHECK_SPACING_S = 0.005  # at most this far apart in time, within the bounds above
_JERK_DPHI_RAD = 1e-4  # central difference of the cone's acceleration over phi
_AXES = ("alpha", "beta")
CONE_FORCE_MAX_POINTS = 2000  # a turn's force samples: one per period up to this many
SINE_CHECK_POINTS = 72  # points of a sine's cycle checked against the workspace (and
# each axis's extremes, where its sine is +-1); its limits are its analytic peaks
SINE_FORCE_MAX_POINTS = 2000  # a cycle's force samples: one per period up to this many
TRIANGLE_CHECK_POINTS = 9  # points of a triangle's line (its ends included) checked
SWEEP_LIMIT_POINTS = 4001  # times across a sweep its peaks are taken at (ends included)
SWEEP_FORCE_MAX_POINTS = 200_000  # a sweep's force samples: one per period up to this many


class RefusalKind(enum.Enum):
    NOT_FINITE = "not_finite"  # NaN or infinity in a target
    INVALID_ITEM = "invalid_item"  # out of its domain (negative dwell, theta >= pi/2, ...)
    EMPTY_PROGRAM = "empty_program"
    OUTSIDE_WORKSPACE = "outside_workspace"  # a target or a cone point
    PATH_OUTSIDE_WORKSPACE = "path_outside_workspace"  # a point of a planned trajectory
    EXCEEDS_LIMITS = "exceeds_limits"  # a cone needs more velocity/acceleration/jerk
    PLANNING_FAILED = "planning_failed"  # ruckig could not plan a checked path
    EXCEEDS_FORCE = "exceeds_force"  # an actuator would need more than its force share


class StrokeLimit(enum.Enum):
    MIN = "min"
    MAX = "max"


@dataclass(frozen=True, slots=True)
class Refusal:
    """Why a target or program was not accepted; the motion goes on unchanged.

    item_index: the program item (0 for set_target); point_index: the cone point (of
    CONE_CHECK_POINTS) or path sample; actuator: 1 or 2 and stroke_limit, for workspace
    refusals; axis, for limit refusals. For EXCEEDS_FORCE: actuator, time_s (s into
    the item), force_n (what it needs, N) and limit_n (the share of what it can make
    at the supply, N).
    """

    kind: RefusalKind
    message: str
    item_index: int | None = None
    point_index: int | None = None
    actuator: int | None = None
    stroke_limit: StrokeLimit | None = None
    axis: Axis | None = None
    time_s: float | None = None
    force_n: float | None = None
    limit_n: float | None = None

    def __str__(self) -> str:
        return self.message


class ProgramChecks:
    """The checks of `TrajectoryGenerator`'s targets and programs, with a ruckig of
    their own (planning a path to check it leaves the cycle's input alone).

    period_s: the generator's (force needs are taken at every step it will take);
    capacity: None checks paths only (no force is checked).
    """

    def __init__(self, envelope: Envelope, period_s: float) -> None:
        band = envelope.band
        self._model, self._margin_m, self._band = band.model, band.margin_m, band
        self._limits, self._capacity = envelope.limits, envelope.capacity
        self._dt = period_s
        self._inv_dt = 1.0 / period_s
        self._ruckig = ruckig.Ruckig(2, period_s)
        self._input = envelope.limits.new_input()
        self._trajectory = ruckig.Trajectory(2)
        self._elapsed_s = 0.0  # the last sine checked: its time, approach to stop (s)

    def check_all(
        self,
        program: tuple,
        label_single: str | None,
        start: tuple[Pair, Pair, Pair],
        supply: tuple[float, bool],
    ) -> Refusal | CheckedProgram:
        """Each item from the rest state the previous one ends in (the first from
        `start`: position, velocity, acceleration); supply: (Pa abs, measured). The
        first refusal, or the program with its needs. label_single: the label of a
        program of one (a `set_target`), None: "item i (kind)"."""
        if not program:
            return Refusal(RefusalKind.EMPTY_PROGRAM, "program: no items")
        per_item: list[ForceNeed] = []
        for i, item in enumerate(program):
            label = label_single or f"item {i} ({type(item).__name__})"
            named = label_single or f"program item {i} ({item_kind(item)})"
            if isinstance(item, Target):
                refusal, end, need = self._check_target(i, item, label, named, start)
            elif isinstance(item, ConeSweep):
                refusal, end, need = self._check_cone(i, item, label, named, start)
            elif isinstance(item, Sine):
                refusal, end, need = self._check_sine(i, item, label, named, start)
            elif isinstance(item, Hold):  # a Target with a dwell, checked as one
                if (refusal := _invalid(i, item, label)) is not None:
                    return refusal
                refusal, end, need = self._check_target(i, item.as_target(), label, named, start)
            elif isinstance(item, SweptSine):
                refusal, end, need = self._check_sweep(i, item, label, named, start)
            elif isinstance(item, Triangle):
                refusal, end, need = self._check_triangle(i, item, label, named, start)
            elif isinstance(item, SteppedSine):
                refusal, end, need = self._check_stepped(i, item, label, named, start)
            else:
                return Refusal(
                    RefusalKind.INVALID_ITEM,
                    f"{label}: not a program item: {item!r}",
                    item_index=i,
                )
            if refusal is None and need is not None:
                refusal = self._force_refusal(need, supply)
                per_item.append(need)
            if refusal is not None:
                return refusal
            start = (end, (0.0, 0.0), (0.0, 0.0))
        return CheckedProgram(program, remaining_needs(per_item))

    def _force_refusal(self, need: ForceNeed, supply: tuple[float, bool]) -> Refusal | None:
        capacity = self._capacity
        assert capacity is not None  # needs are made only with a capacity
        supply_pa, measured = supply
        limit = capacity.allowed_n(supply_pa)
        if need.force_n <= limit:
            return None
        return Refusal(
            RefusalKind.EXCEEDS_FORCE,
            f"{need.label}: {need.describe(capacity, supply_pa, measured)}",
            item_index=need.item_index,
            actuator=need.actuator,
            time_s=need.t_s,
            force_n=need.force_n,
            limit_n=limit,
        )

    def _check_target(self, i: int, item: Target, label: str, named: str, start) -> tuple:
        refusal = _invalid(i, item, label)
        if refusal is not None:
            return refusal, None, None
        end = (float(item.alpha_rad), float(item.beta_rad))
        refusal = self._check_point(
            end[0], end[1], RefusalKind.OUTSIDE_WORKSPACE, f"{label}: ", i, None
        )
        if refusal is None:
            refusal = self._check_path(start, (end, (0.0, 0.0), (0.0, 0.0)), label, "move", i)
        if refusal is not None:
            return refusal, end, None
        # the move, then at rest at the target (its last sample): the dwell, the hold
        return None, end, self._path_need(i, named, 0.0, "in the move")

    def _check_cone(self, i: int, item: ConeSweep, label: str, named: str, start) -> tuple:
        refusal = _invalid(i, item, label)
        if refusal is not None:
            return refusal, None, None
        theta, rate = item.theta_rad, item.phi_rate_rad_s
        frac = CONE_LIMIT_FRACTION
        for k in range(CONE_CHECK_POINTS):
            phi = item.phi_start_rad + 2.0 * math.pi * k / CONE_CHECK_POINTS
            m = cone_motion(theta, phi, rate)
            where = (
                f"{label}: cone point {k} of {CONE_CHECK_POINTS}"
                f" (phi = {math.degrees(phi):.1f} deg, alpha = {m.alpha:.4f} rad,"
                f" beta = {m.beta:.4f} rad)"
            )
            refusal = self._check_point(
                m.alpha, m.beta, RefusalKind.OUTSIDE_WORKSPACE, where + " ", i, k
            )
            if refusal is not None:
                return refusal, None, None
            ahead = cone_motion(theta, phi + _JERK_DPHI_RAD, rate)
            behind = cone_motion(theta, phi - _JERK_DPHI_RAD, rate)
            scale = rate / (2.0 * _JERK_DPHI_RAD)
            vels = (m.alpha_dot, m.beta_dot)
            accs = (m.alpha_ddot, m.beta_ddot)
            jerks = (
                (ahead.alpha_ddot - behind.alpha_ddot) * scale,
                (ahead.beta_ddot - behind.beta_ddot) * scale,
            )
            for axis in Axis:
                j = axis.value
                vel, acc, jerk = vels[j], accs[j], jerks[j]
                reach = _reach(vel, acc, self._limits.jerk[j])
                needs = (
                    ("velocity", reach, self._limits.velocity[j], "rad/s"),
                    ("acceleration", abs(acc), self._limits.acceleration[j], "rad/s^2"),
                    ("jerk", abs(jerk), self._limits.jerk[j], "rad/s^3"),
                )
                for what, value, limit, unit in needs:
                    if value > frac * limit:
                        return (
                            Refusal(
                                RefusalKind.EXCEEDS_LIMITS,
                                f"{where}: needs {what} {value:.4g} {unit} on {_AXES[j]},"
                                f" above {frac:.0%} of its limit {limit:g} {unit}",
                                item_index=i,
                                point_index=k,
                                axis=axis,
                            ),
                            None,
                            None,
                        )
        m0 = cone_motion(theta, item.phi_start_rad, rate)
        me = cone_motion(theta, item.phi_end_rad, rate)
        return self._approach_and_stop(
            i, label, named, start, "cone",
            ((m0.alpha, m0.beta), (m0.alpha_dot, m0.beta_dot), (m0.alpha_ddot, m0.beta_ddot)),
            ((me.alpha, me.beta), (me.alpha_dot, me.beta_dot), (me.alpha_ddot, me.beta_ddot)),
            item.sweep_duration_s,
            lambda approach_s: self._sweep_need(i, named, item, approach_s),
        )  # fmt: skip

    def _check_stepped(self, i: int, item: SteppedSine, label: str, named: str, start):
        """A stepped sine: its sines (`SteppedSine.sines`) checked as Sine items in order,
        each from rest at the previous one's end point; a refusal names the frequency."""
        refusal = _invalid(i, item, label)
        if refusal is not None:
            return refusal, None, None
        sines = item.sines()
        need, t0_s, end = None, 0.0, None
        for k, sine in enumerate(sines):
            which = f", frequency {k} of {len(sines)} ({sine.frequency_hz:g} Hz)"
            refusal, end, part = self._check_sine(i, sine, label + which, named + which,
                                                  start, t0_s)  # fmt: skip
            if refusal is not None:
                return refusal, end, None
            need = harder(need, part)
            t0_s += self._elapsed_s
            start = (end, (0.0, 0.0), (0.0, 0.0))
        return None, end, need

    def _check_sine(
        self, i: int, item: Sine, label: str, named: str, start, t0_s: float = 0.0
    ) -> tuple:
        """A sine: its points (a cycle's, and each axis's extremes) in the workspace, its
        analytic peaks (amplitude x (2 pi f)^1, ^2, ^3) within CONE_LIMIT_FRACTION of the
        per-axis limits, the approach to its start and the stop from its end planned
        and inside, and the force along all three. t0_s: when in its item it starts
        (s, a stepped sine's); `_elapsed_s` is then its time, approach to stop."""
        refusal = _invalid(i, item, label)
        if refusal is None:
            refusal = self._sine_limits(i, item, label)
        if refusal is not None:
            return refusal, None, None
        w = item.omega_rad_s
        times = [k / (SINE_CHECK_POINTS * item.frequency_hz) for k in range(SINE_CHECK_POINTS)]
        for phase in (item.alpha_phase_rad, item.beta_phase_rad):
            for x in (0.5 * math.pi, 1.5 * math.pi):  # where this axis's sine is +-1
                times.append(((x - phase) % (2.0 * math.pi)) / w)
        points = []
        for s in times:
            alpha, beta = item.state_at(s)[:2]
            where = f"{label}: sine point at t = {s:.4f} s of its cycle"
            points.append((alpha, beta, where))
        refusal = self._check_points(i, points)
        if refusal is not None:
            return refusal, None, None
        on = item.state_at(0.0)
        on_sine = ((on[0], on[1]), (on[2], on[3]), (on[4], on[5]))
        # it ends where it began (whole cycles), as it began
        leaving = (item.end_point, on_sine[1], on_sine[2])
        return self._approach_and_stop(
            i, label, named, start, "sine", on_sine, leaving, item.duration_s,
            lambda approach_s: self._sine_need(i, named, item, t0_s + approach_s), t0_s,
        )  # fmt: skip

    def _check_sweep(self, i: int, item: SweptSine, label: str, named: str, start) -> tuple:
        """A swept sine: its peaks (`_sweep_limits`), its points in the workspace (one
        cycle of its phase: the path of every cycle of the sweep), the approach to its
        start and the stop from its end planned and inside, the force along all three
        (on the sweep at every step the generator takes, `_sweep_states`)."""
        refusal = _invalid(i, item, label)
        if refusal is None:
            refusal = self._sweep_limits(i, item, label)
        if refusal is not None:
            return refusal, None, None
        xs = [2.0 * math.pi * k / SINE_CHECK_POINTS for k in range(SINE_CHECK_POINTS)]
        for phase in (item.alpha_phase_rad, item.beta_phase_rad):
            xs += [0.5 * math.pi - phase, 1.5 * math.pi - phase]  # each axis's extremes
        points = [
            (
                item.alpha_offset_rad
                + item.alpha_amplitude_rad * math.sin(item.alpha_phase_rad + x),
                item.beta_offset_rad + item.beta_amplitude_rad * math.sin(item.beta_phase_rad + x),
                f"{label}: sweep point at phase {x % (2.0 * math.pi):.4f} rad of a cycle",
            )
            for x in xs
        ]
        refusal = self._check_points(i, points)
        if refusal is not None:
            return refusal, None, None
        on, last = item.state_at(0.0), item.state_at(item.duration_s)

        def on_the_sweep(approach_s: float) -> ForceNeed | None:
            if self._capacity is None:
                return None
            count = max(8, min(math.ceil(item.duration_s * self._inv_dt), SWEEP_FORCE_MAX_POINTS))
            s = np.arange(count + 1) * (item.duration_s / count)
            return self._worst_need(
                i, named, "on the sweep", approach_s + s, *_sweep_states(item, s)
            )

        return self._approach_and_stop(
            i, label, named, start, "sweep",
            ((on[0], on[1]), (on[2], on[3]), (on[4], on[5])),
            ((last[0], last[1]), (last[2], last[3]), (last[4], last[5])),
            item.duration_s, on_the_sweep,
        )  # fmt: skip

    def _check_points(self, i: int, points: Sequence[tuple[float, float, str]]) -> Refusal | None:
        """Each (alpha, beta, where) inside the workspace; a refusal names the first that
        is not (`where`, with its angles), with its index."""
        for k, (alpha, beta, where) in enumerate(points):
            where = f"{where} (alpha = {alpha:.4f} rad, beta = {beta:.4f} rad) "
            refusal = self._check_point(alpha, beta, RefusalKind.OUTSIDE_WORKSPACE, where, i, k)
            if refusal is not None:
                return refusal
        return None

    def _approach_and_stop(
        self, i: int, label: str, named: str, start, word: str, on, leaving,
        duration_s: float, item_need: Callable[[float], ForceNeed | None], t0_s: float = 0.0,
    ) -> tuple:  # fmt: skip
        """What every periodic item (a cone, a sine, a sweep) is checked for around it:
        the approach from `start` to its first state `on` ((angles), (rates), (accels)),
        and the stop from its last, `leaving`, to rest there, each planned and inside;
        the force along the approach, on the item (`item_need(approach_s)`, given when
        the approach ends) and along the stop. t0_s: when in its item it starts (s, a
        stepped sine's); `_elapsed_s` is then its time, approach to stop. (refusal,
        the end point, the need), as every item's check returns."""
        refusal = self._check_path(start, on, label, f"approach to the {word}", i)
        if refusal is not None:
            return refusal, None, None
        approach_s = self._trajectory.duration
        need = self._path_need(i, named, t0_s, f"in the approach to the {word}")
        need = harder(need, item_need(approach_s))
        end = leaving[0]
        refusal = self._check_path(leaving, (end, (0.0, 0.0), (0.0, 0.0)), label, "stop", i)
        if refusal is not None:
            return refusal, end, None
        stop_t0 = approach_s + duration_s
        need = harder(
            need, self._path_need(i, named, t0_s + stop_t0, f"in the stop after the {word}")
        )
        self._elapsed_s = stop_t0 + self._trajectory.duration
        return None, end, need

    def _sweep_limits(self, i: int, item: SweptSine, label: str) -> Refusal | None:
        """The sweep's peak velocity, acceleration and jerk per axis: the analytic peak
        over the phase at each time (`SweptSine.peaks_at`, the chirp-rate terms in), the
        largest over SWEEP_LIMIT_POINTS times across it, ends included (each peak is a
        smooth function of the frequency alone, no oscillation to miss between them),
        and the velocity ruckig must reach at its start; each within
        CONE_LIMIT_FRACTION of its limit; its highest frequency below half the loop's
        rate. A refusal names the limit exceeded most, as a multiple, then the others."""
        refusal = self._beyond_nyquist(
            i, label, max(item.start_frequency_hz, item.end_frequency_hz)
        )
        if refusal is not None:
            return refusal
        times = np.linspace(0.0, item.duration_s, SWEEP_LIMIT_POINTS)
        peaks = np.array([item.peaks_at(float(s)) for s in times])  # (n, 3) per unit amp.
        worst = peaks.argmax(axis=0)
        frac = CONE_LIMIT_FRACTION
        start = item.state_at(0.0)
        limits = self._limits
        over = []
        for axis in Axis:
            j = axis.value
            amp = (item.alpha_amplitude_rad, item.beta_amplitude_rad)[j]
            reach = _reach(start[2 + j], start[4 + j], limits.jerk[j])
            needs = (
                ("velocity", max(amp * peaks[worst[0], 0], reach), limits.velocity[j], "rad/s",
                 times[worst[0]]),
                ("acceleration", amp * peaks[worst[1], 1], limits.acceleration[j], "rad/s^2",
                 times[worst[1]]),
                ("jerk", amp * peaks[worst[2], 2], limits.jerk[j], "rad/s^3", times[worst[2]]),
            )  # fmt: skip
            for what, value, limit, unit, at in needs:
                if value > frac * limit:
                    over.append((value / limit, axis, amp, what, value, limit, unit, at))
        if not over:
            return None
        over.sort(key=lambda o: -o[0])
        ratio, axis, amp, what, value, limit, unit, at = over[0]
        text = (
            f"{label}: a sweep of {amp:.4g} rad from {item.start_frequency_hz:g} to"
            f" {item.end_frequency_hz:g} Hz on {_AXES[axis.value]} needs peak {what}"
            f" {value:.4g} {unit} (at t = {at:.3f} s, {item.frequency_at(float(at)):.4g} Hz),"
            f" {ratio:.2f} x its limit {limit:g} {unit} (at most {frac:.0%} of it allowed)"
        )
        return Refusal(RefusalKind.EXCEEDS_LIMITS, text + _also(over), item_index=i, axis=axis)

    def _check_triangle(self, i: int, item: Triangle, label: str, named: str, start) -> tuple:
        """A triangle: its rate within the velocity limit and its turnarounds within its
        amplitude (`_triangle_limits`), its line's ends and points between in the
        workspace, the approach to its start and the stop from its end planned and
        inside, the force along all three (one period on it: it repeats)."""
        refusal = _invalid(i, item, label)
        if refusal is None:
            refusal = self._triangle_limits(i, item, label)
        if refusal is not None:
            return refusal, None, None
        profile = triangle_profile(item, self._limits)
        for k in range(TRIANGLE_CHECK_POINTS):
            u = -1.0 + 2.0 * k / (TRIANGLE_CHECK_POINTS - 1)
            alpha = item.alpha_offset_rad + u * item.alpha_amplitude_rad
            beta = item.beta_offset_rad + u * item.beta_amplitude_rad
            where = f"{label}: triangle point (alpha = {alpha:.4f} rad, beta = {beta:.4f} rad)"
            refusal = self._check_point(
                alpha, beta, RefusalKind.OUTSIDE_WORKSPACE, where + " ", i, k
            )
            if refusal is not None:
                return refusal, None, None
        on = profile.state_at(0.0)
        on_line = ((on[0], on[1]), (on[2], on[3]), (on[4], on[5]))
        refusal = self._check_path(start, on_line, label, "approach to the triangle", i)
        if refusal is not None:
            return refusal, None, None
        approach_s = self._trajectory.duration
        need = self._path_need(i, named, 0.0, "in the approach to the triangle")
        if self._capacity is not None:
            period = profile.period_s
            count = max(8, min(math.ceil(period * self._inv_dt), SINE_FORCE_MAX_POINTS))
            s = np.arange(count + 1) * (period / count)
            states = np.array([profile.state_at(float(x)) for x in s]).T
            need = harder(
                need, self._worst_need(i, named, "on the triangle", approach_s + s, *states)
            )
        end = item.end_point
        refusal = self._check_path((end, on_line[1], on_line[2]), (end, (0.0, 0.0), (0.0, 0.0)),
                                   label, "stop", i)  # fmt: skip
        if refusal is not None:
            return refusal, end, None
        stop_t0 = approach_s + profile.duration_s
        need = harder(need, self._path_need(i, named, stop_t0, "in the stop after the triangle"))
        return None, end, need

    def _triangle_limits(self, i: int, item: Triangle, label: str) -> Refusal | None:
        """Each axis's stroke rate within CONE_LIMIT_FRACTION of its velocity limit; the
        turnaround (at the acceleration and jerk `triangle_profile` gives) turning
        within the amplitude: its apex no farther than the amplitude past where the
        strokes end, i.e. overshoot <= amplitude."""
        frac = CONE_LIMIT_FRACTION
        big = max(item.alpha_amplitude_rad, item.beta_amplitude_rad)
        over = []
        for axis in Axis:
            j = axis.value
            amp = (item.alpha_amplitude_rad, item.beta_amplitude_rad)[j]
            rate = item.rate_rad_s * amp / big
            limit = self._limits.velocity[j]
            if rate > frac * limit:
                over.append((rate / limit, axis, rate, limit))
        if over:
            ratio, axis, rate, limit = max(over, key=lambda o: o[0])
            return Refusal(
                RefusalKind.EXCEEDS_LIMITS,
                f"{label}: a stroke at {rate:.4g} rad/s on {_AXES[axis.value]} needs velocity"
                f" {ratio:.2f} x its limit {limit:g} rad/s (at most {frac:.0%} of it allowed)",
                item_index=i,
                axis=axis,
            )
        profile = triangle_profile(item, self._limits)
        if profile.overshoot_rad > big:
            return Refusal(
                RefusalKind.EXCEEDS_LIMITS,
                f"{label}: turning at {item.rate_rad_s:g} rad/s within the acceleration and"
                f" jerk limits ({profile.acceleration:.4g} rad/s^2, {profile.jerk:.4g}"
                f" rad/s^3 on the larger axis) takes {profile.overshoot_rad:.4g} rad, more"
                f" than the amplitude {big:.4g} rad ({profile.overshoot_rad / big:.2f} x it)",
                item_index=i,
            )
        return None

    def _sine_limits(self, i: int, item: Sine, label: str) -> Refusal | None:
        """The sine's peak velocity, acceleration and jerk per axis, A w, A w^2, A w^3
        (and, as for a cone, the velocity ruckig must reach at the start state), each
        within CONE_LIMIT_FRACTION of its limit; its frequency below half the loop's
        rate. A refusal names the limit it exceeds most (as a multiple of the limit: a
        fast sine of small amplitude breaks jerk first) with its figures, then any
        others it exceeds."""
        refusal = self._beyond_nyquist(i, label, item.frequency_hz)
        if refusal is not None:
            return refusal
        w = item.omega_rad_s
        frac = CONE_LIMIT_FRACTION
        start = item.state_at(0.0)
        limits = self._limits
        over = []
        for axis in Axis:
            j = axis.value
            amp = (item.alpha_amplitude_rad, item.beta_amplitude_rad)[j]
            reach = _reach(start[2 + j], start[4 + j], limits.jerk[j])
            needs = (
                ("velocity", max(amp * w, reach), limits.velocity[j], "rad/s"),
                ("acceleration", amp * w * w, limits.acceleration[j], "rad/s^2"),
                ("jerk", amp * w * w * w, limits.jerk[j], "rad/s^3"),
            )
            for what, value, limit, unit in needs:
                if value > frac * limit:
                    over.append((value / limit, axis, amp, what, value, limit, unit))
        if not over:
            return None
        over.sort(key=lambda o: -o[0])
        ratio, axis, amp, what, value, limit, unit = over[0]
        text = (
            f"{label}: a sine of {amp:.4g} rad at {item.frequency_hz:g} Hz on"
            f" {_AXES[axis.value]} needs peak {what} {value:.4g} {unit}, {ratio:.2f} x its"
            f" limit {limit:g} {unit} (at most {frac:.0%} of it allowed)"
        )
        return Refusal(RefusalKind.EXCEEDS_LIMITS, text + _also(over), item_index=i, axis=axis)

    def _beyond_nyquist(self, i: int, label: str, frequency_hz: float) -> Refusal | None:
        """A sine or sweep at or above half the loop's rate (sampled once a period it is
        no sine) is refused, naming both frequencies."""
        nyquist_hz = 0.5 * self._inv_dt
        if frequency_hz < nyquist_hz:
            return None
        return Refusal(
            RefusalKind.EXCEEDS_LIMITS,
            f"{label}: frequency {frequency_hz:g} Hz is at or above half the loop's rate,"
            f" {nyquist_hz:g} Hz ({frequency_hz / nyquist_hz:.2f} x it)",
            item_index=i,
        )

    def _sine_need(self, i: int, named: str, sine: Sine, t0_s: float) -> ForceNeed | None:
        """The worst force on the sine: it repeats every cycle, so one cycle, at one
        sample a period (at most SINE_FORCE_MAX_POINTS, ends included)."""
        if self._capacity is None:
            return None
        period = 1.0 / sine.frequency_hz
        count = max(8, min(math.ceil(period * self._inv_dt), SINE_FORCE_MAX_POINTS))
        s = np.arange(count + 1) * (period / count)
        w = sine.omega_rad_s
        xa = w * s + sine.alpha_phase_rad
        xb = w * s + sine.beta_phase_rad
        aa, ab = sine.alpha_amplitude_rad, sine.beta_amplitude_rad
        sa, sb = np.sin(xa), np.sin(xb)
        return self._worst_need(
            i, named, "on the sine", t0_s + s,
            sine.alpha_offset_rad + aa * sa, sine.beta_offset_rad + ab * sb,
            aa * w * np.cos(xa), ab * w * np.cos(xb), -aa * w * w * sa, -ab * w * w * sb,
        )  # fmt: skip

    def _path_need(self, i: int, named: str, t0_s: float, phase: str) -> ForceNeed | None:
        """The worst force of the path just planned (`_check_path`), at every step the
        generator will take on it: k * period from its start, and its end (at rest,
        or arriving on a cone); None without a capacity."""
        if self._capacity is None:
            return None
        trajectory = self._trajectory
        duration = trajectory.duration
        dt = self._dt
        times = [k * dt for k in range(int(duration * self._inv_dt) + 1)]
        if times[-1] < duration:  # (at_time beyond the end extrapolates: not sampled)
            times.append(duration)
        states = np.array([trajectory.at_time(t) for t in times])
        p, v, a = states[:, 0], states[:, 1], states[:, 2]
        t = np.array(times) + t0_s
        return self._worst_need(
            i, named, phase, t, p[:, 0], p[:, 1], v[:, 0], v[:, 1], a[:, 0], a[:, 1]
        )

    def _sweep_need(self, i: int, named: str, cone: ConeSweep, t0_s: float) -> ForceNeed | None:
        """The worst force on the cone: its motion repeats every turn, so one turn (or
        the fraction swept), at the azimuth one period advances (at most
        CONE_FORCE_MAX_POINTS samples a turn, ends included)."""
        if self._capacity is None:
            return None
        rate = cone.phi_rate_rad_s
        span = 2.0 * math.pi * min(cone.turns, 1.0)
        per_turn = min(math.ceil(2.0 * math.pi / (abs(rate) * self._dt)), CONE_FORCE_MAX_POINTS)
        count = max(1, math.ceil(per_turn * span / (2.0 * math.pi)))
        fraction = np.arange(count + 1) / count
        phi = cone.phi_start_rad + math.copysign(span, rate) * fraction
        t = t0_s + fraction * (span / abs(rate))
        return self._worst_need(i, named, "on the cone", t, *cone_states(cone.theta_rad, phi, rate))

    def _worst_need(self, i: int, named: str, phase: str, t, alpha, beta, ad, bd, add, bdd):
        """The ForceNeed of the largest |force| of either actuator over these samples
        (a NaN counts as the largest)."""
        capacity = self._capacity
        assert capacity is not None
        _, _, f1, f2 = actuator_forces(self._model, alpha, beta, ad, bd, add, bdd)
        m1, m2 = np.abs(f1), np.abs(f2)
        k1, k2 = int(np.argmax(m1)), int(np.argmax(m2))
        force_1, force_2 = float(m1[k1]), float(m2[k2])
        if force_2 > force_1 or force_2 != force_2:
            actuator, k, force = 2, k2, force_2
        else:
            actuator, k, force = 1, k1, force_1
        return ForceNeed(
            i, named, actuator, force, float(t[k]), phase, float(alpha[k]), float(beta[k]),
            capacity.supply_for(force),
        )  # fmt: skip

    def _check_point(
        self,
        alpha: float,
        beta: float,
        kind: RefusalKind,
        prefix: str,
        item_index: int,
        point_index: int | None,
    ) -> Refusal | None:
        reason = workspace_violation(self._model, alpha, beta, self._margin_m)
        if reason is None:
            return None
        low = self._model.stroke_min_m + self._margin_m
        actuator, limit = 1, StrokeLimit.MAX
        for n, d in enumerate(actuator_lengths(self._model, alpha, beta), start=1):
            if not d >= low:
                actuator, limit = n, StrokeLimit.MIN
                break
            if not d <= self._model.stroke_max_m - self._margin_m:
                actuator, limit = n, StrokeLimit.MAX
                break
        if point_index is None:
            prefix = f"{prefix}(alpha = {alpha:.4f} rad, beta = {beta:.4f} rad) "
        return Refusal(
            kind,
            f"{prefix}outside the workspace: {reason}",
            item_index=item_index,
            point_index=point_index,
            actuator=actuator,
            stroke_limit=limit,
        )

    def _check_path(self, start, target, label: str, what: str, item_index: int):
        """Plan start -> target (each (position, velocity, acceleration)) and sample it."""
        inp = self._input
        inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, start)
        inp.target_position, inp.target_velocity, inp.target_acceleration = map(list, target)
        trajectory = self._trajectory
        try:
            result = self._ruckig.calculate(inp, trajectory)
        except Exception as exc:
            result, detail = None, f"{type(exc).__name__}: {exc}".strip()
        else:
            detail = f"ruckig returned {result}"
        if result != ruckig.Result.Working and result != ruckig.Result.Finished:
            return Refusal(
                RefusalKind.PLANNING_FAILED,
                f"{label}: cannot plan the {what}: {detail}",
                item_index=item_index,
            )
        duration = trajectory.duration
        count = math.ceil(duration / PATH_CHECK_SPACING_S)
        count = min(PATH_CHECK_MAX_POINTS, max(PATH_CHECK_MIN_POINTS, count))
        # a path from a state already outside the margin (a measured state after
        # reset) may stay that far out, no farther: the way back in is allowed
        allowed = self._band.depth_m(start[0][0], start[0][1]) + 1e-12
        for k in range(1, count + 1):
            t = duration * k / count
            alpha, beta = trajectory.at_time(t)[0]
            if self._band.depth_m(alpha, beta) <= allowed:
                continue
            return self._check_point(
                alpha,
                beta,
                RefusalKind.PATH_OUTSIDE_WORKSPACE,
                f"{label}: the {what} passes (alpha = {alpha:.4f} rad, beta = {beta:.4f} rad)"
                f" at t = {t:.3f} s, ",
                item_index,
                k,
            )
        return None


def _sweep_states(item: SweptSine, s: np.ndarray) -> tuple:
    """`SweptSine.state_at` at the times s (s), vectorized: (alpha, beta, alpha_dot,
    beta_dot, alpha_ddot, beta_ddot), for the force need."""
    f0, c = item.start_frequency_hz, item.rate
    w = 2.0 * math.pi
    if item.spacing is SweepSpacing.LINEAR:
        f = f0 + c * s
        theta = w * (f0 * s + 0.5 * c * s * s)
        d1, d2 = w * f, np.full_like(s, w * c)
    else:
        f = f0 * np.exp(c * s)
        theta = w * f0 * s if c == 0.0 else w * f0 * np.expm1(c * s) / c
        d1, d2 = w * f, w * c * f
    out = []
    for amp, off, ph in (
        (item.alpha_amplitude_rad, item.alpha_offset_rad, item.alpha_phase_rad),
        (item.beta_amplitude_rad, item.beta_offset_rad, item.beta_phase_rad),
    ):
        x = ph + theta
        sx, cx = np.sin(x), np.cos(x)
        out.append((off + amp * sx, amp * d1 * cx, amp * (d2 * cx - d1 * d1 * sx)))
    (pa, va, aa), (pb, vb, ab) = out
    return pa, pb, va, vb, aa, ab


def triangle_profile(item: Triangle, limits: AxisLimits) -> TriangleProfile:
    """The triangle's motion as the generator runs it: turnarounds at the largest
    acceleration and jerk (on the axis of the larger amplitude) that keep every axis
    within CONE_LIMIT_FRACTION of its limits, the other axis moving in proportion."""
    big = max(item.alpha_amplitude_rad, item.beta_amplitude_rad)
    acc, jerk = math.inf, math.inf
    for j, amp in enumerate((item.alpha_amplitude_rad, item.beta_amplitude_rad)):
        if amp > 0.0:
            acc = min(acc, limits.acceleration[j] * big / amp)
            jerk = min(jerk, limits.jerk[j] * big / amp)
    return item.profile(CONE_LIMIT_FRACTION * acc, CONE_LIMIT_FRACTION * jerk)


def _reach(velocity: float, acceleration: float, jerk_limit: float) -> float:
    """The speed a jerk-limited path must pass through to take on a state of this
    velocity and acceleration: ruckig rejects a target state from which the velocity
    limit must be overshot, so this, not the velocity, is held to it."""
    return abs(velocity) + acceleration * acceleration / (2.0 * jerk_limit)


def _also(over: list[tuple]) -> str:
    """The limits a sine or sweep exceeds besides its worst (`over`, worst first: ratio,
    axis, amplitude, what, value, limit, unit, ...), for its refusal's text."""
    if len(over) < 2:
        return ""
    return "; also " + ", ".join(
        f"{o[3]} {o[4]:.4g} {o[6]} on {_AXES[o[1].value]} ({o[0]:.2f} x {o[5]:g})" for o in over[1:]
    )


def _invalid(i: int, item: ProgramItem, label: str) -> Refusal | None:
    """NOT_FINITE or INVALID_ITEM, from what the item says of its own fields."""
    problem = item.not_finite()
    if problem is not None:
        return Refusal(RefusalKind.NOT_FINITE, f"{label}: {problem}", item_index=i)
    problem = item.out_of_domain()
    if problem is not None:
        return Refusal(RefusalKind.INVALID_ITEM, f"{label}: {problem}", item_index=i)
    return None
