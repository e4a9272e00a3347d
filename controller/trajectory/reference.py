"""What the trajectory hands the control law every cycle: `Reference` (one cycle's
reference per axis), `Segment` (what the reference is doing) and `TrajectoryFault` (why
a sample repeats the last good one)."""

from __future__ import annotations

import enum
from typing import NamedTuple

Pair = tuple[float, float]


class Segment(enum.Enum):
    """What the reference is doing in a cycle."""

    IDLE = "idle"  # at rest where reset() put it, no program
    MOVE = "move"  # a Target's state-to-state trajectory
    DWELL = "dwell"  # at rest at a Target, for its dwell time
    CONE_APPROACH = "cone_approach"  # to the cone's start point, arriving at the cone's rate
    CONE_SWEEP = "cone_sweep"  # on the cone (moving target)
    CONE_STOP = "cone_stop"  # after the last turn, to rest at the last point
    SINE_APPROACH = "sine_approach"  # to the sine's start, arriving with its velocity, acc.
    SINE = "sine"  # on the sine: the formula, every cycle (ruckig not asked)
    SINE_STOP = "sine_stop"  # after the last cycle, to rest at the sine's end point
    SWEEP_APPROACH = "sweep_approach"  # to a swept sine's start, arriving with its state
    SWEEP = "sweep"  # on the swept sine: its formula, every cycle (ruckig not asked)
    SWEEP_STOP = "sweep_stop"  # after the sweep, to rest at its end point
    TRIANGLE_APPROACH = "triangle_approach"  # to a triangle's start (mid up-stroke, moving)
    TRIANGLE = "triangle"  # on the triangle: its formula, every cycle (ruckig not asked)
    TRIANGLE_STOP = "triangle_stop"  # after its last period, to rest at its offset
    HOLD_APPROACH = "hold_approach"  # a Hold item's move to its point (a Target's MOVE)
    # a Hold item at rest at its point for its duration (a Target's DWELL); telemetry
    # and summaries name it "<item> hold" (`phase`): HOLD's value is taken
    HOLD_ITEM = "hold_item"
    HOLD = "hold"  # the program is done: at rest at its last point
    STOP = "stop"  # stop(): jerk-limited braking to rest
    STOPPED = "stopped"  # at rest where stop() ended

    @property
    def phase(self) -> str:
        """The segment's name in telemetry and summaries after the item's index: its
        value, but "hold" for a Hold item's hold (the program's end, HOLD, has no index)."""
        return "hold" if self is Segment.HOLD_ITEM else self.value


def is_done(segment: Segment) -> bool:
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


class Reference(NamedTuple):
    """One cycle's reference, per axis (alpha, beta).

    t_s: time of this sample since reset(), s. q_ref rad, qd_ref rad/s, qdd_ref rad/s^2,
    jerk_ref rad/s^3 (finite difference of qdd_ref over the period). program_index: the
    program item being run, -1 outside a program. done: no motion pending (idle, program
    finished, or stopped). fault: TrajectoryFault.NONE, or why this sample repeats the last
    good one.

    A NamedTuple, not a frozen dataclass: one is made every control cycle, and a frozen
    dataclass's __init__ (object.__setattr__ per field) costs ~1.5 us against ~0.4 us
    for a tuple (`TrajectoryGenerator.step` builds it with tuple.__new__). Immutable
    all the same; read it by field name (its order is no contract).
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
