"""Jerk-limited reference trajectories for the two joint angles (alpha, beta), by ruckig.

One `ruckig.Ruckig(2, period_s)` instance, one `InputParameter` and one `OutputParameter`
are made once and reused every cycle. Sequences are successive state-to-state
trajectories; ruckig's intermediate waypoints are never used (in the free version they
are computed by a remote web service, docs/design.md).

Program items (`rig.program`, re-exported here):

- `Target`: go to (alpha, beta) and arrive at rest, then stay there `dwell_s`.
- `ConeSweep`: the platform axis sweeps a cone of half-angle theta. First a
  state-to-state trajectory to the cone's start point that arrives with the cone's own
  velocity and acceleration there, so that the sweep starts on the cone at full rate
  with no chase transient. Then, every cycle, ruckig gets the cone's state at the time
  of the cycle's output sample (position, velocity and acceleration from
  `rig.kinematics.cone_motion`) as a moving target. Once on the cone this reproduces it
  to ~1e-13 rad in theta; if the reference is ever off the cone it converges back
  within ruckig's limits. After `turns` turns the reference comes to rest at the last
  point of the cone (it overshoots along the tangent by the stopping distance and
  comes back; that path is checked against the workspace when the program is
  accepted).

Every target is checked before it is accepted, and a refused one changes nothing:
finite numbers, the end point (and for a cone 72 points of it) inside the workspace
with `workspace_margin_m` (`rig.kinematics.workspace_violation`), the planned paths
sampled inside the workspace too (the move from the current reference state, which may
be moving, the approach to a cone and the stop after it), and a cone's velocity,
acceleration and jerk inside the per-axis limits.

Force feasibility (with the actuators' `HydraulicParams`): along every item's path the
inverse-dynamics force of each actuator (`rig.dynamics.inverse_dynamics`: inertia,
velocity coupling, gravity and the viscous b_a d_dot the actuator must overcome) stays
within `max_force_share` of what it can make at the supply, A (p_supply - p_tank) less
its Coulomb friction. The path is taken at every reference step the generator will
produce: a move, a cone's approach and its stop at every period from their start (the
loop's ruckig samples the very trajectory planned here, at k * period), the sweep
over one turn (it repeats) at the azimuth one period advances; a dwell and the hold
after the program are the last sample (at rest). The supply is the last measured one
(`set_supply`, the HPU's frames; the rated supply until one came). An accepted program
keeps, per item, the lowest supply at which the rest of the program from that item on
stays feasible (`ForceNeed`); `step()` compares the measured supply with it every cycle
(one comparison) and faults, FORCE_INFEASIBLE, naming item, point, actuator and forces,
as soon as the rest of the program would ask more than the share. `check_program` off
the loop hands this table back in its `CheckedProgram`, for `start_checked`.

A stop's braking path is checked against the workspace too, with the targets' margin
(`workspace_margin_m`): the stop's reference keeps as far from the stroke ends as every
other reference, and the room between that margin (5 mm) and the safety layer's
stroke band (2 mm) is left for the platform's tracking error while it brakes (with a
load heavier than the model it lags the reference). A braking path that would go
deeper than the margin, or than where it starts if it starts beyond it, is shaped:
the same stop, faster (acceleration limits x s, jerk limits x s^2 for this stop only,
s up to STOP_SCALES[-1]), the smallest s that stays inside, and no harder than the
actuators can push at the measured supply (the force share along the braking path);
when none stays inside, the hardest within the force share (the shallowest).

`step()` never raises: a ruckig error (a returned error code or a `RuckigError`
exception, which the Python bindings raise for input that fails validation) becomes
`Reference.fault`, latched; the reference then repeats the last good state until
`stop()`, `reset()`, `set_target()` or `run_program()`.

The jerk reference is the finite difference of ruckig's acceleration output,
(a_k - a_{k-1}) / period: the mean jerk over the cycle, consistent with the
acceleration samples. ruckig 0.19's `OutputParameter.new_jerk` gives the profile's
instantaneous jerk at the sample time instead, which is 0 whenever the sample lies past
the end of the current trajectory; that happens every cycle of a cone sweep (each
cycle's trajectory reaches the moving target in less than one period), so `new_jerk`
would read 0 while the cone's jerk is theta * phi_rate^3.

All methods are for the control loop's thread. `python3 -m controller.trajectory` prints
what step(), stop() and the acceptance checks cost.
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import ruckig

from rig.config import ControllerConfig
from rig.hydraulics import HydraulicParams
from rig.kinematics import (
    actuator_lengths,
    alpha_beta_from_theta_phi,
    cone_motion,
    workspace_violation,
)
from rig.model import RigModel
from rig.program import (  # noqa: F401 (re-exported: the controller's code imports them here)
    ConeSweep,
    ProgramItem,
    Target,
    item_from_row,
    item_kind,
    item_row,
)
from rig.protocol import Axis

Pair = tuple[float, float]

CONE_CHECK_POINTS = 72  # points of a cone checked against the workspace and the limits
CONE_LIMIT_FRACTION = 0.98  # a cone may use this much of a limit (the samples miss peaks)
PATH_CHECK_MIN_POINTS = 32  # samples of a planned path checked against the workspace
PATH_CHECK_MAX_POINTS = 200
PATH_CHECK_SPACING_S = 0.005  # at most this far apart in time, within the bounds above
_JERK_DPHI_RAD = 1e-4  # central difference of the cone's acceleration over phi
_AXES = ("alpha", "beta")
CONE_FORCE_MAX_POINTS = 2000  # a turn's force samples: one per period up to this many
# a stop that would leave the workspace brakes this much harder at most (acceleration
# limits x s, jerk limits x s^2: the same stop, s times faster), the smallest that fits
STOP_SCALES = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0)
STOP_CHECK_POINTS = 32  # samples of a braking path checked for depth and force


# --- force feasibility ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ForceCapacity:
    """What an actuator can push or pull (double rod: the same both ways), and the share
    of it a reference may ask for.

    piston_area_m2, tank_pressure_pa (Pa abs), coulomb_friction_n (N): the
    actuator's; share: `max_force_share`; rated_supply_pa: the supply until one is
    measured.
    """

    piston_area_m2: float
    tank_pressure_pa: float
    coulomb_friction_n: float
    share: float
    rated_supply_pa: float

    @classmethod
    def of(cls, hydraulics: HydraulicParams, share: float) -> ForceCapacity:
        if not (isinstance(share, numbers.Real) and 0.0 < share <= 1.0):
            raise ValueError(f"max_force_share = {share!r}: expected a number in (0, 1]")
        return cls(
            hydraulics.piston_area_m2,
            hydraulics.tank_pressure_pa,
            hydraulics.coulomb_friction_n,
            float(share),
            hydraulics.supply_pressure_pa,
        )

    def available_n(self, supply_pa: float) -> float:
        """A (p_supply - p_tank) - F_coulomb, N, at least 0 (NaN for a NaN supply)."""
        force = self.piston_area_m2 * (supply_pa - self.tank_pressure_pa)
        return max(force - self.coulomb_friction_n, 0.0) if force == force else math.nan

    def allowed_n(self, supply_pa: float) -> float:
        """The share of `available_n`, N: the most a reference may ask of an actuator."""
        return self.share * self.available_n(supply_pa)

    def supply_for(self, force_n: float) -> float:
        """The lowest supply, Pa abs, at which force_n (N) is within the share."""
        return self.tank_pressure_pa + (force_n / self.share + self.coulomb_friction_n) / (
            self.piston_area_m2
        )


@dataclass(frozen=True, slots=True)
class ForceNeed:
    """The most demanding point of a program item's path: actuator `actuator` (1 or 2)
    needs force_n (N, magnitude) at t_s (s into the item, `phase` of it, e.g. "on the
    cone") at (alpha_rad, beta_rad); supply_pa (Pa abs): the lowest supply at which that
    is within the force share. `label` names the item ("program item 3 (cone_sweep)")."""

    item_index: int
    label: str
    actuator: int
    force_n: float
    t_s: float
    phase: str
    alpha_rad: float
    beta_rad: float
    supply_pa: float

    def row(self) -> tuple:
        """As plain values, what crosses a process boundary (`ForceNeed(*row)`)."""
        return (
            self.item_index, self.label, self.actuator, self.force_n, self.t_s,
            self.phase, self.alpha_rad, self.beta_rad, self.supply_pa,
        )  # fmt: skip

    def describe(self, capacity: ForceCapacity, supply_pa: float, measured: bool) -> str:
        """'actuator 1 needs 412.0 N at t = 0.840 s on the cone (alpha 12.1 deg, beta
        -3.0 deg), more than 0.8 x 480.0 N = 384.0 N at the measured supply 70.0 bar'."""
        available = capacity.available_n(supply_pa)
        which = "measured" if measured else "rated"
        return (
            f"actuator {self.actuator} needs {self.force_n:.1f} N at t = {self.t_s:.3f} s"
            f" {self.phase} (alpha {math.degrees(self.alpha_rad):.1f} deg,"
            f" beta {math.degrees(self.beta_rad):.1f} deg), more than"
            f" {capacity.share:g} x {available:.1f} N = {capacity.share * available:.1f} N"
            f" at the {which} supply {supply_pa * 1e-5:.1f} bar"
        )


@dataclass(frozen=True, slots=True)
class CheckedProgram(Sequence):
    """A program as the check accepted it: a Sequence of its items (whatever carries a
    program carries this one unchanged) and `needs`, per item, the most demanding point
    of the rest of the program from that item on (what `step()` holds the measured
    supply against); () when the forces were not checked."""

    items: tuple[ProgramItem, ...]
    needs: tuple[ForceNeed, ...] = ()

    def __getitem__(self, index):  # type: ignore[override]
        return self.items[index]

    def __len__(self) -> int:
        return len(self.items)


def remaining_needs(per_item: Sequence[ForceNeed]) -> tuple[ForceNeed, ...]:
    """Per item, the need with the highest supply among it and the items after it."""
    out: list[ForceNeed] = []
    worst: ForceNeed | None = None
    for need in reversed(per_item):
        if worst is None or not need.supply_pa <= worst.supply_pa:  # a NaN wins
            worst = need
        out.append(worst)
    return tuple(reversed(out))


def actuator_forces(
    model: RigModel,
    alpha: np.ndarray,
    beta: np.ndarray,
    alpha_dot: np.ndarray,
    beta_dot: np.ndarray,
    alpha_ddot: np.ndarray,
    beta_ddot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(d1, d2, f1, f2) along arrays of states: the actuator lengths (m) and the active
    forces (N) of `rig.dynamics.inverse_dynamics`, the same equations on numpy arrays
    (a path of a thousand samples in tens of microseconds, not milliseconds); NaN or
    inf where the actuator Jacobian is singular."""
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)

    def one(platform_joint, base_joint):
        px, py, pz = platform_joint
        bx, by, bz = base_joint
        ry = ca * py - sa * pz
        rz = sa * py + ca * pz
        ux = cb * px + sb * rz - bx
        uy = ry - by
        uz = -sb * px + cb * rz - bz
        d = np.sqrt(ux * ux + uy * uy + uz * uz)
        dd_dalpha = (ux * sb * ry - uy * rz + uz * cb * ry) / d
        dd_dbeta = (ux * (cb * rz - sb * px) - uz * (cb * px + sb * rz)) / d
        return d, dd_dalpha, dd_dbeta

    d1, j11, j12 = one(model.platform_joint_1_m, model.base_joint_1_m)
    d2, j21, j22 = one(model.platform_joint_2_m, model.base_joint_2_m)
    a, c = model.inertia_transverse_o_kg_m2, model.inertia_axial_o_kg_m2
    gx, gy, gz = model.gravity_m_s2
    k = model.mass_moment_kg_m
    gravity_alpha = -k * (gx * sb * sa + gy * ca + gz * cb * sa)
    gravity_beta = k * ca * (gx * cb - gz * sb)
    coupling = (a - c) * sa * ca
    q_alpha = a * alpha_ddot - (gravity_alpha - coupling * beta_dot * beta_dot)
    q_beta = (a * ca * ca + c * sa * sa) * beta_ddot - (
        gravity_beta + 2.0 * coupling * alpha_dot * beta_dot
    )
    b = model.damping_n_s_per_m
    with np.errstate(divide="ignore", invalid="ignore"):
        det = j11 * j22 - j21 * j12
        f1 = (j22 * q_alpha - j21 * q_beta) / det + b * (j11 * alpha_dot + j12 * beta_dot)
        f2 = (j11 * q_beta - j12 * q_alpha) / det + b * (j21 * alpha_dot + j22 * beta_dot)
    return d1, d2, f1, f2


def cone_states(theta: float, phi: np.ndarray, phi_rate: float) -> tuple[np.ndarray, ...]:
    """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) on the cone at the
    azimuths `phi`, at a constant rate: `rig.kinematics.cone_motion` on numpy arrays."""
    st, tt = math.sin(theta), math.tan(theta)
    sp, cp = np.sin(phi), np.cos(phi)
    alpha = np.arcsin(st * cp)
    beta = np.arctan2(st * sp, math.cos(theta))
    ca, sa = np.cos(alpha), np.sin(alpha)
    alpha_dot = -st * sp * phi_rate / ca
    alpha_ddot = (-st * cp * phi_rate * phi_rate + sa * alpha_dot * alpha_dot) / ca
    v = tt * sp
    v_dot = tt * cp * phi_rate
    v_ddot = -tt * sp * phi_rate * phi_rate
    w = 1.0 + v * v
    beta_dot = v_dot / w
    beta_ddot = v_ddot / w - 2.0 * v * v_dot * v_dot / (w * w)
    return alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot


# --- results ----------------------------------------------------------------------


class Segment(enum.Enum):
    """What the reference is doing in a cycle."""

    IDLE = "idle"  # at rest where reset() put it, no program
    MOVE = "move"  # a Target's state-to-state trajectory
    DWELL = "dwell"  # at rest at a Target, for its dwell time
    CONE_APPROACH = "cone_approach"  # to the cone's start point, arriving at the cone's rate
    CONE_SWEEP = "cone_sweep"  # on the cone (moving target)
    CONE_STOP = "cone_stop"  # after the last turn, to rest at the last point
    HOLD = "hold"  # the program is done: at rest at its last point
    STOP = "stop"  # stop(): jerk-limited braking to rest
    STOPPED = "stopped"  # at rest where stop() ended


def _is_done(segment: Segment) -> bool:
    # identity tests: cheaper than hashing an Enum into a set, every cycle
    return segment is Segment.HOLD or segment is Segment.IDLE or segment is Segment.STOPPED


class TrajectoryFault(enum.Enum):
    """Why step() could not produce a new reference (it then repeats the last good one)."""

    NONE = "none"
    INVALID_INPUT = "invalid_input"  # ruckig rejected its input (limits, target state)
    POSITIONAL_LIMITS = "positional_limits"
    EXECUTION_TIME = "execution_time_calculation"
    SYNCHRONIZATION = "synchronization_calculation"
    ERROR = "error"  # ruckig's generic error code
    EXCEPTION = "exception"  # anything else raised inside the cycle
    # the measured supply no longer carries the rest of the program (its forces would
    # exceed max_force_share of what the actuators make at it): fault_message names
    # the item, the point, the actuator and both forces
    FORCE_INFEASIBLE = "force_infeasible"


_FAULT_OF_RESULT = {
    ruckig.Result.ErrorInvalidInput: TrajectoryFault.INVALID_INPUT,
    ruckig.Result.ErrorPositionalLimits: TrajectoryFault.POSITIONAL_LIMITS,
    ruckig.Result.ErrorExecutionTimeCalculation: TrajectoryFault.EXECUTION_TIME,
    ruckig.Result.ErrorSynchronizationCalculation: TrajectoryFault.SYNCHRONIZATION,
    ruckig.Result.Error: TrajectoryFault.ERROR,
}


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


@dataclass(frozen=True, slots=True)
class Reference:
    """One cycle's reference, per axis (alpha, beta).

    t_s: time of this sample since reset(), s. q_ref rad, qd_ref rad/s, qdd_ref rad/s^2,
    jerk_ref rad/s^3 (finite difference of qdd_ref over the period). program_index: the
    program item being run, -1 outside a program. done: no motion pending (idle, program
    finished, or stopped). fault: TrajectoryFault.NONE, or why this sample repeats the last
    good one.
    """

    t_s: float
    q_ref: Pair
    qd_ref: Pair
    qdd_ref: Pair
    jerk_ref: Pair
    segment: Segment
    program_index: int
    done: bool
    fault: TrajectoryFault = TrajectoryFault.NONE


@dataclass(frozen=True, slots=True)
class TrajectorySnapshot:
    """All a generator's next references depend on: ruckig's input, the program and
    where the generator is in it. `TrajectoryGenerator.restore` goes on from one, so
    that a copy off the loop can step ahead to where the loop's generator will be.

    steps: the steps taken since the last reset (the generator's own clock: one per
    control deadline, the loop's catch-up steps included). course: how many times the
    reference was given a new course (reset, stop, a program started): a snapshot of
    the same course and fewer steps is the generator's past. needs: the running
    program's `CheckedProgram.needs`; supply_pa (Pa abs) and supply_measured: the supply
    the checks take (`set_supply`); limits_scale: a shaped stop's s (1 otherwise).
    """

    steps: int
    course: int
    control_interface: ruckig.ControlInterface
    current: tuple[Pair, Pair, Pair]
    target: tuple[Pair, Pair, Pair]
    program: tuple[ProgramItem, ...]
    index: int
    segment: Segment
    fault: TrajectoryFault
    fault_message: str
    dwell_left: int
    cone: ConeSweep | None
    cone_end: Pair
    sweep_time: float
    prev_acc: Pair
    last: Reference
    needs: tuple[ForceNeed, ...] = ()
    supply_pa: float = math.nan
    supply_measured: bool = False
    limits_scale: float = 1.0

    @property
    def settled(self) -> bool:
        """Nothing moves without a new command: at rest (idle, held, stopped) or held
        at the last good state by a fault."""
        return _is_done(self.segment) or self.fault is not TrajectoryFault.NONE


# --- the generator ----------------------------------------------------------------


class TrajectoryGenerator:
    """The controller's reference, one `step()` per control cycle of period_s (s).

    hydraulics: the actuators' parameters: with them, targets and programs are held
    to `controller_config.max_force_share` of what the actuators make at the supply
    (module docstring) and a shaped stop brakes no harder than that; None: paths only
    (no force is checked; a tool that plans without the hydraulics).
    """

    def __init__(
        self,
        model: RigModel,
        controller_config: ControllerConfig,
        period_s: float,
        hydraulics: HydraulicParams | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s = {period_s!r}: expected a positive number (s)")
        limits = controller_config.limits
        for name in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3"):
            values = getattr(limits, name)
            if len(values) != 2 or not all(math.isfinite(x) and x > 0.0 for x in values):
                raise ValueError(f"limits.{name} = {values!r}: expected 2 positive numbers")
        self._model = model
        self._margin_m = controller_config.workspace_margin_m
        self._dt = float(period_s)
        self._inv_dt = 1.0 / self._dt
        self._vmax: Pair = tuple(float(x) for x in limits.velocity_rad_s)
        self._amax: Pair = tuple(float(x) for x in limits.acceleration_rad_s2)
        self._jmax: Pair = tuple(float(x) for x in limits.jerk_rad_s3)

        self._capacity = (
            None
            if hydraulics is None
            else ForceCapacity.of(hydraulics, controller_config.max_force_share)
        )
        self._supply_pa = hydraulics.supply_pressure_pa if hydraulics is not None else math.nan
        self._supply_measured = False
        self._needs: tuple[ForceNeed, ...] = ()  # the running program's (CheckedProgram)
        self._limits_scale = 1.0  # a shaped stop's (the live input's limits x s, x s^2)

        self._ruckig = ruckig.Ruckig(2, self._dt)
        self._input = self._new_input()
        self._output = ruckig.OutputParameter(2)
        self._check_input = self._new_input()  # for planning checks, off the cycle's input
        self._check_trajectory = ruckig.Trajectory(2)
        self._stop_input = self._new_input()  # a stop's braking path, planned to be checked
        self._stop_input.control_interface = ruckig.ControlInterface.Velocity
        self._stop_trajectory = ruckig.Trajectory(2)
        # reused lists for the per-cycle target (the bindings copy them into C++ arrays)
        self._tp = [0.0, 0.0]
        self._tv = [0.0, 0.0]
        self._ta = [0.0, 0.0]

        self._program: tuple[ProgramItem, ...] = ()
        self._index = -1
        self._segment = Segment.IDLE
        self._fault = TrajectoryFault.NONE
        self._fault_message = ""
        self._dwell_left = 0
        self._cone: ConeSweep | None = None
        self._cone_end: Pair = (0.0, 0.0)
        self._sweep_time = 0.0
        self._cycle = 0
        self._prev_acc: list[float] = [0.0, 0.0]
        self._last = Reference(
            0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), Segment.IDLE, -1, True
        )
        self._course = 0
        self.reset(0.0, 0.0)

    def _new_input(self) -> ruckig.InputParameter:
        inp = ruckig.InputParameter(2)
        self._apply_limits(inp, 1.0)
        return inp

    def _apply_limits(self, inp: ruckig.InputParameter, scale: float) -> None:
        """The configured limits, acceleration x scale and jerk x scale^2 (a stop
        `scale` times faster; the velocity limit stays)."""
        inp.max_velocity = list(self._vmax)
        inp.max_acceleration = [scale * a for a in self._amax]
        inp.max_jerk = [scale * scale * j for j in self._jmax]

    def _set_live_limits(self, scale: float) -> None:
        self._apply_limits(self._input, scale)
        self._limits_scale = scale

    # --- state ----------------------------------------------------------------------

    @property
    def period_s(self) -> float:
        return self._dt

    @property
    def segment(self) -> Segment:
        return self._segment

    @property
    def program_index(self) -> int:
        """Index of the running program item, -1 when none runs."""
        return self._index

    @property
    def active_item(self) -> ProgramItem | None:
        if 0 <= self._index < len(self._program):
            return self._program[self._index]
        return None

    @property
    def program(self) -> tuple[ProgramItem, ...]:
        return self._program

    @property
    def done(self) -> bool:
        """True when nothing is pending: idle, the program finished, or stopped at rest."""
        return _is_done(self._segment)

    @property
    def fault(self) -> TrajectoryFault:
        return self._fault

    @property
    def fault_message(self) -> str:
        return self._fault_message

    @property
    def reference(self) -> Reference:
        """The last reference step() returned (or the rest state after reset())."""
        return self._last

    @property
    def steps(self) -> int:
        """Steps taken since the last reset() (one per control deadline)."""
        return self._cycle

    @property
    def course(self) -> int:
        """Courses set so far: reset(), stop() and every program started count one."""
        return self._course

    @property
    def capacity(self) -> ForceCapacity | None:
        """The actuators' force capacity the checks use (None: forces not checked)."""
        return self._capacity

    @property
    def supply_pa(self) -> float:
        """The supply the checks take, Pa abs: the last `set_supply`, else the rated."""
        return self._supply_pa

    @property
    def needs(self) -> tuple[ForceNeed, ...]:
        """The running program's needs, per item (`CheckedProgram.needs`)."""
        return self._needs

    @property
    def limits_scale(self) -> float:
        """1, or the s of a shaped stop running (acceleration x s, jerk x s^2)."""
        return self._limits_scale

    def set_supply(self, supply_pa: float) -> None:
        """The measured supply pressure, Pa abs (the HPU's frames): what targets and
        programs are checked at from now on, and what `step()` holds the running
        program's needs against (a NaN faults a program that has needs). O(1)."""
        self._supply_pa = supply_pa
        self._supply_measured = True

    def snapshot(self) -> TrajectorySnapshot:
        """Everything the next references depend on (a few microseconds: a copy)."""
        inp = self._input
        return TrajectorySnapshot(
            steps=self._cycle,
            course=self._course,
            control_interface=inp.control_interface,
            current=self.current_state(),
            target=(
                tuple(inp.target_position),
                tuple(inp.target_velocity),
                tuple(inp.target_acceleration),
            ),  # type: ignore[arg-type]
            program=self._program,
            index=self._index,
            segment=self._segment,
            fault=self._fault,
            fault_message=self._fault_message,
            dwell_left=self._dwell_left,
            cone=self._cone,
            cone_end=self._cone_end,
            sweep_time=self._sweep_time,
            prev_acc=(self._prev_acc[0], self._prev_acc[1]),
            last=self._last,
            needs=self._needs,
            supply_pa=self._supply_pa,
            supply_measured=self._supply_measured,
            limits_scale=self._limits_scale,
        )

    def restore(self, snap: TrajectorySnapshot) -> None:
        """Go on from `snap` (another generator's, of the same limits and period).

        ruckig starts afresh from the snapshot's state: within a state-to-state move
        the loop's ruckig samples the trajectory it planned at the move's start, this
        one plans the rest of it from here, so positions agree to ~1e-12 rad, not to
        the bit (a cone sweep plans anew every cycle on both sides: bit for bit).
        """
        inp = self._input
        inp.control_interface = snap.control_interface
        inp.current_position, inp.current_velocity, inp.current_acceleration = map(
            list, snap.current
        )
        self._tp[:], self._tv[:], self._ta[:] = snap.target
        inp.target_position = self._tp
        inp.target_velocity = self._tv
        inp.target_acceleration = self._ta
        self._ruckig.reset()
        self._cycle = snap.steps
        self._course = snap.course
        self._program = snap.program
        self._index = snap.index
        self._segment = snap.segment
        self._fault = snap.fault
        self._fault_message = snap.fault_message
        self._dwell_left = snap.dwell_left
        self._cone = snap.cone
        self._cone_end = snap.cone_end
        self._sweep_time = snap.sweep_time
        self._prev_acc = list(snap.prev_acc)
        self._last = snap.last
        self._needs = snap.needs
        self._supply_pa = snap.supply_pa
        self._supply_measured = snap.supply_measured
        self._set_live_limits(snap.limits_scale)

    # --- commands -------------------------------------------------------------------

    def reset(self, alpha: float, beta: float) -> Refusal | None:
        """Start over at rest at the measured (alpha, beta), rad; no program, no fault.

        The measured state is taken as it is, even outside the workspace margin (the
        way back in is a target, checked as usual); only NaN/inf are refused.
        """
        if not (math.isfinite(alpha) and math.isfinite(beta)):
            return Refusal(
                RefusalKind.NOT_FINITE, f"reset: alpha = {alpha!r}, beta = {beta!r} not finite"
            )
        inp = self._input
        inp.control_interface = ruckig.ControlInterface.Position
        inp.current_position = [alpha, beta]
        inp.current_velocity = [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]
        inp.target_position = [alpha, beta]
        inp.target_velocity = [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        if self._limits_scale != 1.0:
            self._set_live_limits(1.0)
        self._ruckig.reset()
        self._course += 1
        self._program = ()
        self._needs = ()
        self._index = -1
        self._segment = Segment.IDLE
        self._fault = TrajectoryFault.NONE
        self._fault_message = ""
        self._cycle = 0
        self._prev_acc = [0.0, 0.0]
        zero = (0.0, 0.0)
        self._last = Reference(0.0, (alpha, beta), zero, zero, zero, Segment.IDLE, -1, True)
        return None

    def set_target(self, alpha: float, beta: float) -> Refusal | None:
        """Go to (alpha, beta), rad, and stay there: a program of one Target, no dwell."""
        return self._accept((Target(alpha, beta, 0.0),), label_single="target")

    def run_program(self, items: Iterable[ProgramItem]) -> Refusal | None:
        """Replace whatever runs by `items`, starting from the current reference state.

        The whole program is checked first (each item from the rest state the previous
        one ends in; the forces at the supply `set_supply` gave); one item refused
        refuses it all and changes nothing.
        """
        try:
            program = tuple(items)
        except TypeError as exc:
            return Refusal(RefusalKind.INVALID_ITEM, f"program: not a sequence of items ({exc})")
        return self._accept(program, label_single=None)

    def stop(
        self,
        from_position: tuple[float, float] | None = None,
        from_velocity: tuple[float, float] | None = None,
    ) -> None:
        """Brake to rest, jerk-limited (the safety layer's HOLD_STOP).

        From the current reference state, or from the given measured state (rad,
        rad/s; acceleration taken as the reference's, clipped to the limits): a stop
        for a following error starts where the platform is, not where the reference
        ran off to. Ends any program and clears a latched fault; the reference comes
        to rest where braking ends (ruckig's velocity interface: the shortest stop).

        The braking path is checked against the workspace first and, if it would go
        deeper than the margin, shaped to stay inside (module docstring;
        `limits_scale` says how much harder it brakes). Costs one ruckig plan and
        STOP_CHECK_POINTS samples (~0.1 ms), a few more near a stroke end.
        """
        inp = self._input
        if from_position is not None and from_velocity is not None:
            values = (*from_position, *from_velocity)
            if all(math.isfinite(x) for x in values):
                a_max = self._amax
                acc = [max(-a_max[i], min(a_max[i], inp.current_acceleration[i])) for i in (0, 1)]
                inp.current_position = list(from_position)
                inp.current_velocity = list(from_velocity)
                inp.current_acceleration = acc
                self._ruckig.reset()
        scale = self._stop_scale(
            (inp.current_position, inp.current_velocity, inp.current_acceleration)
        )
        if scale != self._limits_scale:
            self._set_live_limits(scale)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.target_velocity = [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        self._course += 1
        self._program = ()
        self._needs = ()
        self._index = -1
        self._segment = Segment.STOP
        self._fault = TrajectoryFault.NONE
        self._fault_message = ""

    # --- the cycle ------------------------------------------------------------------

    def step(self) -> Reference:
        """Advance one period and return the reference at the end of it. Never raises.

        While a program with needs runs, the supply is held against the rest of it
        first (one comparison): below what it needs, FORCE_INFEASIBLE."""
        self._cycle += 1
        if self._fault is not TrajectoryFault.NONE:
            return self._held()
        needs = self._needs
        if needs and self._index >= 0 and not self._supply_pa >= needs[self._index].supply_pa:
            return self._supply_fault(needs[self._index])
        try:
            if self._segment is Segment.CONE_SWEEP:
                self._advance_sweep()
            segment = self._segment
            result = self._ruckig.update(self._input, self._output)
            if result != ruckig.Result.Working and result != ruckig.Result.Finished:
                return self._set_fault(
                    _FAULT_OF_RESULT.get(result, TrajectoryFault.ERROR), f"ruckig returned {result}"
                )
            out = self._output
            out.pass_to_input(self._input)
            p = out.new_position
            v = out.new_velocity
            a = out.new_acceleration
            prev = self._prev_acc
            jerk = ((a[0] - prev[0]) * self._inv_dt, (a[1] - prev[1]) * self._inv_dt)
            self._prev_acc = a
            index = self._index
            if result == ruckig.Result.Finished:
                self._finished(segment, out)
            if segment is Segment.DWELL:
                self._dwell_left -= 1
                if self._dwell_left <= 0:
                    self._enter(index + 1)
            ref = Reference(
                self._cycle * self._dt,
                (p[0], p[1]),
                (v[0], v[1]),
                (a[0], a[1]),
                jerk,
                segment,
                index,
                _is_done(self._segment),
            )
        except Exception as exc:  # the cycle never lets an exception escape
            kind = (
                TrajectoryFault.INVALID_INPUT
                if isinstance(exc, ruckig.RuckigError)
                else TrajectoryFault.EXCEPTION
            )
            return self._set_fault(kind, f"{type(exc).__name__}: {exc}".strip())
        self._last = ref
        return ref

    def _finished(self, segment: Segment, out: ruckig.OutputParameter) -> None:
        """The current state-to-state trajectory ended within this cycle."""
        if segment is Segment.MOVE:
            self._settle(True)
            if self._dwell_left > 0:
                self._segment = Segment.DWELL
            else:
                self._enter(self._index + 1)
        elif segment is Segment.CONE_APPROACH:
            # the sample lies (time - duration) past the arrival on the cone: the sweep
            # started that long ago
            self._segment = Segment.CONE_SWEEP
            self._sweep_time = out.time - out.trajectory.duration
        elif segment is Segment.CONE_STOP:
            self._settle(True)
            self._enter(self._index + 1)
        elif segment is Segment.STOP:
            self._settle(False)
            self._segment = Segment.STOPPED

    def _settle(self, at_target: bool) -> None:
        """Arrived at rest: drop ruckig's round-off (~1e-16 rad/s), so holds do not drift.

        The next sample is then exactly the target (or where braking ended), at rest.
        """
        inp = self._input
        if at_target:
            inp.current_position = self._tp
        inp.current_velocity = [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]

    def _advance_sweep(self) -> None:
        """Set the cone's state at this cycle's sample time as ruckig's target."""
        cone = self._cone
        assert cone is not None
        s = self._sweep_time + self._dt
        self._sweep_time = s
        if s >= cone.sweep_duration_s:
            self._set_target(self._cone_end[0], self._cone_end[1], 0.0, 0.0, 0.0, 0.0)
            self._segment = Segment.CONE_STOP
            return
        rate = cone.phi_rate_rad_s
        m = cone_motion(cone.theta_rad, cone.phi_start_rad + rate * s, rate)
        self._set_target(m.alpha, m.beta, m.alpha_dot, m.beta_dot, m.alpha_ddot, m.beta_ddot)

    def _set_target(self, pa: float, pb: float, va: float, vb: float, aa: float, ab: float):
        tp, tv, ta = self._tp, self._tv, self._ta
        tp[0], tp[1], tv[0], tv[1], ta[0], ta[1] = pa, pb, va, vb, aa, ab
        inp = self._input
        inp.target_position = tp
        inp.target_velocity = tv
        inp.target_acceleration = ta

    def _enter(self, index: int) -> None:
        """Start program item `index` (its target takes effect at the next update)."""
        if index >= len(self._program):
            self._index = -1
            self._segment = Segment.HOLD
            return
        self._index = index
        item = self._program[index]
        if self._limits_scale != 1.0:  # from a shaped stop's rest: the configured limits
            self._set_live_limits(1.0)
        self._input.control_interface = ruckig.ControlInterface.Position
        if isinstance(item, Target):
            self._set_target(item.alpha_rad, item.beta_rad, 0.0, 0.0, 0.0, 0.0)
            self._dwell_left = round(item.dwell_s * self._inv_dt)
            self._segment = Segment.MOVE
        else:
            m = cone_motion(item.theta_rad, item.phi_start_rad, item.phi_rate_rad_s)
            self._set_target(m.alpha, m.beta, m.alpha_dot, m.beta_dot, m.alpha_ddot, m.beta_ddot)
            self._cone = item
            self._cone_end = alpha_beta_from_theta_phi(item.theta_rad, item.phi_end_rad)
            self._sweep_time = 0.0
            self._segment = Segment.CONE_APPROACH

    def _supply_fault(self, need: ForceNeed) -> Reference:
        capacity = self._capacity
        assert capacity is not None  # needs come only from a check with a capacity
        running = self._index
        which = "" if need.item_index == running else f", ahead of item {running} running"
        return self._set_fault(
            TrajectoryFault.FORCE_INFEASIBLE,
            f"{need.label}{which}: the supply fell below what the rest of the program needs:"
            f" {need.describe(capacity, self._supply_pa, self._supply_measured)}",
        )

    def _set_fault(self, fault: TrajectoryFault, message: str) -> Reference:
        self._fault = fault
        self._fault_message = message
        return self._held()

    def _held(self) -> Reference:
        """The last good state again (position, velocity, acceleration), jerk 0."""
        last = self._last
        return Reference(
            self._cycle * self._dt,
            last.q_ref,
            last.qd_ref,
            last.qdd_ref,
            (0.0, 0.0),
            last.segment,
            last.program_index,
            False,
            self._fault,
        )

    # --- acceptance checks (off the cycle's hot path) --------------------------------

    def current_state(self) -> tuple[Pair, Pair, Pair]:
        """The reference's (position, velocity, acceleration) now: where a program starts."""
        inp = self._input
        return (
            tuple(inp.current_position),
            tuple(inp.current_velocity),
            tuple(inp.current_acceleration),
        )  # type: ignore[return-value]

    def check_program(
        self,
        items: Iterable[ProgramItem],
        start: tuple[Pair, Pair, Pair],
        supply_pa: float | None = None,
        *,
        measured: bool = True,
    ) -> Refusal | None:
        """Check `items` as run_program would, from the explicit reference state `start`,
        changing nothing that runs; `plan_program` without the plan."""
        planned = self.plan_program(items, start, supply_pa, measured=measured)
        return planned if isinstance(planned, Refusal) else None

    def plan_program(
        self,
        items: Iterable[ProgramItem],
        start: tuple[Pair, Pair, Pair],
        supply_pa: float | None = None,
        *,
        measured: bool = True,
    ) -> Refusal | CheckedProgram:
        """Check `items` as run_program would, from the explicit reference state `start`
        and at the supply supply_pa (Pa abs; `measured`: said so in a refusal; None:
        the generator's own, `set_supply`), changing nothing that runs. The refusal, or
        the `CheckedProgram` to hand to `start_checked`. Costs ~0.1-0.5 ms a target
        (more for cones): a checker with its own generator calls it, off the loop."""
        try:
            program = tuple(items.items if isinstance(items, CheckedProgram) else items)
        except TypeError as exc:
            return Refusal(RefusalKind.INVALID_ITEM, f"program: not a sequence of items ({exc})")
        if supply_pa is None:
            supply_pa, measured = self._supply_pa, self._supply_measured
        return self._check_all(program, None, start, (supply_pa, measured))

    def start_checked(self, items: Iterable[ProgramItem] | CheckedProgram) -> None:
        """Run a program that check_program accepted from the current state (no check).

        A `CheckedProgram` brings its needs: the measured supply is held against them
        every step. Plain items have none: nothing holds the supply against them."""
        self._course += 1
        if isinstance(items, CheckedProgram):
            self._program, self._needs = items.items, items.needs
        else:
            self._program, self._needs = tuple(items), ()
        self._fault = TrajectoryFault.NONE
        self._fault_message = ""
        self._enter(0)

    def _check_all(
        self,
        program: tuple,
        label_single: str | None,
        start,
        supply: tuple[float, bool],
    ) -> Refusal | CheckedProgram:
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
            else:
                return Refusal(
                    RefusalKind.INVALID_ITEM,
                    f"{label}: not a Target or ConeSweep: {item!r}",
                    item_index=i,
                )
            if refusal is None and need is not None:
                refusal = self._force_refusal(need, supply)
                per_item.append(need)
            if refusal is not None:
                return refusal
            start = (end, (0.0, 0.0), (0.0, 0.0))
        return CheckedProgram(program, remaining_needs(per_item))

    def _accept(self, program: tuple, label_single: str | None) -> Refusal | None:
        supply = (self._supply_pa, self._supply_measured)
        planned = self._check_all(program, label_single, self.current_state(), supply)
        if isinstance(planned, Refusal):
            return planned
        self.start_checked(planned)
        return None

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
                # ruckig also rejects a target state from which vmax must be overshot
                reach = abs(vel) + acc * acc / (2.0 * self._jmax[j])
                needs = (
                    ("velocity", reach, self._vmax[j], "rad/s"),
                    ("acceleration", abs(acc), self._amax[j], "rad/s^2"),
                    ("jerk", abs(jerk), self._jmax[j], "rad/s^3"),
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
        on_cone = ((m0.alpha, m0.beta), (m0.alpha_dot, m0.beta_dot), (m0.alpha_ddot, m0.beta_ddot))
        refusal = self._check_path(start, on_cone, label, "approach to the cone", i)
        if refusal is not None:
            return refusal, None, None
        approach_s = self._check_trajectory.duration
        need = self._path_need(i, named, 0.0, "in the approach to the cone")
        need = _harder(need, self._sweep_need(i, named, item, approach_s))
        me = cone_motion(theta, item.phi_end_rad, rate)
        end = (me.alpha, me.beta)
        leaving = (end, (me.alpha_dot, me.beta_dot), (me.alpha_ddot, me.beta_ddot))
        refusal = self._check_path(leaving, (end, (0.0, 0.0), (0.0, 0.0)), label, "stop", i)
        if refusal is not None:
            return refusal, end, None
        stop_t0 = approach_s + item.sweep_duration_s
        need = _harder(need, self._path_need(i, named, stop_t0, "in the stop after the cone"))
        return None, end, need

    def _path_need(self, i: int, named: str, t0_s: float, phase: str) -> ForceNeed | None:
        """The worst force of the path just planned (`_check_path`), at every step the
        generator will take on it: k * period from its start, and its end (at rest,
        or arriving on a cone); None without a capacity."""
        if self._capacity is None:
            return None
        trajectory = self._check_trajectory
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
        inp = self._check_input
        inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, start)
        inp.target_position, inp.target_velocity, inp.target_acceleration = map(list, target)
        trajectory = self._check_trajectory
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
        allowed = self._depth_m(start[0][0], start[0][1]) + 1e-12
        for k in range(1, count + 1):
            t = duration * k / count
            alpha, beta = trajectory.at_time(t)[0]
            if self._depth_m(alpha, beta) <= allowed:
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

    def _depth_m(self, alpha: float, beta: float) -> float:
        """How far (m) the farther actuator is beyond its stroke limit less the margin.

        0 inside the workspace; inf for NaN lengths.
        """
        low = self._model.stroke_min_m + self._margin_m
        high = self._model.stroke_max_m - self._margin_m
        depth = 0.0
        for d in actuator_lengths(self._model, alpha, beta):
            if not low <= d <= high:
                depth = max(depth, low - d, d - high) if math.isfinite(d) else math.inf
        return depth

    # --- the stop's braking path ---------------------------------------------------

    def _stop_scale(self, start) -> float:
        """How much harder the stop from `start` (position, velocity, acceleration)
        brakes: the first of STOP_SCALES whose braking path stays as deep as allowed
        (inside the margin, or no deeper than the start), no harder than the force
        share at the supply; none: the shallowest of those within the share. 1 when
        the configured stop stays inside, or cannot be planned (then step() says so)."""
        if not all(math.isfinite(x) for pair in start for x in pair):
            return 1.0
        inp = self._stop_input
        inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, start)
        allowed = self._depth_m(start[0][0], start[0][1]) + 1e-12
        capacity = self._capacity
        limit_n = math.inf if capacity is None else capacity.allowed_n(self._supply_pa)
        chosen, chosen_depth = 1.0, math.inf
        for scale in STOP_SCALES:
            self._apply_limits(inp, scale)
            try:
                result = self._ruckig.calculate(inp, self._stop_trajectory)
            except Exception:  # the live stop plans it again and reports it as a fault
                break
            if result != ruckig.Result.Working and result != ruckig.Result.Finished:
                break
            depth, force = self._braking_path()
            if scale > 1.0 and not force <= limit_n:
                break  # the actuators cannot brake this hard: the last that could
            if depth < chosen_depth:
                chosen, chosen_depth = scale, depth
            if depth <= allowed:
                break
        return chosen

    def _braking_path(self) -> tuple[float, float]:
        """(deepest m beyond the margin, largest |force| N) along the planned stop."""
        trajectory = self._stop_trajectory
        duration = trajectory.duration
        n = STOP_CHECK_POINTS
        states = np.array([trajectory.at_time(duration * k / n) for k in range(n + 1)])
        p, v, a = states[:, 0], states[:, 1], states[:, 2]
        d1, d2, f1, f2 = actuator_forces(
            self._model, p[:, 0], p[:, 1], v[:, 0], v[:, 1], a[:, 0], a[:, 1]
        )
        low = self._model.stroke_min_m + self._margin_m
        high = self._model.stroke_max_m - self._margin_m
        beyond = np.maximum(np.maximum(low - d1, d1 - high), np.maximum(low - d2, d2 - high))
        depth = float(np.max(beyond))
        depth = max(depth, 0.0) if depth == depth else math.inf
        force = float(np.max(np.maximum(np.abs(f1), np.abs(f2))))
        return depth, force if force == force else math.inf


def _harder(a: ForceNeed | None, b: ForceNeed | None) -> ForceNeed | None:
    """The need with the larger force (a NaN is larger than any)."""
    if a is None:
        return b
    if b is None:
        return a
    return b if b.force_n > a.force_n or b.force_n != b.force_n else a


def _invalid(i: int, item: Target | ConeSweep, label: str) -> Refusal | None:
    """NOT_FINITE or INVALID_ITEM, from what the item says of its own fields."""
    problem = item.not_finite()
    if problem is not None:
        return Refusal(RefusalKind.NOT_FINITE, f"{label}: {problem}", item_index=i)
    problem = item.out_of_domain()
    if problem is not None:
        return Refusal(RefusalKind.INVALID_ITEM, f"{label}: {problem}", item_index=i)
    return None


# --- benchmark ----------------------------------------------------------------------


def benchmark(cycles: int = 20000) -> dict[str, tuple[float, float, float]]:
    """Cost of step() and of accepting commands, us: (timeit mean, p50, p99 per call).

    Plain target (while moving, and holding), cone sweeps, and ruckig's bare update
    + pass_to_input on the same inputs as a baseline measured in the same run. Printed
    by `python3 -m controller.trajectory`; never asserted (shared, noisy machines).
    """
    import dataclasses
    import time
    import timeit

    from rig.config import load_config

    config = load_config()
    model = RigModel.from_config(config)
    fast = dataclasses.replace(
        config.controller,
        limits=dataclasses.replace(config.controller.limits, velocity_rad_s=(3.0, 3.0)),
    )
    results: dict[str, tuple[float, float, float]] = {}

    def measure(call, number: int, setup=None, repeat: int = 1) -> tuple[float, float, float]:
        samples: list[int] = []
        total = 0.0
        for _ in range(repeat):
            if setup:
                setup()
            total += timeit.timeit(call, number=number)
            if setup:
                setup()
            clock = time.perf_counter_ns
            for _ in range(number):
                t0 = clock()
                call()
                samples.append(clock() - t0)
        samples.sort()
        mean = total / (number * repeat) * 1e6
        return mean, samples[len(samples) // 2] / 1e3, samples[len(samples) * 99 // 100] / 1e3

    gen = TrajectoryGenerator(model, config.controller, 1e-3)

    def to_target() -> None:
        gen.reset(0.0, 0.0)
        gen.set_target(0.3, -0.2)  # 295 cycles of motion

    results["step: plain target, moving"] = measure(gen.step, 290, to_target, repeat=40)
    results["step: plain target, holding"] = measure(gen.step, cycles)
    results["set_target acceptance (0.3 s move)"] = measure(
        lambda: gen.set_target(0.3, -0.2), 100, lambda: gen.reset(0.0, 0.0)
    )
    for rate in (1.0, 2.0 * math.pi):
        gen = TrajectoryGenerator(model, fast, 1e-3)
        cone = ConeSweep(math.radians(15.0), rate, 1000.0)
        gen.run_program([cone])
        while gen.segment is not Segment.CONE_SWEEP:
            gen.step()
        results[f"step: cone 15 deg at {rate:.3g} rad/s"] = measure(gen.step, cycles)
        results[f"run_program(cone) acceptance, {rate:.3g} rad/s"] = measure(
            lambda g=gen, c=cone: g.run_program([c]), 20
        )

    # baselines: ruckig alone on the same inputs
    r = ruckig.Ruckig(2, 1e-3)
    inp = ruckig.InputParameter(2)
    out = ruckig.OutputParameter(2)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [3.0] * 2, [20.0] * 2, [1e3] * 2
    state = [0.0]

    def bare_cone() -> None:
        state[0] += 1e-3
        m = cone_motion(0.2618, 2.0 * math.pi * state[0], 2.0 * math.pi)
        inp.target_position = [m.alpha, m.beta]
        inp.target_velocity = [m.alpha_dot, m.beta_dot]
        inp.target_acceleration = [m.alpha_ddot, m.beta_ddot]
        r.update(inp, out)
        out.pass_to_input(inp)
        _ = out.new_position, out.new_velocity, out.new_acceleration

    def bare_hold() -> None:
        r.update(inp, out)
        out.pass_to_input(inp)
        _ = out.new_position, out.new_velocity, out.new_acceleration

    results["baseline: ruckig update, cone target"] = measure(bare_cone, cycles)
    inp.target_velocity = inp.target_acceleration = [0.0, 0.0]
    results["baseline: ruckig update, holding"] = measure(bare_hold, cycles)
    results["baseline: cone_motion alone"] = measure(lambda: cone_motion(0.26, 1.0, 6.28), cycles)
    return results


if __name__ == "__main__":
    print(f"{'':42s} {'mean':>9s} {'p50':>9s} {'p99':>9s}  (us)")
    for name, (mean, p50, p99) in benchmark().items():
        print(f"{name:42s} {mean:9.2f} {p50:9.2f} {p99:9.2f}")
