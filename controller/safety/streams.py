"""The frame streams the safety layer watches, and the axes its texts name.

Shared by the checks (the watchdogs index their arrays by these) and the fault texts.
"""

from __future__ import annotations

from rig.protocol import ValveState

__all__ = [
    "ALPHA",
    "AXES",
    "BETA",
    "HPU",
    "PRESSURE_1",
    "PRESSURE_2",
    "STREAMS",
    "TIME_EPS_S",
    "VALVE_1",
    "VALVE_2",
    "VALVE_ARMABLE",
    "VALVE_BAD",
]

STREAMS = (
    "TRANSDUCER_ALPHA",
    "TRANSDUCER_BETA",
    "VALVE_STATUS_1",
    "VALVE_STATUS_2",
    "HPU_STATUS",
    "VALVE_PRESSURE_1",
    "VALVE_PRESSURE_2",
)
"""The supervised frame streams, in the order of the checks' watchdogs."""
ALPHA, BETA, VALVE_1, VALVE_2, HPU, PRESSURE_1, PRESSURE_2 = range(len(STREAMS))
AXES = ("alpha", "beta")

VALVE_BAD = (ValveState.FAILSAFE, ValveState.FAULT, ValveState.BOOT)
"""Valve states that fault (VALVE_FAILSAFE): the node has left our control."""
VALVE_ARMABLE = (ValveState.READY, ValveState.ACTIVE)

# A time compared with a timeout may carry rounding from k / rate_hz: a sample exactly
# one timeout old is still fresh.
TIME_EPS_S = 1e-9
