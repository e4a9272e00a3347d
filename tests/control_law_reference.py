"""The control law as it was written before its per-cycle fast path (issue 15): composed
of rig.dynamics' reference functions (`joint_space_terms`, `forces_from_terms`,
`inverse_dynamics` with its NamedTuple and condition number), the reference's pairs
indexed where used, one filter coefficient computed per filter. tests/test_control_law.py
holds `controller.control.control` to it, output and state, bit for bit.

Kept as it was (only renamed: `control` is `reference_control`; the output's actuator
lengths added, the joint-space terms' d1, d2); the helpers the fast path did not change (valve inversion, compression flow, integral bound, friction,
pressure feedback gain) are the controller's own.
"""

from __future__ import annotations

import math

from controller.control import (
    _ADAPT_P0,
    _ADAPT_P_MAX,
    _LOWPASS_DAMPING,
    ControlOutput,
    _bounded_integral,
    _coulomb_forces,
    compression_flow,
    pressure_feedback_gain,
    spool_for_flow,
)
from controller.trajectory.reference import Reference
from rig.config import ControlLaw, ControllerConfig
from rig.dynamics import forces_from_terms, inverse_dynamics, joint_space_terms
from rig.hydraulics import HydraulicParams
from rig.model import RigModel


class ReferenceLawState:
    """`ControlLawState` as it was before the law's flat state (issue 15): named lists,
    changed in place by the reference law. tests/test_control_law.py compares its
    fields with `ControlLawState`'s named views of its flat state."""

    def __init__(self) -> None:
        self.valve_gain = [1.0, 1.0]
        self.valve_null_flow = [0.0, 0.0]
        self.adapt_covariance = [[_ADAPT_P0[0], 0.0, _ADAPT_P0[1]] for _ in range(2)]
        self.pressure_gain: tuple[float, float] | None = None
        self.reset()

    def reset(self) -> None:
        self.integral_alpha = self.integral_beta = 0.0
        self.lowpass = [[0.0, 0.0], [0.0, 0.0]]  # per axis: output, its rate
        self.pressure_previous: list[float | None] = [None, None]  # the error x, last cycle
        self.highpass = [[0.0, 0.0], [0.0, 0.0]]  # per valve: last input, last output
        # per valve: the low-passed output (v) and regressors (kv x, kv), each [y, y']
        self.adapt_filters = [[[0.0, 0.0] for _ in range(3)] for _ in range(2)]
        self.last_spool = [0.0, 0.0]


def reference_force_rate(
    model: RigModel, ref: Reference, step_s: float = 1e-4
) -> tuple[float, float]:
    """d/dt of the inverse-dynamics forces along the reference (N/s), from its jerk.

    A directional difference: the reference state a short step ahead, by its own
    derivatives, against the reference now. Exact to O(step) for the smooth profiles
    ruckig produces; no feedback signal is differentiated.
    """
    (a, b), (ad, bd), (add, bdd) = ref.q_ref, ref.qd_ref, ref.qdd_ref
    now = inverse_dynamics(model, a, b, ad, bd, add, bdd)
    ahead = inverse_dynamics(
        model,
        ref.q_ref[0] + ref.qd_ref[0] * step_s,
        ref.q_ref[1] + ref.qd_ref[1] * step_s,
        ref.qd_ref[0] + ref.qdd_ref[0] * step_s,
        ref.qd_ref[1] + ref.qdd_ref[1] * step_s,
        ref.qdd_ref[0] + ref.jerk_ref[0] * step_s,
        ref.qdd_ref[1] + ref.jerk_ref[1] * step_s,
    )
    return (
        (ahead.force_1_n - now.force_1_n) / step_s,
        (ahead.force_2_n - now.force_2_n) / step_s,
    )


def reference_control(
    model: RigModel,
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ReferenceLawState,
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
    """
    if cfg.law is ControlLaw.ROBUST:
        return reference_robust_control(
            model, hp, cfg, state, period_s, alpha, beta, alpha_dot, beta_dot, ref,
            supply_pa, load_pressures_pa,
        )  # fmt: skip
    kp, kd = cfg.kp_per_s2, cfg.kd_per_s
    e_a, e_b = ref.q_ref[0] - alpha, ref.q_ref[1] - beta
    accel_a = ref.qdd_ref[0] + kd * (ref.qd_ref[0] - alpha_dot) + kp * e_a
    accel_b = ref.qdd_ref[1] + kd * (ref.qd_ref[1] - beta_dot) + kp * e_b
    feedforward = cfg.law is ControlLaw.COMPUTED_TORQUE

    # velocity command: the integral of the computed-torque acceleration
    integral_a, integral_b = _bounded_integral(cfg, state, e_a, e_b, period_s)
    rate_a = kd * e_a + kp * integral_a
    rate_b = kd * e_b + kp * integral_b
    if feedforward:
        lead = cfg.valve_lead_s
        rate_a += ref.qd_ref[0] + lead * (ref.qdd_ref[0] + 0.5 * lead * ref.jerk_ref[0])
        rate_b += ref.qd_ref[1] + lead * (ref.qdd_ref[1] + 0.5 * lead * ref.jerk_ref[1])

    terms = joint_space_terms(model, alpha, beta, alpha_dot, beta_dot)
    d1, d2, j11, j12, j21, j22 = terms[0], terms[1], terms[2], terms[3], terms[4], terms[5]
    d1_rate = j11 * rate_a + j12 * rate_b
    d2_rate = j21 * rate_a + j22 * rate_b
    flow_1 = hp.piston_area_m2 * d1_rate
    flow_2 = hp.piston_area_m2 * d2_rate
    force_1 = force_2 = 0.0
    well_conditioned = True
    if feedforward:
        # the joint-space terms at the estimate are already at hand
        demanded = forces_from_terms(
            terms, alpha_dot, beta_dot, accel_a, accel_b, model.damping_n_s_per_m
        )
        well_conditioned = demanded.well_conditioned
        force_1, force_2 = demanded.force_1_n, demanded.force_2_n
        if cfg.coulomb_compensation:
            friction_1, friction_2 = _coulomb_forces(hp, j11, j12, j21, j22, ref)
            force_1 += friction_1
            force_2 += friction_2
        rate_1, rate_2 = reference_force_rate(model, ref)
        flow_1 += compression_flow(hp, d1, rate_1)
        flow_2 += compression_flow(hp, d2, rate_2)
        if not (math.isfinite(force_1) and math.isfinite(force_2)):
            force_1 = force_2 = 0.0  # singular Jacobian: fall back to the unloaded valve
    spool_1 = spool_for_flow(hp, flow_1, force_1, supply_pa, cfg.min_valve_drop_pa)
    spool_2 = spool_for_flow(hp, flow_2, force_2, supply_pa, cfg.min_valve_drop_pa)
    spool_1, spool_2, saturated_1, saturated_2 = _saturate_and_keep_integral(
        state, (j11, j12, j21, j22), spool_1, spool_2, (e_a, e_b), (integral_a, integral_b)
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
        d1,
        d2,
    )


def reference_robust_control(
    model: RigModel,
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ReferenceLawState,
    period_s: float,
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    ref: Reference,
    supply_pa: float,
    load_pressures_pa: tuple[float, float] | None,
) -> ControlOutput:
    """`reference_control` with ControlLaw.ROBUST."""
    kp, kd = cfg.kp_per_s2, cfg.kd_per_s
    e_a, e_b = ref.q_ref[0] - alpha, ref.q_ref[1] - beta
    accel_a = ref.qdd_ref[0] + kd * (ref.qd_ref[0] - alpha_dot) + kp * e_a
    accel_b = ref.qdd_ref[1] + kd * (ref.qd_ref[1] - beta_dot) + kp * e_b

    integral_a, integral_b = _bounded_integral(cfg, state, e_a, e_b, period_s)
    feedback_a = kd * e_a + kp * integral_a
    feedback_b = kd * e_b + kp * integral_b
    if cfg.feedback_lowpass_hz > 0.0:
        w = 2.0 * math.pi * cfg.feedback_lowpass_hz
        feedback_a = _lowpass_step(state.lowpass[0], feedback_a, w, period_s)
        feedback_b = _lowpass_step(state.lowpass[1], feedback_b, w, period_s)
    lead = cfg.valve_lead_s
    rate_a = feedback_a + ref.qd_ref[0] + lead * (ref.qdd_ref[0] + 0.5 * lead * ref.jerk_ref[0])
    rate_b = feedback_b + ref.qd_ref[1] + lead * (ref.qdd_ref[1] + 0.5 * lead * ref.jerk_ref[1])

    terms = joint_space_terms(model, alpha, beta, alpha_dot, beta_dot)
    d1, d2, j11, j12, j21, j22 = terms[0], terms[1], terms[2], terms[3], terms[4], terms[5]
    area = hp.piston_area_m2
    flow = [area * (j11 * rate_a + j12 * rate_b), area * (j21 * rate_a + j22 * rate_b)]
    demanded = forces_from_terms(
        terms, alpha_dot, beta_dot, accel_a, accel_b, model.damping_n_s_per_m
    )
    force = [demanded.force_1_n, demanded.force_2_n]
    if cfg.coulomb_compensation:
        friction_1, friction_2 = _coulomb_forces(hp, j11, j12, j21, j22, ref)
        force[0] += friction_1
        force[1] += friction_2
    if not (math.isfinite(force[0]) and math.isfinite(force[1])):
        force = [0.0, 0.0]  # singular Jacobian: fall back to the unloaded valve
    force_rate_1, force_rate_2 = reference_force_rate(model, ref)
    flow[0] += compression_flow(hp, d1, force_rate_1)
    flow[1] += compression_flow(hp, d2, force_rate_2)

    inversion_force = force
    if load_pressures_pa is not None:
        pf = cfg.pressure_feedback
        if state.pressure_gain is None:  # the state serves one rig: derived once
            state.pressure_gain = pressure_feedback_gain(model, hp, pf.damping_ratio)
        gains = state.pressure_gain
        highpass = 1.0 / (1.0 + 2.0 * math.pi * pf.highpass_hz * period_s)
        for i in (0, 1):
            # the load pressure the demanded force does not explain: the oil column's
            # own motion (and, below the high-pass, the model's error)
            x = load_pressures_pa[i] - force[i] / area
            previous = state.pressure_previous[i]
            x_lead = x + pf.lead_periods * (x - (x if previous is None else previous))
            state.pressure_previous[i] = x
            hp_state = state.highpass[i]
            if previous is None:
                hp_state[0] = x_lead  # no step into the high-pass at the first sample
            y = highpass * (hp_state[1] + x_lead - hp_state[0])
            hp_state[0], hp_state[1] = x_lead, y
            flow[i] -= gains[i] * y
        inversion_force = [load_pressures_pa[0] * area, load_pressures_pa[1] * area]
        if cfg.valve_adaptation.enabled:
            _adapt_valves(
                hp, cfg, state, period_s, supply_pa, load_pressures_pa,
                (j11 * alpha_dot + j12 * beta_dot, j21 * alpha_dot + j22 * beta_dot),
            )  # fmt: skip
    else:
        state.pressure_previous = [None, None]
    gain = state.valve_gain
    spool_1 = spool_for_flow(
        hp, flow[0] / gain[0], inversion_force[0], supply_pa, cfg.min_valve_drop_pa
    )
    spool_2 = spool_for_flow(
        hp, flow[1] / gain[1], inversion_force[1], supply_pa, cfg.min_valve_drop_pa
    )
    spool_1, spool_2, saturated_1, saturated_2 = _saturate_and_keep_integral(
        state, (j11, j12, j21, j22), spool_1, spool_2, (e_a, e_b), (integral_a, integral_b)
    )
    state.last_spool = [spool_1, spool_2]
    return ControlOutput(
        spool_1,
        spool_2,
        force[0],
        force[1],
        accel_a,
        accel_b,
        saturated_1,
        saturated_2,
        demanded.well_conditioned,
        d1,
        d2,
    )


def _saturate_and_keep_integral(
    state: ReferenceLawState,
    jacobian: tuple[float, float, float, float],
    spool_1: float,
    spool_2: float,
    errors: tuple[float, float],
    integrals: tuple[float, float],
) -> tuple[float, float, bool, bool]:
    """Clamp the spools to full opening and store the integrals, keeping the old one
    on an axis whose actuator is saturated and would be pushed further by a growing
    integral (anti-windup); (spool 1, spool 2, saturated 1, saturated 2)."""
    j11, j12, j21, j22 = jacobian
    integral_a, integral_b = integrals
    saturated_1, saturated_2 = abs(spool_1) > 1.0, abs(spool_2) > 1.0
    spool_1 = min(max(spool_1, -1.0), 1.0)
    spool_2 = min(max(spool_2, -1.0), 1.0)
    if saturated_1 or saturated_2:
        if _pushes_further(j11, j21, spool_1, spool_2, saturated_1, saturated_2, errors[0]):
            integral_a = state.integral_alpha
        if _pushes_further(j12, j22, spool_1, spool_2, saturated_1, saturated_2, errors[1]):
            integral_b = state.integral_beta
    state.integral_alpha, state.integral_beta = integral_a, integral_b
    return spool_1, spool_2, saturated_1, saturated_2


def _lowpass_step(y_state: list[float], u: float, w_rad_s: float, period_s: float) -> float:
    """One step of y'' = w^2 (u - y) - 2 zeta w y' (semi-implicit Euler, stable at any
    step); `y_state` is [y, y'], updated in place; returns the new y."""
    y, rate = y_state
    rate = (rate + period_s * w_rad_s * w_rad_s * (u - y)) / (
        1.0 + 2.0 * _LOWPASS_DAMPING * w_rad_s * period_s
    )
    y += period_s * rate
    y_state[0], y_state[1] = y, rate
    return y


def _adapt_valves(
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ReferenceLawState,
    period_s: float,
    supply_pa: float,
    load_pressures_pa: tuple[float, float],
    actuator_rates_m_s: tuple[float, float],
) -> None:
    """One recursive-least-squares step per valve (module docstring): the velocity the
    actuator made against g * kv x + c * kv, with the spool x commanded last cycle."""
    adapt = cfg.valve_adaptation
    w = 2.0 * math.pi * adapt.filter_hz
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
        filters = state.adapt_filters[i]
        measured, h0, h1 = (
            _lowpass_step(pair, u, w, period_s)
            for pair, u in zip(filters, (actuator_rates_m_s[i], kv * x, kv), strict=True)
        )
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
