"""Jerk-limited reference trajectories for the two joint angles (alpha, beta), by ruckig.

Sequences are successive state-to-state trajectories; ruckig's intermediate waypoints
are never used (in the free version they are computed by a remote web service,
docs/design.md).

The program items (`rig.program`, re-exported here):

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
- `Sine`: offset + amplitude * sin(2 pi f s + phase) per axis for whole cycles. First
  a state-to-state trajectory to its start that arrives with its velocity and
  acceleration (as the cone's approach); then the formula itself every cycle
  (`Sine.state_at`: ruckig is not asked, and its input is kept at the sine's state, so
  a stop or a new program starts from it); after the last cycle a jerk-limited stop
  to rest at the end point (where it began). The jerk steps where ruckig hands over,
  by at most the limit plus the sine's peak (checked below 98 % of the limit): no more
  than a ruckig profile's own switches from +limit to -limit.
- `SteppedSine`: its `sines()` run as exactly those Sine items in order (the
  snapshot's `part` says which), bit for bit the program of its sines.
- `SweptSine` and `Triangle`: run as the sine is (approach, the formula every cycle,
  stop; segments sweep_* and triangle_*). A triangle's formula is its `TriangleProfile`
  at 98 % of the acceleration and jerk limits of the axis that binds
  (`triangle_profile`: the check and the run take the same one).
- `Hold`: its Target with a dwell (`as_target`), under segments hold_approach and
  hold_item (named "<i> hold").

Force feasibility (with the actuators' `HydraulicParams`): along every item's path the
inverse-dynamics force of each actuator (`rig.dynamics.inverse_dynamics`: inertia,
velocity coupling, gravity and the viscous b_a d_dot the actuator must overcome) stays
within `max_force_share` of what it can make at the supply, A (p_supply - p_tank) less
its Coulomb friction. The path is taken at every reference step the generator will
produce: a move, a cone's or sine's approach and its stop at every period from their
start (the loop's ruckig samples the very trajectory planned here, at k * period), the
sweep over one turn (it repeats) at the azimuth one period advances, a sine over one
cycle at a sample a period; a dwell and the hold
after the program are the last sample (at rest). The supply is the last measured one
(`set_supply`, the HPU's frames; the rated supply until one came). An accepted program
keeps, per item, the lowest supply at which the rest of the program from that item on
stays feasible (`ForceNeed`); `step()` compares the measured supply with it every cycle
(one comparison) and faults, FORCE_INFEASIBLE, naming item, point, actuator and forces,
as soon as the rest of the program would ask more than the share. `check_program` off
the loop hands this table back in its `CheckedProgram`, for `start_checked`.

The parts, each a module of this package:

| module | holds |
|---|---|
| `reference` | what the control law takes each cycle: `Reference`, `Segment`, `TrajectoryFault` |
| `generator` | the cycle: `TrajectoryGenerator` (step, commands, state) |
| `cone` | the cone sweep's per-cycle target: `ConeTrack` (`cone_motion`, its constants once) |
| `snapshot` | the generator's state as a value: `TrajectorySnapshot` |
| `acceptance` | the program's acceptance checks (workspace, paths, limits, forces): `Refusal` |
| `forces` | force feasibility: `ForceCapacity`, `ForceNeed`, `CheckedProgram` |
| `limits` | the per-axis limits and the workspace less its margin |
| `stopping` | the stop's shaping: a braking path kept inside the margin |
"""

from controller.trajectory.acceptance import (
    CONE_CHECK_POINTS,
    CONE_FORCE_MAX_POINTS,
    CONE_LIMIT_FRACTION,
    PATH_CHECK_MAX_POINTS,
    PATH_CHECK_MIN_POINTS,
    PATH_CHECK_SPACING_S,
    ProgramChecks,
    Refusal,
    RefusalKind,
    StrokeLimit,
    triangle_profile,
)
from controller.trajectory.forces import (
    CheckedProgram,
    ForceCapacity,
    ForceNeed,
    actuator_forces,
    cone_states,
    remaining_needs,
)
from controller.trajectory.generator import TrajectoryGenerator
from controller.trajectory.limits import AxisLimits, Envelope, WorkspaceBand
from controller.trajectory.reference import Pair, Reference, Segment, TrajectoryFault
from controller.trajectory.snapshot import TrajectorySnapshot
from controller.trajectory.stopping import STOP_CHECK_POINTS, STOP_SCALES, StopShaper
from rig.program import (
    ConeSweep,
    Hold,
    ProgramItem,
    Sine,
    SteppedSine,
    SweepSpacing,
    SweptSine,
    Target,
    Triangle,
    TriangleProfile,
    item_from_row,
    item_kind,
    item_row,
)

__all__ = [
    "CONE_CHECK_POINTS",
    "CONE_FORCE_MAX_POINTS",
    "CONE_LIMIT_FRACTION",
    "PATH_CHECK_MAX_POINTS",
    "PATH_CHECK_MIN_POINTS",
    "PATH_CHECK_SPACING_S",
    "STOP_CHECK_POINTS",
    "STOP_SCALES",
    "AxisLimits",
    "CheckedProgram",
    "ConeSweep",
    "Envelope",
    "ForceCapacity",
    "ForceNeed",
    "Hold",
    "Pair",
    "ProgramChecks",
    "ProgramItem",
    "Reference",
    "Refusal",
    "RefusalKind",
    "Segment",
    "Sine",
    "SteppedSine",
    "StopShaper",
    "StrokeLimit",
    "SweepSpacing",
    "SweptSine",
    "Target",
    "TrajectoryFault",
    "TrajectoryGenerator",
    "TrajectorySnapshot",
    "Triangle",
    "TriangleProfile",
    "WorkspaceBand",
    "actuator_forces",
    "cone_states",
    "item_from_row",
    "item_kind",
    "item_row",
    "remaining_needs",
    "triangle_profile",
]
