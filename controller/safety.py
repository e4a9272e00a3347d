"""The safety layer: mode state machine, per-cycle checks, latched faults and reactions.

A pure block: no I/O, no clock (time is passed in), no threads. The Controller calls
`SafetySupervisor.update(t_s, inputs)` once per cycle with what the cycle knows
(`SafetyInputs`) and obeys the `SafetyDecision` it returns; operator commands
(`arm`, `disarm`, `estop`, `reset`, `start_motion`, `motion_done`) are plain method
calls made between cycles, each returning a refusal reason or None.

Modes and transitions
---------------------

======== =========================================== ========== ======================
from     event                                       to         spools
======== =========================================== ========== ======================
INIT     both transducers fresh and estimate valid   IDLE       null
IDLE     a transducer stale or estimate invalid      INIT       null
IDLE     ``arm()`` accepted (all interlocks pass)    ARMED      active: hold the pose
ARMED    ``start_motion()`` (target/program taken)   RUNNING    active
RUNNING  ``motion_done()`` (program ended, at rest)  ARMED      active: hold
ARMED    ``disarm()`` at rest                        IDLE       null in the same cycle
RUNNING  ``disarm()`` moving                         ARMED,     active: HOLD_STOP, then
         (``disarm()`` at rest: IDLE at once)        stopping   IDLE and null at rest
ARMED,   a check fails                               FAULT      per reaction (below)
RUNNING
FAULT    ``reset()`` accepted (every cause gone)     IDLE/INIT  null
any      ``estop()``                                 ESTOP      null in the same cycle
ESTOP    ``reset()`` accepted                        IDLE/INIT  null
======== =========================================== ========== ======================

`Mode` and `FaultKind` are the ground floor's (`rig.modes`, `rig.fault_kinds`): the
samples and the clients name modes and faults by them too; they are re-exported here.

ESTOP is its own latched mode rather than a FAULT with kind ESTOP, so that status and
telemetry show at a glance that an operator stopped the rig. It is latched like a
fault (a `Fault` of kind ESTOP is recorded) and released only by `reset()`; the
software e-stop has no condition that could persist, so reset releases it as soon as
every other latched fault's cause is gone (a hardware e-stop circuit, when the rig
gets one, becomes a check of its own here). INIT and IDLE never latch faults: nothing
is commanded there, and what would stop an arming is said by `arm()`'s refusal.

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

Reactions
---------

HOLD_STOP is a jerk-limited stop to rest (ruckig from the current state) with the
control law still active; it needs a valid estimate (both sensors fresh) and actuators
that still follow. NULL_SPOOLS puts both spools at null in the same cycle: the valves
are flow sources with closed centres, so null blocks the flow and the actuators lock
hydraulically (a hard stop, the force bounded by the cross-port reliefs at supply).

================== =========== ==========================================================
kind               reaction    why
================== =========== ==========================================================
SENSOR_TIMEOUT     NULL        no measurement: a stop (~0.1 s from 3 rad/s) would outlast
                               the estimator's 20 ms of prediction
VALVE_HEARTBEAT_   NULL        the node may not follow commands any more
LOST
PRESSURE_TIMEOUT   HOLD_STOP   the law has lost its pressure feedback, not its state:
                               both sensors are fresh and the valves follow, so the law
                               (its pressure terms frozen or off) brakes; arming is
                               refused while a pressure stream is stale
VALVE_FAILSAFE     NULL        the node has left our control (its spool is at fail-safe)
HPU_HEARTBEAT_LOST NULL        supply unknown: the actuators may not follow
SUPPLY_LOST        NULL        without pressure the actuators cannot follow a stop
BUS_LINK_LOST      NULL        no frame reaches the valves and none comes back: nothing
                               could follow a stop (the nodes go to fail-safe on their
                               command timeout anyway); named with the read's error
BUS_ERRORS         HOLD_STOP   as E2E_ERRORS: what still arrives whole is good and the
                               sensors are fresh; a stop before the bus gets worse
FOREIGN_COMMANDER  NULL        another node drives our valves or our SYNC: whatever we
                               command is not what the valves do; named with the id
E2E_ERRORS         HOLD_STOP   the frames that pass their checks are still good and both
                               sensors still fresh; a gentle stop before the bus gets
                               worse (if a sensor then times out: escalation)
FOLLOWING_ERROR    HOLD_STOP   typically model mismatch or a too demanding reference: a
                               stop lowers the demand; a blocked or runaway actuator is
                               caught by escalation (error > 2x its limit, or no rest in
                               time)
OSCILLATION        HOLD_STOP   a limit cycle (the loop near its stability margin): a
                               stop to rest ends it before its growth has the
                               estimator's gate reject the samples; the stop ends, and
                               the spools null, once its *reference* is at rest (the
                               estimated rate keeps the oscillation's). Named with the
                               axis, amplitude and frequency: ``alpha 2.1 mrad at 48 Hz``
STROKE_LIMIT       NULL        the margin (2 mm) is far shorter than a jerk-limited stop
                               needs (~5 mm of stroke from 1 rad/s); null stops within
                               the oil's compliance
ANGLE_LIMIT        NULL        as STROKE_LIMIT: the workspace checks were bypassed
SATURATION         HOLD_STOP   the valve cannot pass the demanded flow; braking needs
                               less flow, so a stop is within reach
NON_FINITE         NULL        no control output can be trusted
DEADLINE_MISSES    NULL        the loop cannot run a stop in time (the valve nodes go to
                               fail-safe after 20 ms without commands anyway)
ESTIMATE_INVALID   NULL        no state to stop from
TRAJECTORY_FAULT   HOLD_STOP   ruckig's stop (velocity interface) is a separate, simple
                               calculation; if it fails too: escalation
STOP_FAILED        NULL        the escalation itself (below)
ESTOP              NULL        the operator's order
================== =========== ==========================================================

A HOLD_STOP is downgraded to NULL_SPOOLS when, in the cycle it latches, the estimate
is invalid or a transducer stale, another fault of the same cycle needs NULL_SPOOLS,
or a stop is already running (a second fault). A running HOLD_STOP escalates to
NULL_SPOOLS (latching STOP_FAILED) when it has not reached rest within
``hold_stop_timeout_s``, or when a following error it was stopping for grows beyond
``following_error_escalation_factor`` times its limit. Rest is the estimate's and the
reference's (``rest_velocity_rad_s``), but an OSCILLATION's stop ends, and nulls the
spools, once its reference is at rest: the oscillation keeps the estimated rate far
above rest, and the law that oscillates should not hold on. `Fault.reaction` is the
reaction actually applied.

Per cycle cost: a handful of float comparisons per check; no string is formatted and
nothing is allocated unless a fault latches or the decision changes.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from controller.oscillation import OscillationDetector
from rig.fault_kinds import FaultKind
from rig.modes import Mode
from rig.protocol import HpuState, ValveState, message_name

if TYPE_CHECKING:
    from rig.config import RigConfig

__all__ = [
    "REACTION",
    "STREAMS",
    "Fault",
    "FaultKind",
    "Mode",
    "Reaction",
    "SafetyConfig",
    "SafetyDecision",
    "SafetyInputs",
    "SafetySupervisor",
    "following_error_limit",
]

Pair = tuple[float, float]

# A time compared with a timeout may carry rounding from k / rate_hz: a sample exactly
# one timeout old is still fresh.
_TIME_EPS_S = 1e-9
# armed outside a limit: how far beyond the pose the widened limits lie (the hold's
# noise and the first cycles of a move back in stay well inside these)
_RECOVERY_STROKE_TOL_M = 0.5e-3
_RECOVERY_ANGLE_TOL_RAD = 5.0e-3

STREAMS = (
    "TRANSDUCER_ALPHA",
    "TRANSDUCER_BETA",
    "VALVE_STATUS_1",
    "VALVE_STATUS_2",
    "HPU_STATUS",
    "VALVE_PRESSURE_1",
    "VALVE_PRESSURE_2",
)
"""The supervised frame streams, in the order of `SafetySupervisor`'s watchdogs."""
_ALPHA, _BETA, _VALVE_1, _VALVE_2, _HPU, _PRESSURE_1, _PRESSURE_2 = range(7)
_AXES = ("alpha", "beta")

_VALVE_BAD = (ValveState.FAILSAFE, ValveState.FAULT, ValveState.BOOT)
_VALVE_ARMABLE = (ValveState.READY, ValveState.ACTIVE)


class Reaction(enum.Enum):
    HOLD_STOP = "hold_stop"  # jerk-limited stop to rest, control law active
    NULL_SPOOLS = "null_spools"  # both spools at null in the same cycle


REACTION: dict[FaultKind, Reaction] = {
    FaultKind.SENSOR_TIMEOUT: Reaction.NULL_SPOOLS,
    FaultKind.VALVE_HEARTBEAT_LOST: Reaction.NULL_SPOOLS,
    FaultKind.PRESSURE_TIMEOUT: Reaction.HOLD_STOP,
    FaultKind.VALVE_FAILSAFE: Reaction.NULL_SPOOLS,
    FaultKind.HPU_HEARTBEAT_LOST: Reaction.NULL_SPOOLS,
    FaultKind.SUPPLY_LOST: Reaction.NULL_SPOOLS,
    FaultKind.BUS_LINK_LOST: Reaction.NULL_SPOOLS,
    FaultKind.BUS_ERRORS: Reaction.HOLD_STOP,
    FaultKind.FOREIGN_COMMANDER: Reaction.NULL_SPOOLS,
    FaultKind.E2E_ERRORS: Reaction.HOLD_STOP,
    FaultKind.FOLLOWING_ERROR: Reaction.HOLD_STOP,
    FaultKind.OSCILLATION: Reaction.HOLD_STOP,  # ends when its reference rests (docstring)
    FaultKind.STROKE_LIMIT: Reaction.NULL_SPOOLS,
    FaultKind.ANGLE_LIMIT: Reaction.NULL_SPOOLS,
    FaultKind.SATURATION: Reaction.HOLD_STOP,
    FaultKind.NON_FINITE: Reaction.NULL_SPOOLS,
    FaultKind.DEADLINE_MISSES: Reaction.NULL_SPOOLS,
    FaultKind.ESTIMATE_INVALID: Reaction.NULL_SPOOLS,
    FaultKind.TRAJECTORY_FAULT: Reaction.HOLD_STOP,
    FaultKind.STOP_FAILED: Reaction.NULL_SPOOLS,
    FaultKind.ESTOP: Reaction.NULL_SPOOLS,
    FaultKind.INTERNAL_ERROR: Reaction.NULL_SPOOLS,
}
"""The reaction each kind calls for (the module docstring gives the reasons)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyConfig:
    """Limits and timeouts of the safety layer (SI units, named in each field).

    No field has a default: every value comes from the configuration file, through
    `from_rig` (config/rig.toml's [safety] says why each value is what it is), so that
    the supervisor never runs, nor is tested, with limits the rig does not use. Tests
    replace single fields with `from_rig(config, name=value)`.
    """

    # watchdogs: time since the stream's last valid frame
    transducer_timeout_s: float
    valve_status_timeout_s: float
    hpu_status_timeout_s: float
    # E2E errors: a fault when more than `e2e_error_limit` fall within `e2e_window_s`
    e2e_error_limit: int
    e2e_window_s: float
    # bus errors (error frames, malformed frames or lines, failed sends): a fault when
    # more than `bus_error_limit` fall within `bus_error_window_s`
    bus_error_limit: int
    bus_error_window_s: float
    # FOREIGN_COMMANDER: reset (and arming) refused until no foreign frame for this long
    foreign_frame_hold_s: float
    # following error, per axis, as LinuxCNC's FERROR / MIN_FERROR (see
    # `following_error_limit`): the limit is max_following_error_rad at
    # max_velocity_rad_s, scaled down with the reference speed, never below
    # min_following_error_rad
    min_following_error_rad: float
    max_following_error_rad: float
    max_velocity_rad_s: Pair  # the trajectory's limits ([controller.limits])
    following_error_escalation_factor: float  # during its HOLD_STOP
    # strokes: fault outside [stroke_min_m + margin, stroke_max_m - margin] (the strokes
    # of [actuators]); targets keep [controller] workspace_margin_m inside, more than
    # this margin, which leaves the difference for overshoot
    stroke_min_m: float
    stroke_max_m: float
    stroke_margin_m: float
    # angles: |alpha|, |beta| at most this
    max_angle_rad: Pair
    # a spool saturated (the law asked for more than full opening) longer than this
    saturation_time_s: float
    # consecutive missed deadlines
    max_consecutive_missed_deadlines: int
    # arming needs this many cycles in a row without a missed deadline
    arm_healthy_cycles: int
    # supply pressure below this (or the HPU not RUNNING) is loss of supply
    min_supply_pressure_pa: float
    # HOLD_STOP: rest is |qd_est| <= rest_velocity_rad_s and |qd_ref| <= that / 10
    hold_stop_timeout_s: float
    rest_velocity_rad_s: float
    # chamber pressures (VALVE_PRESSURE_1/2, sampled on every SYNC), watched while the
    # law uses them
    pressure_timeout_s: float
    # OSCILLATION: the tracking error (sample - reference), band-passed to
    # oscillation_band_hz, in alternating half-waves of at least
    # oscillation_amplitude_rad for at least oscillation_time_s (and at least
    # controller.oscillation.MIN_HALF_WAVES of them); the figures behind the rig's
    # values are in controller/oscillation.py's docstring
    oscillation_amplitude_rad: float
    oscillation_time_s: float
    oscillation_band_hz: Pair
    # the control loop's rate ([controller] rate_hz): the band lies below its Nyquist rate
    loop_rate_hz: float

    def __post_init__(self) -> None:
        positive = (
            "transducer_timeout_s",
            "valve_status_timeout_s",
            "hpu_status_timeout_s",
            "e2e_window_s",
            "bus_error_window_s",
            "foreign_frame_hold_s",
            "min_following_error_rad",
            "max_following_error_rad",
            "saturation_time_s",
            "min_supply_pressure_pa",
            "hold_stop_timeout_s",
            "rest_velocity_rad_s",
            "following_error_escalation_factor",
            "pressure_timeout_s",
            "oscillation_amplitude_rad",
            "oscillation_time_s",
            "loop_rate_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected a positive number")
        integers = (
            "e2e_error_limit",
            "bus_error_limit",
            "max_consecutive_missed_deadlines",
            "arm_healthy_cycles",
        )
        for name in integers:
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected an integer >= 1")
        for name in ("max_velocity_rad_s", "max_angle_rad"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(v) and v > 0 for v in value):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected two positive numbers")
        band = self.oscillation_band_hz
        nyquist = self.loop_rate_hz / 2.0
        if not (
            len(band) == 2
            and all(isinstance(v, int | float) and math.isfinite(v) for v in band)
            and 0.0 < band[0] < band[1] < nyquist
        ):
            raise ValueError(
                f"SafetyConfig.oscillation_band_hz = {band!r}: expected (low, high) with"
                f" 0 < low < high < the loop's Nyquist rate {nyquist:g} Hz (loop_rate_hz / 2)"
            )
        if not 0.0 <= self.stroke_margin_m < (self.stroke_max_m - self.stroke_min_m) / 2:
            raise ValueError(
                f"SafetyConfig.stroke_margin_m = {self.stroke_margin_m!r}: expected"
                " 0 <= margin < half the stroke range"
            )

    @classmethod
    def from_rig(cls, config: RigConfig, **overrides: object) -> SafetyConfig:
        """The rig's [safety] section, its stroke limits, the trajectory's velocity
        limits and the loop's rate; `overrides` replace single fields (tests,
        scenarios). Raises ValueError naming the field when a value is not usable."""
        section = {
            f.name: getattr(config.safety, f.name) for f in dataclasses.fields(config.safety)
        }
        values = {
            "stroke_min_m": config.actuators.stroke_min_m,
            "stroke_max_m": config.actuators.stroke_max_m,
            "max_velocity_rad_s": tuple(config.controller.limits.velocity_rad_s),
            "loop_rate_hz": config.controller.rate_hz,
            **section,
            **overrides,
        }
        # built once, with the overrides: a rig value an override replaces is never checked
        return cls(**values)  # type: ignore[arg-type]


def following_error_limit(
    min_error_rad: float, max_error_rad: float, velocity_rad_s: float, max_velocity_rad_s: float
) -> float:
    """The following error allowed at the reference speed `velocity_rad_s`.

    LinuxCNC's rule (src/emc/motion/control.c, process_inputs(): ``ferror_limit =
    max_ferror * vel_cmd / vel_limit``, raised to ``min_ferror`` when below; the INI
    keys are [JOINT_n] FERROR and MIN_FERROR): FERROR applies at the axis's maximum
    velocity and scales with the commanded speed, so half speed allows half the error,
    and MIN_FERROR keeps slow moves and standstill from faulting on noise.
    """
    scaled = max_error_rad * abs(velocity_rad_s) / max_velocity_rad_s
    return scaled if scaled > min_error_rad else min_error_rad


class SafetyInputs(NamedTuple):
    """What one cycle knows, gathered by the Controller after its control law ran.

    Pairs are [alpha, beta] (rad, rad/s) or [actuator 1, actuator 2].
    """

    alpha_sample: bool
    """A valid, fresh TRANSDUCER_ALPHA sample arrived this cycle (E2E, status OK, SYNC)."""
    beta_sample: bool
    valve_1: ValveState | None
    """The state in this cycle's VALVE_STATUS_1 frame; None when none arrived."""
    valve_2: ValveState | None
    hpu_state: HpuState | None
    """The state in this cycle's HPU_STATUS frame; None when none arrived."""
    supply_pressure_pa: float
    """Supply pressure of this cycle's HPU_STATUS frame (ignored when hpu_state is None)."""
    e2e_errors: int
    """New E2E errors this cycle: bad CRC and other undecodable frames, repeated
    counters (not lost or late frames: the watchdogs see those)."""
    bus_errors: int
    """New bus errors this cycle: CAN error frames (a malformed frame or socketcand line
    arrives as one), failed sends."""
    link_error: str | None
    """Why this cycle's read of the bus failed (the connection is gone or was reset);
    None when it did not."""
    foreign_frame: int | None
    """The id of a frame on one of the controller's own ids (SYNC, a valve command) that
    arrived this cycle: another commander on the bus. None when none came."""
    estimate_valid: bool
    estimate_reason: str | None
    """The estimator's invalid_reason (None when valid)."""
    q_est: Pair
    qd_est: Pair
    q_ref: Pair
    """This cycle's reference (the estimate itself when no reference is followed)."""
    qd_ref: Pair
    spool: Pair
    """The spools the control law computed this cycle (0 when it did not run)."""
    saturated: tuple[bool, bool]
    """ControlOutput.saturated_1/2: the law asked for more than full opening."""
    d_m: Pair
    """Actuator lengths at q_est, m."""
    missed_deadlines: int
    """Deadlines skipped just before this cycle (k - k_previous - 1); 0 when on time."""
    trajectory_fault: str | None
    """The trajectory's fault message this cycle, None when it stepped fine."""
    non_finite: str | None
    """The name of a non-finite value the Controller found elsewhere (e.g. a force)."""
    q_meas: tuple[float | None, float | None] = (None, None)
    """This cycle's transducer samples as the estimator took them (None: none fused or
    offered for that axis), rad: what the oscillation check watches against q_ref."""
    pressure_samples: tuple[bool, bool] | None = None
    """A valid, fresh VALVE_PRESSURE_1/2 sample arrived this cycle; None when the law
    does not use the chamber pressures (nothing to watch)."""


@dataclass(frozen=True, slots=True)
class Fault:
    kind: FaultKind
    cause: str
    """A sentence naming the values, e.g. 'TRANSDUCER_BETA: no valid sample for 7.0 ms
    (timeout 5.0 ms)'."""
    t_s: float
    reaction: Reaction
    """The reaction applied when it latched."""

    def __str__(self) -> str:
        return f"{self.kind.name}: {self.cause}"


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    """What the Controller must do this cycle."""

    mode: Mode
    new_faults: tuple[Fault, ...]
    """Faults latched in this update (empty in a normal cycle)."""
    reaction: Reaction | None
    """What starts this cycle: HOLD_STOP = start the jerk-limited stop now;
    NULL_SPOOLS = spools to null now (fault, e-stop, escalation, disarm or a stop that
    reached rest). None: nothing changes."""
    motion_allowed: bool
    """True: write this cycle's control-law spools (ACTIVE); False: write null."""
    stopping: bool
    """A HOLD_STOP is running: follow the stop reference, accept no target."""


class _EventWindow:
    """Whether more than `limit` events fell within the last `window_s` seconds.

    Keeps the times of the last limit + 1 events in a ring: the oldest of them is the
    (limit + 1)-th most recent, and the limit is exceeded while it is younger than the
    window. Adding n events costs n list stores; the test is one subtraction.
    """

    __slots__ = ("_next", "_ring", "limit", "window_s")

    def __init__(self, limit: int, window_s: float) -> None:
        self.limit = limit
        self.window_s = window_s
        self._ring = [-math.inf] * (limit + 1)
        self._next = 0

    def add(self, t_s: float, count: int) -> None:
        ring = self._ring
        size = len(ring)
        i = self._next
        for _ in range(count if count < size else size):
            ring[i] = t_s
            i = (i + 1) % size
        self._next = i

    def exceeded(self, t_s: float) -> bool:
        return t_s - self._ring[self._next] < self.window_s

    def span_s(self, t_s: float) -> float:
        """The time the last limit + 1 events took (inf when there were fewer)."""
        return t_s - self._ring[self._next]


class SafetySupervisor:
    """The safety state machine. Holds only what the checks need between cycles."""

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self._mode = Mode.INIT
        self._last_seen = [-math.inf] * len(STREAMS)
        self._valve_state: list[ValveState | None] = [None, None]
        self._hpu_state: HpuState | None = None
        self._supply_pa = math.nan
        self._e2e = _EventWindow(self.config.e2e_error_limit, self.config.e2e_window_s)
        self._bus_errors = _EventWindow(self.config.bus_error_limit, self.config.bus_error_window_s)
        self._link_error: str | None = None  # the last cycle's failed read, None if it read
        self._foreign_id = -1  # the id and time of the last foreign command frame
        self._foreign_t = -math.inf
        self._sat_since = [math.nan, math.nan]
        self._miss_run = 0
        self._cycles_since_miss = 0
        self._latched: dict[FaultKind, Fault] = {}
        self._stopping = False
        self._stop_t0 = 0.0
        self._stop_to_idle = False  # the running stop is a disarm's: IDLE at rest
        # the running stop is an OSCILLATION's: it ends when its reference is at rest
        # (the estimated rate keeps the oscillation's, 0.3 rad/s at 1 mrad and 48 Hz,
        # far above rest_velocity_rad_s: waiting for it would end in STOP_FAILED)
        self._stop_on_reference = False
        self._pending_reaction: Reaction | None = None
        self._pending_faults: list[Fault] = []
        self._found: list[tuple[FaultKind, str]] = []
        self._last: SafetyInputs | None = None
        self._last_t = -math.inf
        self._decision = SafetyDecision(Mode.INIT, (), None, False, False)
        cfg = self.config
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
        # each stream's watchdog timeout, in the order of STREAMS
        self._timeouts = (
            (cfg.transducer_timeout_s,) * 2
            + (cfg.valve_status_timeout_s,) * 2
            + (cfg.hpu_status_timeout_s,)
            + (cfg.pressure_timeout_s,) * 2
        )
        # the chamber pressures are watched while the law uses them (the last input's
        # pressure_samples was not None)
        self._pressures_watched = False
        # OSCILLATION: one detector per axis on the tracking error; restarted on the
        # first checked cycle after any unchecked one (a gap in its input)
        self._oscillation = tuple(
            OscillationDetector(
                cfg.oscillation_band_hz,
                cfg.oscillation_amplitude_rad,
                cfg.oscillation_time_s,
                cfg.loop_rate_hz,
            )
            for _ in _AXES
        )
        self._oscillation_primed = False

    # --- state ------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def latched_faults(self) -> tuple[Fault, ...]:
        return tuple(self._latched.values())

    @property
    def stopping(self) -> bool:
        return self._stopping

    @property
    def link_error(self) -> str | None:
        """Why the last update's read of the bus failed (the link is lost), or None."""
        return self._link_error

    @property
    def motion_allowed(self) -> bool:
        """Whether this cycle's control law should run (ARMED, RUNNING, a HOLD_STOP)."""
        return self._mode in (Mode.ARMED, Mode.RUNNING) or self._stopping

    @property
    def decision(self) -> SafetyDecision:
        """The last update's decision."""
        return self._decision

    # --- the cycle --------------------------------------------------------------

    def update(self, t_s: float, x: SafetyInputs) -> SafetyDecision:
        seen = self._last_seen
        if x.alpha_sample:
            seen[_ALPHA] = t_s
        if x.beta_sample:
            seen[_BETA] = t_s
        if x.valve_1 is not None:
            seen[_VALVE_1] = t_s
            self._valve_state[0] = x.valve_1
        if x.valve_2 is not None:
            seen[_VALVE_2] = t_s
            self._valve_state[1] = x.valve_2
        if x.hpu_state is not None:
            seen[_HPU] = t_s
            self._hpu_state = x.hpu_state
            self._supply_pa = x.supply_pressure_pa
        pressures = x.pressure_samples
        if pressures is None:
            self._pressures_watched = False
        else:
            self._pressures_watched = True
            if pressures[0]:
                seen[_PRESSURE_1] = t_s
            if pressures[1]:
                seen[_PRESSURE_2] = t_s
        if x.e2e_errors > 0:
            self._e2e.add(t_s, x.e2e_errors)
        if x.bus_errors > 0:
            self._bus_errors.add(t_s, x.bus_errors)
        self._link_error = x.link_error
        if x.foreign_frame is not None:
            self._foreign_id = x.foreign_frame
            self._foreign_t = t_s
        m = x.missed_deadlines
        if m > 0:
            self._miss_run += m
            self._cycles_since_miss = 0
        else:
            self._miss_run = 0
            self._cycles_since_miss += 1
        sat = self._sat_since
        for i in (0, 1):
            if x.saturated[i]:
                if sat[i] != sat[i]:  # NaN: saturation starts now
                    sat[i] = t_s
            elif sat[i] == sat[i]:
                sat[i] = math.nan
        self._last = x
        self._last_t = t_s

        reaction = self._pending_reaction
        self._pending_reaction = None
        new: tuple[Fault, ...] = ()
        if self._pending_faults:
            new = tuple(self._pending_faults)
            self._pending_faults.clear()

        mode = self._mode
        if mode is Mode.INIT:
            self._oscillation_primed = False
            if self._sensors_ok(t_s, x):
                self._mode = Mode.IDLE
        elif mode is Mode.IDLE:
            self._oscillation_primed = False
            if not self._sensors_ok(t_s, x):
                self._mode = Mode.INIT
        elif mode in (Mode.ARMED, Mode.RUNNING) or self._stopping:
            found = self._found
            found.clear()
            self._check(t_s, x, found)
            if self._stopping and not found:
                self._check_stop(t_s, x, found)
            if found:
                latched, r = self._latch(t_s, x, found)
                new = new + latched
                reaction = r
            elif self._stopping and self._stop_done(x):
                self._stopping = False
                self._stop_on_reference = False
                reaction = Reaction.NULL_SPOOLS
                if self._stop_to_idle:
                    self._stop_to_idle = False
                    self._mode = Mode.IDLE if self._sensors_ok(t_s, x) else Mode.INIT
        else:  # FAULT with the spools at null, ESTOP: nothing is checked
            self._oscillation_primed = False

        mode = self._mode
        allowed = mode in (Mode.ARMED, Mode.RUNNING) or self._stopping
        d = self._decision
        if (
            new
            or reaction is not None
            or d.mode is not mode
            or d.motion_allowed is not allowed
            or d.stopping is not self._stopping
            or d.new_faults
            or d.reaction is not None
        ):
            d = self._decision = SafetyDecision(mode, new, reaction, allowed, self._stopping)
        return d

    def _latch(
        self, t_s: float, x: SafetyInputs, found: list[tuple[FaultKind, str]]
    ) -> tuple[tuple[Fault, ...], Reaction]:
        """Latch the faults found this cycle and start their common reaction."""
        hold = (
            not self._stopping
            and self._sensors_ok(t_s, x)
            and all(REACTION[kind] is Reaction.HOLD_STOP for kind, _ in found)
        )
        oscillating = any(kind is FaultKind.OSCILLATION for kind, _ in found)
        reaction = Reaction.HOLD_STOP if hold else Reaction.NULL_SPOOLS
        faults = tuple(Fault(kind, cause, t_s, reaction) for kind, cause in found)
        for fault in faults:
            self._latched[fault.kind] = fault
        self._mode = Mode.FAULT
        self._stop_to_idle = False
        self._stop_on_reference = hold and oscillating
        if hold:
            self._stopping = True
            self._stop_t0 = t_s
        else:
            self._stopping = False
        return faults, reaction

    def _check(self, t_s: float, x: SafetyInputs, found: list[tuple[FaultKind, str]]) -> None:
        """Append (kind, cause) for every failing check whose kind is not latched yet."""
        cfg = self.config
        latched = self._latched
        free = not latched  # the usual case: no dict lookups (an Enum hashes in Python)
        seen = self._last_seen
        k = FaultKind.SENSOR_TIMEOUT
        if free or k not in latched:
            limit = cfg.transducer_timeout_s + _TIME_EPS_S
            if t_s - seen[_ALPHA] > limit or t_s - seen[_BETA] > limit:
                found.append((k, self._stale_text(t_s, (_ALPHA, _BETA))))
        k = FaultKind.VALVE_HEARTBEAT_LOST
        if free or k not in latched:
            limit = cfg.valve_status_timeout_s + _TIME_EPS_S
            if t_s - seen[_VALVE_1] > limit or t_s - seen[_VALVE_2] > limit:
                found.append((k, self._stale_text(t_s, (_VALVE_1, _VALVE_2))))
        k = FaultKind.PRESSURE_TIMEOUT
        if self._pressures_watched and (free or k not in latched):
            limit = cfg.pressure_timeout_s + _TIME_EPS_S
            if t_s - seen[_PRESSURE_1] > limit or t_s - seen[_PRESSURE_2] > limit:
                found.append((k, self._stale_text(t_s, (_PRESSURE_1, _PRESSURE_2))))
        k = FaultKind.VALVE_FAILSAFE
        if free or k not in latched:
            v1, v2 = self._valve_state
            if v1 in _VALVE_BAD or v2 in _VALVE_BAD:
                found.append((k, self._valve_text(_VALVE_BAD)))
        k = FaultKind.HPU_HEARTBEAT_LOST
        if (free or k not in latched) and t_s - seen[_HPU] > cfg.hpu_status_timeout_s + _TIME_EPS_S:
            found.append((k, self._stale_text(t_s, (_HPU,))))
        k = FaultKind.SUPPLY_LOST
        if free or k not in latched:
            text = self._supply_text()
            if text is not None:
                found.append((k, text))
        k = FaultKind.BUS_LINK_LOST
        if (free or k not in latched) and x.link_error is not None:
            found.append((k, x.link_error))
        k = FaultKind.FOREIGN_COMMANDER
        if (free or k not in latched) and x.foreign_frame is not None:
            found.append((k, self._foreign_text(t_s)))
        k = FaultKind.BUS_ERRORS
        if (free or k not in latched) and self._bus_errors.exceeded(t_s):
            found.append((k, self._bus_error_text(t_s)))
        k = FaultKind.E2E_ERRORS
        if (free or k not in latched) and self._e2e.exceeded(t_s):
            found.append((k, self._e2e_text(t_s)))
        k = FaultKind.DEADLINE_MISSES
        if (free or k not in latched) and self._miss_run >= cfg.max_consecutive_missed_deadlines:
            found.append(
                (
                    k,
                    f"{self._miss_run} consecutive missed deadlines"
                    f" (limit {cfg.max_consecutive_missed_deadlines})",
                )
            )
        k = FaultKind.ESTIMATE_INVALID
        if (free or k not in latched) and not x.estimate_valid:
            found.append((k, f"estimate invalid: {x.estimate_reason or 'no reason given'}"))
        k = FaultKind.TRAJECTORY_FAULT
        if (free or k not in latched) and x.trajectory_fault is not None:
            found.append((k, f"trajectory: {x.trajectory_fault}"))
        # every checked cycle feeds the detectors, latched or not (no gap in their input)
        alpha_osc, beta_osc = self._oscillation
        if not self._oscillation_primed:
            alpha_osc.reset()
            beta_osc.reset()
            self._oscillation_primed = True
        m, q, r, rd = x.q_meas, x.q_est, x.q_ref, x.qd_ref
        m0, m1 = m
        # the sample where there is one: the estimate lags a fast oscillation, and the
        # gate leaves it on its prediction once the samples are rejected. A sample was
        # taken at the last SYNC, a period ago: against the reference of that instant
        # (else the reference's own motion, qd_ref x 1 ms, 2 mrad at 2 rad/s, rings
        # through the band-pass on every fast move)
        age = 1.0 / self.config.loop_rate_hz
        e0 = q[0] - r[0] if m0 is None else m0 - (r[0] - rd[0] * age)
        e1 = q[1] - r[1] if m1 is None else m1 - (r[1] - rd[1] * age)
        o0 = alpha_osc.update(t_s, e0)
        o1 = beta_osc.update(t_s, e1)
        k = FaultKind.OSCILLATION
        if (o0 or o1) and (free or k not in latched):
            found.append((k, self._oscillation_text()))
        k = FaultKind.NON_FINITE
        if free or k not in latched:
            q, qd, r, rd, s, d = x.q_est, x.qd_est, x.q_ref, x.qd_ref, x.spool, x.d_m
            total = q[0] + q[1] + qd[0] + qd[1] + r[0] + r[1] + rd[0] + rd[1]
            total += s[0] + s[1] + d[0] + d[1]
            if x.non_finite is not None or not math.isfinite(total):
                found.append((k, _non_finite_text(x)))
                return  # the value checks below would only repeat it
        d, q = x.d_m, x.q_est
        band = self._stroke_band
        if band is None:
            lo, hi = self._stroke_lo, self._stroke_hi
            outside = not (lo <= d[0] <= hi and lo <= d[1] <= hi)
        else:
            outside = not (band[0] <= d[0] <= band[1] and band[2] <= d[1] <= band[3])
        k = FaultKind.STROKE_LIMIT
        if (free or k not in latched) and outside:
            found.append((k, self._stroke_text(d, band)))
        a0, a1 = cfg.max_angle_rad if self._angle_band is None else self._angle_band
        k = FaultKind.ANGLE_LIMIT
        if (free or k not in latched) and not (abs(q[0]) <= a0 and abs(q[1]) <= a1):
            found.append((k, self._angle_text(q, self._angle_band)))
        if band is not None or self._angle_band is not None:
            self._follow_back_in(d, q)
        k = FaultKind.FOLLOWING_ERROR
        if free or k not in latched:
            # inline following_error_limit (LinuxCNC's FERROR / MIN_FERROR) for speed
            r, rd, low, g0, g1 = x.q_ref, x.qd_ref, self._fe_min, self._fe_gain0, self._fe_gain1
            l0, l1 = g0 * abs(rd[0]), g1 * abs(rd[1])
            if not (
                abs(r[0] - q[0]) <= (l0 if l0 > low else low)
                and abs(r[1] - q[1]) <= (l1 if l1 > low else low)
            ):
                found.append((k, self._following_text(x, 1.0)))
        k = FaultKind.SATURATION
        if free or k not in latched:
            sat = self._sat_since
            limit = cfg.saturation_time_s + _TIME_EPS_S
            # NaN (not saturated) compares False
            if t_s - sat[0] > limit or t_s - sat[1] > limit:
                found.append((k, self._saturation_text(t_s, x)))

    def _check_stop(self, t_s: float, x: SafetyInputs, found: list[tuple[FaultKind, str]]) -> None:
        """Escalation of a running HOLD_STOP (only when no other fault was found)."""
        if FaultKind.STOP_FAILED in self._latched:
            return
        cfg = self.config
        if FaultKind.FOLLOWING_ERROR in self._latched:
            factor = cfg.following_error_escalation_factor
            text = self._following_text(x, factor)
            if text is not None:
                found.append((FaultKind.STOP_FAILED, f"during the HOLD_STOP, {text}"))
                return
        elapsed = t_s - self._stop_t0
        if elapsed > cfg.hold_stop_timeout_s + _TIME_EPS_S and not self._stop_done(x):
            found.append(
                (
                    FaultKind.STOP_FAILED,
                    f"HOLD_STOP not at rest after {elapsed * 1e3:.1f} ms"
                    f" (timeout {cfg.hold_stop_timeout_s * 1e3:.1f} ms): " + self._motion_text(x),
                )
            )

    # --- the conditions (cheap) and their texts (only when a fault latches) ----

    def _fresh(self, t_s: float, stream: int) -> bool:
        return t_s - self._last_seen[stream] <= self._timeouts[stream] + _TIME_EPS_S

    def _sensors_ok(self, t_s: float, x: SafetyInputs) -> bool:
        return x.estimate_valid and self._fresh(t_s, _ALPHA) and self._fresh(t_s, _BETA)

    def _at_rest(self, x: SafetyInputs) -> bool:
        v = self.config.rest_velocity_rad_s
        qd, rd = x.qd_est, x.qd_ref
        vr = 0.1 * v
        return abs(qd[0]) <= v and abs(qd[1]) <= v and abs(rd[0]) <= vr and abs(rd[1]) <= vr

    def _reference_at_rest(self, x: SafetyInputs) -> bool:
        vr = 0.1 * self.config.rest_velocity_rad_s
        rd = x.qd_ref
        return abs(rd[0]) <= vr and abs(rd[1]) <= vr

    def _stop_done(self, x: SafetyInputs) -> bool:
        """The running stop has reached its end: rest (its reference's alone for an
        OSCILLATION's stop)."""
        if self._stop_on_reference:
            return self._reference_at_rest(x)
        return self._at_rest(x)

    def _stale_text(self, t_s: float, streams: tuple[int, ...]) -> str | None:
        parts = []
        for s in streams:
            if not self._fresh(t_s, s):
                timeout = self._timeouts[s]
                age = t_s - self._last_seen[s]
                if math.isinf(age):
                    parts.append(f"{STREAMS[s]}: never received")
                else:
                    parts.append(
                        f"{STREAMS[s]}: no valid frame for {age * 1e3:.1f} ms"
                        f" (timeout {timeout * 1e3:.1f} ms)"
                    )
        return "; ".join(parts) if parts else None

    def _oscillation_text(self) -> str:
        cfg = self.config
        low, high = cfg.oscillation_band_hz
        parts = [
            f"{_AXES[i]} {d.amplitude_rad * 1e3:.1f} mrad at {d.frequency_hz:.0f} Hz"
            f" for {d.duration_s * 1e3:.0f} ms"
            for i, d in enumerate(self._oscillation)
            if d.oscillating
        ]
        return (
            "; ".join(parts) + f" (the tracking error in {low:g}-{high:g} Hz; limit"
            f" {cfg.oscillation_amplitude_rad * 1e3:g} mrad for"
            f" {cfg.oscillation_time_s * 1e3:g} ms)"
        )

    def _valve_text(self, bad: tuple[ValveState, ...]) -> str | None:
        parts = [
            f"VALVE_STATUS_{i + 1} reports {state.name}"
            for i, state in enumerate(self._valve_state)
            if state in bad
        ]
        return "; ".join(parts) if parts else None

    def _supply_text(self) -> str | None:
        state, p = self._hpu_state, self._supply_pa
        minimum = self.config.min_supply_pressure_pa
        if state is None:
            return None  # never heard: the heartbeat check says so
        if state is not HpuState.RUNNING:
            return f"HPU reports {state.name} (supply {p / 1e5:.1f} bar)"
        if not p >= minimum:  # also NaN
            return f"supply pressure {p / 1e5:.1f} bar below the minimum {minimum / 1e5:.1f} bar"
        return None

    def _e2e_text(self, t_s: float) -> str:
        cfg = self.config
        span = self._e2e.span_s(t_s)
        return (
            f"{cfg.e2e_error_limit + 1} E2E errors (bad CRC, length or range, repeated"
            f" counters) within {span * 1e3:.1f} ms (limit {cfg.e2e_error_limit}"
            f" in {cfg.e2e_window_s * 1e3:.0f} ms)"
        )

    def _bus_error_text(self, t_s: float) -> str:
        cfg = self.config
        return (
            f"{cfg.bus_error_limit + 1} bus errors (error frames, malformed frames or"
            f" lines, failed sends) within {self._bus_errors.span_s(t_s) * 1e3:.1f} ms"
            f" (limit {cfg.bus_error_limit} in {cfg.bus_error_window_s * 1e3:.0f} ms)"
        )

    def _foreign_recent(self, t_s: float) -> bool:
        return t_s - self._foreign_t < self.config.foreign_frame_hold_s

    def _foreign_text(self, t_s: float) -> str:
        ident = self._foreign_id
        name = message_name(ident) or "unknown"
        age = t_s - self._foreign_t
        when = "this cycle" if age <= _TIME_EPS_S else f"{age * 1e3:.1f} ms ago"
        return (
            f"a {name} frame (id 0x{ident:03X}) we did not send, {when}: another"
            " commander on the bus"
        )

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

    @property
    def recovering(self) -> bool:
        """Armed outside a limit after a limit fault: only the way back in is allowed."""
        return self._stroke_band is not None or self._angle_band is not None

    def _stroke_text(self, d: Pair, band: list[float] | None = None) -> str | None:
        cfg = self.config
        low = cfg.stroke_min_m + cfg.stroke_margin_m
        high = cfg.stroke_max_m - cfg.stroke_margin_m
        if band is not None:
            lows, highs = (band[0], band[2]), (band[1], band[3])
        else:
            lows, highs = (low, low), (high, high)
        if lows[0] <= d[0] <= highs[0] and lows[1] <= d[1] <= highs[1]:
            return None
        parts = []
        for i in (0, 1):
            if band is not None and not lows[i] <= d[i] <= highs[i]:
                parts.append(
                    f"actuator {i + 1} length {d[i] * 1e3:.2f} mm moved farther out than"
                    f" the recovery allows ({lows[i] * 1e3:.2f} to {highs[i] * 1e3:.2f} mm)"
                )
            elif d[i] < low:
                parts.append(
                    f"actuator {i + 1} length {d[i] * 1e3:.2f} mm below the stroke minimum"
                    f" {cfg.stroke_min_m * 1e3:.1f} mm + margin {cfg.stroke_margin_m * 1e3:.1f} mm"
                )
            elif d[i] > high:
                parts.append(
                    f"actuator {i + 1} length {d[i] * 1e3:.2f} mm above the stroke maximum"
                    f" {cfg.stroke_max_m * 1e3:.1f} mm - margin {cfg.stroke_margin_m * 1e3:.1f} mm"
                )
        return "; ".join(parts)

    def _angle_text(self, q: Pair, band: list[float] | None = None) -> str | None:
        lim = self.config.max_angle_rad if band is None else band
        if abs(q[0]) <= lim[0] and abs(q[1]) <= lim[1]:
            return None
        return "; ".join(
            f"{_AXES[i]} {math.degrees(q[i]):.2f} deg beyond the limit"
            f" ±{math.degrees(lim[i]):.2f} deg"
            for i in (0, 1)
            if not abs(q[i]) <= lim[i]
        )

    def _following_text(self, x: SafetyInputs, factor: float) -> str | None:
        cfg = self.config
        lo, hi, vmax = (
            cfg.min_following_error_rad,
            cfg.max_following_error_rad,
            cfg.max_velocity_rad_s,
        )
        q, r, rd = x.q_est, x.q_ref, x.qd_ref
        e0, e1 = abs(r[0] - q[0]), abs(r[1] - q[1])
        l0 = factor * following_error_limit(lo, hi, rd[0], vmax[0])
        l1 = factor * following_error_limit(lo, hi, rd[1], vmax[1])
        if e0 <= l0 and e1 <= l1:
            return None
        parts = []
        for i, e, lim in ((0, e0, l0), (1, e1, l1)):
            if e > lim:
                scale = f"{factor:g} x " if factor != 1.0 else ""
                parts.append(
                    f"{_AXES[i]} following error {e * 1e3:.2f} mrad exceeds {scale}the limit"
                    f" {lim / factor * 1e3:.2f} mrad at reference speed {abs(rd[i]):.3f} rad/s"
                )
        return "; ".join(parts)

    def _saturation_text(self, t_s: float, x: SafetyInputs) -> str:
        limit = self.config.saturation_time_s
        parts = []
        for i in (0, 1):
            since = self._sat_since[i]
            if t_s - since > limit + _TIME_EPS_S:
                parts.append(
                    f"actuator {i + 1} spool saturated ({x.spool[i]:+.2f}) for"
                    f" {(t_s - since) * 1e3:.1f} ms (limit {limit * 1e3:.1f} ms)"
                )
        return "; ".join(parts)

    def _motion_text(self, x: SafetyInputs) -> str:
        v = self.config.rest_velocity_rad_s
        return (
            f"alpha_dot {x.qd_est[0]:+.3f} rad/s, beta_dot {x.qd_est[1]:+.3f} rad/s,"
            f" reference {x.qd_ref[0]:+.3f}, {x.qd_ref[1]:+.3f} rad/s (rest: below {v:g} rad/s)"
        )

    # --- commands ---------------------------------------------------------------

    def arm(self, t_s: float) -> str | None:
        """IDLE -> ARMED; the reason of a refusal (every failing interlock), or None.

        Refused unless both transducers are fresh and the estimate valid, both valve
        heartbeats fresh and READY or ACTIVE, the HPU fresh and RUNNING above the
        minimum supply pressure, the last `arm_healthy_cycles` cycles without a missed
        deadline, the E2E and bus error counts within their limits, the last read of
        the bus whole (the link up), no foreign command frame within
        `foreign_frame_hold_s`, both chamber-pressure streams fresh while the law uses
        them (`SafetyInputs.pressure_samples` not None), and no fault latched. Outside a
        stroke or angle limit (where a limit fault's null spools left it) it arms only
        at rest, and then in recovery: the limits widen to the pose and follow the
        platform back in, never out. Already ARMED or RUNNING: None.
        """
        mode = self._mode
        if mode in (Mode.ARMED, Mode.RUNNING) and not self._stopping:
            return None
        if mode is Mode.ESTOP or mode is Mode.FAULT or self._latched:
            faults = "; ".join(str(f) for f in self._latched.values())
            return f"{mode.name}: latched {faults}; reset first"
        if self._stopping:
            return "a stop is still running (disarm in progress)"
        x = self._last
        if x is None:
            return "no cycle has run yet"
        reasons = []
        stale = self._stale_text(t_s, (_ALPHA, _BETA))
        if stale:
            reasons.append(stale)
        if not x.estimate_valid:
            reasons.append(f"estimate invalid: {x.estimate_reason or 'no reason given'}")
        stale = self._stale_text(t_s, (_VALVE_1, _VALVE_2))
        if stale:
            reasons.append(stale)
        for i, state in enumerate(self._valve_state):
            if state is not None and state not in _VALVE_ARMABLE:
                reasons.append(f"VALVE_STATUS_{i + 1} reports {state.name} (needs READY or ACTIVE)")
        stale = self._stale_text(t_s, (_HPU,))
        if stale:
            reasons.append(stale)
        if self._pressures_watched:
            stale = self._stale_text(t_s, (_PRESSURE_1, _PRESSURE_2))
            if stale:
                reasons.append(stale)
        supply = self._supply_text()
        if supply:
            reasons.append(supply)
        cfg = self.config
        if self._cycles_since_miss < cfg.arm_healthy_cycles:
            reasons.append(
                f"timing: {self._cycles_since_miss} cycles since the last missed deadline"
                f" or start (needs {cfg.arm_healthy_cycles})"
            )
        if self._e2e.exceeded(t_s):
            reasons.append(self._e2e_text(t_s))
        if self._bus_errors.exceeded(t_s):
            reasons.append(self._bus_error_text(t_s))
        if self._link_error is not None:
            reasons.append(f"bus link lost: {self._link_error}")
        if self._foreign_recent(t_s):
            reasons.append(self._foreign_text(t_s))
        outside = self._stroke_text(x.d_m) or self._angle_text(x.q_est)
        if outside and not self._at_rest(x):
            reasons.append(f"{outside}, and moving: {self._motion_text(x)}")
        if mode is Mode.INIT and not reasons:
            reasons.append("still in INIT (sensors not yet valid)")
        if reasons:
            return "; ".join(reasons)
        self._mode = Mode.ARMED
        self._sat_since[0] = self._sat_since[1] = math.nan
        self._stroke_band = self._angle_band = None
        if outside:
            # at rest outside a limit (after a limit fault): the limits widen to the
            # pose and follow the platform back in; a target takes it inside
            tol = _RECOVERY_STROKE_TOL_M
            d = x.d_m
            lo, hi = self._stroke_lo, self._stroke_hi
            self._stroke_band = [
                min(lo, d[0] - tol), max(hi, d[0] + tol), min(lo, d[1] - tol), max(hi, d[1] + tol)
            ]  # fmt: skip
            lim = cfg.max_angle_rad
            q = x.q_est
            self._angle_band = [max(lim[i], abs(q[i]) + _RECOVERY_ANGLE_TOL_RAD) for i in (0, 1)]
        return None

    def disarm(self) -> str | None:
        """ARMED/RUNNING -> IDLE: at rest at once (spools null in the next update);
        moving: a HOLD_STOP first, IDLE and null at rest. Elsewhere a no-op."""
        if self._mode not in (Mode.ARMED, Mode.RUNNING) or self._stopping:
            return None
        x = self._last
        if x is None or self._at_rest(x):
            self._mode = Mode.IDLE
            self._pending_reaction = Reaction.NULL_SPOOLS
        else:
            self._mode = Mode.ARMED
            self._stopping = True
            self._stop_to_idle = True
            self._stop_on_reference = False
            self._stop_t0 = self._last_t
            self._pending_reaction = Reaction.HOLD_STOP
        return None

    def estop(self, t_s: float) -> None:
        """From any mode: ESTOP, latched; the next update says NULL_SPOOLS (call it, or
        write null, in the same cycle)."""
        if self._mode is Mode.ESTOP:
            return
        fault = Fault(FaultKind.ESTOP, "e-stop commanded", t_s, Reaction.NULL_SPOOLS)
        self._latched[FaultKind.ESTOP] = fault
        self._pending_faults.append(fault)
        self._pending_reaction = Reaction.NULL_SPOOLS
        self._mode = Mode.ESTOP
        self._stopping = False
        self._stop_to_idle = False
        self._stop_on_reference = False

    def internal_fault(self, t_s: float, cause: str) -> Fault:
        """The cycle raised: latch INTERNAL_ERROR (NULL_SPOOLS, the caller has nulled
        them); FAULT unless in ESTOP. Reset releases it (nothing to re-check)."""
        fault = Fault(FaultKind.INTERNAL_ERROR, cause, t_s, Reaction.NULL_SPOOLS)
        self._latched[FaultKind.INTERNAL_ERROR] = fault
        if self._mode is not Mode.ESTOP:
            self._mode = Mode.FAULT
        self._stopping = False
        self._stop_to_idle = False
        self._stop_on_reference = False
        return fault

    def reset(self, t_s: float) -> str | None:
        """FAULT/ESTOP -> IDLE (or INIT when the sensors are not valid): clears every
        latched fault once no cause persists; otherwise refused naming each persisting
        cause. Nothing latched: None (a no-op)."""
        if not self._latched and self._mode not in (Mode.FAULT, Mode.ESTOP):
            return None
        if self._stopping:
            return "a HOLD_STOP is still running; reset once the rig is at rest"
        x = self._last
        if x is None:
            return "no cycle has run yet"
        persisting = []
        for kind in self._latched:
            cause = self._persists(kind, t_s, x)
            if cause is not None:
                persisting.append(f"{kind.name}: {cause}")
        if persisting:
            return "cause persists: " + "; ".join(persisting)
        self._latched.clear()
        self._sat_since[0] = self._sat_since[1] = math.nan
        self._mode = Mode.IDLE if self._sensors_ok(t_s, x) else Mode.INIT
        return None

    def start_motion(self) -> str | None:
        """ARMED -> RUNNING when a target or program is accepted; None, or why not."""
        mode = self._mode
        if self._stopping:
            return "a stop is running"
        if mode is Mode.RUNNING:
            return None
        if mode is Mode.ARMED:
            self._mode = Mode.RUNNING
            return None
        if mode in (Mode.FAULT, Mode.ESTOP):
            faults = "; ".join(str(f) for f in self._latched.values())
            return f"{mode.name}: latched {faults}; reset and arm first"
        return f"not armed (mode {mode.name}); arm first"

    def motion_done(self) -> None:
        """RUNNING -> ARMED: the program ended and holds its last point."""
        if self._mode is Mode.RUNNING and not self._stopping:
            self._mode = Mode.ARMED

    def _persists(self, kind: FaultKind, t_s: float, x: SafetyInputs) -> str | None:
        """Why `kind`'s cause is still there now, or None when its check passes."""
        if kind is FaultKind.SENSOR_TIMEOUT:
            return self._stale_text(t_s, (_ALPHA, _BETA))
        if kind is FaultKind.VALVE_HEARTBEAT_LOST:
            return self._stale_text(t_s, (_VALVE_1, _VALVE_2))
        if kind is FaultKind.PRESSURE_TIMEOUT:
            if not self._pressures_watched:
                return None  # the law no longer uses them
            return self._stale_text(t_s, (_PRESSURE_1, _PRESSURE_2))
        if kind is FaultKind.VALVE_FAILSAFE:
            return self._valve_text(_VALVE_BAD)
        if kind is FaultKind.HPU_HEARTBEAT_LOST:
            return self._stale_text(t_s, (_HPU,))
        if kind is FaultKind.SUPPLY_LOST:
            if not self._fresh(t_s, _HPU):
                return self._stale_text(t_s, (_HPU,))
            return self._supply_text()
        if kind is FaultKind.E2E_ERRORS:
            return self._e2e_text(t_s) if self._e2e.exceeded(t_s) else None
        if kind is FaultKind.BUS_ERRORS:
            return self._bus_error_text(t_s) if self._bus_errors.exceeded(t_s) else None
        if kind is FaultKind.BUS_LINK_LOST:
            return None if self._link_error is None else f"still lost: {self._link_error}"
        if kind is FaultKind.FOREIGN_COMMANDER:
            if not self._foreign_recent(t_s):
                return None
            hold = self.config.foreign_frame_hold_s
            return f"{self._foreign_text(t_s)} (reset needs {hold:g} s without one)"
        if kind is FaultKind.NON_FINITE:
            return _non_finite_text(x) if _has_non_finite(x) else None
        if kind is FaultKind.DEADLINE_MISSES:
            if self._miss_run > 0:
                return f"still missing deadlines ({self._miss_run} in a row)"
            return None
        if kind is FaultKind.ESTIMATE_INVALID:
            if x.estimate_valid:
                return None
            return f"estimate invalid: {x.estimate_reason or 'no reason given'}"
        if kind is FaultKind.TRAJECTORY_FAULT:
            return None if x.trajectory_fault is None else f"trajectory: {x.trajectory_fault}"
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
            v = self.config.rest_velocity_rad_s
            qd = x.qd_est
            if abs(qd[0]) <= v and abs(qd[1]) <= v:
                return None
            return "still moving: " + self._motion_text(x)
        return None  # ESTOP, INTERNAL_ERROR: released by reset itself


def _has_non_finite(x: SafetyInputs) -> bool:
    if x.non_finite is not None:
        return True
    return not all(
        math.isfinite(v) for pair in (x.q_est, x.qd_est, x.q_ref, x.qd_ref, x.spool, x.d_m)
        for v in pair
    )  # fmt: skip


def _non_finite_text(x: SafetyInputs) -> str:
    names = []
    if x.non_finite is not None:
        names.append(x.non_finite)
    for field_name in ("q_est", "qd_est", "q_ref", "qd_ref", "spool", "d_m"):
        pair = getattr(x, field_name)
        for i in (0, 1):
            if not math.isfinite(pair[i]):
                names.append(f"{field_name}[{i}] = {pair[i]!r}")
    return "non-finite value: " + ", ".join(names)
