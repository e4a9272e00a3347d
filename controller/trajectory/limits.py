"""What a reference may do: the per-axis velocity, acceleration and jerk limits
(`AxisLimits`, as ruckig takes them), the workspace less its margin (`WorkspaceBand`:
how deep a point lies beyond it) and, with the actuators' force capacity, the
`Envelope` the acceptance checks and the stop's shaping hold planned paths to."""

from __future__ import annotations

import math
from dataclasses import dataclass

import ruckig

from controller.trajectory.forces import ForceCapacity
from controller.trajectory.reference import Pair
from rig.config import ControllerLimitsConfig
from rig.kinematics import actuator_lengths
from rig.model import RigModel


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """The configured limits per axis (alpha, beta): rad/s, rad/s^2, rad/s^3."""

    velocity: Pair
    acceleration: Pair
    jerk: Pair

    @classmethod
    def of(cls, limits: ControllerLimitsConfig) -> AxisLimits:
        """From the config's `[controller.limits]`; ValueError naming one that is not 2
        positive numbers."""
        for name in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3"):
            values = getattr(limits, name)
            if len(values) != 2 or not all(math.isfinite(x) and x > 0.0 for x in values):
                raise ValueError(f"limits.{name} = {values!r}: expected 2 positive numbers")
        return cls(
            tuple(float(x) for x in limits.velocity_rad_s),  # type: ignore[arg-type]
            tuple(float(x) for x in limits.acceleration_rad_s2),  # type: ignore[arg-type]
            tuple(float(x) for x in limits.jerk_rad_s3),  # type: ignore[arg-type]
        )

    def apply(self, inp: ruckig.InputParameter, scale: float) -> None:
        """Into ruckig's input: the limits, acceleration x scale and jerk x scale^2 (a
        stop `scale` times faster; the velocity limit stays)."""
        inp.max_velocity = list(self.velocity)
        inp.max_acceleration = [scale * a for a in self.acceleration]
        inp.max_jerk = [scale * scale * j for j in self.jerk]

    def new_input(self) -> ruckig.InputParameter:
        """A ruckig input of two axes with these limits."""
        inp = ruckig.InputParameter(2)
        self.apply(inp, 1.0)
        return inp


@dataclass(frozen=True, slots=True)
class WorkspaceBand:
    """The actuators' strokes less margin_m (m) at both ends: where references stay."""

    model: RigModel
    margin_m: float

    @property
    def low_m(self) -> float:
        return self.model.stroke_min_m + self.margin_m

    @property
    def high_m(self) -> float:
        return self.model.stroke_max_m - self.margin_m

    def depth_m(self, alpha: float, beta: float) -> float:
        """How far (m) the farther actuator is beyond its stroke limit less the margin.

        0 inside the workspace; inf for NaN lengths.
        """
        low = self.model.stroke_min_m + self.margin_m
        high = self.model.stroke_max_m - self.margin_m
        depth = 0.0
        for d in actuator_lengths(self.model, alpha, beta):
            if not low <= d <= high:
                depth = max(depth, low - d, d - high) if math.isfinite(d) else math.inf
        return depth


@dataclass(frozen=True, slots=True)
class Envelope:
    """What every planned path is held to: the workspace band, the per-axis limits and
    the actuators' force capacity (None: forces not checked)."""

    band: WorkspaceBand
    limits: AxisLimits
    capacity: ForceCapacity | None
