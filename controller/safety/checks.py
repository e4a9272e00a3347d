"""The safety layer's per-cycle checks (`Checks`): what they remember between cycles,
the faults they find, the interlocks that refuse an arming and the causes that refuse
a reset.

Checks (run in ARMED and RUNNING, and in FAULT while a HOLD_STOP runs)
-----------------------------------------------------------------------

Every stream has a watchdog (time since its last valid frame against its timeout; the
chamber pressures VALVE_PRESSURE_1/2 only while the law uses them, i.e. while
`SafetyInputs.pressure_samples` is not None); E2E errors (bad CRC, wrong length or
range, repeated counters) are counted over a sliding window, and so are bus errors (CAN
error frames, malformed frames or socketcand lines, failed sends); a read of the bus
that fails (a dead or reset connection) is a lost link; a frame on one of the
controller's own ids that it did not send (SYNC, a valve command) is another commander
on the bus; the following error is limited velocity-scaled as LinuxCNC does; strokes
and angles are limited; a spool saturated for too long faults; any non-finite value
faults; so do too many consecutive missed deadlines, a valve node in FAILSAFE/FAULT (or
rebooted, BOOT), loss of supply pressure, an invalid estimate and a trajectory error.

The oscillation check watches each axis's tracking error, the cycle's transducer sample
(`SafetyInputs.q_meas`; the estimate where there is none) less the reference at the
instant it was taken (a period ago: q_ref - qd_ref / loop_rate_hz), through a
`controller.oscillation.OscillationDetector`: band-passed to ``oscillation_band_hz``, at
least `MIN_HALF_WAVES` alternating half-waves in the band, each of at least
``oscillation_amplitude_rad``, for at least ``oscillation_time_s`` is OSCILLATION. The
samples, not the estimate: the estimate lags a fast oscillation, and once the gate
rejects samples it is left on its prediction. The detectors restart on the first checked
cycle after unchecked ones (a gap in their input is no half-wave).

=============================== =================================== =======================
inputs                          condition                           fault (reaction)
=============================== =================================== =======================
``pressure_samples`` None       not watched (the law uses none)     none
``pressure_samples`` (f1, f2)   a stream without a fresh sample for PRESSURE_TIMEOUT
                                more than ``pressure_timeout_s``    (HOLD_STOP); ``arm()``
                                                                    refused while so
``q_meas`` (or ``q_est``) less  in one axis, half-waves in          OSCILLATION (HOLD_STOP
``q_ref``                       ``oscillation_band_hz`` of at least to a reference at
                                ``oscillation_amplitude_rad`` for   rest, then null)
                                ``oscillation_time_s``
=============================== =================================== =======================

The stop's own escalation (STOP_FAILED) is the supervisor's: it watches the stop it
started (`controller.safety.supervisor`).

Per cycle cost: one pass of float comparisons over the inputs, unpacked once, against
limits computed at construction; no kind is looked up, no string formatted and nothing
allocated unless a check fails.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from controller.oscillation import OscillationDetector
from controller.safety import texts
from controller.safety.config import Pair, SafetyConfig
from controller.safety.event_window import EventWindow
from controller.safety.inputs import SafetyInputs
from controller.safety.streams import (
    ALPHA,
    AXES,
    BETA,
    HPU,
    PRESSURE_1,
    PRESSURE_2,
    STREAMS,
    TIME_EPS_S,
    VALVE_1,
    VALVE_2,
    VALVE_ARMABLE,
    VALVE_BAD,
)
from rig.fault_kinds import FaultKind
from rig.protocol import HpuState, ValveState

__all__ = ["Checks", "at_rest", "has_non_finite", "reference_at_rest"]

# armed outside a limit: how far beyond the pose the widened limits lie (the hold's
# noise and the first cycles of a move back in stay well inside these)
_RECOVERY_STROKE_TOL_M = 0.5e-3
_RECOVERY_ANGLE_TOL_RAD = 5.0e-3

# the members, looked up once: a member's lookup on its Enum is a descriptor call
_SENSOR_TIMEOUT = FaultKind.SENSOR_TIMEOUT
_VALVE_HEARTBEAT_LOST = FaultKind.VALVE_HEARTBEAT_LOST
_PRESSURE_TIMEOUT = FaultKind.PRESSURE_TIMEOUT
_VALVE_FAILSAFE = FaultKind.VALVE_FAILSAFE
_HPU_HEARTBEAT_LOST = FaultKind.HPU_HEARTBEAT_LOST
_SUPPLY_LOST = FaultKind.SUPPLY_LOST
_BUS_LINK_LOST = FaultKind.BUS_LINK_LOST
_FOREIGN_COMMANDER = FaultKind.FOREIGN_COMMANDER
_BUS_ERRORS = FaultKind.BUS_ERRORS
_E2E_ERRORS = FaultKind.E2E_ERRORS
_DEADLINE_MISSES = FaultKind.DEADLINE_MISSES
_ESTIMATE_INVALID = FaultKind.ESTIMATE_INVALID
_TRAJECTORY_FAULT = FaultKind.TRAJECTORY_FAULT
_OSCILLATION = FaultKind.OSCILLATION
_NON_FINITE = FaultKind.NON_FINITE
_STROKE_LIMIT = FaultKind.STROKE_LIMIT
_ANGLE_LIMIT = FaultKind.ANGLE_LIMIT
_FOLLOWING_ERROR = FaultKind.FOLLOWING_ERROR
_SATURATION = FaultKind.SATURATION
_HPU_RUNNING = HpuState.RUNNING


class Checks:
    """The checks and the state they keep between cycles: when each stream last
    arrived, the valves' and HPU's last states, the error windows, the deadline and
    saturation counts, the oscillation detectors and a limit's recovery band.

    `observe` takes every cycle's inputs (checked or not) and, given a list for what it
    finds, checks the cycle.
    """

    def __init__(self, config: SafetyConfig) -> None:
        cfg = self.config = config
        self.last_seen = [-math.inf] * len(STREAMS)
        self.valve_state: list[ValveState | None] = [None, None]
        self.hpu_state: HpuState | None = None
        self.supply_pa = math.nan
        self.e2e = EventWindow(cfg.e2e_error_limit, cfg.e2e_window_s)
        self.bus_errors = EventWindow(cfg.bus_error_limit, cfg.bus_error_window_s)
        self._errors_seen = False  # an E2E or bus error was ever added to its window
        self.link_error: str | None = None  # the last cycle's failed read, None if it read
        self.foreign_id = -1  # the id and time of the last foreign command frame
        self.foreign_t = -math.inf
        self.sat_since = [math.nan, math.nan]
        self.miss_run = 0
        self.cycles_since_miss = 0
        self._stroke_lo = cfg.stroke_min_m + cfg.stroke_margin_m
        self._stroke_hi = cfg.stroke_max_m - cfg.stroke_margin_m
        # Recovery from a limit: armed at rest outside a limit, the limits widen to the
        # pose (plus a tolerance) and follow the platform back in, never out. None:
        # the normal limits. [d1 low, d1 high, d2 low, d2 high] m, [|alpha|, |beta|] rad
        self._stroke_band: list[float] | None = None
        self._angle_band: list[float] | None = None
        self._fe_min = cfg.min_following_error_rad
        self._fe_gain0 = cfg.max_following_error_rad / cfg.max_velocity_rad_s[0]
        self._fe_gain1 = cfg.max_following_error_rad / cfg.max_velocity_rad_s[1]
        # the limits as `observe` compares them, computed once (the same floats)
        self._transducer_limit_s = cfg.transducer_timeout_s + TIME_EPS_S
        self._valve_limit_s = cfg.valve_status_timeout_s + TIME_EPS_S
        self._pressure_limit_s = cfg.pressure_timeout_s + TIME_EPS_S
        self._hpu_limit_s = cfg.hpu_status_timeout_s + TIME_EPS_S
        self._saturation_limit_s = cfg.saturation_time_s + TIME_EPS_S
        self._min_supply_pa = cfg.min_supply_pressure_pa
        self._max_misses = cfg.max_consecutive_missed_deadlines
        self._max_angle_rad = cfg.max_angle_rad
        # a transducer sample was taken at the last SYNC, a period ago
        self._sample_age_s = 1.0 / cfg.loop_rate_hz
        # each stream's watchdog timeout, in the order of STREAMS
        self.timeouts = (
            (cfg.transducer_timeout_s,) * 2
            + (cfg.valve_status_timeout_s,) * 2
            + (cfg.hpu_status_timeout_s,)
            + (cfg.pressure_timeout_s,) * 2
        )
        # the chamber pressures are watched while the law uses them (the last input's
        # pressure_samples was not None)
        self.pressures_watched = False
        # OSCILLATION: one detector per axis on the tracking error; restarted on the
        # first checked cycle after any unchecked one (a gap in its input)
        self.oscillation = tuple(
            OscillationDetector(
                cfg.oscillation_band_hz,
                cfg.oscillation_amplitude_rad,
                cfg.oscillation_time_s,
                cfg.loop_rate_hz,
            )
            for _ in AXES
        )
        self._oscillation_primed = False

    # --- every cycle ------------------------------------------------------------

    def observe(
        self,
        t_s: float,
        x: SafetyInputs,
        latched: Mapping[FaultKind, object] | None = None,
        found: list[tuple[FaultKind, str]] | None = None,
    ) -> None:
        """Take this cycle's inputs into the watchdogs, windows and counters; with
        `found` (the cycle is checked), then append (kind, cause) for every failing
        check whose kind is not in `latched` yet.

        One unpack of the inputs, then one pass evaluates every condition on plain
        floats (the limits precomputed in `__init__`); only when one fails are the
        kinds and texts looked at, in the order of the module docstring's checks (the
        order the faults latch in).
        """
        # one unpack of the inputs (their field order) instead of an attribute each
        (
            alpha_sample, beta_sample, valve_1, valve_2, hpu_state, supply_pa, e2e_errors,
            bus_errors, link_error, foreign_frame, estimate_valid, _, q, qd, r, rd, s,
            saturated, d, missed, trajectory_fault, non_finite, q_meas, pressures,
        ) = x  # fmt: skip
        seen = self.last_seen
        if alpha_sample:
            seen[ALPHA] = t_s
        if beta_sample:
            seen[BETA] = t_s
        if valve_1 is not None:
            seen[VALVE_1] = t_s
            self.valve_state[0] = valve_1
        if valve_2 is not None:
            seen[VALVE_2] = t_s
            self.valve_state[1] = valve_2
        if hpu_state is not None:
            seen[HPU] = t_s
            self.hpu_state = hpu_state
            self.supply_pa = supply_pa
        if pressures is None:
            self.pressures_watched = False
        else:
            self.pressures_watched = True
            if pressures[0]:
                seen[PRESSURE_1] = t_s
            if pressures[1]:
                seen[PRESSURE_2] = t_s
        if e2e_errors > 0:
            self.e2e.add(t_s, e2e_errors)
            self._errors_seen = True
        if bus_errors > 0:
            self.bus_errors.add(t_s, bus_errors)
            self._errors_seen = True
        self.link_error = link_error
        if foreign_frame is not None:
            self.foreign_id = foreign_frame
            self.foreign_t = t_s
        if missed > 0:
            self.miss_run += missed
            self.cycles_since_miss = 0
        else:
            self.miss_run = 0
            self.cycles_since_miss += 1
        sat = self.sat_since
        saturated_1, saturated_2 = saturated
        if saturated_1:
            if sat[0] != sat[0]:  # NaN: saturation starts now
                sat[0] = t_s
        elif sat[0] == sat[0]:
            sat[0] = math.nan
        if saturated_2:
            if sat[1] != sat[1]:
                sat[1] = t_s
        elif sat[1] == sat[1]:
            sat[1] = math.nan
        if found is None:
            return  # not checked (`latched` is read only with `found`)
        seen_alpha, seen_beta, seen_v1, seen_v2, seen_hpu, seen_p1, seen_p2 = self.last_seen
        limit = self._transducer_limit_s
        sensor = t_s - seen_alpha > limit or t_s - seen_beta > limit
        limit = self._valve_limit_s
        valve_lost = t_s - seen_v1 > limit or t_s - seen_v2 > limit
        limit = self._pressure_limit_s
        pressure = self.pressures_watched and (t_s - seen_p1 > limit or t_s - seen_p2 > limit)
        v1, v2 = self.valve_state
        failsafe = v1 in VALVE_BAD or v2 in VALVE_BAD
        hpu_lost = t_s - seen_hpu > self._hpu_limit_s
        hpu = self.hpu_state
        # texts.supply_text's condition (never heard: the heartbeat check says so)
        supply = hpu is not None and (
            hpu is not _HPU_RUNNING or not self.supply_pa >= self._min_supply_pa
        )
        if self._errors_seen:
            bus_errors = self.bus_errors.exceeded(t_s)
            e2e = self.e2e.exceeded(t_s)
        else:  # windows that never had an event are not exceeded: no calls
            bus_errors = e2e = False
        deadlines = self.miss_run >= self._max_misses
        # every checked cycle feeds the detectors, latched or not (no gap in their input)
        alpha_osc, beta_osc = self.oscillation
        if not self._oscillation_primed:
            alpha_osc.reset()
            beta_osc.reset()
            self._oscillation_primed = True
        m0, m1 = q_meas
        q0, q1 = q
        qd0, qd1 = qd
        r0, r1 = r
        rd0, rd1 = rd
        s0, s1 = s
        d0, d1 = d
        # the sample where there is one: the estimate lags a fast oscillation, and the
        # gate leaves it on its prediction once the samples are rejected. A sample was
        # taken at the last SYNC, a period ago: against the reference of that instant
        # (else the reference's own motion, qd_ref x 1 ms, 2 mrad at 2 rad/s, rings
        # through the band-pass on every fast move)
        age = self._sample_age_s
        e0 = q0 - r0 if m0 is None else m0 - (r0 - rd0 * age)
        e1 = q1 - r1 if m1 is None else m1 - (r1 - rd1 * age)
        oscillating = alpha_osc.update(t_s, e0) | beta_osc.update(t_s, e1)
        total = q0 + q1 + qd0 + qd1 + r0 + r1 + rd0 + rd1
        total += s0 + s1 + d0 + d1
        not_finite = non_finite is not None or not math.isfinite(total)
        band = self._stroke_band
        if band is None:
            lo, hi = self._stroke_lo, self._stroke_hi
            stroke = not (lo <= d0 <= hi and lo <= d1 <= hi)
        else:
            stroke = not (band[0] <= d0 <= band[1] and band[2] <= d1 <= band[3])
        angles = self._angle_band
        a0, a1 = self._max_angle_rad if angles is None else angles
        angle = not (abs(q0) <= a0 and abs(q1) <= a1)
        # following_error_limit (LinuxCNC's FERROR / MIN_FERROR) inline
        low = self._fe_min
        l0, l1 = self._fe_gain0 * abs(rd0), self._fe_gain1 * abs(rd1)
        following = not (
            abs(r0 - q0) <= (l0 if l0 > low else low) and abs(r1 - q1) <= (l1 if l1 > low else low)
        )
        sat_1, sat_2 = self.sat_since
        limit = self._saturation_limit_s
        saturation = t_s - sat_1 > limit or t_s - sat_2 > limit  # NaN compares False
        if not (
            sensor
            or valve_lost
            or pressure
            or failsafe
            or hpu_lost
            or supply
            or link_error is not None
            or foreign_frame is not None
            or bus_errors
            or e2e
            or deadlines
            or not estimate_valid
            or trajectory_fault is not None
            or oscillating
            or not_finite
            or stroke
            or angle
            or following
            or saturation
        ):
            if band is not None or angles is not None:
                self._follow_back_in(d, q)
            return  # the usual cycle: nothing to name
        cfg = self.config
        free = not latched  # then no dict lookups (an Enum hashes in Python)
        if sensor and (free or _SENSOR_TIMEOUT not in latched):
            found.append((_SENSOR_TIMEOUT, self._stale_text(t_s, (ALPHA, BETA))))
        if valve_lost and (free or _VALVE_HEARTBEAT_LOST not in latched):
            found.append((_VALVE_HEARTBEAT_LOST, self._stale_text(t_s, (VALVE_1, VALVE_2))))
        if pressure and (free or _PRESSURE_TIMEOUT not in latched):
            found.append((_PRESSURE_TIMEOUT, self._stale_text(t_s, (PRESSURE_1, PRESSURE_2))))
        if failsafe and (free or _VALVE_FAILSAFE not in latched):
            found.append((_VALVE_FAILSAFE, texts.valve_text(self.valve_state, VALVE_BAD)))
        if hpu_lost and (free or _HPU_HEARTBEAT_LOST not in latched):
            found.append((_HPU_HEARTBEAT_LOST, self._stale_text(t_s, (HPU,))))
        if supply and (free or _SUPPLY_LOST not in latched):
            found.append((_SUPPLY_LOST, texts.supply_text(cfg, hpu, self.supply_pa)))
        if link_error is not None and (free or _BUS_LINK_LOST not in latched):
            found.append((_BUS_LINK_LOST, link_error))
        if foreign_frame is not None and (free or _FOREIGN_COMMANDER not in latched):
            found.append((_FOREIGN_COMMANDER, self._foreign_text(t_s)))
        if bus_errors and (free or _BUS_ERRORS not in latched):
            found.append((_BUS_ERRORS, texts.bus_error_text(cfg, self.bus_errors.span_s(t_s))))
        if e2e and (free or _E2E_ERRORS not in latched):
            found.append((_E2E_ERRORS, texts.e2e_text(cfg, self.e2e.span_s(t_s))))
        if deadlines and (free or _DEADLINE_MISSES not in latched):
            found.append((_DEADLINE_MISSES, texts.deadline_text(cfg, self.miss_run)))
        if not estimate_valid and (free or _ESTIMATE_INVALID not in latched):
            found.append((_ESTIMATE_INVALID, texts.estimate_text(x)))
        if trajectory_fault is not None and (free or _TRAJECTORY_FAULT not in latched):
            found.append((_TRAJECTORY_FAULT, texts.trajectory_text(x)))
        if oscillating and (free or _OSCILLATION not in latched):
            found.append((_OSCILLATION, texts.oscillation_text(cfg, self.oscillation)))
        if not_finite and (free or _NON_FINITE not in latched):
            found.append((_NON_FINITE, texts.non_finite_text(x)))
            return  # the value checks below would only repeat it
        if stroke and (free or _STROKE_LIMIT not in latched):
            found.append((_STROKE_LIMIT, texts.stroke_text(cfg, d, band)))
        if angle and (free or _ANGLE_LIMIT not in latched):
            found.append((_ANGLE_LIMIT, texts.angle_text(cfg, q, angles)))
        if band is not None or angles is not None:
            self._follow_back_in(d, q)
        if following and (free or _FOLLOWING_ERROR not in latched):
            found.append((_FOLLOWING_ERROR, texts.following_text(cfg, x, 1.0)))
        if saturation and (free or _SATURATION not in latched):
            found.append((_SATURATION, texts.saturation_text(cfg, t_s, self.sat_since, s)))

    def unchecked(self) -> None:
        """This cycle is not checked: the oscillation detectors restart on the next
        checked one (a gap in their input is no half-wave)."""
        self._oscillation_primed = False

    # --- the conditions (cheap) -------------------------------------------------

    def fresh(self, t_s: float, stream: int) -> bool:
        return t_s - self.last_seen[stream] <= self.timeouts[stream] + TIME_EPS_S

    def sensors_ok(self, t_s: float, x: SafetyInputs) -> bool:
        """Both transducers fresh and the estimate valid."""
        return x.estimate_valid and self.fresh(t_s, ALPHA) and self.fresh(t_s, BETA)

    def foreign_recent(self, t_s: float) -> bool:
        return t_s - self.foreign_t < self.config.foreign_frame_hold_s

    @property
    def recovering(self) -> bool:
        """Armed outside a limit after a limit fault: only the way back in is allowed."""
        return self._stroke_band is not None or self._angle_band is not None

    def _stale_text(self, t_s: float, streams: tuple[int, ...]) -> str | None:
        return texts.stale_text(t_s, streams, self.last_seen, self.timeouts)

    def _foreign_text(self, t_s: float) -> str:
        return texts.foreign_text(self.foreign_id, t_s - self.foreign_t)

    # --- arming, recovery and reset ---------------------------------------------

    def interlocks(self, t_s: float, x: SafetyInputs) -> list[str]:
        """Why an arming is refused now (every failing interlock; see
        `SafetySupervisor.arm`), empty when nothing stops it."""
        reasons = []
        stale = self._stale_text(t_s, (ALPHA, BETA))
        if stale:
            reasons.append(stale)
        if not x.estimate_valid:
            reasons.append(texts.estimate_text(x))
        stale = self._stale_text(t_s, (VALVE_1, VALVE_2))
        if stale:
            reasons.append(stale)
        for i, state in enumerate(self.valve_state):
            if state is not None and state not in VALVE_ARMABLE:
                reasons.append(f"VALVE_STATUS_{i + 1} reports {state.name} (needs READY or ACTIVE)")
        stale = self._stale_text(t_s, (HPU,))
        if stale:
            reasons.append(stale)
        if self.pressures_watched:
            stale = self._stale_text(t_s, (PRESSURE_1, PRESSURE_2))
            if stale:
                reasons.append(stale)
        cfg = self.config
        supply = texts.supply_text(cfg, self.hpu_state, self.supply_pa)
        if supply:
            reasons.append(supply)
        if self.cycles_since_miss < cfg.arm_healthy_cycles:
            reasons.append(
                f"timing: {self.cycles_since_miss} cycles since the last missed deadline"
                f" or start (needs {cfg.arm_healthy_cycles})"
            )
        if self.e2e.exceeded(t_s):
            reasons.append(texts.e2e_text(cfg, self.e2e.span_s(t_s)))
        if self.bus_errors.exceeded(t_s):
            reasons.append(texts.bus_error_text(cfg, self.bus_errors.span_s(t_s)))
        if self.link_error is not None:
            reasons.append(f"bus link lost: {self.link_error}")
        if self.foreign_recent(t_s):
            reasons.append(self._foreign_text(t_s))
        outside = self._outside(x)
        if outside and not at_rest(cfg, x):
            reasons.append(f"{outside}, and moving: {texts.motion_text(cfg, x)}")
        return reasons

    def _outside(self, x: SafetyInputs) -> str | None:
        """Which of the normal stroke or angle limits the pose is beyond, or None."""
        return texts.stroke_text(self.config, x.d_m) or texts.angle_text(self.config, x.q_est)

    def armed(self, x: SafetyInputs) -> None:
        """An arming was accepted at `x`'s pose: the saturation timers restart, and at
        rest outside a limit (after a limit fault) the limits widen to the pose and
        follow the platform back in; a target takes it inside."""
        self.sat_since[0] = self.sat_since[1] = math.nan
        self._stroke_band = self._angle_band = None
        if self._outside(x):
            tol = _RECOVERY_STROKE_TOL_M
            d = x.d_m
            lo, hi = self._stroke_lo, self._stroke_hi
            self._stroke_band = [
                min(lo, d[0] - tol), max(hi, d[0] + tol), min(lo, d[1] - tol), max(hi, d[1] + tol)
            ]  # fmt: skip
            lim = self.config.max_angle_rad
            q = x.q_est
            self._angle_band = [max(lim[i], abs(q[i]) + _RECOVERY_ANGLE_TOL_RAD) for i in (0, 1)]

    def _follow_back_in(self, d: Pair, q: Pair) -> None:
        """Narrow the recovery limits as the platform moves back inside (never out)."""
        band = self._stroke_band
        if band is not None:
            tol = _RECOVERY_STROKE_TOL_M
            lo, hi = self._stroke_lo, self._stroke_hi
            for i in (0, 1):
                band[2 * i] = min(lo, max(band[2 * i], d[i] - tol))
                band[2 * i + 1] = max(hi, min(band[2 * i + 1], d[i] + tol))
            if band == [lo, hi, lo, hi]:
                self._stroke_band = None
        angles = self._angle_band
        if angles is not None:
            lim = self.config.max_angle_rad
            for i in (0, 1):
                angles[i] = max(lim[i], min(angles[i], abs(q[i]) + _RECOVERY_ANGLE_TOL_RAD))
            if angles == list(lim):
                self._angle_band = None

    def reset(self) -> None:
        """Every latched fault was released: the saturation timers restart."""
        self.sat_since[0] = self.sat_since[1] = math.nan

    def persists(self, kind: FaultKind, t_s: float, x: SafetyInputs) -> str | None:
        """Why `kind`'s cause is still there now, or None when its check passes."""
        cfg = self.config
        if kind is FaultKind.SENSOR_TIMEOUT:
            return self._stale_text(t_s, (ALPHA, BETA))
        if kind is FaultKind.VALVE_HEARTBEAT_LOST:
            return self._stale_text(t_s, (VALVE_1, VALVE_2))
        if kind is FaultKind.PRESSURE_TIMEOUT:
            if not self.pressures_watched:
                return None  # the law no longer uses them
            return self._stale_text(t_s, (PRESSURE_1, PRESSURE_2))
        if kind is FaultKind.VALVE_FAILSAFE:
            return texts.valve_text(self.valve_state, VALVE_BAD)
        if kind is FaultKind.HPU_HEARTBEAT_LOST:
            return self._stale_text(t_s, (HPU,))
        if kind is FaultKind.SUPPLY_LOST:
            if not self.fresh(t_s, HPU):
                return self._stale_text(t_s, (HPU,))
            return texts.supply_text(cfg, self.hpu_state, self.supply_pa)
        if kind is FaultKind.E2E_ERRORS:
            return texts.e2e_text(cfg, self.e2e.span_s(t_s)) if self.e2e.exceeded(t_s) else None
        if kind is FaultKind.BUS_ERRORS:
            if not self.bus_errors.exceeded(t_s):
                return None
            return texts.bus_error_text(cfg, self.bus_errors.span_s(t_s))
        if kind is FaultKind.BUS_LINK_LOST:
            return None if self.link_error is None else f"still lost: {self.link_error}"
        if kind is FaultKind.FOREIGN_COMMANDER:
            if not self.foreign_recent(t_s):
                return None
            hold = cfg.foreign_frame_hold_s
            return f"{self._foreign_text(t_s)} (reset needs {hold:g} s without one)"
        if kind is FaultKind.NON_FINITE:
            return texts.non_finite_text(x) if has_non_finite(x) else None
        if kind is FaultKind.DEADLINE_MISSES:
            if self.miss_run > 0:
                return f"still missing deadlines ({self.miss_run} in a row)"
            return None
        if kind is FaultKind.ESTIMATE_INVALID:
            return None if x.estimate_valid else texts.estimate_text(x)
        if kind is FaultKind.TRAJECTORY_FAULT:
            return None if x.trajectory_fault is None else texts.trajectory_text(x)
        if kind in (
            FaultKind.FOLLOWING_ERROR,
            FaultKind.OSCILLATION,
            FaultKind.SATURATION,
            FaultKind.STOP_FAILED,
            FaultKind.STROKE_LIMIT,
            FaultKind.ANGLE_LIMIT,
        ):
            # limits: at rest the platform stays where the null spools locked it, maybe
            # beyond a limit; arming there allows only the way back in (see arm())
            # re-arming holds the pose where it is: the cause is gone once at rest
            v = cfg.rest_velocity_rad_s
            qd = x.qd_est
            if abs(qd[0]) <= v and abs(qd[1]) <= v:
                return None
            return "still moving: " + texts.motion_text(cfg, x)
        return None  # ESTOP, INTERNAL_ERROR: released by reset itself


def at_rest(cfg: SafetyConfig, x: SafetyInputs) -> bool:
    """The estimate's rates within rest, and the reference's within a tenth of it."""
    v = cfg.rest_velocity_rad_s
    qd, rd = x.qd_est, x.qd_ref
    vr = 0.1 * v
    return abs(qd[0]) <= v and abs(qd[1]) <= v and abs(rd[0]) <= vr and abs(rd[1]) <= vr


def reference_at_rest(cfg: SafetyConfig, x: SafetyInputs) -> bool:
    vr = 0.1 * cfg.rest_velocity_rad_s
    rd = x.qd_ref
    return abs(rd[0]) <= vr and abs(rd[1]) <= vr


def has_non_finite(x: SafetyInputs) -> bool:
    if x.non_finite is not None:
        return True
    return not all(
        math.isfinite(v) for pair in (x.q_est, x.qd_est, x.q_ref, x.qd_ref, x.spool, x.d_m)
        for v in pair
    )  # fmt: skip
