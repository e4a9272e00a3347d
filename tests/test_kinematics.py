"""Kinematics against identities and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.kinematics import (
    actuator_geometry,
    actuator_lengths,
    actuator_rates,
    alpha_beta_from_theta_phi,
    cone_motion,
    in_workspace,
    jacobian_condition_number,
    platform_angular_velocity,
    platform_axis,
    platform_points,
    point_in_base,
    reachable_angle_bounds,
    rotation_base_from_platform,
    theta_phi_from_alpha_beta,
    workspace_violation,
)
from tests.conftest import random_workspace_states

angles = st.floats(-1.2, 1.2)


def test_both_actuators_are_248_mm_at_the_centre(model):
    d1, d2 = actuator_lengths(model, 0.0, 0.0)
    assert d1 * 1e3 == pytest.approx(248.0, abs=0.05)
    assert d2 * 1e3 == pytest.approx(248.0, abs=0.05)


@given(angles, angles)
def test_rotation_is_proper_and_matches_point_transform(alpha, beta):
    rot = rotation_base_from_platform(alpha, beta)
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-14)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-14)
    p = (0.1, -0.2, 0.3)
    assert np.allclose(point_in_base(alpha, beta, p), rot @ np.array(p), atol=1e-15)
    assert np.allclose(platform_axis(alpha, beta), rot[:, 2], atol=1e-15)


@given(angles, angles, st.floats(-3, 3), st.floats(-3, 3))
def test_angular_velocity_matches_rotation_rate(alpha, beta, alpha_dot, beta_dot):
    """skew(omega_S) = T_SF dT_FS/dt: checks eq. (5) as corrected in docs/design.md."""
    h = 1e-6
    rot_plus = rotation_base_from_platform(alpha + h * alpha_dot, beta + h * beta_dot)
    rot_minus = rotation_base_from_platform(alpha - h * alpha_dot, beta - h * beta_dot)
    rate = (rot_plus - rot_minus) / (2 * h)
    skew = rotation_base_from_platform(alpha, beta).T @ rate
    omega_fd = (skew[2, 1], skew[0, 2], skew[1, 0])
    assert np.allclose(platform_angular_velocity(alpha, alpha_dot, beta_dot), omega_fd, atol=1e-8)


def test_jacobian_matches_finite_differences(model):
    h = 1e-6
    for alpha, beta, _, _ in random_workspace_states(model, 200, seed=11):
        g = actuator_geometry(model, alpha, beta)
        da = np.subtract(
            actuator_lengths(model, alpha + h, beta), actuator_lengths(model, alpha - h, beta)
        )
        db = np.subtract(
            actuator_lengths(model, alpha, beta + h), actuator_lengths(model, alpha, beta - h)
        )
        assert g.dd1_dalpha == pytest.approx(da[0] / (2 * h), abs=1e-9)
        assert g.dd2_dalpha == pytest.approx(da[1] / (2 * h), abs=1e-9)
        assert g.dd1_dbeta == pytest.approx(db[0] / (2 * h), abs=1e-9)
        assert g.dd2_dbeta == pytest.approx(db[1] / (2 * h), abs=1e-9)


def test_actuator_rates_match_lengths_along_a_path(model):
    """d_dot = J q_dot against the time derivative of d along a cone motion."""
    h = 1e-6
    for phi in np.linspace(0, 2 * math.pi, 37):
        m = cone_motion(0.3, phi, 1.7)
        plus = cone_motion(0.3, phi + 1.7 * h, 1.7)
        minus = cone_motion(0.3, phi - 1.7 * h, 1.7)
        fd = np.subtract(
            actuator_lengths(model, plus.alpha, plus.beta),
            actuator_lengths(model, minus.alpha, minus.beta),
        ) / (2 * h)
        rates = actuator_rates(model, m.alpha, m.beta, m.alpha_dot, m.beta_dot)
        assert np.allclose(rates, fd, atol=1e-8)


def test_lengths_are_distances_between_the_named_points(model):
    for alpha, beta, _, _ in random_workspace_states(model, 20, seed=3):
        pts = platform_points(model, alpha, beta)
        d1 = np.linalg.norm(pts.platform_joint_1 - pts.base_joint_1)
        d2 = np.linalg.norm(pts.platform_joint_2 - pts.base_joint_2)
        assert actuator_lengths(model, alpha, beta) == pytest.approx((d1, d2), abs=1e-15)
        # P, L and C stay on the platform axis at their distances from O
        for point, dist in ((pts.platform_cm, model.platform_cm_m), (pts.load_cm, model.load_cm_m)):
            assert np.linalg.norm(point) == pytest.approx(dist, abs=1e-15)
            assert np.allclose(point / dist, platform_axis(alpha, beta), atol=1e-15)


def test_jacobian_is_well_conditioned_inside_the_workspace(model):
    worst = max(
        jacobian_condition_number(actuator_geometry(model, a, b))
        for a, b, _, _ in random_workspace_states(model, 500, seed=5)
    )
    assert 1.0 <= worst < 2.0


@given(st.floats(0.0, 1.5), st.floats(-math.pi + 1e-9, math.pi))
def test_theta_phi_round_trip(theta, phi):
    alpha, beta = alpha_beta_from_theta_phi(theta, phi)
    assert math.cos(theta) == pytest.approx(math.cos(alpha) * math.cos(beta), abs=1e-12)
    theta2, phi2 = theta_phi_from_alpha_beta(alpha, beta)
    assert theta2 == pytest.approx(theta, abs=1e-9)
    if theta > 1e-6:
        assert math.remainder(phi2 - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-7)


def test_phi_convention_from_minus_y_towards_plus_x():
    # phi = 0: the axis leans towards -y, which is a positive alpha (rotation about x')
    alpha, beta = alpha_beta_from_theta_phi(0.2, 0.0)
    assert (alpha, beta) == pytest.approx((0.2, 0.0))
    assert platform_axis(alpha, beta)[1] < 0
    # phi = pi/2: towards +x, a positive beta (rotation about y)
    alpha, beta = alpha_beta_from_theta_phi(0.2, math.pi / 2)
    assert (alpha, beta) == pytest.approx((0.0, 0.2), abs=1e-15)
    assert platform_axis(alpha, beta)[0] > 0


@pytest.mark.parametrize("phi_ddot", [0.0, 0.8])
def test_cone_motion_rates_match_finite_differences(phi_ddot):
    theta, phi_dot, h = math.radians(80.0), 1.3, 1e-5

    def at(t):
        return cone_motion(
            theta, 0.4 + phi_dot * t + 0.5 * phi_ddot * t * t, phi_dot + phi_ddot * t, phi_ddot
        )

    for t in np.linspace(0.0, 5.0, 41):
        m, plus, minus = at(t), at(t + h), at(t - h)
        assert m.alpha_dot == pytest.approx(
            (plus.alpha - minus.alpha) / (2 * h), rel=1e-7, abs=1e-6
        )
        assert m.beta_dot == pytest.approx((plus.beta - minus.beta) / (2 * h), rel=1e-7, abs=1e-6)
        assert m.alpha_ddot == pytest.approx(
            (plus.alpha_dot - minus.alpha_dot) / (2 * h), rel=1e-7, abs=1e-5
        )
        assert m.beta_ddot == pytest.approx(
            (plus.beta_dot - minus.beta_dot) / (2 * h), rel=1e-7, abs=1e-5
        )
        # the axis stays on the cone
        assert theta_phi_from_alpha_beta(m.alpha, m.beta)[0] == pytest.approx(theta, abs=1e-12)


def test_workspace_check_names_actuator_and_limit(model):
    assert in_workspace(model, 0.0, 0.0)
    assert in_workspace(model, 0.0, 0.0, margin_m=0.049)
    assert not in_workspace(model, 0.0, 0.0, margin_m=0.051)  # 248 mm is 50 mm from both limits
    # a large positive beta extends actuator 1 (it sits on -x and drives beta)
    reason = workspace_violation(model, 0.0, 0.7)
    assert reason is not None and "actuator 1" in reason and "above the stroke maximum" in reason
    reason = workspace_violation(model, 0.0, -0.7)
    assert reason is not None and "actuator 1" in reason and "below the stroke minimum" in reason
    # and a negative alpha extends actuator 2
    reason = workspace_violation(model, -0.7, 0.0)
    assert reason is not None and "actuator 2" in reason and "above" in reason
    assert workspace_violation(model, math.nan, 0.0) is not None


def _scanned_bounds(model, step_rad=0.02, span_rad=1.5):
    """The pose-by-pose scan `reachable_angle_bounds` was (the reference its numpy
    pass is held to): None where no grid pose lies within the strokes."""
    count = round(span_rad / step_rad)
    grid = [k * step_rad for k in range(-count, count + 1)]
    reach = [-1.0, -1.0]
    for alpha in grid:
        for beta in grid:
            d1, d2 = actuator_lengths(model, alpha, beta)
            inside = model.stroke_min_m <= d1 <= model.stroke_max_m
            if inside and model.stroke_min_m <= d2 <= model.stroke_max_m:
                reach[0] = max(reach[0], abs(alpha))
                reach[1] = max(reach[1], abs(beta))
    return None if reach[0] < 0.0 else (reach[0] + step_rad, reach[1] + step_rad)


def _varied_models(model):
    """The shipped rig, its strokes shortened and lengthened, joints moved, a coarser
    and a finer grid: bounds set by either actuator, either axis, and other steps."""
    yield model, 0.02
    for low, high in ((0.20, 0.30), (0.24, 0.26), (0.2475, 0.2485), (0.10, 0.40)):
        yield model._replace(stroke_min_m=low, stroke_max_m=high), 0.02
    px, py, pz = model.platform_joint_1_m
    yield model._replace(platform_joint_1_m=(px * 1.3, py, pz * 0.9)), 0.02
    bx, by, bz = model.base_joint_2_m
    yield model._replace(base_joint_2_m=(bx, by * 1.1, bz - 0.01)), 0.05
    yield model, 0.013


def test_reachable_bounds_are_the_pose_by_pose_scans_to_the_bit(model):
    """The numpy pass gives the bounds of the scan with `actuator_lengths` exactly
    (same lengths to the bit: math's sines, the same operations in the same order)."""
    seen = set()
    for varied, step in _varied_models(model):
        expected = _scanned_bounds(varied, step)
        if expected is None or max(expected) - step >= 1.5:
            with pytest.raises(ValueError):
                reachable_angle_bounds.__wrapped__(varied, step)
        else:
            assert reachable_angle_bounds.__wrapped__(varied, step) == expected
        seen.add(expected)
    assert len(seen) >= 6  # the variations did move the bounds


def test_reachable_bounds_refuse_a_geometry_that_cannot_hold_the_platform(model):
    nowhere = model._replace(stroke_min_m=0.5, stroke_max_m=0.6)
    with pytest.raises(ValueError, match=r"no pose of the grid .* lies within the strokes"):
        reachable_angle_bounds.__wrapped__(nowhere)
    everywhere = model._replace(stroke_min_m=0.0, stroke_max_m=10.0)
    with pytest.raises(ValueError, match="the grid's edge"):
        reachable_angle_bounds.__wrapped__(everywhere)


def test_the_grids_lengths_are_actuator_lengths_to_the_bit(model):
    from rig.kinematics import _grid_lengths

    grid = [k * 0.02 for k in range(-75, 76)]
    d1, d2 = _grid_lengths(model, grid)
    for i, alpha in enumerate(grid):
        for j, beta in enumerate(grid):
            assert (d1[i, j], d2[i, j]) == actuator_lengths(model, alpha, beta), (alpha, beta)
