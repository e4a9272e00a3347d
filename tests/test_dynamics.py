"""Equations of motion against invariants: energy, Euler's law, inverse of forward."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from rig.dynamics import (
    angular_momentum_about_o,
    applied_moment,
    dynamics_constants,
    forces_from_terms,
    forward_dynamics,
    inverse_dynamics,
    inverse_dynamics_flat,
    joint_reaction,
    joint_space_terms,
    mechanical_energy,
    moment_about_o,
)
from rig.integrate import constant_forces, rigid_body, rk4_step
from rig.kinematics import actuator_geometry, actuator_lengths, actuator_rates, cone_motion
from tests.conftest import random_workspace_states


@pytest.fixture
def undamped(model):
    return model._replace(damping_n_s_per_m=0.0)


@pytest.mark.parametrize(
    "start", [(0.1, -0.15, 0.8, -0.6), (-0.3, 0.25, -1.5, 2.0), (0.0, 0.0, 0.0, 1e-3)]
)
def test_energy_is_conserved_without_force_or_damping(undamped, start):
    """2 s of fixed-step RK4 from a moving start: E(t) stays within 1e-9 of E(0).

    The platform is an inverted pendulum, so it falls and swings through large angles:
    the coupling terms that the printed eqs. (25)-(26) get wrong are exercised hard.
    """
    derivative = rigid_body(undamped, constant_forces(0.0, 0.0))
    step, state = 1e-4, start
    e0 = mechanical_energy(undamped, *state)
    scale = abs(e0)
    worst = 0.0
    for k in range(20000):
        state = rk4_step(derivative, k * step, state, step)
        worst = max(worst, abs(mechanical_energy(undamped, *state) - e0))
    assert abs(state[0]) + abs(state[1]) > 1.0, "the motion should have gone far from the start"
    assert worst / scale < 1e-9


def test_printed_equation_25_would_not_conserve_energy(undamped):
    """The check has teeth: the printed (25) (no sin a cos a on b_dot^2) drifts at once."""
    a, c = undamped.inertia_transverse_o_kg_m2, undamped.inertia_axial_o_kg_m2

    def printed(t, state):
        alpha, beta, ad, bd = state
        add, bdd = forward_dynamics(undamped, alpha, beta, ad, bd, 0.0, 0.0)
        # replace our coupling term by the printed one
        add += ((a - c) * math.sin(alpha) * math.cos(alpha) - (a - c)) * bd * bd / a
        return (ad, bd, add, bdd)

    state, step = (0.1, -0.15, 0.8, -0.6), 1e-4
    e0 = mechanical_energy(undamped, *state)
    for k in range(2000):
        state = rk4_step(printed, k * step, state, step)
    assert abs(mechanical_energy(undamped, *state) - e0) / abs(e0) > 1e-3


def test_power_balance_with_forces_and_damping(model):
    """E(t) - E(0) equals the work of the actuator force magnitudes f = F - b_a d_dot."""
    forces = (40.0, -25.0)

    def deriv(x):
        alpha, beta, ad, bd, _work = x
        add, bdd = forward_dynamics(model, alpha, beta, ad, bd, *forces)
        d1dot, d2dot = actuator_rates(model, alpha, beta, ad, bd)
        power = sum(
            (f - model.damping_n_s_per_m * r) * r
            for f, r in zip(forces, (d1dot, d2dot), strict=True)
        )
        return np.array([ad, bd, add, bdd, power])

    x, h = np.array([0.05, -0.02, 0.3, 0.1, 0.0]), 1e-4
    e0 = mechanical_energy(model, *x[:4])
    for _ in range(3000):
        k1 = deriv(x)
        k2 = deriv(x + 0.5 * h * k1)
        k3 = deriv(x + 0.5 * h * k2)
        k4 = deriv(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    gained = mechanical_energy(model, *x[:4]) - e0
    assert abs(gained) > 0.1  # a real exchange of energy took place
    assert gained == pytest.approx(x[4], rel=1e-9)


def test_inverse_of_forward_returns_the_forces(model):
    rng = random.Random(7)
    for state in random_workspace_states(model, 1000, seed=1):
        forces = (rng.uniform(-300, 300), rng.uniform(-300, 300))
        accel = forward_dynamics(model, *state, *forces)
        result = inverse_dynamics(model, *state, *accel)
        assert result.well_conditioned
        error = math.hypot(result.force_1_n - forces[0], result.force_2_n - forces[1])
        assert error <= 1e-9 * math.hypot(*forces)


def test_forward_of_inverse_returns_the_accelerations(model):
    rng = random.Random(8)
    for state in random_workspace_states(model, 300, seed=2):
        accel = (rng.uniform(-50, 50), rng.uniform(-50, 50))
        result = inverse_dynamics(model, *state, *accel)
        again = forward_dynamics(model, *state, result.force_1_n, result.force_2_n)
        assert np.allclose(again, accel, rtol=1e-9, atol=1e-9)


def test_euler_law_holds_in_three_dimensions(model):
    """With forward-dynamics accelerations, M_O - tau (eq. 24, by cross products) is
    exactly a reaction along (0, sin a, cos a): the closed form agrees with eq. (17)."""
    rng = random.Random(9)
    for alpha, beta, ad, bd in random_workspace_states(model, 200, seed=4):
        forces = (rng.uniform(-100, 100), rng.uniform(-100, 100))
        accel = forward_dynamics(model, alpha, beta, ad, bd, *forces)
        m_o = np.array(moment_about_o(model, alpha, beta, ad, bd, *accel))
        tau = applied_moment(model, alpha, beta, ad, bd, *forces)
        m_j = joint_reaction(model, alpha, beta, ad, bd, *accel, *forces)
        reaction = m_j * np.array([0.0, math.sin(alpha), math.cos(alpha)])
        scale = np.linalg.norm(tau) + np.linalg.norm(m_o)
        assert np.linalg.norm(m_o - tau - reaction) <= 1e-12 * scale


def test_moment_is_rate_of_angular_momentum(model):
    """M_O = dH_O/dt + omega x H_O (eq. 16), dH_O/dt by finite differences of eq. (15)."""
    h = 1e-5
    for phi in np.linspace(0.0, 2 * math.pi, 25):
        m = cone_motion(0.5, phi, 1.3)
        hp = np.array(
            angular_momentum_about_o(model, *_alpha_rates(cone_motion(0.5, phi + 1.3 * h, 1.3)))
        )
        hm = np.array(
            angular_momentum_about_o(model, *_alpha_rates(cone_motion(0.5, phi - 1.3 * h, 1.3)))
        )
        h_o = np.array(angular_momentum_about_o(model, *_alpha_rates(m)))
        omega = np.array(
            [m.alpha_dot, m.beta_dot * math.cos(m.alpha), -m.beta_dot * math.sin(m.alpha)]
        )
        expected = (hp - hm) / (2 * h) + np.cross(omega, h_o)
        assert np.allclose(moment_about_o(model, *m), expected, atol=1e-7)


def _alpha_rates(m):
    return m.alpha, m.alpha_dot, m.beta_dot


def test_damping_opposes_motion(model):
    """Same state and command, with and without damping: damping removes power."""
    undamped = model._replace(damping_n_s_per_m=0.0)
    for state in random_workspace_states(model, 100, seed=6):
        with_damping = np.array(forward_dynamics(model, *state, 10.0, -5.0))
        without = np.array(forward_dynamics(undamped, *state, 10.0, -5.0))
        # the damping's generalized force -b J^T J q_dot does negative power
        mass = np.diag([model.inertia_transverse_o_kg_m2, 0.0])
        mass[1, 1] = (
            model.inertia_transverse_o_kg_m2 * math.cos(state[0]) ** 2
            + model.inertia_axial_o_kg_m2 * math.sin(state[0]) ** 2
        )
        power = (mass @ (with_damping - without)) @ np.array(state[2:])
        assert power < 0


def test_singular_jacobian_is_reported_not_raised(model):
    flat = model._replace(
        platform_joint_2_m=model.platform_joint_1_m, base_joint_2_m=model.base_joint_1_m
    )
    result = inverse_dynamics(flat, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)
    assert not result.well_conditioned
    assert math.isinf(result.condition_number)
    assert math.isnan(result.force_1_n) and math.isnan(result.force_2_n)


def test_ill_conditioning_is_flagged_against_the_limit(model):
    ok = inverse_dynamics(model, 0.1, 0.1, 0.0, 0.0, 1.0, 1.0)
    assert ok.well_conditioned and ok.condition_number < 2.0
    strict = inverse_dynamics(model, 0.1, 0.1, 0.0, 0.0, 1.0, 1.0, condition_limit=1.0)
    assert not strict.well_conditioned
    assert (strict.force_1_n, strict.force_2_n) == (ok.force_1_n, ok.force_2_n)


def test_gravity_alone_tips_the_platform_outwards(model):
    """Inverted pendulum: at rest, off-centre, gravity accelerates the tilt away from 0."""
    alpha_ddot, beta_ddot = forward_dynamics(model, 0.1, -0.2, 0.0, 0.0, 0.0, 0.0)
    assert alpha_ddot > 0 and beta_ddot < 0
    # and at the centre nothing moves without force
    assert forward_dynamics(model, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)


def test_the_per_cycle_inverse_dynamics_is_the_reference_bit_for_bit(model):
    """`inverse_dynamics_flat` (the control law's path, three a cycle) against
    `joint_space_terms` + `forces_from_terms` (and `inverse_dynamics`) over seeded states
    across the workspace, rates to 3 rad/s, accelerations to 200 rad/s^2, with and
    without damping: the same lengths, Jacobian and forces to the last bit. So is
    `actuator_lengths` (the safety's, once a cycle) to `actuator_geometry`."""
    rng = random.Random(15)
    for m in (model, model._replace(damping_n_s_per_m=0.0)):
        for alpha, beta, alpha_dot, beta_dot in random_workspace_states(m, 400, seed=15):
            accel = (rng.uniform(-200.0, 200.0), rng.uniform(-200.0, 200.0))
            flat = inverse_dynamics_flat(
                dynamics_constants(m), alpha, beta, alpha_dot, beta_dot, *accel
            )
            terms = joint_space_terms(m, alpha, beta, alpha_dot, beta_dot)
            forces = forces_from_terms(terms, alpha_dot, beta_dot, *accel, m.damping_n_s_per_m)
            assert flat == (*terms[:6], forces.force_1_n, forces.force_2_n)
            reference = inverse_dynamics(m, alpha, beta, alpha_dot, beta_dot, *accel)
            assert flat[6:] == (reference.force_1_n, reference.force_2_n)
            assert actuator_lengths(m, alpha, beta) == actuator_geometry(m, alpha, beta)[:2]


def test_the_per_cycle_inverse_dynamics_is_nan_where_the_reference_is(model):
    """A singular Jacobian (both actuators on one line): NaN forces, as the reference's."""
    collinear = model._replace(
        platform_joint_2_m=model.platform_joint_1_m, base_joint_2_m=model.base_joint_1_m
    )
    forces = inverse_dynamics_flat(dynamics_constants(collinear), 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)[6:]
    assert all(math.isnan(f) for f in forces)
