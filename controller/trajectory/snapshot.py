"""The generator's state as a value: `TrajectorySnapshot`, what a copy off the loop
restores to step ahead to where the loop's generator will be."""

from __future__ import annotations

import math
from dataclasses import dataclass

import ruckig

from controller.trajectory.forces import ForceNeed
from controller.trajectory.reference import Pair, Reference, Segment, TrajectoryFault, is_done
from rig.program import ConeSweep, ProgramItem, Sine, SweptSine, Triangle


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
    cone, cone_end, sweep_time: the running cone's or sine's item, end point and time
    on it (s); part: which of a stepped sine's sines runs (0 otherwise).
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
    cone: ConeSweep | Sine | SweptSine | Triangle | None  # the running item with a clock
    cone_end: Pair
    sweep_time: float
    prev_acc: Pair
    last: Reference
    needs: tuple[ForceNeed, ...] = ()
    supply_pa: float = math.nan
    supply_measured: bool = False
    limits_scale: float = 1.0
    part: int = 0  # a stepped sine's: which of its sines runs

    @property
    def settled(self) -> bool:
        """Nothing moves without a new command: at rest (idle, held, stopped) or held
        at the last good state by a fault."""
        return is_done(self.segment) or self.fault is not TrajectoryFault.NONE
