"""The trajectory generator's cycle: `TrajectoryGenerator`, one ruckig update a control
cycle (one `ruckig.Ruckig(2, period_s)`, one `InputParameter` and one
`OutputParameter`, made once and reused), running the program items
(`rig.program`) and stopping; the acceptance checks (`controller.trajectory.acceptance`)
and the stop's shaping (`controller.trajectory.stopping`) are its parts.

One thing at this size: the generator's commands and its cycle read and write the one
ruckig input they share (a command sets what the next `step()` continues from).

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

The cycle's cost (issue 15): at rest (a dwell, the hold, stopped, idle) step() asks
ruckig nothing, its sample being the rest state bit for bit (`_settle`); a move samples
ruckig's trajectory (one update); a cone sweep re-plans every cycle (one update that
calculates, most of the sweep's step); on a sine step() evaluates its formula and
asks ruckig nothing. What is Python around them is kept to globals,
bound methods and one tuple per field (`Reference` is a NamedTuple for this).

All methods are for the control loop's thread.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import ruckig

from controller.trajectory.acceptance import (
    ProgramChecks,
    Refusal,
    RefusalKind,
    triangle_profile,
)
from controller.trajectory.cone import ConeTrack
from controller.trajectory.forces import CheckedProgram, ForceCapacity, ForceNeed
from controller.trajectory.limits import AxisLimits, Envelope, WorkspaceBand
from controller.trajectory.reference import Pair, Reference, Segment, TrajectoryFault, is_done
from controller.trajectory.snapshot import TrajectorySnapshot
from controller.trajectory.stopping import StopShaper
from rig.config import ControllerConfig
from rig.hydraulics import HydraulicParams
from rig.kinematics import alpha_beta_from_theta_phi, cone_motion
from rig.model import RigModel
from rig.program import (
    ConeSweep,
    Hold,
    ProgramItem,
    Sine,
    SteppedSine,
    SweptSine,
    Target,
    Triangle,
    TriangleProfile,
)

_FAULT_OF_RESULT = {
    ruckig.Result.ErrorInvalidInput: TrajectoryFault.INVALID_INPUT,
    ruckig.Result.ErrorPositionalLimits: TrajectoryFault.POSITIONAL_LIMITS,
    ruckig.Result.ErrorExecutionTimeCalculation: TrajectoryFault.EXECUTION_TIME,
    ruckig.Result.ErrorSynchronizationCalculation: TrajectoryFault.SYNCHRONIZATION,
    ruckig.Result.Error: TrajectoryFault.ERROR,
}

# the members step() tests every cycle, as module globals: an Enum member read through
# its class costs ~0.1 us in Python 3.11, a global ~0.02 us
_WORKING = ruckig.Result.Working
_FINISHED = ruckig.Result.Finished
_NO_FAULT = TrajectoryFault.NONE
_MOVE = Segment.MOVE
_DWELL = Segment.DWELL
_CONE_APPROACH = Segment.CONE_APPROACH
_CONE_SWEEP = Segment.CONE_SWEEP
_CONE_STOP = Segment.CONE_STOP
_SINE_APPROACH = Segment.SINE_APPROACH
_SINE = Segment.SINE
_SINE_STOP = Segment.SINE_STOP
_SWEEP_APPROACH = Segment.SWEEP_APPROACH
_SWEEP = Segment.SWEEP
_SWEEP_STOP = Segment.SWEEP_STOP
_TRIANGLE_APPROACH = Segment.TRIANGLE_APPROACH
_TRIANGLE = Segment.TRIANGLE
_TRIANGLE_STOP = Segment.TRIANGLE_STOP
_HOLD = Segment.HOLD
_HOLD_APPROACH = Segment.HOLD_APPROACH
_HOLD_ITEM = Segment.HOLD_ITEM
_IDLE = Segment.IDLE
_STOP = Segment.STOP
_STOPPED = Segment.STOPPED
# Reference(*fields) through its NamedTuple __new__ (a Python function) costs ~0.3 us
# more than the tuple's own constructor, which takes all the fields, in their order
_new_tuple = tuple.__new__
_ZERO = (0.0, 0.0)
# the items run by their formula (`state_at`): their segments, approach, run, stop
_FORMULA_SEGMENTS = {
    Sine: (_SINE_APPROACH, _SINE, _SINE_STOP),
    SweptSine: (_SWEEP_APPROACH, _SWEEP, _SWEEP_STOP),
    Triangle: (_TRIANGLE_APPROACH, _TRIANGLE, _TRIANGLE_STOP),
}
_RUN_OF = {approach: run for approach, run, _ in _FORMULA_SEGMENTS.values()}
_STOP_OF = {run: stop for _, run, stop in _FORMULA_SEGMENTS.values()}
_ON_FORMULA = frozenset(x for segments in _FORMULA_SEGMENTS.values() for x in segments)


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
        self._limits = AxisLimits.of(controller_config.limits)
        self._dt = float(period_s)
        self._inv_dt = 1.0 / self._dt

        self._capacity = (
            None
            if hydraulics is None
            else ForceCapacity.of(hydraulics, controller_config.max_force_share)
        )
        self._supply_pa = hydraulics.supply_pressure_pa if hydraulics is not None else math.nan
        self._supply_measured = False
        self._needs: tuple[ForceNeed, ...] = ()  # the running program's (CheckedProgram)
        self._limits_scale = 1.0  # a shaped stop's (the live input's limits x s, x s^2)

        envelope = Envelope(
            WorkspaceBand(model, controller_config.workspace_margin_m),
            self._limits,
            self._capacity,
        )
        self._checks = ProgramChecks(envelope, self._dt)
        self._stopper = StopShaper(envelope, self._dt)
        self._ruckig = ruckig.Ruckig(2, self._dt)
        self._input = self._limits.new_input()
        self._output = ruckig.OutputParameter(2)
        # bound once: step() calls them every cycle (the objects live as long as this)
        self._update = self._ruckig.update
        self._pass_to_input = self._output.pass_to_input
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
        self._track: ConeTrack | None = None  # the running cone's (its constants)
        # the running item of a formula (a sine, a sweep; its end point: _cone_end) and
        # what gives its state (the item; a triangle's profile at this one's limits)
        self._formula_item: Sine | SweptSine | Triangle | None = None
        self._sine: Sine | SweptSine | TriangleProfile | None = None
        # a stepped sine's sines and the one running (SteppedSine.sines: run in turn)
        self._parts: tuple[Sine, ...] = ()
        self._part = 0
        # where ruckig's input rests at its target, or None (step() then asks ruckig)
        self._rest: Pair | None = None
        self._cone_end: Pair = (0.0, 0.0)
        self._sweep_time = 0.0
        self._cycle = 0
        self._prev_acc: list[float] = [0.0, 0.0]
        self._last = Reference(
            0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), Segment.IDLE, -1, True
        )
        self._course = 0
        self.reset(0.0, 0.0)

    def _set_live_limits(self, scale: float) -> None:
        self._limits.apply(self._input, scale)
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
        return is_done(self._segment)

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
            cone=self._formula_item if self._segment in _ON_FORMULA else self._cone,
            cone_end=self._cone_end,
            sweep_time=self._sweep_time,
            prev_acc=(self._prev_acc[0], self._prev_acc[1]),
            last=self._last,
            needs=self._needs,
            supply_pa=self._supply_pa,
            supply_measured=self._supply_measured,
            limits_scale=self._limits_scale,
            part=self._part,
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
        self._rest = None  # ruckig samples until the next arrival at rest
        self._cycle = snap.steps
        self._course = snap.course
        self._program = snap.program
        self._index = snap.index
        self._segment = snap.segment
        self._fault = snap.fault
        self._fault_message = snap.fault_message
        self._dwell_left = snap.dwell_left
        moving = snap.cone
        if isinstance(moving, Sine | SweptSine | Triangle):
            self._formula_item, self._sine = moving, self._formula_of(moving)
            self._cone, self._track = None, None
        else:
            self._formula_item, self._sine, self._cone = None, None, moving
            self._track = None if moving is None else ConeTrack.of(moving)
        self._part = snap.part
        running = self.active_item
        self._parts = running.sines() if isinstance(running, SteppedSine) else ()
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
        self._rest = (float(alpha), float(beta))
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
                a_max = self._limits.acceleration
                acc = [max(-a_max[i], min(a_max[i], inp.current_acceleration[i])) for i in (0, 1)]
                inp.current_position = list(from_position)
                inp.current_velocity = list(from_velocity)
                inp.current_acceleration = acc
                self._ruckig.reset()
        scale = self._stopper.scale_for(
            (inp.current_position, inp.current_velocity, inp.current_acceleration),
            self._supply_pa,
        )
        if scale != self._limits_scale:
            self._set_live_limits(scale)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.target_velocity = [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        self._rest = None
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
        cycle = self._cycle + 1
        self._cycle = cycle
        if self._fault is not _NO_FAULT:
            return self._held()
        needs = self._needs
        if needs and self._index >= 0 and not self._supply_pa >= needs[self._index].supply_pa:
            return self._supply_fault(needs[self._index])
        try:
            segment = self._segment
            if segment is _CONE_SWEEP:
                self._advance_sweep()
                segment = self._segment
            elif segment is _SINE or segment is _SWEEP or segment is _TRIANGLE:
                segment = self._advance_sine(segment)
            rest = self._rest
            if segment is _SINE or segment is _SWEEP or segment is _TRIANGLE:
                # on the sine: the formula at this cycle's time, ruckig's input kept at
                # it (a stop, a new program or the sine's own stop start from here)
                result = _WORKING
                sine = self._sine
                assert sine is not None
                pa, pb, va, vb, a_a, a_b = sine.state_at(self._sweep_time)
                q, qd, qdd = (pa, pb), (va, vb), (a_a, a_b)
                a = qdd
                inp = self._input
                inp.current_position = q
                inp.current_velocity = qd
                inp.current_acceleration = qdd
            elif rest is None:
                inp = self._input
                out = self._output
                result = self._update(inp, out)
                if result != _WORKING and result != _FINISHED:
                    return self._set_fault(
                        _FAULT_OF_RESULT.get(result, TrajectoryFault.ERROR),
                        f"ruckig returned {result}",
                    )
                self._pass_to_input(inp)
                p = out.new_position
                v = out.new_velocity
                a = out.new_acceleration
                q = (p[0], p[1])
                qd = (v[0], v[1])
                qdd = (a[0], a[1])
            else:
                # at rest at the target (a dwell, the hold, stopped, idle): ruckig's
                # sample would be this state, bit for bit (a trajectory of no length,
                # extrapolated at zero velocity and acceleration), ~1 us in C++ saved
                result = _FINISHED
                q = rest
                qd = qdd = a = _ZERO
            prev = self._prev_acc
            inv_dt = self._inv_dt
            jerk = ((a[0] - prev[0]) * inv_dt, (a[1] - prev[1]) * inv_dt)
            self._prev_acc = a
            index = self._index
            # a trajectory ended within this cycle: only these segments move on then (a
            # dwell, the sweep and the resting ones see Finished every cycle)
            if result == _FINISHED and (
                segment is _MOVE
                or segment is _HOLD_APPROACH
                or segment is _CONE_APPROACH
                or segment is _CONE_STOP
                or segment is _STOP
                or segment is _SINE_APPROACH
                or segment is _SINE_STOP
                or segment is _SWEEP_APPROACH
                or segment is _SWEEP_STOP
                or segment is _TRIANGLE_APPROACH
                or segment is _TRIANGLE_STOP
            ):
                self._finished(segment, out)
            elif segment is _DWELL or segment is _HOLD_ITEM:
                self._dwell_left -= 1
                if self._dwell_left <= 0:
                    self._enter(index + 1)
            now = self._segment
            ref = _new_tuple(
                Reference,
                (
                    cycle * self._dt,
                    q,
                    qd,
                    qdd,
                    jerk,
                    segment,
                    index,
                    now is _HOLD or now is _IDLE or now is _STOPPED,  # is_done(now)
                    _NO_FAULT,
                ),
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
        """The current state-to-state trajectory of a move, a cone's approach or stop,
        or a stop ended within this cycle."""
        if segment is _MOVE or segment is _HOLD_APPROACH:
            self._settle(True)
            if self._dwell_left > 0:
                self._segment = _DWELL if segment is _MOVE else _HOLD_ITEM
            else:
                self._enter(self._index + 1)
        elif segment is _CONE_APPROACH:
            # the sample lies (time - duration) past the arrival on the cone: the sweep
            # started that long ago
            self._segment = _CONE_SWEEP
            self._sweep_time = out.time - out.trajectory.duration
        elif segment is _CONE_STOP or segment is _SWEEP_STOP or segment is _TRIANGLE_STOP:
            self._settle(True)
            self._enter(self._index + 1)
        elif segment is _SINE_STOP:
            self._settle(True)
            part = self._part + 1
            if part < len(self._parts):  # a stepped sine's next: as the next item would
                self._part = part
                self._enter_sine(self._parts[part])
            else:
                self._enter(self._index + 1)
        elif (
            segment is _SINE_APPROACH or segment is _SWEEP_APPROACH or segment is _TRIANGLE_APPROACH
        ):
            # as the cone's: the sine started (time - duration) before this sample
            self._segment = _RUN_OF[segment]
            self._sweep_time = out.time - out.trajectory.duration
        elif segment is _STOP:
            self._settle(False)
            self._segment = _STOPPED

    def _settle(self, at_target: bool) -> None:
        """Arrived at rest: drop ruckig's round-off (~1e-16 rad/s), so holds do not drift.

        The next sample is then exactly the target (or where braking ended), at rest;
        so is every one after it until the input changes, and step() gives it without
        asking ruckig (`_rest`).
        """
        inp = self._input
        if at_target:
            inp.current_position = self._tp
        inp.current_velocity = [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]
        p = inp.current_position
        self._rest = (p[0], p[1])

    def _advance_sweep(self) -> None:
        """Set the cone's state at this cycle's sample time as ruckig's target."""
        track = self._track
        assert track is not None
        s = self._sweep_time + self._dt
        self._sweep_time = s
        if s >= track.sweep_duration_s:
            self._set_target(self._cone_end[0], self._cone_end[1], 0.0, 0.0, 0.0, 0.0)
            self._segment = _CONE_STOP
            return
        tp, tv, ta = self._tp, self._tv, self._ta
        tp[0], tp[1], tv[0], tv[1], ta[0], ta[1] = track.state_at(s)
        inp = self._input
        inp.target_position = tp
        inp.target_velocity = tv
        inp.target_acceleration = ta

    def _advance_sine(self, running: Segment) -> Segment:
        """The sine's (or sweep's) time at this cycle's sample; past its end, its stop:
        ruckig from the last sample (its input holds it) to rest at the end point."""
        sine = self._sine
        assert sine is not None
        s = self._sweep_time + self._dt
        if s >= sine.duration_s:
            self._set_target(self._cone_end[0], self._cone_end[1], 0.0, 0.0, 0.0, 0.0)
            self._ruckig.reset()  # the input's current state is the sine's, not ruckig's
            stop = _STOP_OF[running]
            self._segment = stop
            return stop
        self._sweep_time = s
        return running

    def _set_target(self, pa: float, pb: float, va: float, vb: float, aa: float, ab: float):
        tp, tv, ta = self._tp, self._tv, self._ta
        tp[0], tp[1], tv[0], tv[1], ta[0], ta[1] = pa, pb, va, vb, aa, ab
        self._rest = None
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
        self._parts, self._part = (), 0
        if self._limits_scale != 1.0:  # from a shaped stop's rest: the configured limits
            self._set_live_limits(1.0)
        self._input.control_interface = ruckig.ControlInterface.Position
        if isinstance(item, Target):
            self._set_target(item.alpha_rad, item.beta_rad, 0.0, 0.0, 0.0, 0.0)
            self._dwell_left = round(item.dwell_s * self._inv_dt)
            self._segment = Segment.MOVE
        elif isinstance(item, Hold):  # a Target with a dwell, under its own names
            self._set_target(item.alpha_rad, item.beta_rad, 0.0, 0.0, 0.0, 0.0)
            self._dwell_left = round(item.duration_s * self._inv_dt)
            self._segment = Segment.HOLD_APPROACH
        elif isinstance(item, Sine | SweptSine | Triangle):
            self._enter_sine(item)
        elif isinstance(item, SteppedSine):  # its sines in turn (_finished)
            self._parts = item.sines()
            self._part = 0
            self._enter_sine(self._parts[0])
        else:
            m = cone_motion(item.theta_rad, item.phi_start_rad, item.phi_rate_rad_s)
            self._set_target(m.alpha, m.beta, m.alpha_dot, m.beta_dot, m.alpha_ddot, m.beta_ddot)
            self._cone = item
            self._track = ConeTrack.of(item)
            self._cone_end = alpha_beta_from_theta_phi(item.theta_rad, item.phi_end_rad)
            self._sweep_time = 0.0
            self._segment = Segment.CONE_APPROACH

    def _formula_of(self, item: Sine | SweptSine | Triangle) -> Sine | SweptSine | TriangleProfile:
        """What gives the item's state: itself, or a triangle's profile at the limits."""
        return triangle_profile(item, self._limits) if isinstance(item, Triangle) else item

    def _enter_sine(self, item: Sine | SweptSine | Triangle) -> None:
        """Start an item run by its formula: ruckig to its start state, then the formula."""
        formula = self._formula_of(item)
        pa, pb, va, vb, a_a, a_b = formula.state_at(0.0)
        self._set_target(pa, pb, va, vb, a_a, a_b)
        self._formula_item = item
        self._sine = formula
        self._cone_end = item.end_point
        self._sweep_time = 0.0
        self._segment = _FORMULA_SEGMENTS[type(item)][0]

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
        """`ProgramChecks.check_all`: the one place every acceptance goes through."""
        return self._checks.check_all(program, label_single, start, supply)

    def _accept(self, program: tuple, label_single: str | None) -> Refusal | None:
        supply = (self._supply_pa, self._supply_measured)
        planned = self._check_all(program, label_single, self.current_state(), supply)
        if isinstance(planned, Refusal):
            return planned
        self.start_checked(planned)
        return None
