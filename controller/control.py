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
the robust law's filter states and its valve estimates in one flat list of floats
(and two caches: the `law_constants` derived once from the rig and the configuration,
with the flat floats the kernel reads; and, in the flat state, the last reference's
force rate).

The robust law's per-cycle arithmetic is one pure function, `robust_law_kernel`, over
floats, flat constants and the flat state changed in place: `robust_control` calls it
in plain Python (the reference), and controller/compiled_law.py compiles the same
source with numba for the controller's cycle (`[controller] law_kernel`;
tests/test_control_law_compiled.py holds the two bit for bit), as plant_sim/compiled.py
does for the plant.

One module at this size: the robust law is the cycle's hot path, so it is written out
in line on unpacked constants (issue 15), each block naming the helper it is; the
helpers stay here beside it (the PD and computed-torque laws and
tests/control_law_reference.py use them), so that each written-out block and the
function it mirrors are read, and changed, together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence, Sequence
from typing import NamedTuple

from controller.trajectory.reference import Reference
from rig.config import ControlLaw, ControllerConfig
from rig.dynamics import (
    JACOBIAN_CONDITION_LIMIT,
    DynamicsConstants,
    JointSpaceTerms,
    dynamics_constants,
    inverse_dynamics_flat,
    joint_space_terms,
)
from rig.hydraulics import HydraulicParams, chamber_volumes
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
    # the actuator lengths (m) at the estimate, as `actuator_lengths` gives them (the
    # law has them at hand: the caller need not compute them again)
    length_1_m: float
    length_2_m: float


# building the output through tuple.__new__ skips the NamedTuple's Python-level __new__
_new_output = tuple.__new__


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
    dynamics: DynamicsConstants, ref: Reference, step_s: float = 1e-4
) -> tuple[float, float]:
    """d/dt of the inverse-dynamics forces along the reference (N/s), from its jerk.

    A directional difference: the reference state a short step ahead, by its own
    derivatives, against the reference now. Exact to O(step) for the smooth profiles
    ruckig produces; no feedback signal is differentiated. `dynamics` is the rig's
    `dynamics_constants`.
    """
    (a, b), (ad, bd), (add, bdd), (jerk_a, jerk_b) = (
        ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
    )  # fmt: skip
    now = inverse_dynamics_flat(dynamics, a, b, ad, bd, add, bdd)
    ahead = inverse_dynamics_flat(
        dynamics,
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


class LawConstants(NamedTuple):
    """What the laws derive from the rig, its hydraulics, their configuration and the
    period, once for a `ControlLawState` (`law_constants`) rather than every cycle: the
    laws unpack it in one step into locals. Each derived number is the float the
    per-cycle expression it replaces gives (the same operations in the same order)."""

    model: RigModel  # the inputs it was derived from (the state's cache key)
    hp: HydraulicParams
    cfg: ControllerConfig
    period_s: float
    dynamics: DynamicsConstants
    kp_per_s2: float
    kd_per_s: float
    integral_bound_rad_s: float  # |integral| within this (inf without kp: no bound)
    lead_s: float
    half_lead_s: float  # 0.5 * lead
    lowpass_on: bool
    lowpass_gain: float  # `_lowpass_coefficients` of the feedback low-pass
    lowpass_denominator: float
    coulomb_on: bool
    coulomb_n: float
    friction_velocity_m_s: float
    area_m2: float
    flow_gain_m3_s_per_sqrt_pa: float
    tank_pa: float
    half_min_drop_pa: float  # 0.5 * min_valve_drop_pa
    stroke_min_m: float
    stroke_m: float  # stroke_max - stroke_min
    dead_volume_m3: float
    area_bulk_modulus: float  # A beta (compression_flow's first product)
    lead_periods: float  # the pressure feedback's
    highpass: float  # its high-pass coefficient
    pressure_gain: tuple[float, float]  # `pressure_feedback_gain`
    adapt_on: bool
    adapt_gain: float  # `_lowpass_coefficients` of the adaptation's filters
    adapt_denominator: float
    forget: float
    gain_low: float
    gain_high: float
    min_velocity_m_s: float
    max_null: float


def law_constants(
    model: RigModel, hp: HydraulicParams, cfg: ControllerConfig, period_s: float
) -> LawConstants:
    kp = cfg.kp_per_s2
    lead = cfg.valve_lead_s
    lowpass = _lowpass_coefficients(2.0 * math.pi * cfg.feedback_lowpass_hz, period_s)
    pf, adapt = cfg.pressure_feedback, cfg.valve_adaptation
    adapt_lowpass = _lowpass_coefficients(2.0 * math.pi * adapt.filter_hz, period_s)
    return LawConstants(
        model,
        hp,
        cfg,
        period_s,
        dynamics_constants(model),
        kp,
        cfg.kd_per_s,
        cfg.integral_limit_rad_s / kp if kp > 0.0 else math.inf,
        lead,
        0.5 * lead,
        cfg.feedback_lowpass_hz > 0.0,
        *lowpass,
        cfg.coulomb_compensation,
        hp.coulomb_friction_n,
        hp.friction_velocity_m_s,
        hp.piston_area_m2,
        hp.valve_flow_gain_m3_s_per_sqrt_pa,
        hp.tank_pressure_pa,
        0.5 * cfg.min_valve_drop_pa,
        hp.stroke_min_m,
        hp.stroke_max_m - hp.stroke_min_m,
        hp.dead_volume_m3,
        hp.piston_area_m2 * hp.bulk_modulus_pa,
        pf.lead_periods,
        1.0 / (1.0 + 2.0 * math.pi * pf.highpass_hz * period_s),
        pressure_feedback_gain(model, hp, pf.damping_ratio),
        adapt.enabled,
        *adapt_lowpass,
        1.0 - period_s / adapt.time_constant_s,
        *adapt.gain_bounds,
        adapt.min_velocity_m_s,
        adapt.max_null,
    )


# `ControlLawState.flat`, the robust law's state as `robust_law_kernel` reads it: the
# integrals (alpha, beta); the feedback low-pass per axis (output, its rate); whether
# the last cycle had pressures, and each valve's pressure error x then; the high-pass
# per valve (last input, last output); per valve the adaptation's three low-passes
# (v, kv x, kv: each output, its rate); the spools last commanded; the adapted gains;
# the adapted null flows; per valve the covariance (p00, p01, p11); the force rate's
# cache (valid, the reference's 8 floats, force rate 1, 2 in N/s)
_STATE_SIZE = 48
_FORCE_RATE_VALID = 37


class ControlLawState:
    """The law's state: the integral of the tracking error per axis (rad*s), and the
    robust law's filters and valve estimates (per valve: index 0 = valve 1), all in
    one flat list of floats, `flat` (the layout above), which the robust law's kernel
    changes in place; the named views below read and write it, as Python floats (the
    compiled law holds `flat` as a float64 array instead: controller/compiled_law.py)."""

    def __init__(self) -> None:
        self.flat: MutableSequence[float] = [0.0] * _STATE_SIZE
        """The state's floats (the layout above `ControlLawState`)."""
        self.flat[27] = self.flat[28] = 1.0  # the model's flow gain
        for p in (31, 34):
            self.flat[p], self.flat[p + 2] = _ADAPT_P0
        self.pressure_gain: tuple[float, float] | None = None
        """`pressure_feedback_gain` of the rig this state serves, once first needed."""
        self.constants: LawConstants | None = None
        """`law_constants` of the last cycle's inputs: derived again when they change."""
        self.kernel_constants: tuple[float, ...] = ()
        """`robust_kernel_constants(self.constants)`, derived with it."""

    def reset(self) -> None:
        """A new hold (arm, reset): the integral and the filters start afresh; what was
        learnt of the valves is kept (it is the valves', not the hold's)."""
        s = self.flat
        s[0:25] = [0.0] * 25
        s[25] = s[26] = 0.0

    @property
    def valve_null(self) -> tuple[float, float]:
        """The adapted null bias per valve, fraction of spool travel."""
        s = self.flat
        return float(s[29] / s[27]), float(s[30] / s[28])

    @property
    def integral_alpha(self) -> float:
        return float(self.flat[0])

    @integral_alpha.setter
    def integral_alpha(self, value: float) -> None:
        self.flat[0] = value

    @property
    def integral_beta(self) -> float:
        return float(self.flat[1])

    @integral_beta.setter
    def integral_beta(self, value: float) -> None:
        self.flat[1] = value

    @property
    def lowpass(self) -> list[list[float]]:
        """Per axis: the feedback low-pass's output, its rate."""
        s = [float(x) for x in self.flat[2:6]]
        return [[s[0], s[1]], [s[2], s[3]]]

    @property
    def pressure_previous(self) -> list[float | None]:
        """Per valve the pressure error x last cycle (None: the last cycle had none)."""
        s = self.flat
        return [float(s[7]), float(s[8])] if s[6] != 0.0 else [None, None]

    @property
    def highpass(self) -> list[list[float]]:
        """Per valve: the high-pass's last input, last output."""
        s = [float(x) for x in self.flat[9:13]]
        return [[s[0], s[1]], [s[2], s[3]]]

    @property
    def adapt_filters(self) -> list[list[list[float]]]:
        """Per valve: the low-passed output (v) and regressors (kv x, kv), each [y, y']."""
        s = [float(x) for x in self.flat]
        return [[[s[f + 2 * j], s[f + 2 * j + 1]] for j in range(3)] for f in (13, 19)]

    @property
    def last_spool(self) -> list[float]:
        return [float(self.flat[25]), float(self.flat[26])]

    @last_spool.setter
    def last_spool(self, value: list[float]) -> None:
        self.flat[25], self.flat[26] = value

    @property
    def valve_gain(self) -> list[float]:
        """The adapted flow-gain factor on the model's, per valve."""
        return [float(self.flat[27]), float(self.flat[28])]

    @property
    def valve_null_flow(self) -> list[float]:
        """The adapted null, as gain * bias (the least squares' second parameter)."""
        return [float(self.flat[29]), float(self.flat[30])]

    @property
    def adapt_covariance(self) -> list[list[float]]:
        """Per valve, the symmetric 2x2 covariance as (p00, p01, p11)."""
        s = [float(x) for x in self.flat[31:37]]
        return [s[0:3], s[3:6]]


def _constants(
    model: RigModel,
    hp: HydraulicParams,
    cfg: ControllerConfig,
    state: ControlLawState,
    period_s: float,
) -> LawConstants:
    """The state's `law_constants`, derived again if any input is another object."""
    k = state.constants
    if k is None or k[2] is not cfg or k[0] is not model or k[1] is not hp or k[3] != period_s:
        k = state.constants = law_constants(model, hp, cfg, period_s)
    return k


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

    Per cycle in plain floats, on the state's `law_constants` (derived once), the rig's
    physics through `inverse_dynamics_flat` and the small helpers (valve inversion,
    compression flow, clamps) written out in line: tests/test_control_law.py holds
    every law to the same law composed from rig.dynamics' reference functions and the
    helpers, bit for bit (a clamp written out is `min`/`max`'s own comparison).
    """
    if cfg.law is ControlLaw.ROBUST:
        return robust_control(
            model, hp, cfg, state, period_s, alpha, beta, alpha_dot, beta_dot, ref,
            supply_pa, load_pressures_pa,
        )  # fmt: skip
    k = _constants(model, hp, cfg, state, period_s)
    kp, kd = k.kp_per_s2, k.kd_per_s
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
        lead, half_lead = k.lead_s, k.half_lead_s
        rate_a += qd_a + lead * (qdd_a + half_lead * jerk_a)
        rate_b += qd_b + lead * (qdd_b + half_lead * jerk_b)

    d1, d2, j11, j12, j21, j22, force_1, force_2 = inverse_dynamics_flat(
        k.dynamics, alpha, beta, alpha_dot, beta_dot, accel_a, accel_b
    )
    area = k.area_m2
    flow_1 = area * (j11 * rate_a + j12 * rate_b)
    flow_2 = area * (j21 * rate_a + j22 * rate_b)
    well_conditioned = True
    if feedforward:
        well_conditioned = _well_conditioned(j11, j12, j21, j22)
        if k.coulomb_on:
            friction_1, friction_2 = _coulomb_forces(hp, j11, j12, j21, j22, ref)
            force_1 += friction_1
            force_2 += friction_2
        rate_1, rate_2 = reference_force_rate(k.dynamics, ref)
        flow_1 += compression_flow(hp, d1, rate_1)
        flow_2 += compression_flow(hp, d2, rate_2)
        if not (math.isfinite(force_1) and math.isfinite(force_2)):
            force_1 = force_2 = 0.0  # singular Jacobian: fall back to the unloaded valve
    else:
        force_1 = force_2 = 0.0  # the PD law inverts the valve at zero load
    spool_1 = spool_for_flow(hp, flow_1, force_1, supply_pa, cfg.min_valve_drop_pa)
    spool_2 = spool_for_flow(hp, flow_2, force_2, supply_pa, cfg.min_valve_drop_pa)
    return _saturated_output(
        state, j11, j12, j21, j22, spool_1, spool_2, e_a, e_b, integral_a, integral_b,
        force_1, force_2, accel_a, accel_b, well_conditioned, d1, d2,
    )  # fmt: skip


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
    """One cycle of the robust law (module docstring); `control` with ControlLaw.ROBUST.

    The hot path of the cycle: `robust_law_kernel` on the state's flat constants and
    flat state (tests/control_law_reference.py has the law composed of the helpers, and
    tests/test_control_law.py holds the two bit for bit).
    """
    k = state.constants
    if k is None or k[2] is not cfg or k[0] is not model or k[1] is not hp or k[3] != period_s:
        k = state.constants = law_constants(model, hp, cfg, period_s)
        state.kernel_constants = robust_kernel_constants(k)
        state.flat[_FORCE_RATE_VALID] = 0.0  # of another rig's dynamics, perhaps
    if load_pressures_pa is not None and state.pressure_gain is None:
        state.pressure_gain = k.pressure_gain  # the state serves one rig: derived once
    return call_robust_kernel(
        robust_law_kernel, k.dynamics, state.kernel_constants, state.flat, alpha, beta,
        alpha_dot, beta_dot, ref, supply_pa, load_pressures_pa,
    )  # fmt: skip


def call_robust_kernel(
    kernel: Callable[..., tuple],
    dynamics: Sequence[float],
    constants: Sequence[float],
    flat: MutableSequence[float],
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    ref: Reference,
    supply_pa: float,
    load_pressures_pa: tuple[float, float] | None,
) -> ControlOutput:
    """`kernel` (`robust_law_kernel`, or it compiled) on one cycle's inputs as the law
    takes them: the reference's 8 floats and the load pressures unpacked, the output
    built from what it returns. Plain and compiled paths share it."""
    (q_a, q_b), (qd_a, qd_b), (qdd_a, qdd_b), (jerk_a, jerk_b) = (
        ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
    )  # fmt: skip
    if load_pressures_pa is None:
        have_pressures, load_1, load_2 = False, 0.0, 0.0
    else:
        have_pressures = True
        load_1, load_2 = load_pressures_pa
    return _new_output(  # type: ignore[no-any-return]
        ControlOutput,
        kernel(
            dynamics, constants, flat, alpha, beta, alpha_dot, beta_dot, q_a, q_b, qd_a,
            qd_b, qdd_a, qdd_b, jerk_a, jerk_b, supply_pa, have_pressures, load_1, load_2,
        ),
    )  # fmt: skip


def robust_kernel_constants(k: LawConstants) -> tuple[float, ...]:
    """The floats `robust_law_kernel` reads, in its unpacking's order (flags as 1.0 /
    0.0): one flat tuple for the plain path, `np.array` of it for the compiled one."""
    return (
        k.kp_per_s2, k.kd_per_s, k.integral_bound_rad_s, k.lead_s, k.half_lead_s,
        float(k.lowpass_on), k.lowpass_gain, k.lowpass_denominator, float(k.coulomb_on),
        k.coulomb_n, k.friction_velocity_m_s, k.area_m2, k.flow_gain_m3_s_per_sqrt_pa,
        k.tank_pa, k.half_min_drop_pa, k.stroke_min_m, k.stroke_m, k.dead_volume_m3,
        k.area_bulk_modulus, k.lead_periods, k.highpass, k.pressure_gain[0],
        k.pressure_gain[1], float(k.adapt_on), k.adapt_gain, k.adapt_denominator, k.forget,
        k.gain_low, k.gain_high, k.min_velocity_m_s, k.max_null, k.period_s,
        _ADAPT_P_MAX[0], _ADAPT_P_MAX[1],
    )  # fmt: skip


def robust_law_kernel(
    dynamics: Sequence[float],
    constants: Sequence[float],
    s: MutableSequence[float],
    alpha: float,
    beta: float,
    alpha_dot: float,
    beta_dot: float,
    q_a: float,
    q_b: float,
    qd_a: float,
    qd_b: float,
    qdd_a: float,
    qdd_b: float,
    jerk_a: float,
    jerk_b: float,
    supply_pa: float,
    have_pressures: bool,
    load_1: float,
    load_2: float,
) -> tuple[float, float, float, float, float, float, bool, bool, bool, float, float]:
    """The robust law's per-cycle arithmetic, once: plain Python calls it with tuples
    and a list (the reference), numba compiles the same source over float64 arrays
    (controller/compiled_law.py). `dynamics` is `dynamics_constants`' 21 floats,
    `constants` `robust_kernel_constants`', `s` the flat state (`_STATE_SIZE` floats,
    the layout beside it), changed in place; the reference's 8 floats; the load
    pressures (Pa) when `have_pressures`. Returns `ControlOutput`'s fields in order.
    Each block names the helper it writes out."""
    (
        kp, kd, bound, lead, half_lead, lowpass_on, lp_gain, lp_denominator, coulomb_on,
        coulomb_n, friction_velocity, area, flow_gain, tank, half_min_drop, stroke_min,
        stroke, dead, area_bulk, lead_periods, highpass, gain_1, gain_2, adapt_on, _, _, _,
        _, _, _, _, period_s, _, _,
    ) = constants  # fmt: skip
    e_a, e_b = q_a - alpha, q_b - beta
    accel_a = qdd_a + kd * (qd_a - alpha_dot) + kp * e_a
    accel_b = qdd_b + kd * (qd_b - beta_dot) + kp * e_b

    # _bounded_integral (the clamps as min(max(x, -bound), bound) compares)
    integral_a = s[0] + e_a * period_s
    integral_b = s[1] + e_b * period_s
    if -bound > integral_a:
        integral_a = -bound
    if bound < integral_a:
        integral_a = bound
    if -bound > integral_b:
        integral_b = -bound
    if bound < integral_b:
        integral_b = bound
    feedback_a = kd * e_a + kp * integral_a
    feedback_b = kd * e_b + kp * integral_b
    if lowpass_on:  # _lowpass_step per axis
        y_rate = (s[3] + lp_gain * (feedback_a - s[2])) / lp_denominator
        feedback_a = s[2] + period_s * y_rate
        s[2] = feedback_a
        s[3] = y_rate
        y_rate = (s[5] + lp_gain * (feedback_b - s[4])) / lp_denominator
        feedback_b = s[4] + period_s * y_rate
        s[4] = feedback_b
        s[5] = y_rate
    rate_a = feedback_a + qd_a + lead * (qdd_a + half_lead * jerk_a)
    rate_b = feedback_b + qd_b + lead * (qdd_b + half_lead * jerk_b)

    d1, d2, j11, j12, j21, j22, force_1, force_2 = inverse_dynamics_flat(
        dynamics, alpha, beta, alpha_dot, beta_dot, accel_a, accel_b
    )
    well_conditioned = _well_conditioned(j11, j12, j21, j22)
    flow_1 = area * (j11 * rate_a + j12 * rate_b)
    flow_2 = area * (j21 * rate_a + j22 * rate_b)
    if coulomb_on:  # _coulomb_forces
        force_1 += coulomb_n * math.tanh((j11 * qd_a + j12 * qd_b) / friction_velocity)
        force_2 += coulomb_n * math.tanh((j21 * qd_a + j22 * qd_b) / friction_velocity)
    if not (math.isfinite(force_1) and math.isfinite(force_2)):
        force_1 = force_2 = 0.0  # singular Jacobian: fall back to the unloaded valve
    # reference_force_rate, its step 1e-4 s; a reference the same as last cycle's (a
    # hold, a dwell: over half the demo's cycles) has the same force rate, so it is
    # kept with the reference it was computed for (both evaluations are pure)
    if (
        s[37] != 0.0
        and s[38] == q_a and s[39] == q_b and s[40] == qd_a and s[41] == qd_b
        and s[42] == qdd_a and s[43] == qdd_b and s[44] == jerk_a and s[45] == jerk_b
    ):  # fmt: skip
        force_rate_1 = s[46]
        force_rate_2 = s[47]
    else:
        now = inverse_dynamics_flat(dynamics, q_a, q_b, qd_a, qd_b, qdd_a, qdd_b)
        ahead = inverse_dynamics_flat(
            dynamics,
            q_a + qd_a * 1e-4,
            q_b + qd_b * 1e-4,
            qd_a + qdd_a * 1e-4,
            qd_b + qdd_b * 1e-4,
            qdd_a + jerk_a * 1e-4,
            qdd_b + jerk_b * 1e-4,
        )
        force_rate_1 = (ahead[6] - now[6]) / 1e-4
        force_rate_2 = (ahead[7] - now[7]) / 1e-4
        s[37] = 1.0
        s[38], s[39], s[40], s[41] = q_a, q_b, qd_a, qd_b
        s[42], s[43], s[44], s[45] = qdd_a, qdd_b, jerk_a, jerk_b
        s[46] = force_rate_1
        s[47] = force_rate_2
    # compression_flow per actuator (chamber_volumes' clamp to the stroke)
    extension = d1 - stroke_min
    if extension < 0.0:
        extension = 0.0
    if stroke < extension:
        extension = stroke
    flow_1 += force_rate_1 / (
        area_bulk * (1.0 / (dead + area * extension) + 1.0 / (dead + area * (stroke - extension)))
    )
    extension = d2 - stroke_min
    if extension < 0.0:
        extension = 0.0
    if stroke < extension:
        extension = stroke
    flow_2 += force_rate_2 / (
        area_bulk * (1.0 / (dead + area * extension) + 1.0 / (dead + area * (stroke - extension)))
    )

    inversion_1, inversion_2 = force_1, force_2
    if have_pressures:
        # the load pressure the demanded force does not explain (the oil column's own
        # motion and, below the high-pass, the model's error), extrapolated
        # `lead_periods` ahead and high-passed; the first sample after none starts the
        # high-pass without a step
        fresh = s[6] == 0.0
        x = load_1 - force_1 / area
        x_lead = x + lead_periods * (x - (x if fresh else s[7]))
        s[7] = x
        if fresh:
            s[9] = x_lead
        y = highpass * (s[10] + x_lead - s[9])
        s[9] = x_lead
        s[10] = y
        flow_1 -= gain_1 * y
        x = load_2 - force_2 / area
        x_lead = x + lead_periods * (x - (x if fresh else s[8]))
        s[8] = x
        if fresh:
            s[11] = x_lead
        y = highpass * (s[12] + x_lead - s[11])
        s[11] = x_lead
        s[12] = y
        flow_2 -= gain_2 * y
        s[6] = 1.0
        inversion_1, inversion_2 = load_1 * area, load_2 * area
        if adapt_on:
            _adapt_valves_kernel(
                constants, s, supply_pa, load_1, load_2,
                j11 * alpha_dot + j12 * beta_dot, j21 * alpha_dot + j22 * beta_dot,
            )  # fmt: skip
    else:
        s[6] = s[7] = s[8] = 0.0
    # spool_for_flow per valve, on the adapted gain
    available = supply_pa - tank
    flow = flow_1 / s[27]
    load = inversion_1 / area
    drop = 0.5 * (available - load if flow >= 0.0 else available + load)
    if half_min_drop > drop:
        drop = half_min_drop
    spool_1 = flow / (flow_gain * math.sqrt(drop))
    flow = flow_2 / s[28]
    load = inversion_2 / area
    drop = 0.5 * (available - load if flow >= 0.0 else available + load)
    if half_min_drop > drop:
        drop = half_min_drop
    spool_2 = flow / (flow_gain * math.sqrt(drop))
    spool_1, spool_2, saturated_1, saturated_2, integral_a, integral_b = _clamped_spools(
        j11, j12, j21, j22, spool_1, spool_2, e_a, e_b, integral_a, integral_b, s[0], s[1]
    )
    s[0] = integral_a
    s[1] = integral_b
    s[25] = spool_1
    s[26] = spool_2
    return (
        spool_1, spool_2, force_1, force_2, accel_a, accel_b, saturated_1, saturated_2,
        well_conditioned, d1, d2,
    )  # fmt: skip


def _well_conditioned(j11: float, j12: float, j21: float, j22: float) -> bool:
    """`condition_number_2x2(j11, j12, j21, j22) <= JACOBIAN_CONDITION_LIMIT`, written
    out (its operations in its order; a singular Jacobian is not well conditioned)."""
    det = abs(j11 * j22 - j12 * j21)
    if det == 0.0:
        return False
    frob2 = j11 * j11 + j12 * j12 + j21 * j21 + j22 * j22
    radicand = frob2 * frob2 - 4.0 * det * det
    if radicand < 0.0:
        radicand = 0.0
    return 0.5 * (frob2 + math.sqrt(radicand)) / det <= JACOBIAN_CONDITION_LIMIT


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


def _saturated_output(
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
    force_1: float,
    force_2: float,
    accel_a: float,
    accel_b: float,
    well_conditioned: bool,
    d1: float,
    d2: float,
) -> ControlOutput:
    """Clamp the spools and store the integrals (`_clamped_spools`), and build the
    output. The actuator Jacobian (j11 .. j22), the errors and the integrals come as
    plain floats."""
    spool_1, spool_2, saturated_1, saturated_2, integral_a, integral_b = _clamped_spools(
        j11, j12, j21, j22, spool_1, spool_2, e_a, e_b, integral_a, integral_b,
        state.integral_alpha, state.integral_beta,
    )  # fmt: skip
    state.integral_alpha = integral_a
    state.integral_beta = integral_b
    return _new_output(  # type: ignore[no-any-return]
        ControlOutput,
        (
            spool_1, spool_2, force_1, force_2, accel_a, accel_b, saturated_1, saturated_2,
            well_conditioned, d1, d2,
        ),
    )  # fmt: skip


def _clamped_spools(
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
    previous_a: float,
    previous_b: float,
) -> tuple[float, float, bool, bool, float, float]:
    """The spools clamped to full opening, whether each was saturated, and the
    integrals to keep: the previous one on an axis whose actuator is saturated and
    would be pushed further by a growing integral (anti-windup). Every law's (the
    robust law's kernel compiles it with itself)."""
    saturated_1 = abs(spool_1) > 1.0
    saturated_2 = abs(spool_2) > 1.0
    if saturated_1 or saturated_2:
        # min(max(spool, -1.0), 1.0) as its compares (NaN passes through, as there)
        if spool_1 < -1.0:
            spool_1 = -1.0
        if spool_1 > 1.0:
            spool_1 = 1.0
        if spool_2 < -1.0:
            spool_2 = -1.0
        if spool_2 > 1.0:
            spool_2 = 1.0
        # would growing this axis's integral (by its error) open a saturated spool further?
        if (saturated_1 and j11 * e_a * spool_1 > 0.0) or (
            saturated_2 and j21 * e_a * spool_2 > 0.0
        ):
            integral_a = previous_a
        if (saturated_1 and j12 * e_b * spool_1 > 0.0) or (
            saturated_2 and j22 * e_b * spool_2 > 0.0
        ):
            integral_b = previous_b
    return spool_1, spool_2, saturated_1, saturated_2, integral_a, integral_b


def _lowpass_coefficients(w_rad_s: float, period_s: float) -> tuple[float, float]:
    """The (gain, denominator) of one step of y'' = w^2 (u - y) - 2 zeta w y'
    (semi-implicit Euler, stable at any step) for corner `w_rad_s` at `period_s`:
    rate = (rate + gain (u - y)) / denominator, y += period * rate."""
    return period_s * w_rad_s * w_rad_s, 1.0 + 2.0 * _LOWPASS_DAMPING * w_rad_s * period_s


def _adapt_valves(
    k: LawConstants,
    state: ControlLawState,
    supply_pa: float,
    load_pressures_pa: tuple[float, float],
    actuator_rates_m_s: tuple[float, float],
) -> None:
    """One recursive-least-squares step per valve (`_adapt_valves_kernel`) on a state,
    with the spool x commanded last cycle. `k` is the law's `law_constants`."""
    _adapt_valves_kernel(
        robust_kernel_constants(k), state.flat, supply_pa, load_pressures_pa[0],
        load_pressures_pa[1], actuator_rates_m_s[0], actuator_rates_m_s[1],
    )  # fmt: skip


def _adapt_valves_kernel(
    constants: Sequence[float],
    s: MutableSequence[float],
    supply_pa: float,
    load_1: float,
    load_2: float,
    rate_1: float,
    rate_2: float,
) -> None:
    """One recursive-least-squares step per valve (module docstring): the velocity the
    actuator made against g * kv x + c * kv, with the spool x commanded last cycle, on
    `robust_law_kernel`'s flat constants and state; the clamps are written as min/max
    compare."""
    (
        _, _, _, _, _, _, _, _, _, _, _, area, flow_gain, tank, half_min_drop, _, _, _, _, _,
        _, _, _, _, lp_gain, lp_denominator, forget, low, high, min_velocity, max_null,
        period_s, p00_max, p11_max,
    ) = constants  # fmt: skip
    available = supply_pa - tank
    for i in range(2):
        x = s[25 + i]
        load = load_1 if i == 0 else load_2
        drop = 0.5 * (available - load if x >= 0.0 else available + load)
        if half_min_drop > drop:
            drop = half_min_drop
        # actuator velocity per unit opening that the model's valve gives at this load
        kv = flow_gain * math.sqrt(drop) / area
        f = 13 + 6 * i  # this valve's filters: v, kv x, kv, each [y, y']
        # the three low-passes (`_lowpass_coefficients`' step)
        y_rate = (s[f + 1] + lp_gain * ((rate_1 if i == 0 else rate_2) - s[f])) / lp_denominator
        measured = s[f] + period_s * y_rate
        s[f] = measured
        s[f + 1] = y_rate
        y_rate = (s[f + 3] + lp_gain * (kv * x - s[f + 2])) / lp_denominator
        h0 = s[f + 2] + period_s * y_rate
        s[f + 2] = h0
        s[f + 3] = y_rate
        y_rate = (s[f + 5] + lp_gain * (kv - s[f + 4])) / lp_denominator
        h1 = s[f + 4] + period_s * y_rate
        s[f + 4] = h1
        s[f + 5] = y_rate
        if abs(measured) <= min_velocity or abs(h0) <= min_velocity:
            # at rest (or nearly) the null and the gain are not observable: a hold whose
            # spool sits off centre to cancel a null bias moves nothing, and there h0
            # and h1 are proportional (learning there once threw the gain to 0.5)
            continue
        p = 31 + 3 * i
        p00, p01, p11 = s[p], s[p + 1], s[p + 2]
        ph0 = p00 * h0 + p01 * h1
        ph1 = p01 * h0 + p11 * h1
        denominator = forget + h0 * ph0 + h1 * ph1
        k0, k1 = ph0 / denominator, ph1 / denominator
        g, c = s[27 + i], s[29 + i]
        error = measured - (g * h0 + c * h1)
        g += k0 * error
        if low > g:
            g = low
        if high < g:
            g = high
        bound = max_null * g
        s[27 + i] = g
        c += k1 * error
        if -bound > c:
            c = -bound
        if bound < c:
            c = bound
        s[29 + i] = c
        p00 = (p00 - k0 * ph0) / forget
        if p00_max < p00:
            p00 = p00_max
        p11 = (p11 - k1 * ph1) / forget
        if p11_max < p11:
            p11 = p11_max
        # the caps must leave the covariance positive definite: bound the coupling
        bound_01 = 0.99 * math.sqrt((0.0 if p00 < 0.0 else p00) * (0.0 if p11 < 0.0 else p11))
        p01 = (p01 - k0 * ph1) / forget
        if -bound_01 > p01:
            p01 = -bound_01
        if bound_01 < p01:
            p01 = bound_01
        s[p] = p00
        s[p + 1] = p01
        s[p + 2] = p11
