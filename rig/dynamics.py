"""Equations of motion of the platform and load (seed paper, Sec. 3).

Derivation (from eqs. 13-18, not from the printed 25-26)
--------------------------------------------------------
Platform and load are rigid on S, centres of mass on z'', inertias diag(I1, I1, I3),
so their inertia about the fixed point O in S is J = diag(A, A, C) with
A = I1P + lP^2 mP + I1L + lL^2 mL and C = I3P + I3L (eq. 15: H_O = J omega).
With omega = (a_dot, b_dot cos a, -b_dot sin a) (eq. 5, corrected) Euler's law
(eq. 16, the printed dot on H_O is lost) gives in S

    M_O = J omega_dot + omega x J omega
        = (A omega_dot_1 + (C - A) w2 w3,  A omega_dot_2 + (A - C) w1 w3,  C omega_dot_3).

Eq. (17) equates M_O to the applied moments tau (gravity, actuators) plus the joint
reaction M_J (0, sin a, cos a) of eq. (18), which is unknown. Projecting on the two
joint axes, x' = (1, 0, 0) and y = (0, cos a, -sin a) in S, both orthogonal to the
reaction, eliminates M_J and leaves

    A a_ddot                    + (A - C) sin a cos a b_dot^2        = Q_a
    (A cos^2 a + C sin^2 a) b_ddot - 2 (A - C) sin a cos a a_dot b_dot = Q_b

with Q the projections of tau, i.e. the generalized forces. For the actuators
Q = J_d^T f (virtual work; J_d = d(d1, d2)/d(a, b)); for gravity Q = K dn/dq . g
with K = mP lP + mL lL and n = z'' in F. These are also Lagrange's equations of
T = (A a_dot^2 + (A cos^2 a + C sin^2 a) b_dot^2) / 2, V = -K n . g.

Where this differs from the print
---------------------------------
* Eq. (25) has (A - C) b_dot^2 where the derivation gives (A - C) sin a cos a b_dot^2.
* Eq. (26) has (2A - C) sin a in the a_dot b_dot term and the denominator
  A cos a - C sin a tan a (= (A cos^2 a - C sin^2 a) / cos a), which crosses zero at
  tan^2 a = A/C (a ~ 30 deg with Table 1); the derived inertia A cos^2 a + C sin^2 a is
  always positive. Both printed forms break energy conservation; ours conserve it
  (tests/test_dynamics.py).
* Eqs. (21)-(22) print F1 + b_a d_dot; a damper opposes motion, so the actuator force
  magnitude is f_i = F_i - b_a d_i_dot with d_dot > 0 meaning extension.

Units: rad, rad/s, rad/s^2, N (actuator force magnitudes, positive pushing the
platform away from the base joint), N*m, J. The functions are pure and work on
floats; `force_*_n` arguments are the active forces, damping is added from the model.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rig.config import Vec3
from rig.kinematics import (
    _one_actuator,
    condition_number_2x2,
    platform_angular_velocity,
    platform_points,
    point_in_base,
    rotation_base_from_platform,
)
from rig.model import RigModel

# Above this 2-norm condition number of the actuator Jacobian the force solution is
# reported as ill-conditioned. Inside the stroke limits the Table 1 geometry stays
# below 1.67; near 100 a 1 % error in the demanded generalized force moves the actuator
# forces by ~100 %, which no controller should act on.
JACOBIAN_CONDITION_LIMIT = 100.0


def forward_dynamics(
    model: RigModel,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    force_1_n: float,
    force_2_n: float,
) -> tuple[float, float]:
    """(alpha_ddot, beta_ddot) in rad/s^2 for the active actuator forces (N).

    The force along actuator i is force_i_n - b_a * d_i_dot.
    """
    terms = joint_space_terms(model, alpha, beta, alpha_dot, beta_dot)
    return accelerations_from_forces(
        terms, alpha_dot, beta_dot, model.damping_n_s_per_m, force_1_n, force_2_n
    )


JointSpaceTerms = tuple[float, float, float, float, float, float, float, float, float, float]


def accelerations_from_forces(
    terms: JointSpaceTerms,
    alpha_dot: float,
    beta_dot: float,
    damping_n_s_per_m: float,
    force_1_n: float,
    force_2_n: float,
) -> tuple[float, float]:
    """(alpha_ddot, beta_ddot) from precomputed `joint_space_terms` (see forward_dynamics)."""
    _, _, j11, j12, j21, j22, m_alpha, m_beta, free_alpha, free_beta = terms
    f1 = force_1_n - damping_n_s_per_m * (j11 * alpha_dot + j12 * beta_dot)
    f2 = force_2_n - damping_n_s_per_m * (j21 * alpha_dot + j22 * beta_dot)
    return (j11 * f1 + j21 * f2 + free_alpha) / m_alpha, (j12 * f1 + j22 * f2 + free_beta) / m_beta


def joint_space_terms(
    model: RigModel, alpha: float, beta: float, alpha_dot: float, beta_dot: float
) -> JointSpaceTerms:
    """The equations of motion at a state, M q_ddot = J_d^T f + free, as plain floats.

    Returns the actuator lengths (d1, d2), the actuator Jacobian (j11, j12, j21, j22;
    row i = actuator i), the diagonal
    mass matrix (m_alpha, m_beta) and the generalized forces present without actuator
    force (gravity less the velocity coupling of the derivation above).
    """
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    d1, j11, j12 = _one_actuator(model.platform_joint_1_m, model.base_joint_1_m, sa, ca, sb, cb)
    d2, j21, j22 = _one_actuator(model.platform_joint_2_m, model.base_joint_2_m, sa, ca, sb, cb)
    a, c = model.inertia_transverse_o_kg_m2, model.inertia_axial_o_kg_m2
    gx, gy, gz = model.gravity_m_s2
    k = model.mass_moment_kg_m
    # K dn/dq . g with n = (sin b cos a, -sin a, cos b cos a)
    gravity_alpha = -k * (gx * sb * sa + gy * ca + gz * cb * sa)
    gravity_beta = k * ca * (gx * cb - gz * sb)
    coupling = (a - c) * sa * ca
    return (
        d1,
        d2,
        j11,
        j12,
        j21,
        j22,
        a,
        a * ca * ca + c * sa * sa,
        gravity_alpha - coupling * beta_dot * beta_dot,
        gravity_beta + 2.0 * coupling * alpha_dot * beta_dot,
    )


class InverseDynamics(NamedTuple):
    """Active actuator forces for a demanded motion, and how trustworthy they are."""

    force_1_n: float
    force_2_n: float
    condition_number: float  # of the actuator Jacobian, 2-norm
    well_conditioned: bool  # condition_number <= the limit; forces are NaN if singular


def inverse_dynamics(
    model: RigModel,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    alpha_ddot: float,
    beta_ddot: float,
    condition_limit: float = JACOBIAN_CONDITION_LIMIT,
) -> InverseDynamics:
    """The active forces (N) that produce (alpha_ddot, beta_ddot) at this state.

    Solves J_d^T f = M q_ddot + h - Q_gravity for the force magnitudes f, then adds
    back the damping b_a d_dot that the actuators must overcome.
    """
    return forces_from_terms(
        joint_space_terms(model, alpha, beta, alpha_dot, beta_dot),
        alpha_dot,
        beta_dot,
        alpha_ddot,
        beta_ddot,
        model.damping_n_s_per_m,
        condition_limit,
    )


def forces_from_terms(
    terms: JointSpaceTerms,
    alpha_dot: float,
    beta_dot: float,
    alpha_ddot: float,
    beta_ddot: float,
    damping_n_s_per_m: float,
    condition_limit: float = JACOBIAN_CONDITION_LIMIT,
) -> InverseDynamics:
    """`inverse_dynamics` from precomputed `joint_space_terms` (the twin of
    `accelerations_from_forces`), for callers that already have them."""
    _, _, j11, j12, j21, j22, m_alpha, m_beta, free_alpha, free_beta = terms
    q_alpha = m_alpha * alpha_ddot - free_alpha
    q_beta = m_beta * beta_ddot - free_beta
    # [j11 j21; j12 j22] [f1; f2] = [q_alpha; q_beta]
    det = j11 * j22 - j21 * j12
    if det == 0.0:
        return InverseDynamics(math.nan, math.nan, math.inf, False)
    condition = condition_number_2x2(j11, j12, j21, j22)
    damping = damping_n_s_per_m
    f1 = (j22 * q_alpha - j21 * q_beta) / det + damping * (j11 * alpha_dot + j12 * beta_dot)
    f2 = (j11 * q_beta - j12 * q_alpha) / det + damping * (j21 * alpha_dot + j22 * beta_dot)
    return InverseDynamics(f1, f2, condition, condition <= condition_limit)


ActuatorDynamics = tuple[float, float, float, float, float, float, float, float]


class DynamicsConstants(NamedTuple):
    """The model's numbers that `inverse_dynamics_flat` reads, as one flat tuple: the
    per-cycle path unpacks them in one step instead of a dozen attribute and tuple
    look-ups. Built once per model by `dynamics_constants`."""

    p1x: float  # platform joint 1 in S (m)
    p1y: float
    p1z: float
    b1x: float  # base joint 1 in F (m)
    b1y: float
    b1z: float
    p2x: float
    p2y: float
    p2z: float
    b2x: float
    b2y: float
    b2z: float
    transverse_kg_m2: float  # A
    axial_kg_m2: float  # C
    transverse_less_axial_kg_m2: float  # A - C (the same float joint_space_terms forms)
    gx: float  # gravity in F (m/s^2)
    gy: float
    gz: float
    mass_moment_kg_m: float  # K
    neg_mass_moment_kg_m: float  # -K (negation is exact)
    damping_n_s_per_m: float


def dynamics_constants(model: RigModel) -> DynamicsConstants:
    a, c = model.inertia_transverse_o_kg_m2, model.inertia_axial_o_kg_m2
    k = model.mass_moment_kg_m
    return DynamicsConstants(
        *model.platform_joint_1_m,
        *model.base_joint_1_m,
        *model.platform_joint_2_m,
        *model.base_joint_2_m,
        a,
        c,
        a - c,
        *model.gravity_m_s2,
        k,
        -k,
        model.damping_n_s_per_m,
    )


def inverse_dynamics_flat(
    constants: DynamicsConstants,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    alpha_ddot: float,
    beta_ddot: float,
) -> ActuatorDynamics:
    """`inverse_dynamics` for the per-cycle path, as plain floats: (d1, d2) in m, the
    actuator Jacobian (j11, j12, j21, j22) in m/rad and the active forces (f1, f2) in N.

    The same arithmetic as `joint_space_terms` (with `_one_actuator` for each actuator)
    and `forces_from_terms`, operation for operation, in one frame and on the model's
    numbers unpacked from `dynamics_constants(model)` at once: no call per actuator, no
    tuple of terms in between, no NamedTuple and no condition number (a caller that needs
    it has the Jacobian: `condition_number_2x2(j11, j12, j21, j22)`). The control law
    calls it three times a cycle. tests/test_dynamics.py holds it to those functions bit
    for bit. The forces are NaN where the Jacobian is singular, as there.
    """
    (
        p1x, p1y, p1z, b1x, b1y, b1z, p2x, p2y, p2z, b2x, b2y, b2z,
        a, c, a_less_c, gx, gy, gz, k, neg_k, damping,
    ) = constants  # fmt: skip
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    # _one_actuator for actuator 1, then 2 (its comments say what each line is), the
    # joint's F coordinates (x_f, z_f) formed once: -sb px + cb rz is cb rz - sb px to
    # the bit (IEEE addition commutes, and negating a product is exact)
    ry = ca * p1y - sa * p1z
    rz = sa * p1y + ca * p1z
    x_f = cb * p1x + sb * rz
    z_f = cb * rz - sb * p1x
    ux = x_f - b1x
    uy = ry - b1y
    uz = z_f - b1z
    d1 = math.sqrt(ux * ux + uy * uy + uz * uz)
    j11 = (ux * sb * ry - uy * rz + uz * cb * ry) / d1
    j12 = (ux * z_f - uz * x_f) / d1
    ry = ca * p2y - sa * p2z
    rz = sa * p2y + ca * p2z
    x_f = cb * p2x + sb * rz
    z_f = cb * rz - sb * p2x
    ux = x_f - b2x
    uy = ry - b2y
    uz = z_f - b2z
    d2 = math.sqrt(ux * ux + uy * uy + uz * uz)
    j21 = (ux * sb * ry - uy * rz + uz * cb * ry) / d2
    j22 = (ux * z_f - uz * x_f) / d2
    det = j11 * j22 - j21 * j12
    if det == 0.0:
        return d1, d2, j11, j12, j21, j22, math.nan, math.nan
    coupling = a_less_c * sa * ca
    # joint_space_terms' free generalized forces, then forces_from_terms' solve
    free_alpha = neg_k * (gx * sb * sa + gy * ca + gz * cb * sa) - coupling * beta_dot * beta_dot
    free_beta = k * ca * (gx * cb - gz * sb) + 2.0 * coupling * alpha_dot * beta_dot
    q_alpha = a * alpha_ddot - free_alpha
    q_beta = (a * ca * ca + c * sa * sa) * beta_ddot - free_beta
    return (
        d1,
        d2,
        j11,
        j12,
        j21,
        j22,
        (j22 * q_alpha - j21 * q_beta) / det + damping * (j11 * alpha_dot + j12 * beta_dot),
        (j11 * q_beta - j12 * q_alpha) / det + damping * (j21 * alpha_dot + j22 * beta_dot),
    )


def moment_about_o(
    model: RigModel,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    alpha_ddot: float,
    beta_ddot: float,
) -> Vec3:
    """M_O of eq. (16), dH_O/dt + omega x H_O, in S coordinates (N*m).

    This is the moment the actuators, gravity and the joint must apply together for the
    motion; its z'' component is the paper's "moment on z''".
    """
    sa, ca = math.sin(alpha), math.cos(alpha)
    a, c = model.inertia_transverse_o_kg_m2, model.inertia_axial_o_kg_m2
    w1, w2, w3 = alpha_dot, beta_dot * ca, -beta_dot * sa
    dw1 = alpha_ddot
    dw2 = beta_ddot * ca - alpha_dot * beta_dot * sa
    dw3 = -beta_ddot * sa - alpha_dot * beta_dot * ca
    return (a * dw1 + (c - a) * w2 * w3, a * dw2 + (a - c) * w1 * w3, c * dw3)


def applied_moment(
    model: RigModel,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    force_1_n: float,
    force_2_n: float,
) -> np.ndarray:
    """tau of eq. (24): moment about O of gravity and both actuators, in S (N*m).

    Built literally from eqs. (17), (19)-(24) with cross products, so the tests can
    hold the generalized-force form of `forward_dynamics` against it.
    """
    points = platform_points(model, alpha, beta)
    rotation = rotation_base_from_platform(alpha, beta)
    omega_f = rotation @ np.array(platform_angular_velocity(alpha, alpha_dot, beta_dot))
    g = np.array(model.gravity_m_s2)
    total = np.cross(points.platform_cm, model.platform_mass_kg * g)
    total += np.cross(points.load_cm, model.load_mass_kg * g)
    joints = (
        (points.base_joint_1, points.platform_joint_1, force_1_n),
        (points.base_joint_2, points.platform_joint_2, force_2_n),
    )
    for base, tip, active in joints:
        axis = tip - base
        length = float(np.linalg.norm(axis))
        unit = axis / length
        # rate of extension: velocity of the tip (omega x r, in F) along the axis
        d_dot = float(unit @ np.cross(omega_f, tip))
        magnitude = active - model.damping_n_s_per_m * d_dot
        total += np.cross(tip, unit * magnitude)
    return rotation.T @ total


def joint_reaction(
    model: RigModel,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    alpha_ddot: float,
    beta_ddot: float,
    force_1_n: float,
    force_2_n: float,
) -> float:
    """M_J of eq. (18) (N*m): the universal joint's reaction about z' that closes eq. (17).

    The reaction vector in S is M_J (0, sin alpha, cos alpha); this returns its magnitude
    M_J as the projection of M_O - tau on that unit vector.
    """
    residual = np.array(
        moment_about_o(model, alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot)
    ) - applied_moment(model, alpha, beta, alpha_dot, beta_dot, force_1_n, force_2_n)
    return float(residual[1] * math.sin(alpha) + residual[2] * math.cos(alpha))


def angular_momentum_about_o(
    model: RigModel, alpha: float, alpha_dot: float, beta_dot: float
) -> Vec3:
    """H_O of eq. (15) in S (kg*m^2/s): H_P + r_P x G_P + H_L + r_L x G_L, body by body."""
    w1, w2, w3 = platform_angular_velocity(alpha, alpha_dot, beta_dot)
    hx = hy = hz = 0.0
    for mass, distance, transverse, axial in _bodies(model):
        # G = m v with v = omega x r, r = (0, 0, l) (eqs. 6, 8, 14); r x G has no z part
        gx, gy = mass * w2 * distance, -mass * w1 * distance
        hx += transverse * w1 - distance * gy
        hy += transverse * w2 + distance * gx
        hz += axial * w3
    return (hx, hy, hz)


def _bodies(model: RigModel) -> tuple[tuple[float, float, float, float], ...]:
    """(mass, distance of the centre of mass along z'', I1, I3) of platform and load."""
    return (
        (
            model.platform_mass_kg,
            model.platform_cm_m,
            model.platform_inertia_transverse_kg_m2,
            model.platform_inertia_axial_kg_m2,
        ),
        (
            model.load_mass_kg,
            model.load_cm_m,
            model.load_inertia_transverse_kg_m2,
            model.load_inertia_axial_kg_m2,
        ),
    )


def mechanical_energy(
    model: RigModel, alpha: float, beta: float, alpha_dot: float, beta_dot: float
) -> float:
    """Kinetic plus gravitational potential energy of platform and load (J).

    Computed body by body from eqs. (6)-(8), (11)-(14) (v = omega x r), not from the
    mass matrix of the equations of motion, so that conservation tests check one
    against the other.
    """
    w1, w2, w3 = platform_angular_velocity(alpha, alpha_dot, beta_dot)
    g = model.gravity_m_s2
    total = 0.0
    for mass, distance, transverse, axial in _bodies(model):
        # v = omega x (0, 0, l) in S
        vx, vy = w2 * distance, -w1 * distance
        spin = transverse * (w1 * w1 + w2 * w2) + axial * w3 * w3
        total += 0.5 * (mass * (vx * vx + vy * vy) + spin)
        r = point_in_base(alpha, beta, (0.0, 0.0, distance))
        total -= mass * (r[0] * g[0] + r[1] * g[1] + r[2] * g[2])
    return total
