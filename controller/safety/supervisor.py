"""The safety layer's mode machine (`SafetySupervisor`): the modes, the latched faults,
the reaction each cycle starts, and the operator's commands.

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
ARMED,   a check fails                               FAULT      per reaction
RUNNING
FAULT    ``reset()`` accepted (every cause gone)     IDLE/INIT  null
any      ``estop()``                                 ESTOP      null in the same cycle
ESTOP    ``reset()`` accepted                        IDLE/INIT  null
======== =========================================== ========== ======================

ESTOP is its own latched mode rather than a FAULT with kind ESTOP, so that status and
telemetry show at a glance that an operator stopped the rig. It is latched like a
fault (a `Fault` of kind ESTOP is recorded) and released only by `reset()`; the
software e-stop has no condition that could persist, so reset releases it as soon as
every other latched fault's cause is gone (a hardware e-stop circuit, when the rig
gets one, becomes a check of its own here). INIT and IDLE never latch faults: nothing
is commanded there, and what would stop an arming is said by `arm()`'s refusal.

The checks it runs each cycle are `controller.safety.checks`' (its docstring has their
table), the reactions `controller.safety.reactions`' (with the reasons for each), the
words of every fault `controller.safety.texts`'.

Per cycle cost: in the steady state (ARMED or RUNNING, nothing latched, pending or
stopping, and the last decision said so) an update is the checks' `observe` (which
checks the cycle too when given a list for what it finds) and, when nothing fails, the
last decision again: no mode is looked up and nothing is built. Any command ends the
steady state; the next update then decides afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.safety import texts
from controller.safety.checks import Checks, at_rest, reference_at_rest
from controller.safety.config import SafetyConfig
from controller.safety.inputs import SafetyInputs
from controller.safety.reactions import REACTION, Fault, Reaction
from controller.safety.streams import TIME_EPS_S
from rig.fault_kinds import FaultKind
from rig.modes import Mode

__all__ = ["SafetyDecision", "SafetySupervisor"]

# the members, looked up once: a member's lookup on its Enum is a descriptor call
_INIT, _IDLE, _ARMED, _RUNNING = Mode.INIT, Mode.IDLE, Mode.ARMED, Mode.RUNNING
_NULL_SPOOLS = Reaction.NULL_SPOOLS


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


class SafetySupervisor:
    """The safety state machine. Holds the mode, the latched faults and the running
    stop; what the checks need between cycles is the `Checks`' own."""

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self._checks = Checks(config)
        self._mode = Mode.INIT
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
        # the last decision was a quiet one of ARMED or RUNNING (see update)
        self._steady = False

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
        return self._checks.link_error

    @property
    def motion_allowed(self) -> bool:
        """Whether this cycle's control law should run (ARMED, RUNNING, a HOLD_STOP)."""
        mode = self._mode
        return mode is _ARMED or mode is _RUNNING or self._stopping

    @property
    def decision(self) -> SafetyDecision:
        """The last update's decision."""
        return self._decision

    @property
    def recovering(self) -> bool:
        """Armed outside a limit after a limit fault: only the way back in is allowed."""
        return self._checks.recovering

    # --- the cycle --------------------------------------------------------------

    def update(self, t_s: float, x: SafetyInputs) -> SafetyDecision:
        checks = self._checks
        self._last = x
        self._last_t = t_s
        if self._steady:
            # ARMED or RUNNING with nothing latched, pending or stopping, and the last
            # decision said so: unless a check fails this decision is that one again
            found = self._found
            found.clear()
            checks.observe(t_s, x, self._latched, found)
            if not found:
                return self._decision
            new, reaction = self._latch(t_s, x, found)
            return self._decide(new, reaction)

        reaction = self._pending_reaction
        self._pending_reaction = None
        new: tuple[Fault, ...] = ()
        if self._pending_faults:
            new = tuple(self._pending_faults)
            self._pending_faults.clear()

        mode = self._mode
        if mode is _INIT:
            checks.observe(t_s, x)
            checks.unchecked()
            if checks.sensors_ok(t_s, x):
                self._mode = _IDLE
        elif mode is _IDLE:
            checks.observe(t_s, x)
            checks.unchecked()
            if not checks.sensors_ok(t_s, x):
                self._mode = _INIT
        elif mode is _ARMED or mode is _RUNNING or self._stopping:
            found = self._found
            found.clear()
            checks.observe(t_s, x, self._latched, found)
            if self._stopping and not found:
                self._check_stop(t_s, x, found)
            if found:
                latched, r = self._latch(t_s, x, found)
                new = new + latched
                reaction = r
            elif self._stopping and self._stop_done(x):
                self._stopping = False
                self._stop_on_reference = False
                reaction = _NULL_SPOOLS
                if self._stop_to_idle:
                    self._stop_to_idle = False
                    self._mode = _IDLE if checks.sensors_ok(t_s, x) else _INIT
        else:  # FAULT with the spools at null, ESTOP: nothing is checked
            checks.observe(t_s, x)
            checks.unchecked()
        return self._decide(new, reaction)

    def _decide(self, new: tuple[Fault, ...], reaction: Reaction | None) -> SafetyDecision:
        """This update's decision: the last one again when nothing in it changed."""
        mode = self._mode
        stopping = self._stopping
        allowed = mode is _ARMED or mode is _RUNNING or stopping
        d = self._decision
        if (
            new
            or reaction is not None
            or d.mode is not mode
            or d.motion_allowed is not allowed
            or d.stopping is not stopping
            or d.new_faults
            or d.reaction is not None
        ):
            d = self._decision = SafetyDecision(mode, new, reaction, allowed, stopping)
        # the next update may take the steady path (see update) when this decision is
        # a quiet one of ARMED or RUNNING; every command that changes a mode, a latch,
        # a stop or what is pending ends it
        self._steady = (
            allowed
            and not stopping
            and not new
            and reaction is None
            and not self._latched
            and self._pending_reaction is None
            and not self._pending_faults
        )
        return d

    def _latch(
        self, t_s: float, x: SafetyInputs, found: list[tuple[FaultKind, str]]
    ) -> tuple[tuple[Fault, ...], Reaction]:
        """Latch the faults found this cycle and start their common reaction."""
        hold = (
            not self._stopping
            and self._checks.sensors_ok(t_s, x)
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

    def _check_stop(self, t_s: float, x: SafetyInputs, found: list[tuple[FaultKind, str]]) -> None:
        """Escalation of a running HOLD_STOP (only when no other fault was found)."""
        if FaultKind.STOP_FAILED in self._latched:
            return
        cfg = self.config
        if FaultKind.FOLLOWING_ERROR in self._latched:
            factor = cfg.following_error_escalation_factor
            text = texts.following_text(cfg, x, factor)
            if text is not None:
                found.append((FaultKind.STOP_FAILED, f"during the HOLD_STOP, {text}"))
                return
        elapsed = t_s - self._stop_t0
        if elapsed > cfg.hold_stop_timeout_s + TIME_EPS_S and not self._stop_done(x):
            found.append(
                (
                    FaultKind.STOP_FAILED,
                    f"HOLD_STOP not at rest after {elapsed * 1e3:.1f} ms"
                    f" (timeout {cfg.hold_stop_timeout_s * 1e3:.1f} ms): "
                    + texts.motion_text(cfg, x),
                )
            )

    def _stop_done(self, x: SafetyInputs) -> bool:
        """The running stop has reached its end: rest (its reference's alone for an
        OSCILLATION's stop)."""
        if self._stop_on_reference:
            return reference_at_rest(self.config, x)
        return at_rest(self.config, x)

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
        self._steady = False  # the next update decides afresh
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
        reasons = self._checks.interlocks(t_s, x)
        if mode is Mode.INIT and not reasons:
            reasons.append("still in INIT (sensors not yet valid)")
        if reasons:
            return "; ".join(reasons)
        self._mode = Mode.ARMED
        self._checks.armed(x)
        return None

    def disarm(self) -> str | None:
        """ARMED/RUNNING -> IDLE: at rest at once (spools null in the next update);
        moving: a HOLD_STOP first, IDLE and null at rest. Elsewhere a no-op."""
        self._steady = False  # the next update decides afresh
        if self._mode not in (Mode.ARMED, Mode.RUNNING) or self._stopping:
            return None
        x = self._last
        if x is None or at_rest(self.config, x):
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
        self._steady = False  # the next update decides afresh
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
        self._steady = False  # the next update decides afresh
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
        self._steady = False  # the next update decides afresh
        if not self._latched and self._mode not in (Mode.FAULT, Mode.ESTOP):
            return None
        if self._stopping:
            return "a HOLD_STOP is still running; reset once the rig is at rest"
        x = self._last
        if x is None:
            return "no cycle has run yet"
        persisting = []
        for kind in self._latched:
            cause = self._checks.persists(kind, t_s, x)
            if cause is not None:
                persisting.append(f"{kind.name}: {cause}")
        if persisting:
            return "cause persists: " + "; ".join(persisting)
        self._latched.clear()
        self._checks.reset()
        self._mode = Mode.IDLE if self._checks.sensors_ok(t_s, x) else Mode.INIT
        return None

    def start_motion(self) -> str | None:
        """ARMED -> RUNNING when a target or program is accepted; None, or why not."""
        self._steady = False  # the next update decides afresh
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
        self._steady = False  # the next update decides afresh
        if self._mode is Mode.RUNNING and not self._stopping:
            self._mode = Mode.ARMED
