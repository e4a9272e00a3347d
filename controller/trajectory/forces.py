"""Force feasibility: what the actuators can push (`ForceCapacity`), what a program item's
path asks of them (`ForceNeed`, `actuator_forces`, `cone_states`) and a program as the
check accepted it (`CheckedProgram`, with the needs `step()` holds the supply against).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig.hydraulics import HydraulicParams
from rig.kinematics import actuator_vectors
from rig.model import RigModel
from rig.program import ProgramItem


@dataclass(frozen=True, slots=True)
class ForceCapacity:
    """What an actuator can push or pull (double rod: the same both ways), and the share
    of it a reference may ask for.

    piston_area_m2, tank_pressure_pa (Pa abs), coulomb_friction_n (N): the
    actuator's; share: `max_force_share`; rated_supply_pa: the supply until one is
    measured.
    """

    piston_area_m2: float
    tank_pressure_pa: float
    coulomb_friction_n: float
    share: float
    rated_supply_pa: float

    @classmethod
    def of(cls, hydraulics: HydraulicParams, share: float) -> ForceCapacity:
        if not (isinstance(share, numbers.Real) and 0.0 < share <= 1.0):
            raise ValueError(f"max_force_share = {share!r}: expected a number in (0, 1]")
        return cls(
            hydraulics.piston_area_m2,
            hydraulics.tank_pressure_pa,
            hydraulics.coulomb_friction_n,
            float(share),
            hydraulics.supply_pressure_pa,
        )

    def available_n(self, supply_pa: float) -> float:
        """A (p_supply - p_tank) - F_coulomb, N, at least 0 (NaN for a NaN supply)."""
        force = self.piston_area_m2 * (supply_pa - self.tank_pressure_pa)
        return max(force - self.coulomb_friction_n, 0.0) if force == force else math.nan

    def allowed_n(self, supply_pa: float) -> float:
        """The share of `available_n`, N: the most a reference may ask of an actuator."""
        return self.share * self.available_n(supply_pa)

    def supply_for(self, force_n: float) -> float:
        """The lowest supply, Pa abs, at which force_n (N) is within the share."""
        return self.tank_pressure_pa + (force_n / self.share + self.coulomb_friction_n) / (
            self.piston_area_m2
        )


@dataclass(frozen=True, slots=True)
class ForceNeed:
    """The most demanding point of a program item's path: actuator `actuator` (1 or 2)
    needs force_n (N, magnitude) at t_s (s into the item, `phase` of it, e.g. "on the
    cone") at (alpha_rad, beta_rad); supply_pa (Pa abs): the lowest supply at which that
    is within the force share. `label` names the item ("program item 3 (cone_sweep)")."""

    item_index: int
    label: str
    actuator: int
    force_n: float
    t_s: float
    phase: str
    alpha_rad: float
    beta_rad: float
    supply_pa: float

    def row(self) -> tuple:
        """As plain values, what crosses a process boundary (`ForceNeed(*row)`)."""
        return (
            self.item_index, self.label, self.actuator, self.force_n, self.t_s,
            self.phase, self.alpha_rad, self.beta_rad, self.supply_pa,
        )  # fmt: skip

    def describe(self, capacity: ForceCapacity, supply_pa: float, measured: bool) -> str:
        """'actuator 1 needs 412.0 N at t = 0.840 s on the cone (alpha 12.1 deg, beta
        -3.0 deg), more than 0.8 x 480.0 N = 384.0 N at the measured supply 70.0 bar'."""
        available = capacity.available_n(supply_pa)
        which = "measured" if measured else "rated"
        return (
            f"actuator {self.actuator} needs {self.force_n:.1f} N at t = {self.t_s:.3f} s"
            f" {self.phase} (alpha {math.degrees(self.alpha_rad):.1f} deg,"
            f" beta {math.degrees(self.beta_rad):.1f} deg), more than"
            f" {capacity.share:g} x {available:.1f} N = {capacity.share * available:.1f} N"
            f" at the {which} supply {supply_pa * 1e-5:.1f} bar"
        )


@dataclass(frozen=True, slots=True)
class CheckedProgram(Sequence):
    """A program as the check accepted it: a Sequence of its items (whatever carries a
    program carries this one unchanged) and `needs`, per item, the most demanding point
    of the rest of the program from that item on (what `step()` holds the measured
    supply against); () when the forces were not checked."""

    items: tuple[ProgramItem, ...]
    needs: tuple[ForceNeed, ...] = ()

    def __getitem__(self, index):  # type: ignore[override]
        return self.items[index]

    def __len__(self) -> int:
        return len(self.items)


def remaining_needs(per_item: Sequence[ForceNeed]) -> tuple[ForceNeed, ...]:
    """Per item, the need with the highest supply among it and the items after it."""
    out: list[ForceNeed] = []
    worst: ForceNeed | None = None
    for need in reversed(per_item):
        if worst is None or not need.supply_pa <= worst.supply_pa:  # a NaN wins
            worst = need
        out.append(worst)
    return tuple(reversed(out))


def actuator_forces(
    model: RigModel,
    alpha: np.ndarray,
    beta: np.ndarray,
    alpha_dot: np.ndarray,
    beta_dot: np.ndarray,
    alpha_ddot: np.ndarray,
    beta_ddot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(d1, d2, f1, f2) along arrays of states: the actuator lengths (m) and the active
    forces (N) of `rig.dynamics.inverse_dynamics`, the same equations on numpy arrays
    (a path of a thousand samples in tens of microseconds, not milliseconds); NaN or
    inf where the actuator Jacobian is singular."""
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)

    def one(platform_joint, base_joint):
        ry, rz, ux, uy, uz, d = actuator_vectors(platform_joint, base_joint, sa, ca, sb, cb)
        px = platform_joint[0]
        dd_dalpha = (ux * sb * ry - uy * rz + uz * cb * ry) / d
        dd_dbeta = (ux * (cb * rz - sb * px) - uz * (cb * px + sb * rz)) / d
        return d, dd_dalpha, dd_dbeta

    d1, j11, j12 = one(model.platform_joint_1_m, model.base_joint_1_m)
    d2, j21, j22 = one(model.platform_joint_2_m, model.base_joint_2_m)
    a, c = model.inertia_transverse_o_kg_m2, model.inertia_axial_o_kg_m2
    gx, gy, gz = model.gravity_m_s2
    k = model.mass_moment_kg_m
    gravity_alpha = -k * (gx * sb * sa + gy * ca + gz * cb * sa)
    gravity_beta = k * ca * (gx * cb - gz * sb)
    coupling = (a - c) * sa * ca
    q_alpha = a * alpha_ddot - (gravity_alpha - coupling * beta_dot * beta_dot)
    q_beta = (a * ca * ca + c * sa * sa) * beta_ddot - (
        gravity_beta + 2.0 * coupling * alpha_dot * beta_dot
    )
    b = model.damping_n_s_per_m
    with np.errstate(divide="ignore", invalid="ignore"):
        det = j11 * j22 - j21 * j12
        f1 = (j22 * q_alpha - j21 * q_beta) / det + b * (j11 * alpha_dot + j12 * beta_dot)
        f2 = (j11 * q_beta - j12 * q_alpha) / det + b * (j21 * alpha_dot + j22 * beta_dot)
    return d1, d2, f1, f2


def cone_states(theta: float, phi: np.ndarray, phi_rate: float) -> tuple[np.ndarray, ...]:
    """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) on the cone at the
    azimuths `phi`, at a constant rate: `rig.kinematics.cone_motion` on numpy arrays."""
    st, tt = math.sin(theta), math.tan(theta)
    sp, cp = np.sin(phi), np.cos(phi)
    alpha = np.arcsin(st * cp)
    beta = np.arctan2(st * sp, math.cos(theta))
    ca, sa = np.cos(alpha), np.sin(alpha)
    alpha_dot = -st * sp * phi_rate / ca
    alpha_ddot = (-st * cp * phi_rate * phi_rate + sa * alpha_dot * alpha_dot) / ca
    v = tt * sp
    v_dot = tt * cp * phi_rate
    v_ddot = -tt * sp * phi_rate * phi_rate
    w = 1.0 + v * v
    beta_dot = v_dot / w
    beta_ddot = v_ddot / w - 2.0 * v * v_dot * v_dot / (w * w)
    return alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot


def harder(a: ForceNeed | None, b: ForceNeed | None) -> ForceNeed | None:
    """The need with the larger force (a NaN is larger than any)."""
    if a is None:
        return b
    if b is None:
        return a
    return b if b.force_n > a.force_n or b.force_n != b.force_n else a
