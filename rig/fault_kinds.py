"""The kinds a latched fault is named by: the one definition the controller, its
samples and the clients that read them share.

A latched fault reads ``KIND: cause`` in the state and status samples (the member's
name, then a sentence naming the values). What each kind checks is in
`controller.safety.checks`' docstring; the reaction each calls for, and why, in
`controller.safety.reactions`'.
"""

from __future__ import annotations

import enum

__all__ = ["FaultKind", "kind_named"]


class FaultKind(enum.Enum):
    SENSOR_TIMEOUT = "sensor_timeout"
    VALVE_HEARTBEAT_LOST = "valve_heartbeat_lost"
    PRESSURE_TIMEOUT = "pressure_timeout"  # a valve's chamber pressures stopped coming
    VALVE_FAILSAFE = "valve_failsafe"
    HPU_HEARTBEAT_LOST = "hpu_heartbeat_lost"
    SUPPLY_LOST = "supply_lost"
    BUS_LINK_LOST = "bus_link_lost"  # a read of the bus failed: the connection is gone
    BUS_ERRORS = "bus_errors"  # too many error frames, malformed frames, failed sends
    FOREIGN_COMMANDER = "foreign_commander"  # a SYNC or valve command we did not send
    E2E_ERRORS = "e2e_errors"
    FOLLOWING_ERROR = "following_error"
    OSCILLATION = "oscillation"  # the tracking error oscillates in the band (a limit cycle)
    STROKE_LIMIT = "stroke_limit"
    ANGLE_LIMIT = "angle_limit"
    SATURATION = "saturation"
    NON_FINITE = "non_finite"
    DEADLINE_MISSES = "deadline_misses"
    ESTIMATE_INVALID = "estimate_invalid"
    TRAJECTORY_FAULT = "trajectory_fault"
    STOP_FAILED = "stop_failed"  # a HOLD_STOP that did not converge: escalation
    ESTOP = "estop"
    INTERNAL_ERROR = "internal_error"  # the cycle raised (a bug): nothing it computed holds


def kind_named(fault_text: str) -> str:
    """The kind's name a latched fault's text starts with ("SENSOR_TIMEOUT: no valid
    frame ..." -> "SENSOR_TIMEOUT"); the whole text if it has no cause."""
    return fault_text.split(":", 1)[0].strip()
