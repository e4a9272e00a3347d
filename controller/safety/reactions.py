"""The reactions to a latched fault: the policy table (`REACTION`) and the latched
fault itself (`Fault`).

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
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from rig.fault_kinds import FaultKind

__all__ = ["REACTION", "Fault", "Reaction"]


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


@dataclass(frozen=True, slots=True)
class Fault:
    """A latched fault: its kind, the cause, when it latched and what it did."""

    kind: FaultKind
    cause: str
    """A sentence naming the values, e.g. 'TRANSDUCER_BETA: no valid sample for 7.0 ms
    (timeout 5.0 ms)'."""
    t_s: float
    reaction: Reaction
    """The reaction applied when it latched."""

    def __str__(self) -> str:
        return f"{self.kind.name}: {self.cause}"
