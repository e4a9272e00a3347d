"""The controller block: one cycle is read -> estimate -> trajectory -> control -> safety -> write.

Time is passed in explicitly; the controller never reads a clock, so the same code
runs on the wall clock (`rigctl run --hw/--sim`) and on simulated time (lockstep).
It reaches the rig only through its `can.BusABC`.

Lifecycle (the modes are `rig.modes.Mode`; `controller/safety/supervisor.py`'s
docstring has the whole table):
`Controller(config, bus)` configures everything and nothing moves. INIT waits, spools
at null, until both transducers deliver valid samples; IDLE keeps the spools at null
too. `arm()` (refused, with every reason, unless the interlocks pass) holds the
measured pose with the control law active (ARMED); `set_target()` / `run_program()`
move (RUNNING) and the end of a program holds its last point (ARMED again).
`disarm()` stops (jerk-limited if moving) and nulls the spools (IDLE). A failed check
latches FAULT with its reaction: a jerk-limited stop to hold from the measured state,
or spools at null in the same cycle. `estop()` nulls the spools at once, from any
mode. `reset()` clears latched faults once their causes are gone. `deactivate()` sends
the spools to null: the last frames a run sends.

Commands are plain calls made between cycles on the loop's thread (the Zenoh service
hands them over; nothing here is thread-safe, nothing needs to be).

One block at this size (~630 lines): the Controller's commands and its cycle, with the
cycle's glue written out where a Python call a cycle is spared (the tuples built by
position, `CycleRecord` built through its slots' setters, `_record_builder`); what the
blocks compute lives in theirs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import can

from controller.bus_io import BusIO, Inbox
from controller.compiled_law import choose_law
from controller.control import ControlLawState
from controller.estimator import Estimator
from controller.safety import (
    Fault,
    Mode,
    Reaction,
    SafetyConfig,
    SafetyDecision,
    SafetyInputs,
    SafetySupervisor,
)
from controller.trajectory import (
    ConeSweep,
    Reference,
    Segment,
    Sine,
    Target,
    TrajectoryFault,
    TrajectoryGenerator,
)
from rig.config import ControlLaw, RigConfig
from rig.hydraulics import hydraulic_params
from rig.kinematics import actuator_lengths, reachable_angle_bounds
from rig.model import RigModel
from rig.protocol import Axis, ValveMode

__all__ = ["REFERENCE_MOVED", "Controller", "CycleRecord", "Fault", "Mode", "Reaction"]


@dataclass(frozen=True, slots=True)
class CycleRecord:
    """What one cycle saw and did (SI units, [alpha, beta] pairs); telemetry's source."""

    seq: int
    t_s: float
    mode: Mode
    segment: str
    q_meas: tuple[float | None, float | None]
    q_est: tuple[float, float]
    qd_est: tuple[float, float]
    q_ref: tuple[float, float]
    qd_ref: tuple[float, float]
    force_n: tuple[float, float]
    spool: tuple[float, float]
    d_m: tuple[float, float]
    faults: tuple[str, ...]
    """The latched faults, 'KIND: cause' each (empty when none)."""


def _record_builder() -> Callable[..., CycleRecord]:
    """`CycleRecord(...)` by position, built through its slots' own setters: the frozen
    dataclass's `__init__` sets each field with `object.__setattr__` (1.9 us hot for the
    13, every cycle), the slots' bound setters cost half that (a test holds the two
    equal, field by field and in type)."""
    names = CycleRecord.__slots__
    assert names == tuple(f.name for f in dataclasses.fields(CycleRecord))
    new = object.__new__
    cls = CycleRecord
    s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12 = (
        getattr(CycleRecord, name).__set__ for name in names
    )

    def build(
        seq: int, t_s: float, mode: Mode, segment: str,
        q_meas: tuple[float | None, float | None], q_est: Pair, qd_est: Pair, q_ref: Pair,
        qd_ref: Pair, force_n: Pair, spool: Pair, d_m: Pair, faults: tuple[str, ...],
    ) -> CycleRecord:  # fmt: skip
        record = new(cls)
        s0(record, seq)
        s1(record, t_s)
        s2(record, mode)
        s3(record, segment)
        s4(record, q_meas)
        s5(record, q_est)
        s6(record, qd_est)
        s7(record, q_ref)
        s8(record, qd_ref)
        s9(record, force_n)
        s10(record, spool)
        s11(record, d_m)
        s12(record, faults)
        return record

    return build


Pair = tuple[float, float]
_new_record = _record_builder()
"""`CycleRecord(...)` by position, the cycle's (`_record_builder`)."""
_ZERO = (0.0, 0.0)
_MOTION_MODES = (Mode.ARMED, Mode.RUNNING)
# beyond this many skipped periods the safety layer has faulted (20 in a row) anyway
_MAX_CATCH_UP_PERIODS = 100
# the reference state a program was checked from, reached (rad, rad/s, rad/s^2): a
# generator stepped ahead off the loop lands within ~1e-15 of the loop's (or, rarely,
# elsewhere: then the program is checked again)
_SAME_STATE_TOL = 1e-9


class Motion(NamedTuple):
    """What one cycle's move block (the trajectory's step and the law on it) gave."""

    ref: Reference | None  # the trajectory's step; None: none (not moving, or it failed)
    segment: str = ""
    spools: Pair = _ZERO  # the law's commands, fractions of full opening
    forces: Pair = _ZERO  # its demanded actuator forces, N
    saturated: tuple[bool, bool] = (False, False)
    accel: Pair = _ZERO  # the commanded joint accelerations, rad/s^2 (the KF's input)
    done: bool = False  # no motion pending (the program finished)
    trajectory_fault: str | None = None  # why the trajectory could not step
    non_finite: str | None = None  # which output was not finite (then all are zero)
    lengths: Pair | None = None  # the law's actuator lengths at q_est (m); None: it did not run


_NO_MOTION = Motion(ref=None)
# building a NamedTuple through tuple.__new__ skips its Python-level __new__ (per cycle)
_new_tuple = tuple.__new__
# an Enum member's lookup on its class costs a Python-level call: the cycle's, once
_ALPHA, _BETA = Axis.ALPHA, Axis.BETA
_NO_ANGLES = (None, None)


def safety_inputs(
    inbox: Inbox,
    errors: tuple[int, int],
    estimator: Estimator,
    valid: bool,
    q_est: Pair,
    qd_est: Pair,
    q_meas: tuple[float | None, float | None],
    motion: Motion,
    d_m: Pair,
    missed_deadlines: int,
    pressure_samples: tuple[bool, bool] | None,
) -> SafetyInputs:
    """The safety layer's view of one cycle, from what each block gave: the read's
    inbox, its (E2E, bus) error counts, the estimate (the estimator's validity,
    position and velocity, as the cycle read them: each is a property call), the
    measurement fused, the move and the actuator lengths at the estimate (m)."""
    hpu = inbox.hpu
    valve = inbox.valve_status
    v1 = valve.get(1)
    v2 = valve.get(2)
    ref = motion.ref
    # by position, in the fields' order (1.3 -> 0.45 us a cycle; a test pins the order),
    # through tuple.__new__ (the NamedTuple's own __new__ is one Python call more)
    return _new_tuple(  # type: ignore[no-any-return]
        SafetyInputs,
        (
            q_meas[0] is not None,  # alpha_sample
            q_meas[1] is not None,  # beta_sample
            v1.state if v1 is not None else None,  # valve_1
            v2.state if v2 is not None else None,  # valve_2
            hpu.state if hpu is not None else None,  # hpu_state
            hpu.supply_pressure_pa if hpu is not None else math.nan,  # supply_pressure_pa
            errors[0],  # e2e_errors
            errors[1],  # bus_errors
            inbox.link_error,  # link_error
            inbox.foreign_frame,  # foreign_frame
            valid,  # estimate_valid
            None if valid else estimator.invalid_reason,  # estimate_reason
            q_est,  # q_est
            qd_est,  # qd_est
            q_est if ref is None else ref.q_ref,  # q_ref
            _ZERO if ref is None else ref.qd_ref,  # qd_ref
            motion.spools,  # spool
            motion.saturated,  # saturated
            d_m,  # d_m
            missed_deadlines,  # missed_deadlines
            motion.trajectory_fault,  # trajectory_fault
            motion.non_finite,  # non_finite
            q_meas,  # q_meas
            pressure_samples,  # pressure_samples
        ),
    )


REFERENCE_MOVED = "the reference moved on since the program was checked"
"""`Controller.start_checked_program`'s answer when the reference is not where the
program was checked from: check it again (not a refusal for the operator)."""


class Controller:
    """The control loop's one block; see the module docstring for the lifecycle."""

    def __init__(
        self, config: RigConfig, bus: can.BusABC, safety: SafetyConfig | None = None
    ) -> None:
        cfg = config.controller
        self.config = config
        self.bus = bus
        self.period_s = 1.0 / cfg.rate_hz
        self.model = RigModel.from_config(config)
        self.hydraulics = hydraulic_params(config)
        self.io = BusIO(bus)
        self.estimator = Estimator(
            cfg.estimator, self.period_s, angle_bound_rad=reachable_angle_bounds(self.model)
        )
        self.trajectory = TrajectoryGenerator(self.model, cfg, self.period_s, self.hydraulics)
        self.law = ControlLawState()
        # the law's call, chosen once (`[controller] law_kernel`): compiled, or the
        # plain-Python reference (configured so, another law, or compiling failed)
        choice = choose_law(self.model, self.hydraulics, cfg, self.law, self.period_s)
        self.law_step = choice.step
        """The law's call each cycle (`LawStep`; `rigctl bench cycle` times it here)."""
        self.law_kernel = choice.kernel
        """What runs the law's arithmetic (`LawKernel`): PYTHON if compiling failed too."""
        self.law_fallback = choice.fallback
        """Why the law runs on the reference though "compiled" was configured ('': it does not)."""
        self.safety = SafetySupervisor(
            safety if safety is not None else SafetyConfig.from_rig(config)
        )
        self.fault_history: list[Fault] = []
        """Every fault latched during the run, in order (reset clears the latch, not this)."""
        self._accel = _ZERO  # the acceleration commanded last cycle, the KF's input
        self._seq = 0
        self._t_s = 0.0
        self._faults_text: tuple[str, ...] = ()
        self._motion_allowed = False  # ARMED/RUNNING and no stop, as last noted
        self._motion_epoch = 0
        self.supply_pa = self.hydraulics.supply_pressure_pa
        # the robust law's chamber pressures: each valve's p_A - p_B as last sampled, and
        # when; older than the safety layer's timeout they are not used (the law runs
        # without them while PRESSURE_TIMEOUT's stop brakes)
        self.uses_pressures = cfg.law is ControlLaw.ROBUST
        self._load_pressure = [math.nan, math.nan]
        self._load_pressure_t = [-math.inf, -math.inf]
        self._pressure_timeout_s = self.safety.config.pressure_timeout_s
        self._law_pressures: tuple[float, float] | None = None  # `load_pressures_pa`
        self._segment_key: tuple[Segment | None, int] = (None, -1)  # the last `_segment_name`'s
        self._segment = ""
        self.last_decision: SafetyDecision = self.safety.decision
        self._was_active = False

    # --- state ----------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        return self.safety.mode

    @property
    def faults(self) -> tuple[str, ...]:
        """The latched faults, 'KIND: cause' each."""
        return self._faults_text

    @property
    def latched_faults(self) -> tuple[Fault, ...]:
        return self.safety.latched_faults

    @property
    def link_error(self) -> str | None:
        """Why the last cycle's read of the bus failed (the link is lost), or None."""
        return self.safety.link_error

    @property
    def motion_epoch(self) -> int:
        """How often motion stopped being allowed (a fault, a stop, a disarm, an
        e-stop: ARMED/RUNNING left): a program checked in another epoch was meant for
        a rig that is gone, and is never started (the node refuses it)."""
        return self._motion_epoch

    def _note_motion(self, decision: SafetyDecision | None = None) -> None:
        """After every change of mode: count each time motion stops being allowed.
        `decision`: the update's just made (its mode and stop are the supervisor's
        now: read from it, the cycle spares two property calls)."""
        if decision is None:
            allowed = self.safety.mode in _MOTION_MODES and not self.safety.stopping
        else:
            allowed = decision.mode in _MOTION_MODES and not decision.stopping
        if self._motion_allowed and not allowed:
            self._motion_epoch += 1
        self._motion_allowed = allowed

    # --- commands (between cycles, on the loop's thread) -----------------------------

    def arm(self) -> str | None:
        """IDLE -> ARMED, holding the measured pose; the refusal's reasons, or None."""
        was = self.safety.mode
        refusal = self.safety.arm(self._t_s)
        if refusal is None and was is not self.safety.mode:
            self._hold_here()
        self._note_motion()
        return refusal

    def disarm(self) -> str | None:
        refusal = self.safety.disarm()
        self._note_motion()
        return refusal

    def estop(self) -> None:
        """ESTOP from any mode: the spools go to null now, not at the next cycle (in
        ESTOP already: nothing more to do, every cycle writes null)."""
        if self.safety.mode is Mode.ESTOP:
            return
        self.safety.estop(self._t_s)
        self._note_motion()
        self._faults_text = tuple(str(f) for f in self.safety.latched_faults)
        self._null_after_active()
        self.io.send_commands(ValveMode.NULL, _ZERO)

    def internal_fault(self, cause: str) -> Fault:
        """The cycle raised (a bug): latch INTERNAL_ERROR; the caller nulls the spools."""
        fault = self.safety.internal_fault(self._t_s, cause)
        self._note_motion()
        self.fault_history.append(fault)
        self._faults_text = tuple(str(f) for f in self.safety.latched_faults)
        self._was_active = False
        self._accel = _ZERO
        return fault

    def reset(self) -> str | None:
        """Clear latched faults once every cause is gone; the refusal, or None."""
        had = bool(self.safety.latched_faults)
        refusal = self.safety.reset(self._t_s)
        if refusal is None and had:
            self._faults_text = ()
            self._hold_here()
        self._note_motion()
        return refusal

    def set_target(self, alpha_rad: float, beta_rad: float) -> str | None:
        """Go to (alpha, beta) and hold there; needs ARMED (or RUNNING: replaces)."""
        return self.run_program([Target(alpha_rad, beta_rad, 0.0)])

    def run_program(self, items: list[Target | ConeSweep | Sine]) -> str | None:
        """Run `items` from the current reference; the refusal, or None when started.

        Checked whole before anything changes (workspace, path, limits); refused
        unless ARMED or RUNNING and no stop is running.
        """
        refusal = self.motion_refusal()
        if refusal is not None:
            return refusal
        rejected = self.trajectory.run_program(items)
        if rejected is not None:
            return str(rejected)
        return self.safety.start_motion()

    def start_checked_program(
        self, items: Sequence[Target | ConeSweep | Sine], checked_from: tuple
    ) -> str | None:
        """Run `items`, already accepted by `TrajectoryGenerator.check_program` from the
        reference state `checked_from` (off the loop); the refusal, or None when started.

        Only from that very state: if the reference is elsewhere now (it moved on, a
        stop ran), nothing changes and REFERENCE_MOVED comes back: the caller checks the
        program again, off the loop, from where the reference will be. The cycle never
        checks a program (a 1000-item check took 116 ms inside one, mid-motion).
        """
        refusal = self.motion_refusal()
        if refusal is not None:
            return refusal
        now = self.trajectory.current_state()
        pairs = zip(now, checked_from, strict=True)
        same = all(
            abs(a - b) <= _SAME_STATE_TOL for p, q in pairs for a, b in zip(p, q, strict=True)
        )
        if not same:
            return REFERENCE_MOVED
        self.trajectory.start_checked(items)
        return self.safety.start_motion()

    def motion_refusal(self) -> str | None:
        """Why a target or program would be refused now by mode (None: it may be checked)."""
        safety = self.safety
        if safety.stopping:
            return "a stop is running; wait until the rig is at rest"
        if safety.mode in (Mode.ARMED, Mode.RUNNING):
            return None
        if safety.mode in (Mode.FAULT, Mode.ESTOP):
            return (
                f"{safety.mode.name}: latched {'; '.join(self._faults_text)}; reset and arm first"
            )
        return f"not armed (mode {safety.mode.name}); arm first"

    def _hold_here(self) -> None:
        q = self.estimator.position
        self.trajectory.reset(*q)
        self.law.reset()

    # --- the cycle ----------------------------------------------------------------

    def cycle(self, t_s: float, missed_deadlines: int = 0) -> CycleRecord:
        """One period at time t_s (s); `missed_deadlines`: periods skipped before it.

        read -> estimate -> move (trajectory and law) -> safety -> write, each block
        owning its state: the bus I/O its counters, the estimator its late samples and
        its settling after a null, the trajectory its program and stops.
        """
        self._t_s = t_s
        io = self.io
        inbox = io.read()
        # the estimate and the reference keep wall time: the platform moved on while
        # the loop was late, by one period plus every deadline skipped since
        periods = 1 + min(missed_deadlines, _MAX_CATCH_UP_PERIODS)
        # SYNC first, so that the samples it triggers have the whole cycle to arrive
        io.send_sync(periods)
        hpu = inbox.hpu
        if hpu is not None:
            self.supply_pa = hpu.supply_pressure_pa
            self.trajectory.set_supply(self.supply_pa)  # force feasibility (trajectory)
        pressure_samples = self._take_pressures(inbox, t_s) if self.uses_pressures else None
        # the samples answer the previous SYNC: fused at that instant, then predicted to
        # this cycle's SYNC with the acceleration commanded over the cycle
        estimator = self.estimator
        # (alpha, beta) of the fresh and of the late samples, rad (None: none of that axis)
        samples = inbox.samples
        alpha = samples.get(_ALPHA)
        beta = samples.get(_BETA)
        fresh = (
            alpha.angle_rad if alpha is not None else None,
            beta.angle_rad if beta is not None else None,
        )
        late = inbox.late
        if late:
            alpha = late.get(_ALPHA)
            beta = late.get(_BETA)
            late_angles = (
                alpha.angle_rad if alpha is not None else None,
                beta.angle_rad if beta is not None else None,
            )
        else:  # the usual cycle: no late sample
            late_angles = _NO_ANGLES
        meas = estimator.cycle(
            fresh, late_angles, inbox.late_age_periods * self.period_s, self._accel, periods
        )
        q_est, qd_est, valid = estimator.estimate()

        safety = self.safety
        motion = _NO_MOTION
        if valid and safety.motion_allowed:
            motion = self._move(q_est, qd_est, periods)
            if motion.done and safety.mode is Mode.RUNNING and not safety.stopping:
                safety.motion_done()
        # the law computed them at the same pose (the same floats); without it, here
        lengths = motion.lengths
        d = lengths if lengths is not None else actuator_lengths(self.model, q_est[0], q_est[1])
        errors = (io.take_e2e_errors(), io.take_bus_errors())
        inputs = safety_inputs(
            inbox, errors, estimator, valid, q_est, qd_est, meas, motion, d, missed_deadlines,
            pressure_samples,
        )  # fmt: skip
        decision = safety.update(t_s, inputs)
        self.last_decision = decision
        if decision.new_faults:
            self.fault_history.extend(decision.new_faults)
            self._faults_text = tuple(str(f) for f in safety.latched_faults)
        if decision.reaction is Reaction.HOLD_STOP:
            # from where the platform is: a following error's reference ran away from it
            self.trajectory.stop(q_est, qd_est)
            if motion.ref is None:
                # the trajectory itself failed, so the law has not run: the stop's first
                # step is this cycle's reference, so that the valves never see a null
                # between motion and braking
                motion = self._move(q_est, qd_est, 1)
        if (
            decision.motion_allowed
            and decision.reaction is not Reaction.NULL_SPOOLS
            and motion.ref is not None
            and motion.non_finite is None
        ):
            self._accel = motion.accel
            io.send_commands(ValveMode.ACTIVE, motion.spools)
            self._was_active = True
        else:
            self._null_after_active()
            io.send_commands(ValveMode.NULL, _ZERO)
            if motion is not _NO_MOTION:  # (it has null spools and no forces already)
                motion = motion._replace(spools=_ZERO, forces=_ZERO)
        self._note_motion(decision)
        self._seq += 1
        ref = motion.ref
        # by position, in the fields' order
        return _new_record(
            self._seq,  # seq
            t_s,  # t_s
            decision.mode,  # mode
            motion.segment,  # segment
            meas,  # q_meas
            q_est,  # q_est
            qd_est,  # qd_est
            q_est if ref is None else ref.q_ref,  # q_ref
            _ZERO if ref is None else ref.qd_ref,  # qd_ref
            motion.forces,  # force_n
            motion.spools,  # spool
            d,  # d_m
            self._faults_text,  # faults
        )

    def _null_after_active(self) -> None:
        """Spools go to null: if they were active, the estimator follows the samples
        until the platform's ringing on its locked oil settled."""
        self._accel = _ZERO
        if self._was_active:
            self._was_active = False
            self.estimator.follow_samples()

    def _take_pressures(self, inbox: Inbox, t_s: float) -> tuple[bool, bool]:
        """Note each valve's chamber pressures (fresh, else one SYNC late), and the load
        pressures the law uses this cycle (`load_pressures_pa`); whether each came
        this cycle (the safety layer's input)."""
        fresh, late = inbox.pressures, inbox.late_pressures
        sample_1 = fresh.get(1) or late.get(1)
        sample_2 = fresh.get(2) or late.get(2)
        pressure, when = self._load_pressure, self._load_pressure_t
        if sample_1 is not None:
            pressure[0] = sample_1.pressure_a_pa - sample_1.pressure_b_pa
            when[0] = t_s
        if sample_2 is not None:
            pressure[1] = sample_2.pressure_a_pa - sample_2.pressure_b_pa
            when[1] = t_s
        # either valve's older than the pressure timeout (or never come): none
        oldest = when[0] if when[0] < when[1] else when[1]
        if t_s - oldest > self._pressure_timeout_s:
            self._law_pressures = None
        elif sample_1 is not None or sample_2 is not None or self._law_pressures is None:
            self._law_pressures = (pressure[0], pressure[1])
        return sample_1 is not None, sample_2 is not None

    @property
    def load_pressures_pa(self) -> tuple[float, float] | None:
        """The load pressures the law uses this cycle (as the last cycle noted them):
        None when the law uses none, or either valve's are older than the pressure
        timeout (or never came)."""
        return self._law_pressures

    @property
    def valve_balance(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The robust law's estimates per valve: (flow-gain factors, nulls as fractions
        of spool travel); (1, 1), (0, 0) until it learnt anything (or another law)."""
        gain = self.law.valve_gain
        return (gain[0], gain[1]), self.law.valve_null

    def _move(self, q_est: Pair, qd_est: Pair, periods: int) -> Motion:
        """The reference `periods` periods on, and the control law on it."""
        trajectory = self.trajectory
        for _ in range(periods - 1):
            trajectory.step()
        ref = trajectory.step()
        if ref.fault is not TrajectoryFault.NONE:
            return _NO_MOTION._replace(
                trajectory_fault=f"{ref.fault.value} ({trajectory.fault_message})"
            )
        out = self.law_step(
            q_est[0], q_est[1], qd_est[0], qd_est[1], ref, self.supply_pa,
            self._law_pressures,
        )  # fmt: skip
        # the segment's name: the last cycle's, most cycles (compared by identity, not
        # hashed: an Enum's hash is a Python call)
        if ref.segment is self._segment_key[0] and ref.program_index == self._segment_key[1]:
            segment = self._segment
        else:
            segment = self._segment = _segment_name(ref)
            self._segment_key = (ref.segment, ref.program_index)
        spool_1, spool_2, force_1, force_2, accel_a, accel_b, sat_1, sat_2, _, d1, d2 = out
        # one sum tells whether every float is finite (NaN and inf propagate; a sum that
        # overflows only takes the check of each)
        if not math.isfinite(
            spool_1 + spool_2 + force_1 + force_2 + accel_a + accel_b + d1 + d2
        ) and not all(math.isfinite(x) for x in out):  # fmt: skip
            return _NO_MOTION._replace(
                ref=ref, segment=segment, done=ref.done, non_finite="control law output"
            )
        # by position, in Motion's fields' order
        return _new_tuple(  # type: ignore[no-any-return]
            Motion,
            (
                ref, segment, (spool_1, spool_2), (force_1, force_2), (sat_1, sat_2),
                (accel_a, accel_b), ref.done, None, None, (d1, d2),
            ),
        )  # fmt: skip

    def deactivate(self) -> None:
        """Spools to null now: the last frames a run sends (shutdown, end of a run)."""
        self._null_after_active()
        self.io.send_commands(ValveMode.NULL, _ZERO)


def _segment_name(step: Reference) -> str:
    """Per program item and phase, e.g. '4 cone_sweep', so summaries read per segment.
    Every cycle: the names are made once per (segment, item) and kept."""
    key = (step.segment, step.program_index)
    name = _SEGMENT_NAMES.get(key)
    if name is None:
        if len(_SEGMENT_NAMES) >= _SEGMENT_NAMES_KEPT:  # a very long program: start afresh
            _SEGMENT_NAMES.clear()
        segment = step.segment
        if segment in (Segment.IDLE, Segment.HOLD, Segment.STOPPED, Segment.STOP):
            name = segment.value
        else:
            name = f"{step.program_index} {segment.phase}"
        _SEGMENT_NAMES[key] = name
    return name


_SEGMENT_NAMES: dict[tuple[Segment, int], str] = {}
_SEGMENT_NAMES_KEPT = 4096
