"""Kinematics of the universal-joint platform (seed paper, Sec. 2).

Frames: F (base) -> R by beta about y -> S by alpha about x'. A point fixed in S with
coordinates p has F coordinates T_FS p, T_FS = T_FR(beta) T_RS(alpha) (eqs. 1-2, 7).
Angles in rad, lengths in m, rates in rad/s and m/s.

The per-cycle functions (`actuator_geometry`, `actuator_lengths`, `actuator_rates`)
work on plain floats with `math`: for 3-vectors numpy's call overhead costs more than
the arithmetic. The numpy functions are for plots, tests and set-up.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from rig.config import Vec3
from rig.model import RigModel


def rotation_base_from_crosshead(beta: float) -> np.ndarray:
    """T_FR of eq. (1): rotation by beta about y."""
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_crosshead_from_platform(alpha: float) -> np.ndarray:
    """T_RS of eq. (2): rotation by alpha about x'."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_base_from_platform(alpha: float, beta: float) -> np.ndarray:
    """T_FS = T_FR T_RS: S coordinates to F coordinates."""
    return rotation_base_from_crosshead(beta) @ rotation_crosshead_from_platform(alpha)


def platform_angular_velocity(alpha: float, alpha_dot: float, beta_dot: float) -> Vec3:
    """omega of the platform in S coordinates, rad/s.

    Eq. (5) as printed reads omega_S = T_SR omega_R + omega_S; the last term is the
    relative rate of S in R, (alpha_dot, 0, 0) of eq. (4). With T_SR = T_RS^T:
    omega = (alpha_dot, beta_dot cos(alpha), -beta_dot sin(alpha)).
    """
    return (alpha_dot, beta_dot * math.cos(alpha), -beta_dot * math.sin(alpha))


def point_in_base(alpha: float, beta: float, point_s: Vec3) -> Vec3:
    """F coordinates of a point fixed in S (eq. 7), m."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    px, py, pz = point_s
    ry = ca * py - sa * pz
    rz = sa * py + ca * pz
    return (cb * px + sb * rz, ry, -sb * px + cb * rz)


def platform_axis(alpha: float, beta: float) -> Vec3:
    """The unit vector z'' in F: the direction of the nozzle (platform) axis."""
    ca = math.cos(alpha)
    return (math.sin(beta) * ca, -math.sin(alpha), math.cos(beta) * ca)


class PlatformPoints(NamedTuple):
    """Positions in F (m) of the named points of Fig. 1, each an array of shape (3,)."""

    platform_cm: np.ndarray  # P
    load_cm: np.ndarray  # L
    top_centre: np.ndarray  # C
    platform_joint_1: np.ndarray  # C31
    platform_joint_2: np.ndarray  # C32
    base_joint_1: np.ndarray  # C21
    base_joint_2: np.ndarray  # C22


def platform_points(model: RigModel, alpha: float, beta: float) -> PlatformPoints:
    def moved(p: Vec3) -> np.ndarray:
        return np.array(point_in_base(alpha, beta, p))

    return PlatformPoints(
        platform_cm=moved((0.0, 0.0, model.platform_cm_m)),
        load_cm=moved((0.0, 0.0, model.load_cm_m)),
        top_centre=moved((0.0, 0.0, model.top_centre_m)),
        platform_joint_1=moved(model.platform_joint_1_m),
        platform_joint_2=moved(model.platform_joint_2_m),
        base_joint_1=np.array(model.base_joint_1_m),
        base_joint_2=np.array(model.base_joint_2_m),
    )


# --- actuators ------------------------------------------------------------------


class ActuatorGeometry(NamedTuple):
    """Lengths (m) and the Jacobian J = d(d1, d2)/d(alpha, beta) (m/rad).

    Row i is actuator i. J also maps forces: the generalized forces of actuator force
    magnitudes f (along C2i -> C3i, positive pushing) are J^T f (virtual work).
    """

    d1: float
    d2: float
    dd1_dalpha: float
    dd1_dbeta: float
    dd2_dalpha: float
    dd2_dbeta: float


def _one_actuator(
    platform_joint: Vec3, base_joint: Vec3, sa: float, ca: float, sb: float, cb: float
) -> tuple[float, float, float]:
    px, py, pz = platform_joint
    bx, by, bz = base_joint
    ry = ca * py - sa * pz  # R coordinates of the joint (after the alpha rotation)
    rz = sa * py + ca * pz
    ux = cb * px + sb * rz - bx  # F vector from C2i to C3i
    uy = ry - by
    uz = -sb * px + cb * rz - bz
    d = math.sqrt(ux * ux + uy * uy + uz * uz)
    # dd/dq = u . (d r_C3i / dq) / d, with
    # d r/d alpha = T_FR (0, -rz, ry) and d r/d beta = (-sb px + cb rz, 0, -cb px - sb rz).
    dd_dalpha = (ux * sb * ry - uy * rz + uz * cb * ry) / d
    dd_dbeta = (ux * (cb * rz - sb * px) - uz * (cb * px + sb * rz)) / d
    return d, dd_dalpha, dd_dbeta


def actuator_geometry(model: RigModel, alpha: float, beta: float) -> ActuatorGeometry:
    """Actuator lengths (eqs. 9-10) and their analytic Jacobian."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    d1, j11, j12 = _one_actuator(model.platform_joint_1_m, model.base_joint_1_m, sa, ca, sb, cb)
    d2, j21, j22 = _one_actuator(model.platform_joint_2_m, model.base_joint_2_m, sa, ca, sb, cb)
    return ActuatorGeometry(d1, d2, j11, j12, j21, j22)


def actuator_lengths(model: RigModel, alpha: float, beta: float) -> tuple[float, float]:
    """(d1, d2), m. Once a cycle (the safety's stroke check): no ActuatorGeometry built."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    return (
        _one_actuator(model.platform_joint_1_m, model.base_joint_1_m, sa, ca, sb, cb)[0],
        _one_actuator(model.platform_joint_2_m, model.base_joint_2_m, sa, ca, sb, cb)[0],
    )


def actuator_lengths_and_rates(
    model: RigModel, alpha: float, beta: float, alpha_dot: float, beta_dot: float
) -> tuple[float, float, float, float]:
    """(d1, d2, d1_dot, d2_dot) in m and m/s, as a plain tuple (numba compiles it)."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    d1, j11, j12 = _one_actuator(model.platform_joint_1_m, model.base_joint_1_m, sa, ca, sb, cb)
    d2, j21, j22 = _one_actuator(model.platform_joint_2_m, model.base_joint_2_m, sa, ca, sb, cb)
    return d1, d2, j11 * alpha_dot + j12 * beta_dot, j21 * alpha_dot + j22 * beta_dot


def actuator_rates(
    model: RigModel, alpha: float, beta: float, alpha_dot: float, beta_dot: float
) -> tuple[float, float]:
    """(d1_dot, d2_dot), m/s, positive when the actuator extends."""
    g = actuator_geometry(model, alpha, beta)
    return (
        g.dd1_dalpha * alpha_dot + g.dd1_dbeta * beta_dot,
        g.dd2_dalpha * alpha_dot + g.dd2_dbeta * beta_dot,
    )


def jacobian_condition_number(g: ActuatorGeometry) -> float:
    """2-norm condition number of the actuator Jacobian (inf when singular)."""
    return condition_number_2x2(g.dd1_dalpha, g.dd1_dbeta, g.dd2_dalpha, g.dd2_dbeta)


def condition_number_2x2(a: float, b: float, c: float, d: float) -> float:
    """2-norm condition number of [[a, b], [c, d]] in closed form (inf when singular)."""
    det = abs(a * d - b * c)
    if det == 0.0:
        return math.inf
    frob2 = a * a + b * b + c * c + d * d
    # singular values s1 >= s2 satisfy s1^2 + s2^2 = frob2 and s1 s2 = |det|
    s1_sq = 0.5 * (frob2 + math.sqrt(max(frob2 * frob2 - 4.0 * det * det, 0.0)))
    return s1_sq / det


# --- workspace ------------------------------------------------------------------


def workspace_violation(
    model: RigModel, alpha: float, beta: float, margin_m: float = 0.0
) -> str | None:
    """Why (alpha, beta) is outside the workspace, or None when it is inside.

    Inside means both actuator lengths lie in [stroke_min + margin, stroke_max - margin].
    """
    reasons = []
    for i, d in enumerate(actuator_lengths(model, alpha, beta), start=1):
        low, high = model.stroke_min_m + margin_m, model.stroke_max_m - margin_m
        if not d >= low:  # also catches NaN
            reasons.append(
                f"actuator {i} length {d * 1e3:.2f} mm below the stroke minimum"
                f" {model.stroke_min_m * 1e3:.1f} mm + margin {margin_m * 1e3:.1f} mm"
            )
        elif not d <= high:
            reasons.append(
                f"actuator {i} length {d * 1e3:.2f} mm above the stroke maximum"
                f" {model.stroke_max_m * 1e3:.1f} mm - margin {margin_m * 1e3:.1f} mm"
            )
    return "; ".join(reasons) or None


def in_workspace(model: RigModel, alpha: float, beta: float, margin_m: float = 0.0) -> bool:
    return workspace_violation(model, alpha, beta, margin_m) is None


@functools.lru_cache(maxsize=16)  # a scan of ~23000 poses: once per model, not per controller
def reachable_angle_bounds(
    model: RigModel, step_rad: float = 0.02, span_rad: float = 1.5
) -> tuple[float, float]:
    """(|alpha| max, |beta| max), rad: bounds no pose within the strokes exceeds.

    A grid of `step_rad` over [-span_rad, span_rad]^2: the largest |alpha| and |beta|
    of the grid points inside the strokes, plus one step, since the true boundary lies
    less than a step beyond the last point inside. (Table 1's rig: about 0.51 and 0.56
    rad.) No pose of the platform lies beyond: an estimate there is not the platform's.

    The grid's lengths in one numpy pass (`_grid_lengths`): the same bounds, to the bit,
    as the pose-by-pose scan with `actuator_lengths` (tests/test_kinematics.py holds it
    to one), in ~1 ms where that scan took ~36 ms of every controller's start-up.
    """
    count = round(span_rad / step_rad)
    grid = [k * step_rad for k in range(-count, count + 1)]
    low, high = model.stroke_min_m, model.stroke_max_m
    d1, d2 = _grid_lengths(model, grid)
    inside = (low <= d1) & (d1 <= high) & (low <= d2) & (d2 <= high)
    if not inside.any():
        raise ValueError(
            f"no pose of the grid (step {step_rad} rad) lies within the strokes"
            f" [{low}, {high}] m: the geometry cannot hold the platform"
        )
    magnitude = np.abs(np.array(grid))
    reach = (
        float(magnitude[inside.any(axis=1)].max()),
        float(magnitude[inside.any(axis=0)].max()),
    )
    if max(reach) >= grid[-1]:
        raise ValueError(
            f"the platform reaches {max(reach)} rad within the strokes, the grid's edge:"
            f" scan beyond span_rad = {span_rad} rad"
        )
    return reach[0] + step_rad, reach[1] + step_rad


def _grid_lengths(model: RigModel, grid: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(d1, d2) at every (grid[i], grid[j]), arrays indexed [i, j] (alpha, beta): what
    `actuator_lengths` gives there, to the bit. The sines and cosines are math's, as
    its (numpy's may differ in the last bit), and the rest `_one_actuator`'s operations
    in its order (`actuator_vectors`), each of them correctly rounded in numpy as in
    Python."""
    sa = np.array([math.sin(a) for a in grid])[:, None]
    ca = np.array([math.cos(a) for a in grid])[:, None]
    sb = np.array([math.sin(b) for b in grid])[None, :]
    cb = np.array([math.cos(b) for b in grid])[None, :]
    d1 = actuator_vectors(model.platform_joint_1_m, model.base_joint_1_m, sa, ca, sb, cb)[5]
    d2 = actuator_vectors(model.platform_joint_2_m, model.base_joint_2_m, sa, ca, sb, cb)[5]
    return d1, d2


def actuator_vectors(
    platform_joint: Vec3,
    base_joint: Vec3,
    sa: np.ndarray,
    ca: np.ndarray,
    sb: np.ndarray,
    cb: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`_one_actuator`'s terms on numpy arrays of the angles' sines and cosines (any
    shapes that broadcast): (ry, rz) the joint's R coordinates, (ux, uy, uz) the vector
    from C2i to C3i, d its length (m), in `_one_actuator`'s operations and order. Its
    callers take the sines and cosines they need (numpy's, or math's to the bit)."""
    px, py, pz = platform_joint
    bx, by, bz = base_joint
    ry = ca * py - sa * pz
    rz = sa * py + ca * pz
    ux = cb * px + sb * rz - bx
    uy = ry - by
    uz = -sb * px + cb * rz - bz
    return ry, rz, ux, uy, uz, np.sqrt(ux * ux + uy * uy + uz * uz)


# --- articulation angle and its azimuth -----------------------------------------


def theta_phi_from_alpha_beta(alpha: float, beta: float) -> tuple[float, float]:
    """Articulation theta (cos theta = cos alpha cos beta) and azimuth phi, rad.

    phi is the angle from -y towards +x of the projection of z'' on the xy plane
    (docs/design.md); it is 0 by convention when theta = 0. phi is in (-pi, pi].
    """
    nx, ny, nz = platform_axis(alpha, beta)
    theta = math.atan2(math.hypot(nx, ny), nz)
    phi = math.atan2(nx, -ny) if theta > 0.0 else 0.0
    return theta, phi


def alpha_beta_from_theta_phi(theta: float, phi: float) -> tuple[float, float]:
    """Inverse of `theta_phi_from_alpha_beta` for 0 <= theta < pi/2."""
    st = math.sin(theta)
    return math.asin(st * math.cos(phi)), math.atan2(st * math.sin(phi), math.cos(theta))


class JointMotion(NamedTuple):
    """Joint angles and their first two time derivatives (rad, rad/s, rad/s^2)."""

    alpha: float
    beta: float
    alpha_dot: float
    beta_dot: float
    alpha_ddot: float
    beta_ddot: float


def cone_motion(theta: float, phi: float, phi_dot: float, phi_ddot: float = 0.0) -> JointMotion:
    """Joint motion of the platform axis sweeping a cone of half-angle theta (rad).

    The axis is z'' = (sin theta sin phi, -sin theta cos phi, cos theta) in F, so
    sin alpha = sin theta cos phi and tan beta = tan theta sin phi; the rates follow by
    the chain rule. Valid for 0 <= theta < pi/2.
    """
    st, tt = math.sin(theta), math.tan(theta)
    sp, cp = math.sin(phi), math.cos(phi)
    alpha, beta = alpha_beta_from_theta_phi(theta, phi)
    ca, sa = math.cos(alpha), math.sin(alpha)
    # u = sin(alpha): u_dot = cos(a) a_dot, u_ddot = cos(a) a_ddot - sin(a) a_dot^2
    u_dot = -st * sp * phi_dot
    u_ddot = -st * (cp * phi_dot * phi_dot + sp * phi_ddot)
    alpha_dot = u_dot / ca
    alpha_ddot = (u_ddot + sa * alpha_dot * alpha_dot) / ca
    # v = tan(beta): beta_dot = v_dot / (1 + v^2)
    v = tt * sp
    v_dot = tt * cp * phi_dot
    v_ddot = tt * (cp * phi_ddot - sp * phi_dot * phi_dot)
    w = 1.0 + v * v
    beta_dot = v_dot / w
    beta_ddot = v_ddot / w - 2.0 * v * v_dot * v_dot / (w * w)
    return JointMotion(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot)
