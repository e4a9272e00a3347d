"""The stop's shaping: a stop's braking path is checked against the workspace with the
targets' margin (`workspace_margin_m`), so that the stop's reference keeps as far from
the stroke ends as every other reference; the room between that margin (5 mm) and the
safety layer's stroke band (2 mm) is left for the platform's tracking error while it
brakes (with a load heavier than the model it lags the reference).

A braking path that would go deeper than the margin, or than where it starts if it
starts beyond it, is shaped: the same stop, faster (acceleration limits x s, jerk limits
x s^2 for this stop only, s up to STOP_SCALES[-1]), the smallest s that stays inside,
and no harder than the actuators can push at the measured supply (the force share
along the braking path); when none stays inside, the hardest within the force share
(the shallowest).
"""

from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.trajectory.forces import actuator_forces
from controller.trajectory.limits import Envelope

# a stop that would leave the workspace brakes this much harder at most (acceleration
# limits x s, jerk limits x s^2: the same stop, s times faster), the smallest that fits
STOP_SCALES = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0)
STOP_CHECK_POINTS = 32  # samples of a braking path checked for depth and force


class StopShaper:
    """Plans a stop's braking path to check it, with a ruckig and an input of its own
    (ruckig's velocity interface: the shortest stop), and picks its scale."""

    def __init__(self, envelope: Envelope, period_s: float) -> None:
        self._envelope = envelope
        self._ruckig = ruckig.Ruckig(2, period_s)
        self._stop_input = envelope.limits.new_input()
        self._stop_input.control_interface = ruckig.ControlInterface.Velocity
        self._stop_trajectory = ruckig.Trajectory(2)

    def scale_for(self, start, supply_pa: float) -> float:
        """How much harder the stop from `start` (position, velocity, acceleration)
        brakes: the first of STOP_SCALES whose braking path stays as deep as allowed
        (inside the margin, or no deeper than the start), no harder than the force
        share at the supply; none: the shallowest of those within the share. 1 when
        the configured stop stays inside, or cannot be planned (then step() says so)."""
        if not all(math.isfinite(x) for pair in start for x in pair):
            return 1.0
        inp = self._stop_input
        inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, start)
        envelope = self._envelope
        allowed = envelope.band.depth_m(start[0][0], start[0][1]) + 1e-12
        capacity = envelope.capacity
        limit_n = math.inf if capacity is None else capacity.allowed_n(supply_pa)
        chosen, chosen_depth = 1.0, math.inf
        for scale in STOP_SCALES:
            envelope.limits.apply(inp, scale)
            try:
                result = self._ruckig.calculate(inp, self._stop_trajectory)
            except Exception:  # the live stop plans it again and reports it as a fault
                break
            if result != ruckig.Result.Working and result != ruckig.Result.Finished:
                break
            depth, force = self._braking_path()
            if scale > 1.0 and not force <= limit_n:
                break  # the actuators cannot brake this hard: the last that could
            if depth < chosen_depth:
                chosen, chosen_depth = scale, depth
            if depth <= allowed:
                break
        return chosen

    def _braking_path(self) -> tuple[float, float]:
        """(deepest m beyond the margin, largest |force| N) along the planned stop."""
        trajectory = self._stop_trajectory
        duration = trajectory.duration
        n = STOP_CHECK_POINTS
        states = np.array([trajectory.at_time(duration * k / n) for k in range(n + 1)])
        p, v, a = states[:, 0], states[:, 1], states[:, 2]
        band = self._envelope.band
        d1, d2, f1, f2 = actuator_forces(
            band.model, p[:, 0], p[:, 1], v[:, 0], v[:, 1], a[:, 0], a[:, 1]
        )
        low, high = band.low_m, band.high_m
        beyond = np.maximum(np.maximum(low - d1, d1 - high), np.maximum(low - d2, d2 - high))
        depth = float(np.max(beyond))
        depth = max(depth, 0.0) if depth == depth else math.inf
        force = float(np.max(np.maximum(np.abs(f1), np.abs(f2))))
        return depth, force if force == force else math.inf
