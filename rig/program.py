"""The program items: what an operator asks the rig's reference to do, defined once.

A program is a sequence of items, each one of:

- `Target`: go to (alpha, beta) and arrive at rest, then stay there `dwell_s`.
- `ConeSweep`: the platform axis sweeps a cone of half-angle theta for `turns` turns
  at an azimuth rate, then comes to rest at the last point.

Everyone speaks these types: the command parser builds them (`rig.telemetry.
parse_program`, the Zenoh command JSON and the program files), the trajectory generator
runs them (`controller.trajectory`), the checker's process moves them as rows of
floats (`item_row` / `item_from_row`). What an item says about itself is here: its
derived quantities (a cone's duration and last azimuth) and whether its fields are in
its domain (`not_finite`, `out_of_domain`). What it needs of the rig (the workspace,
the limits, the forces) is the generator's acceptance check. SI units, in the field
names.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


def _is_finite_number(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True, slots=True)
class Target:
    """Go to (alpha_rad, beta_rad), rad, arriving at rest; then stay there dwell_s, s."""

    alpha_rad: float
    beta_rad: float
    dwell_s: float = 0.0

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        if all(_is_finite_number(x) for x in (self.alpha_rad, self.beta_rad, self.dwell_s)):
            return None
        return (
            f"alpha = {self.alpha_rad!r}, beta = {self.beta_rad!r},"
            f" dwell = {self.dwell_s!r} s: expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a target, else why not."""
        if self.dwell_s < 0.0:
            return f"dwell {self.dwell_s} s is negative"
        return None


@dataclass(frozen=True, slots=True)
class ConeSweep:
    """Sweep the platform axis around a cone of half-angle theta_rad (rad, 0 < theta < pi/2).

    The azimuth phi (rad, from -y towards +x, `rig.kinematics.cone_motion`) starts at
    phi_start_rad and advances at phi_rate_rad_s (rad/s, either sign, not 0) for `turns`
    turns (> 0, fractions allowed); then the reference comes to rest at the last point.
    """

    theta_rad: float
    phi_rate_rad_s: float
    turns: float
    phi_start_rad: float = 0.0

    @property
    def sweep_duration_s(self) -> float:
        """Time on the cone, s: turns * 2 pi / |phi_rate|."""
        return 2.0 * math.pi * self.turns / abs(self.phi_rate_rad_s)

    @property
    def phi_end_rad(self) -> float:
        """Azimuth of the last point, rad."""
        return self.phi_start_rad + math.copysign(2.0 * math.pi * self.turns, self.phi_rate_rad_s)

    def not_finite(self) -> str | None:
        """None when every field is a finite number (a bool is not), else what is not."""
        values = (self.theta_rad, self.phi_rate_rad_s, self.turns, self.phi_start_rad)
        if all(_is_finite_number(x) for x in values):
            return None
        return (
            f"theta = {self.theta_rad!r}, phi_rate = {self.phi_rate_rad_s!r},"
            f" turns = {self.turns!r}, phi_start = {self.phi_start_rad!r}:"
            " expected finite numbers"
        )

    def out_of_domain(self) -> str | None:
        """None when the (finite) fields make a cone sweep, else why not."""
        if not 0.0 < self.theta_rad < 0.5 * math.pi:
            return f"theta {self.theta_rad} rad is not in (0, pi/2)"
        if self.phi_rate_rad_s == 0.0:
            return "phi_rate is 0"
        if self.turns <= 0.0:
            return f"turns {self.turns} is not positive"
        return None


ProgramItem = Target | ConeSweep


def item_row(item: ProgramItem) -> tuple[float, ...]:
    """A program item as plain floats, what crosses a process boundary cheaply:
    (0, alpha, beta, dwell) for a Target, (1, theta, phi_rate, turns, phi_start) for a
    ConeSweep (`item_from_row` gives it back). Raises TypeError for anything else."""
    if isinstance(item, Target):
        return (0.0, item.alpha_rad, item.beta_rad, item.dwell_s)
    if isinstance(item, ConeSweep):
        return (1.0, item.theta_rad, item.phi_rate_rad_s, item.turns, item.phi_start_rad)
    raise TypeError(f"not a Target or ConeSweep: {item!r}")


def item_from_row(row: tuple[float, ...]) -> ProgramItem:
    """The program item of `item_row`'s row."""
    if row[0] == 0.0:
        return Target(row[1], row[2], row[3])
    return ConeSweep(row[1], row[2], row[3], row[4])


def item_kind(item: ProgramItem) -> str:
    """ "target" or "cone_sweep": how messages name an item's kind."""
    return "cone_sweep" if isinstance(item, ConeSweep) else "target"
