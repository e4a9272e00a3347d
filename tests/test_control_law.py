"""The robust law's parts against known answers: the oil column's frequency and the
pressure feedback's damping from the linear equations, the actuator-space mass from
the inverse dynamics, the valve adaptation on a valve of known gain and null, and the
law reducing to computed torque when its additions are off; and every law's per-cycle
fast path against the law composed of the reference physics, bit for bit."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from controller.control import (
    ControlLawState,
    _adapt_valves,
    actuator_space_masses,
    chamber_volumes,
    control,
    law_constants,
    mid_stroke_length_m,
    oil_column_frequency_rad_s,
    pressure_feedback_gain,
)
from controller.trajectory import Reference, Segment
from rig.config import ControlLaw
from rig.dynamics import inverse_dynamics, joint_space_terms
from rig.hydraulics import hydraulic_params, steady_velocity
from rig.kinematics import actuator_lengths
from tests.conftest import random_workspace_states
from tests.control_law_reference import ReferenceLawState, reference_control

PERIOD_S = 1e-3


@pytest.fixture(scope="module")
def hp(config):
    return hydraulic_params(config)


def test_actuator_space_mass_is_what_the_inverse_dynamics_push(model):
    """Actuator 1 accelerated at 1 m/s^2, actuator 2 held: the force on actuator 1 beyond
    the static one is its actuator-space mass (J^-T M J^-1)_11, at rest (no velocity
    terms) and with no damping."""
    m = model._replace(damping_n_s_per_m=0.0)
    terms = joint_space_terms(m, 0.0, 0.0, 0.0, 0.0)
    j = np.array([[terms[2], terms[3]], [terms[4], terms[5]]])
    for i, expected in enumerate(actuator_space_masses(terms)):
        accel = np.linalg.solve(j, np.eye(2)[i])  # joint accelerations for d_i'' = 1
        moving = inverse_dynamics(m, 0.0, 0.0, 0.0, 0.0, *accel)
        static = inverse_dynamics(m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        pushed = (moving.force_1_n - static.force_1_n, moving.force_2_n - static.force_2_n)[i]
        assert pushed == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("damping_ratio", [0.0, 0.12, 0.5])
def test_pressure_feedback_adds_the_stated_damping(model, hp, damping_ratio):
    """The linear oil column at mid-stroke, state (p_L, v): p_L' = c (-K p_L - A v),
    m v' = A p_L. Its eigenvalues give the frequency and the damping ratio K gives."""
    k_gain = pressure_feedback_gain(model, hp, damping_ratio)[0]
    v_a, v_b = chamber_volumes(hp, mid_stroke_length_m(hp))
    c = hp.bulk_modulus_pa * (1.0 / v_a + 1.0 / v_b)
    mass = actuator_space_masses(joint_space_terms(model, 0.0, 0.0, 0.0, 0.0))[0]
    area = hp.piston_area_m2
    a = np.array([[-c * k_gain, -c * area], [area / mass, 0.0]])
    lam = np.linalg.eigvals(a)[0]
    assert abs(lam) == pytest.approx(oil_column_frequency_rad_s(model, hp)[0], rel=1e-9)
    assert -lam.real / abs(lam) == pytest.approx(damping_ratio, abs=1e-9)
    assert 2 * math.pi * 45 < abs(lam) < 2 * math.pi * 60  # the ~50 Hz mode of the rig


def _drive(model, hp, cfg, state, gain, bias, seconds, amplitude=0.3, supply=None):
    """The valve adaptation on an actuator that moves as a valve of `gain` x the model's
    and null `bias` does (steady velocity, no load), the spool a 1 Hz sine."""
    supply = hp.supply_pressure_pa if supply is None else supply
    true_hp = hp._replace(
        valve_flow_gain_m3_s_per_sqrt_pa=hp.valve_flow_gain_m3_s_per_sqrt_pa * gain,
        valve_null_bias=bias,
    )
    constants = law_constants(model, hp, cfg, PERIOD_S)
    for k in range(round(seconds / PERIOD_S)):
        x = amplitude * math.sin(2 * math.pi * k * PERIOD_S)
        rate = steady_velocity(true_hp, x, 0.0, supply)
        state.last_spool = [x, x]
        _adapt_valves(constants, state, supply, (0.0, 0.0), (rate, rate))


@pytest.mark.parametrize(("gain", "bias"), [(0.7, 0.02), (1.3, -0.02), (1.0, 0.0)])
def test_the_adaptation_finds_a_valves_gain_and_null(config, model, hp, gain, bias):
    state = ControlLawState()
    _drive(model, hp, config.controller, state, gain, bias, 4.0)
    assert state.valve_gain[0] == pytest.approx(gain, abs=0.02)
    assert state.valve_null[0] == pytest.approx(bias, abs=0.003)


def test_the_adaptation_learns_nothing_at_rest_and_stays_in_bounds(config, model, hp):
    cfg = config.controller
    state = ControlLawState()
    _drive(model, hp, cfg, state, 1.3, 0.02, 2.0, amplitude=1e-4)  # below min_velocity_m_s
    assert state.valve_gain == [1.0, 1.0] and state.valve_null == (0.0, 0.0)
    low, high = cfg.valve_adaptation.gain_bounds
    state = ControlLawState()
    _drive(model, hp, cfg, state, 3.0, 0.0, 3.0)  # a valve beyond the bounds
    assert state.valve_gain[0] == high
    state = ControlLawState()
    _drive(model, hp, cfg, state, 0.2, 0.0, 3.0)
    assert state.valve_gain[0] == low


REF = Reference(0.0, (0.05, -0.03), (0.4, -0.2), (3.0, -1.0), (50.0, 20.0), Segment.MOVE, 0, False)


def test_without_its_additions_the_robust_law_is_computed_torque(config, model, hp):
    """No pressures, no low-pass, the valve's gain as the model's: the same spools,
    forces and accelerations as computed torque, cycle after cycle."""
    cfg = dataclasses.replace(config.controller, feedback_lowpass_hz=0.0)
    robust = dataclasses.replace(cfg, law=ControlLaw.ROBUST)
    ct = dataclasses.replace(cfg, law=ControlLaw.COMPUTED_TORQUE)
    s_robust, s_ct = ControlLawState(), ControlLawState()
    supply = hp.supply_pressure_pa
    for k in range(50):
        q = (0.05 + 1e-4 * math.sin(k), -0.03 + 2e-4 * math.cos(k))
        args = (PERIOD_S, q[0], q[1], 0.39, -0.21, REF, supply)
        a = control(model, hp, robust, s_robust, *args, None)
        b = control(model, hp, ct, s_ct, *args)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15)


def test_pressure_feedback_opens_against_a_pressure_surge(config, model, hp):
    """A load pressure rising above the demanded one (the oil column compressing) takes
    flow away: the spool closes from where it was, by K dP / (valve gain at the load)."""
    cfg = config.controller
    supply = hp.supply_pressure_pa
    args = (PERIOD_S, 0.05, -0.03, 0.4, -0.2, REF, supply)
    calm, surge = ControlLawState(), ControlLawState()
    demanded = control(model, hp, cfg, ControlLawState(), *args, None)
    steady = (demanded.force_1_n / hp.piston_area_m2, demanded.force_2_n / hp.piston_area_m2)
    control(model, hp, cfg, calm, *args, steady)
    control(model, hp, cfg, surge, *args, steady)
    a = control(model, hp, cfg, calm, *args, steady)
    b = control(model, hp, cfg, surge, *args, (steady[0] + 2e5, steady[1]))
    assert b.spool_1 < a.spool_1
    assert b.spool_2 == pytest.approx(a.spool_2, rel=1e-9)


def test_a_hold_that_cancels_a_null_bias_teaches_nothing(config, model, hp):
    """At a hold the spool sits at -b to cancel a valve's null bias b: the opening the
    model sees is |kv b| (above the learning threshold for 2 %), the actuator does not
    move, and opening and null are indistinguishable; the estimates must not move. (They
    once did: learning there, with the covariance's coupling left unbounded while its
    diagonal was capped, the covariance went indefinite and threw the gain to its bound,
    and the hold rang.)"""
    state = ControlLawState()
    _drive(model, hp, config.controller, state, 1.3, 0.02, 4.0)  # learnt while moving
    learnt = (list(state.valve_gain), state.valve_null)
    true_hp = hp._replace(valve_null_bias=0.02)
    rng = np.random.default_rng(7)
    constants = law_constants(model, hp, config.controller, PERIOD_S)
    for _ in range(8000):
        state.last_spool = [-0.02, -0.02]
        rate = steady_velocity(true_hp, -0.02, 0.0, hp.supply_pressure_pa)
        assert abs(rate) < 1e-12
        rate += rng.normal(0.0, 3e-3)  # the estimated velocity's noise
        _adapt_valves(constants, state, hp.supply_pressure_pa, (0.0, 0.0), (rate, rate))
    assert state.valve_gain == pytest.approx(learnt[0], abs=0.02)
    assert state.valve_null == pytest.approx(learnt[1], abs=0.003)


_STATE_FIELDS = (
    "integral_alpha", "integral_beta", "lowpass", "pressure_previous", "highpass",
    "adapt_filters", "last_spool", "valve_gain", "valve_null_flow", "adapt_covariance",
    "pressure_gain",
)  # fmt: skip


def _law_state(state):
    """The state's every field but its caches (of `law_constants` and of the last
    reference's force rate, which the reference, deriving everything per cycle, never
    fills), by name: `ControlLawState`'s views of its flat state, or
    `ReferenceLawState`'s lists."""
    return {name: getattr(state, name) for name in _STATE_FIELDS}


def _law_variants(cfg):
    """Every law, and the robust law with each of its additions off."""
    replace = dataclasses.replace
    return {
        "pd": replace(cfg, law=ControlLaw.PD),
        "computed_torque": replace(cfg, law=ControlLaw.COMPUTED_TORQUE),
        "computed_torque_no_coulomb": replace(
            cfg, law=ControlLaw.COMPUTED_TORQUE, coulomb_compensation=False
        ),
        "robust": replace(cfg, law=ControlLaw.ROBUST),
        "robust_no_lowpass": replace(cfg, law=ControlLaw.ROBUST, feedback_lowpass_hz=0.0),
        "robust_no_adaptation": replace(
            cfg,
            law=ControlLaw.ROBUST,
            valve_adaptation=dataclasses.replace(cfg.valve_adaptation, enabled=False),
        ),
    }


def law_inputs(model, hp, cycles, seed=1515):
    """The law's inputs for `cycles` cycles of 1 ms, as `control`'s arguments after the
    state (tests/test_control_law_compiled.py records them too): seeded estimates
    across the workspace (rates to 3 rad/s), references off them by up to 0.3 rad one
    cycle in three (the spools saturate, the anti-windup holds an integral), reference
    rates, accelerations and jerks to 2 rad/s, 50 rad/s^2, 2000 rad/s^3, one cycle in
    four the last reference again (a hold: the force rate's cache), supply from nominal
    down to a sixth of it, load pressures to +-15 MPa and for one cycle in ten none
    (the pressure feedback's restart)."""
    rng = random.Random(seed)
    nominal = hp.supply_pressure_pa
    previous_ref = REF
    inputs = []
    for k, (alpha, beta, alpha_dot, beta_dot) in enumerate(
        random_workspace_states(model, cycles, seed=seed)
    ):
        spread = 0.3 if k % 3 == 0 else 0.01
        ref = Reference(
            k * PERIOD_S,
            (alpha + rng.uniform(-spread, spread), beta + rng.uniform(-spread, spread)),
            (rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0)),
            (rng.uniform(-50.0, 50.0), rng.uniform(-50.0, 50.0)),
            (rng.uniform(-2000.0, 2000.0), rng.uniform(-2000.0, 2000.0)),
            Segment.MOVE,
            0,
            False,
        )
        if k % 4 == 1:  # the last reference again, as in a hold (the force rate's cache)
            ref = previous_ref._replace(t_s=k * PERIOD_S)
        previous_ref = ref
        supply = nominal * rng.choice((1.0, 1.0, 0.5, 1.0 / 6.0))
        pressures = None
        if k % 10 != 9:
            pressures = (rng.uniform(-15e6, 15e6), rng.uniform(-15e6, 15e6))
        inputs.append((PERIOD_S, alpha, beta, alpha_dot, beta_dot, ref, supply, pressures))
    return inputs


@pytest.mark.parametrize(
    "variant",
    [
        "pd",
        "computed_torque",
        "computed_torque_no_coulomb",
        "robust",
        "robust_no_lowpass",
        "robust_no_adaptation",
    ],
)
def test_the_fast_law_is_the_law_of_the_reference_physics_bit_for_bit(config, model, hp, variant):
    """`control` against `reference_control` (the law as written on rig.dynamics'
    reference functions, tests/control_law_reference.py), 1500 cycles of 1 ms on one
    state each, `law_inputs`' (the spools saturate, the anti-windup holds an
    integral). Every output and the whole
    state after every cycle are the same floats, and the output's actuator lengths
    are `actuator_lengths`' at the estimate."""
    cfg = _law_variants(config.controller)[variant]
    fast, reference = ControlLawState(), ReferenceLawState()
    saturated = 0
    states = law_inputs(model, hp, 1500)
    for k, args in enumerate(states):
        _, alpha, beta = args[:3]
        out = control(model, hp, cfg, fast, *args)
        assert out == reference_control(model, hp, cfg, reference, *args), k
        # the lengths it reports are the safety's (Controller.cycle may take them)
        assert (out.length_1_m, out.length_2_m) == actuator_lengths(model, alpha, beta), k
        assert _law_state(fast) == _law_state(reference), k
        saturated += out.saturated_1 or out.saturated_2
    assert 0 < saturated < len(states)  # both sides of the clamp were held
    if cfg.law is ControlLaw.ROBUST and cfg.valve_adaptation.enabled:
        assert fast.valve_gain != [1.0, 1.0]  # the adaptation learnt (and was held)
