"""The control laws: computed torque realized through flow-controlled actuators.

Computed torque asks for the joint acceleration

    q_ddot_cmd = q_ddot_ref + kd (q_dot_ref - q_dot) + kp (q_ref - q).

A servovalve does not set a force, it sets a flow, i.e. an actuator velocity (with the
oil's compliance between the two). So the law is realized through its integral: the
actuator velocity command is

    q_dot_cmd = q_dot_ref(t + lead) + kd e + kp * integral(e),

whose derivative is q_ddot_cmd, and the spool is found by inverting the valve and
cylinder model: the flow for that velocity, plus the oil compression that the rate of
change of force needs (the trajectory's jerk gives it), at the load pressure that
the rig's inverse dynamics demand for q_ddot_cmd. The inverse dynamics thus set the
valve's operating point (its flow gain falls with load pressure) and its force-rate
feedforward; the kinematic feedforward q_dot_ref is taken `valve_lead_s` ahead to
make up for the spool's lag.

The PD law, the baseline, is the same loop with every feedforward removed:
q_dot_cmd = kd e + kp * integral(e), the valve inverted at zero load.

The robust law (`ControlLaw.ROBUST`, the rig's) is computed torque made to hold the
plant as it is, not only the model (README "The control law" has its tuning and the
envelope it holds):

- feedback low-pass: kd e + kp * integral(e) passes a 2nd-order low-pass
  (`feedback_lowpass_hz`, damping 0.7), so the feedback does not drive the ~50 Hz oil
  column that the estimate sees through 60-90 degrees of lag;
- pressure feedback (ΔP stabilization): each valve's flow loses
  K * highpass(ΔP_measured - F_demanded / A): a leak the controller makes, which damps
  the oil column wherever the valve sits (a critically lapped valve adds none at null).
  ΔP arrives one SYNC old and is extrapolated `lead_periods` ahead; the high-pass
  leaves the static load to the feedforward and the integral. K = zeta w_h V0 / beta
  adds the damping ratio zeta to the column at mid-stroke (`pressure_feedback_gain`);
- the valve is inverted at the measured load pressure (not the demanded one): its flow
  gain falls with the load it really carries;
- valve adaptation: per valve, recursive least squares fits the actuator velocity to
  g * kv * x + g * b * kv (x the spool commanded, kv the model's velocity per unit
  opening at the measured load), both sides low-passed alike; it learns only while
  the actuator moves (`min_velocity_m_s`: at rest the null is not observable), forgets
  over `time_constant_s`, and keeps g within `gain_bounds`, b within `max_null`. The
  flow command is divided by g; the null b is reported, the integral removes it.

Without chamber pressures (`load_pressures_pa` None: a valve's stream went quiet for
the pressure timeout, and PRESSURE_TIMEOUT's stop is running) the robust law is
computed torque with the low-pass: no pressure feedback, the valve inverted at the
demanded force, the adaptation frozen. When they come back the pressure feedback's
filters start afresh (no step into the high-pass).

Anti-windup: the integral is bounded (kp * integral within `integral_limit_rad_s`)
and does not grow while a spool it drives is saturated in the same direction.
Pure functions of explicit state and parameters; `ControlLawState` holds the integral,
the robust law's filter states and its valve estimates.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from controller.trajectory.reference import Reference
from rig.config import ControlLaw, ControllerConfig
from rig.dynamics import (
    JACOBIAN_CONDITION_LIMIT,
    JointSpaceTerms,
    inverse_dynamics_flat,
    joint_space_terms,
)
from rig.hydraulics import HydraulicParams, chamber_volumes
from rig.kinematics import condition_number_2x2
from rig.model import RigModel


class ControlOutput(NamedTuple):
    spool_1: float  # commanded spool, fraction of full opening, in [-1, 1]
    spool_2: float
    force_1_n: float  # demanded actuator force (active, N)
    force_2_n: float
    accel_alpha: float  # the commanded joint acceleration, rad/s^2 (the estimator's input)
    accel_beta: float
    saturated_1: bool
    saturated_2: bool
    well_conditioned: bool


def spool_for_flow(
    hp: HydraulicParams, flow_m3_s: float, force_n: float, supply_pa: float, min_drop_pa: float
) -> float:
    """The spool opening (unclamped) that passes `flow` while the piston delivers `force`.

    Inverts the steady flow through the two open edges of a critically lapped valve:
    each edge drops (p_s - p_t -/+ F/A) / 2, never taken below min_drop_pa / 2 (near
    saturation the inverse would otherwise ask for an infinite opening).
    """
    load_pa = force_n / hp.piston_area_m2
    available = supply_pa - hp.tank_pressure_pa
    drop = 0.5 * (available - load_pa if flow_m3_s >= 0.0 else available + load_pa)
    drop = max(drop, 0.5 * min_drop_pa)
    return flow_m3_s / (hp.valve_flow_gain_m3_s_per_sqrt_pa * math.sqrt(drop))


def compression_flow(hp: HydraulicParams, length_m: float, force_rate_n_s: float) -> float:
    """Flow (m^3/s) that compresses the oil for a rate of change of actuator force.

    With Q into A and out of B, p_L' = beta (Q - A v) (1/V_A + 1/V_B), so the extra
    flow for F' = A p_L' is F' / (A beta (1/V_A + 1/V_B)).
    """
    v_a, v_b = chamber_volumes(hp, length_m)
    return force_rate_n_s / (hp.piston_area_m2 * hp.bulk_modulus_pa * (1.0 / v_a + 1.0 / v_b))


def reference_force_rate(
    model: RigModel, ref: Reference, step_s: float = 1e-4
) -> tuple[float, float]:
    """d/dt of the inverse-dynamics forces along the reference (N/s), from its jerk.

    A directional difference: the reference state a short step ahead, by its own
    derivatives, against the reference now. Exact to O(step) for the smooth profiles
    ruckig produces; no feedback signal is differentiated.
    """
    (a, b), (ad, bd), (add, bdd), (jerk_a, jerk_b) = (
        ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
    )  # fmt: skip
    now = inverse_dynamics_flat(model, a, b, ad, bd, add, bdd)
    ahead = inverse_dynamics_flat(
        model,
        a + ad * step_s,
        b + bd * step_s,
        ad + add * step_s,
        bd + bdd * step_s,
        add + jerk_a * step_s,
        bdd + jerk_b * step_s,
    )
    return (ahead[6] - now[6]) / step_s, (ahead[7] - now[7]) / step_s


def actuator_space_masses(terms: JointSpaceTerms) -> tuple[float, float]:
    """The mass each actuator sees (kg): the diagonal of J^-T M J^-1 at `terms`'s pose."""
    j11, j12, j21, j22, m_alpha, m_beta = terms[2], terms[3], terms[4], terms[5], terms[6], terms[7]
    det = j11 * j22 - j12 * j21
    # J^-1 = [[j22, -j12], [-j21, j11]] / det; (J^-T M J^-1)_ii = sum_k M_k (J^-1)_ki^2
    m_1 = (m_alpha * j22 * j22 + m_beta * j21 * j21) / (det * det)
    m_2 = (m_alpha * j12 * j12 + m_beta * j11 * j11) / (det * det)
    return m_1, m_2


def mid_stroke_length_m(hp: HydraulicParams) -> float:
    return 0.5 * (hp.stroke_min_m + hp.stroke_max_m)


def oil_column_stiffness_n_m(hp: HydraulicParams, length_m: float) -> float:
    """The oil's spring on the piston with both ports closed: A^2 beta (1/V_A + 1/V_B)."""
    v_a, v_b = chamber_volumes(hp, length_m)
    return hp.piston_area_m2**2 * hp.bulk_modulus_pa * (1.0 / v_a + 1.0 / v_b)


def oil_column_frequency_rad_s(model: RigModel, hp: HydraulicParams) -> tuple[float, float]:
    """Each actuator's oil-column frequency at the centre pose, strokes mid-way (rad/s):
    its oil spring against the mass it sees, sqrt(k / m)."""
    terms = joint_space_terms(model, 0.0, 0.0, 0.0, 0.0)
    k = oil_column_stiffness_n_m(hp, mid_stroke_length_m(hp))
    m_1, m_2 = actuator_space_masses(terms)
    return math.sqrt(k / m_1), math.sqrt(k / m_2)


def pressure_feedback_gain(
    model: RigModel, hp: HydraulicParams, damping_ratio: float
) -> tuple[float, float]:
    """K (m^3/s per Pa) per valve that adds `damping_ratio` to its oil column.

    With Q = -K p_L into a piston of mass m: p_L' = c (Q - A v), c = beta (1/V_A + 1/V_B),
    m v' = A p_L, so s^2 + c K s + c A^2 / m = 0: w_h = A sqrt(c / m), zeta = c K / (2 w_h),
    K = 2 zeta w_h / c (= zeta w_h V0 / beta at mid-stroke, V_A = V_B = V0).
    """
    v_a, v_b = chamber_volumes(hp, mid_stroke_length_m(hp))
    c = hp.bulk_modulus_pa * (1.0 / v_a + 1.0 / v_b)
    w_1, w_2 = oil_column_frequency_rad_s(model, hp)
    return 2.0 * damping_ratio * w_1 / c, 2.0 * damping_ratio * w_2 / c


# the feedback low-pass's damping: flat to ~0.6 f_c, no overshoot worth the name
_LOWPASS_DAMPING = 0.7
# the adaptation's least-squares covariance: start (gain, gain * null) and its caps, so
# that a long excitation-free stretch (forgetting with nothing learnt) cannot wind it up
_ADAPT_P0 = (1.0, 1e-3)
_ADAPT_P_MAX = (10.0, 1e-2)


class ControlLawState:
    """The law's state: the integral of the tracking error per axis (rad*s), and the
    robust law's filters and valve estimates (per valve: index 0 = valve 1)."""

    def __init__(self) -> None:
        self.valve_gain = [1.0, 1.0]
        """The adapted flow-gain factor on the model's, per valve."""
        self.valve_null_flow = [0.0, 0.0]
        """The adapted null, as gain * bias (the least squares' second parameter)."""
        self.adapt_covariance = [[_ADAPT_P0[0], 0.0, _ADAPT_P0[1]] for _ in range(2)]
        """Per valve, the symmetric 2x2 covariance as (p00, p01, p11)."""
        self.pressure_gain: tuple[float, float] | None = None
        """`pressure_feedback_gain` of the rig this state serves, once first needed."""
        self.reset()

    @property
    def valve_null(self) -> tuple[float, float]:
        """The adapted null bias per valve, fraction of spool travel."""
        g, c = self.valve_gain, self.valve_null_flow
        return c[0] / g[0], c[1] / g[1]

    def reset(self) -> None:
        """A new hold (arm, reset): the integral and the filters start afresh; what was
        learnt of the valves is kept (it is the valves', not the hold's)."""
        self.integral_alpha = self.integral_beta = 0.0
        self.lowpass = [[0.0, 0.0], [0.0, 0.0]]  # per axis: output, its rate
        self.pressure_previous: list[float | None] = [None, None]  # the error x, last cycle
        self.highpass = [[0.0, 0.0], [0.0, 0.0]]  # per valve: last input, last output
        # per valve: the low-passed output (v) and regressors (kv x, kv), each [y, y']
        self.adapt_filters = [[[0.0, 0.0] for _ in range(3)] for _ in range(2)]
        self.last_spool = [0.0, 0.0]


def control(
    model: RigModel,
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ControlLawState,
    period_s: float,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    ref: Reference,
    supply_pa: float,
    load_pressures_pa: tuple[float, float] | None = None,
) -> ControlOutput:
    """One cycle of the law from the estimate (alpha, beta, rates) and the reference.

    `load_pressures_pa`: each actuator's measured p_A - p_B (Pa) as sampled at the last
    SYNC, or None when there are none (only the robust law uses them).

    Per cycle in plain floats (the reference's pairs unpacked once, the rig's physics
    through `inverse_dynamics_flat`): tests/test_control_law.py holds every law to the
    same law composed from rig.dynamics' reference functions.
    """
    if cfg.law is ControlLaw.ROBUST:
        return robust_control(
            model, hp, cfg, state, period_s, alpha, beta, alpha_dot, beta_dot, ref,
            supply_pa, load_pressures_pa,
        )  # fmt: skip
    kp, kd = cfg.kp_per_s2, cfg.kd_per_s
    (q_a, q_b), (qd_a, qd_b), (qdd_a, qdd_b), (jerk_a, jerk_b) = (
        ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
    )  # fmt: skip
    e_a, e_b = q_a - alpha, q_b - beta
    accel_a = qdd_a + kd * (qd_a - alpha_dot) + kp * e_a
    accel_b = qdd_b + kd * (qd_b - beta_dot) + kp * e_b
    feedforward = cfg.law is ControlLaw.COMPUTED_TORQUE

    # velocity command: the integral of the computed-torque acceleration
    integral_a, integral_b = _bounded_integral(cfg, state, e_a, e_b, period_s)
    rate_a = kd * e_a + kp * integral_a
    rate_b = kd * e_b + kp * integral_b
    if feedforward:
        lead = cfg.valve_lead_s
        rate_a += qd_a + lead * (qdd_a + 0.5 * lead * jerk_a)
        rate_b += qd_b + lead * (qdd_b + 0.5 * lead * jerk_b)

    d1, d2, j11, j12, j21, j22, force_1, force_2 = inverse_dynamics_flat(
        model, alpha, beta, alpha_dot, beta_dot, accel_a, accel_b
    )
    area = hp.piston_area_m2
    flow_1 = area * (j11 * rate_a + j12 * rate_b)
    flow_2 = area * (j21 * rate_a + j22 * rate_b)
    well_conditioned = True
    if feedforward:
        well_conditioned = condition_number_2x2(j11, j12, j21, j22) <= JACOBIAN_CONDITION_LIMIT
        if cfg.coulomb_compensation:
            friction_1, friction_2 = _coulomb_forces(hp, j11, j12, j21, j22, ref)
            force_1 += friction_1
            force_2 += friction_2
        rate_1, rate_2 = reference_force_rate(model, ref)
        flow_1 += compression_flow(hp, d1, rate_1)
        flow_2 += compression_flow(hp, d2, rate_2)
        if not (math.isfinite(force_1) and math.isfinite(force_2)):
            force_1 = force_2 = 0.0  # singular Jacobian: fall back to the unloaded valve
    else:
        force_1 = force_2 = 0.0  # the PD law inverts the valve at zero load
    spool_1 = spool_for_flow(hp, flow_1, force_1, supply_pa, cfg.min_valve_drop_pa)
    spool_2 = spool_for_flow(hp, flow_2, force_2, supply_pa, cfg.min_valve_drop_pa)
    spool_1, spool_2, saturated_1, saturated_2 = _saturate_and_keep_integral(
        state, j11, j12, j21, j22, spool_1, spool_2, e_a, e_b, integral_a, integral_b
    )
    return ControlOutput(
        spool_1,
        spool_2,
        force_1,
        force_2,
        accel_a,
        accel_b,
        saturated_1,
        saturated_2,
        well_conditioned,
    )


def robust_control(
    model: RigModel,
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ControlLawState,
    period_s: float,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    ref: Reference,
    supply_pa: float,
    load_pressures_pa: tuple[float, float] | None,
) -> ControlOutput:
    """One cycle of the robust law (module docstring); `control` with ControlLaw.ROBUST."""
    kp, kd = cfg.kp_per_s2, cfg.kd_per_s
    (q_a, q_b), (qd_a, qd_b), (qdd_a, qdd_b), (jerk_a, jerk_b) = (
        ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
    )  # fmt: skip
    e_a, e_b = q_a - alpha, q_b - beta
    accel_a = qdd_a + kd * (qd_a - alpha_dot) + kp * e_a
    accel_b = qdd_b + kd * (qd_b - beta_dot) + kp * e_b

    integral_a, integral_b = _bounded_integral(cfg, state, e_a, e_b, period_s)
    feedback_a = kd * e_a + kp * integral_a
    feedback_b = kd * e_b + kp * integral_b
    if cfg.feedback_lowpass_hz > 0.0:
        lp_gain, lp_denominator = _lowpass_coefficients(
            2.0 * math.pi * cfg.feedback_lowpass_hz, period_s
        )
        feedback_a = _lowpass_step(state.lowpass[0], feedback_a, lp_gain, lp_denominator, period_s)
        feedback_b = _lowpass_step(state.lowpass[1], feedback_b, lp_gain, lp_denominator, period_s)
    lead = cfg.valve_lead_s
    rate_a = feedback_a + qd_a + lead * (qdd_a + 0.5 * lead * jerk_a)
    rate_b = feedback_b + qd_b + lead * (qdd_b + 0.5 * lead * jerk_b)

    d1, d2, j11, j12, j21, j22, force_1, force_2 = inverse_dynamics_flat(
        model, alpha, beta, alpha_dot, beta_dot, accel_a, accel_b
    )
    well_conditioned = condition_number_2x2(j11, j12, j21, j22) <= JACOBIAN_CONDITION_LIMIT
    area = hp.piston_area_m2
    flow_1 = area * (j11 * rate_a + j12 * rate_b)
    flow_2 = area * (j21 * rate_a + j22 * rate_b)
    if cfg.coulomb_compensation:
        friction_1, friction_2 = _coulomb_forces(hp, j11, j12, j21, j22, ref)
        force_1 += friction_1
        force_2 += friction_2
    if not (math.isfinite(force_1) and math.isfinite(force_2)):
        force_1 = force_2 = 0.0  # singular Jacobian: fall back to the unloaded valve
    force_rate_1, force_rate_2 = reference_force_rate(model, ref)
    flow_1 += compression_flow(hp, d1, force_rate_1)
    flow_2 += compression_flow(hp, d2, force_rate_2)

    inversion_1, inversion_2 = force_1, force_2
    if load_pressures_pa is not None:
        pf = cfg.pressure_feedback
        if state.pressure_gain is None:  # the state serves one rig: derived once
            state.pressure_gain = pressure_feedback_gain(model, hp, pf.damping_ratio)
        gain_1, gain_2 = state.pressure_gain
        highpass = 1.0 / (1.0 + 2.0 * math.pi * pf.highpass_hz * period_s)
        load_1, load_2 = load_pressures_pa
        # the load pressure the demanded force does not explain: the oil column's own
        # motion (and, below the high-pass, the model's error)
        flow_1 -= gain_1 * _pressure_highpass_step(
            state, 0, load_1 - force_1 / area, pf.lead_periods, highpass
        )
        flow_2 -= gain_2 * _pressure_highpass_step(
            state, 1, load_2 - force_2 / area, pf.lead_periods, highpass
        )
        inversion_1, inversion_2 = load_1 * area, load_2 * area
        if cfg.valve_adaptation.enabled:
            _adapt_valves(
                hp, cfg, state, period_s, supply_pa, load_pressures_pa,
                (j11 * alpha_dot + j12 * beta_dot, j21 * alpha_dot + j22 * beta_dot),
            )  # fmt: skip
    else:
        state.pressure_previous = [None, None]
    gain = state.valve_gain
    spool_1 = spool_for_flow(hp, flow_1 / gain[0], inversion_1, supply_pa, cfg.min_valve_drop_pa)
    spool_2 = spool_for_flow(hp, flow_2 / gain[1], inversion_2, supply_pa, cfg.min_valve_drop_pa)
    spool_1, spool_2, saturated_1, saturated_2 = _saturate_and_keep_integral(
        state, j11, j12, j21, j22, spool_1, spool_2, e_a, e_b, integral_a, integral_b
    )
    state.last_spool = [spool_1, spool_2]
    return ControlOutput(
        spool_1,
        spool_2,
        force_1,
        force_2,
        accel_a,
        accel_b,
        saturated_1,
        saturated_2,
        well_conditioned,
    )


def _pressure_highpass_step(
    state: ControlLawState, valve: int, error_pa: float, lead_periods: float, highpass: float
) -> float:
    """One step of a valve's pressure feedback filter: the error (measured less demanded
    load pressure, Pa) extrapolated `lead_periods` ahead and high-passed; returns the
    output (Pa). The first sample after none starts the filter without a step."""
    previous = state.pressure_previous[valve]
    x_lead = error_pa + lead_periods * (error_pa - (error_pa if previous is None else previous))
    state.pressure_previous[valve] = error_pa
    hp_state = state.highpass[valve]
    if previous is None:
        hp_state[0] = x_lead  # no step into the high-pass at the first sample
    y = highpass * (hp_state[1] + x_lead - hp_state[0])
    hp_state[0], hp_state[1] = x_lead, y
    return y


def _bounded_integral(
    cfg: ControllerConfig, state: ControlLawState, e_a: float, e_b: float, period_s: float
) -> tuple[float, float]:
    """The tracking error's integral per axis, one period on, kp * integral within
    `integral_limit_rad_s` (anti-windup's bound; the state is not changed here)."""
    integral_a = state.integral_alpha + e_a * period_s
    integral_b = state.integral_beta + e_b * period_s
    kp = cfg.kp_per_s2
    if kp > 0.0:
        bound = cfg.integral_limit_rad_s / kp
        integral_a = min(max(integral_a, -bound), bound)
        integral_b = min(max(integral_b, -bound), bound)
    return integral_a, integral_b


def _coulomb_forces(
    hp: HydraulicParams, j11: float, j12: float, j21: float, j22: float, ref: Reference
) -> tuple[float, float]:
    """The nominal Coulomb friction (N) per actuator at the reference's actuator rates."""
    ref_d1 = j11 * ref.qd_ref[0] + j12 * ref.qd_ref[1]
    ref_d2 = j21 * ref.qd_ref[0] + j22 * ref.qd_ref[1]
    return (
        hp.coulomb_friction_n * math.tanh(ref_d1 / hp.friction_velocity_m_s),
        hp.coulomb_friction_n * math.tanh(ref_d2 / hp.friction_velocity_m_s),
    )


def _saturate_and_keep_integral(
    state: ControlLawState,
    j11: float,
    j12: float,
    j21: float,
    j22: float,
    spool_1: float,
    spool_2: float,
    e_a: float,
    e_b: float,
    integral_a: float,
    integral_b: float,
) -> tuple[float, float, bool, bool]:
    """Clamp the spools to full opening and store the integrals, keeping the old one
    on an axis whose actuator is saturated and would be pushed further by a growing
    integral (anti-windup); (spool 1, spool 2, saturated 1, saturated 2). The actuator
    Jacobian (j11 .. j22), the errors and the integrals come as plain floats."""
    saturated_1, saturated_2 = abs(spool_1) > 1.0, abs(spool_2) > 1.0
    spool_1 = min(max(spool_1, -1.0), 1.0)
    spool_2 = min(max(spool_2, -1.0), 1.0)
    if saturated_1 or saturated_2:
        if _pushes_further(j11, j21, spool_1, spool_2, saturated_1, saturated_2, e_a):
            integral_a = state.integral_alpha
        if _pushes_further(j12, j22, spool_1, spool_2, saturated_1, saturated_2, e_b):
            integral_b = state.integral_beta
    state.integral_alpha, state.integral_beta = integral_a, integral_b
    return spool_1, spool_2, saturated_1, saturated_2


def _lowpass_coefficients(w_rad_s: float, period_s: float) -> tuple[float, float]:
    """`_lowpass_step`'s (gain, denominator) for corner `w_rad_s` at `period_s`: once a
    cycle for all the filters that share them."""
    return period_s * w_rad_s * w_rad_s, 1.0 + 2.0 * _LOWPASS_DAMPING * w_rad_s * period_s


def _lowpass_step(
    y_state: list[float], u: float, gain: float, denominator: float, period_s: float
) -> float:
    """One step of y'' = w^2 (u - y) - 2 zeta w y' (semi-implicit Euler, stable at any
    step), with (gain, denominator) of `_lowpass_coefficients`; `y_state` is [y, y'],
    updated in place; returns the new y."""
    y, rate = y_state
    rate = (rate + gain * (u - y)) / denominator
    y += period_s * rate
    y_state[0], y_state[1] = y, rate
    return y


def _adapt_valves(
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ControlLawState,
    period_s: float,
    supply_pa: float,
    load_pressures_pa: tuple[float, float],
    actuator_rates_m_s: tuple[float, float],
) -> None:
    """One recursive-least-squares step per valve (module docstring): the velocity the
    actuator made against g * kv x + c * kv, with the spool x commanded last cycle."""
    adapt = cfg.valve_adaptation
    lp_gain, lp_denominator = _lowpass_coefficients(2.0 * math.pi * adapt.filter_hz, period_s)
    forget = 1.0 - period_s / adapt.time_constant_s
    available = supply_pa - hp.tank_pressure_pa
    low, high = adapt.gain_bounds
    for i in (0, 1):
        x = state.last_spool[i]
        load = load_pressures_pa[i]
        drop = 0.5 * (available - load if x >= 0.0 else available + load)
        drop = max(drop, 0.5 * cfg.min_valve_drop_pa)
        # actuator velocity per unit opening that the model's valve gives at this load
        kv = hp.valve_flow_gain_m3_s_per_sqrt_pa * math.sqrt(drop) / hp.piston_area_m2
        filter_v, filter_x, filter_1 = state.adapt_filters[i]
        measured = _lowpass_step(filter_v, actuator_rates_m_s[i], lp_gain, lp_denominator, period_s)
        h0 = _lowpass_step(filter_x, kv * x, lp_gain, lp_denominator, period_s)
        h1 = _lowpass_step(filter_1, kv, lp_gain, lp_denominator, period_s)
        if abs(measured) <= adapt.min_velocity_m_s or abs(h0) <= adapt.min_velocity_m_s:
            # at rest (or nearly) the null and the gain are not observable: a hold whose
            # spool sits off centre to cancel a null bias moves nothing, and there h0
            # and h1 are proportional (learning there once threw the gain to 0.5)
            continue
        p00, p01, p11 = state.adapt_covariance[i]
        ph0 = p00 * h0 + p01 * h1
        ph1 = p01 * h0 + p11 * h1
        denominator = forget + h0 * ph0 + h1 * ph1
        k0, k1 = ph0 / denominator, ph1 / denominator
        g, c = state.valve_gain[i], state.valve_null_flow[i]
        error = measured - (g * h0 + c * h1)
        g = min(max(g + k0 * error, low), high)
        bound = adapt.max_null * g
        state.valve_gain[i] = g
        state.valve_null_flow[i] = min(max(c + k1 * error, -bound), bound)
        p00 = min((p00 - k0 * ph0) / forget, _ADAPT_P_MAX[0])
        p11 = min((p11 - k1 * ph1) / forget, _ADAPT_P_MAX[1])
        # the caps must leave the covariance positive definite: bound the coupling
        bound_01 = 0.99 * math.sqrt(max(p00, 0.0) * max(p11, 0.0))
        p01 = min(max((p01 - k0 * ph1) / forget, -bound_01), bound_01)
        state.adapt_covariance[i] = [p00, p01, p11]


def _pushes_further(
    gain_1: float,
    gain_2: float,
    spool_1: float,
    spool_2: float,
    saturated_1: bool,
    saturated_2: bool,
    error: float,
) -> bool:
    """Would growing this axis's integral (by `error`) open a saturated spool further?"""
    return (saturated_1 and gain_1 * error * spool_1 > 0.0) or (
        saturated_2 and gain_2 * error * spool_2 > 0.0
    )
