"""The controller's modes: the one definition the controller, its samples and the
clients that read them share.

The controller's safety layer (`controller.safety`) runs the mode machine; its
docstring has the table of transitions. The values are the strings the state and
status samples carry (`"mode": "running"`).
"""

from __future__ import annotations

import enum

__all__ = ["Mode"]


class Mode(enum.Enum):
    INIT = "init"  # waiting for valid sensors; spools at null
    IDLE = "idle"  # sensors valid, not armed; spools at null
    ARMED = "armed"  # holding the pose, ready to move
    RUNNING = "running"  # following a target or program
    FAULT = "fault"  # latched; a HOLD_STOP may still run, then spools at null
    ESTOP = "estop"  # latched by estop(); spools at null
