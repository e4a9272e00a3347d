"""The state estimator: model matrices, convergence, gate, dropouts, initialisation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise

from controller.estimator import (
    Estimator,
    control_matrix,
    measurement_matrix,
    process_noise,
    transition,
)
from rig.config import EstimatorConfig, RigConfig

DT = 1e-3


@pytest.fixture
def cfg(config: RigConfig) -> EstimatorConfig:
    return config.controller.estimator


def truth(t: float) -> tuple[float, float, float, float, float, float]:
    """alpha = 0.1 sin(2 pi t), beta = 0.05 t^2: (alpha, alpha_dot, alpha_ddot, beta, ...)."""
    w = 2.0 * math.pi
    return (
        0.1 * math.sin(w * t),
        0.1 * w * math.cos(w * t),
        -0.1 * w * w * math.sin(w * t),
        0.05 * t * t,
        0.1 * t,
        0.1,
    )


def run_trajectory(
    cfg: EstimatorConfig, seconds: float, seed: int, settle_s: float = 0.5
) -> tuple[Estimator, np.ndarray, np.ndarray]:
    """Noisy samples of the known trajectory every cycle, u = the true acceleration.

    Returns the estimator and the position and velocity errors after ``settle_s``.
    """
    rng = np.random.default_rng(seed)
    est = Estimator(cfg, DT)
    sd = cfg.measurement_std_rad
    pos_err, vel_err = [], []
    for i in range(round(seconds / DT) + 1):
        t = i * DT
        a, ad, _, b, bd, _ = truth(t)
        est.update(a + sd * rng.standard_normal(), b + sd * rng.standard_normal())
        if t >= settle_s:
            p, v = est.position, est.velocity
            pos_err.append((p[0] - a, p[1] - b))
            vel_err.append((v[0] - ad, v[1] - bd))
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)  # acceleration over the coming period
        est.predict(add, bdd)
    return est, np.array(pos_err), np.array(vel_err)


def rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt((e**2).mean(axis=0))


# ------------------------------------------------------------------------ matrices


def test_model_matrices() -> None:
    dt = 2e-3
    f = transition(dt)
    assert np.array_equal(f, [[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]])
    b = control_matrix(dt)
    assert np.array_equal(b, [[dt * dt / 2, 0], [dt, 0], [0, dt * dt / 2], [0, dt]])
    q = process_noise(dt, 20.0)
    # filterpy's own piecewise white-noise model, two axes of [x, x'], ordered by axis
    expected = Q_discrete_white_noise(dim=2, dt=dt, var=400.0, block_size=2)
    np.testing.assert_allclose(q, expected, rtol=1e-12, atol=0)
    assert q[0:2, 2:4].sum() == 0.0
    assert np.array_equal(measurement_matrix(True, True), [[1, 0, 0, 0], [0, 0, 1, 0]])
    assert np.array_equal(measurement_matrix(False, True), [[0, 0, 1, 0]])
    with pytest.raises(ValueError):
        measurement_matrix(False, False)


def test_constructor_checks_period(cfg: EstimatorConfig) -> None:
    with pytest.raises(ValueError, match="period_s"):
        Estimator(cfg, 0.0)
    with pytest.raises(ValueError, match="period_s"):
        Estimator(cfg, math.nan)


# --------------------------------------------------------------------- convergence


def test_converges_on_known_trajectory_with_shipped_noise(cfg: EstimatorConfig) -> None:
    # measured: position RMS 0.66-0.71 sigma_m, velocity RMS 0.0148-0.0159 rad/s (5 seeds)
    est, pos_err, vel_err = run_trajectory(cfg, 2.0, seed=1)
    sd = cfg.measurement_std_rad
    assert np.all(rms(pos_err) < 0.8 * sd)
    assert np.all(np.abs(pos_err).max(axis=0) < 4.0 * sd)
    assert np.all(rms(vel_err) < 0.02)
    assert np.all(np.abs(vel_err).max(axis=0) < 0.08)
    assert est.rejected == 0
    assert est.valid and est.invalid_reason is None


def test_converges_tighter_with_a_quieter_acceleration_model(cfg: EstimatorConfig) -> None:
    # sigma_a = 1 rad/s^2 trusts u more: measured position RMS 0.34-0.38 sigma_m,
    # velocity RMS 0.0016-0.0018 rad/s (5 seeds)
    quiet = dataclasses.replace(cfg, acceleration_std_rad_s2=1.0)
    est, pos_err, vel_err = run_trajectory(quiet, 2.0, seed=2)
    sd = quiet.measurement_std_rad
    assert np.all(rms(pos_err) < 0.45 * sd)
    assert np.all(rms(vel_err) < 0.0025)
    assert est.rejected == 0


def test_innovations_are_consistent_with_s(cfg: EstimatorConfig) -> None:
    """On a plant that is exactly the model (white acceleration of the configured std on
    top of u), the gate's distance squared averages 1: S = H P H^T + R is right."""
    rng = np.random.default_rng(7)
    f, b = transition(DT), control_matrix(DT)
    sa, sd = cfg.acceleration_std_rad_s2, cfg.measurement_std_rad
    x = np.array([[0.05], [0.2], [-0.03], [-0.1]])
    u = np.array([[3.0], [-2.0]])
    est = Estimator(cfg, DT)
    d2 = []
    for i in range(10_000):
        z = x[[0, 2], 0] + sd * rng.standard_normal(2)
        r = est.update(float(z[0]), float(z[1]))
        if i >= 100:
            d2 += [r.alpha_distance**2, r.beta_distance**2]
        x = f @ x + b @ (u + sa * rng.standard_normal((2, 1)))
        est.predict(float(u[0, 0]), float(u[1, 0]))
    assert abs(np.mean(d2) - 1.0) < 0.05  # the mean of 19800 chi2(1): std 0.01


def test_distance_uses_the_filters_s(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    est.update(0.0, 0.0)
    for _ in range(50):
        est.predict(0.0, 0.0)
        est.update(0.0, 0.0)
    est.predict(0.0, 0.0)
    kf = est.kalman_filter
    h = measurement_matrix(False, True)
    s = float((h @ kf.P @ h.T)[0, 0]) + cfg.measurement_std_rad**2
    z = 2.0 * math.sqrt(s)
    r = est.update(None, z)
    assert r.beta_fused and not r.beta_rejected and not r.alpha_fused
    assert math.isnan(r.alpha_distance)
    assert r.beta_distance == pytest.approx(2.0, rel=1e-12)
    assert kf.S.shape == (1, 1) and kf.S[0, 0] == pytest.approx(s, rel=1e-12)


# ------------------------------------------------------------ filterpy quirks: shape, u


@pytest.mark.parametrize(
    "samples", [(0.01, None), (None, 0.02), (0.01, 0.02), (None, None)], ids=str
)
def test_state_keeps_its_column_shape(cfg: EstimatorConfig, samples: tuple) -> None:
    est = Estimator(cfg, DT)
    est.update(0.01, 0.02)
    kf = est.kalman_filter
    for _ in range(20):
        est.predict(1.0, -1.0)
        assert kf.x.shape == (4, 1)
        est.update(*samples)
        assert kf.x.shape == (4, 1)
        assert kf.P.shape == (4, 4)
        assert np.all(np.isfinite(kf.x))
    assert all(isinstance(v, float) for v in (*est.position, *est.velocity))


def test_commanded_acceleration_moves_the_prediction(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    est.update(0.1, -0.2)
    a_alpha, a_beta = 3.0, -5.0
    n = 15  # within max_prediction_s: still valid
    for _ in range(n):
        est.predict(a_alpha, a_beta)
        est.update(None, None)
    t = n * DT
    alpha, beta = est.position
    assert alpha - 0.1 == pytest.approx(0.5 * a_alpha * t * t, rel=1e-9)
    assert beta + 0.2 == pytest.approx(0.5 * a_beta * t * t, rel=1e-9)
    assert est.velocity == pytest.approx((a_alpha * t, a_beta * t), rel=1e-9)
    assert est.valid
    assert est.predict_only_cycles == n

    still = Estimator(cfg, DT)
    still.update(0.1, -0.2)
    for _ in range(n):
        still.predict(0.0, 0.0)
        still.update(None, None)
    assert still.position == (0.1, -0.2)


def test_non_finite_inputs_do_not_poison_the_state(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    est.update(0.1, 0.2)
    est.predict(math.nan, math.inf)
    r = est.update(math.nan, 0.2)
    assert r.alpha_rejected and not r.alpha_fused and r.alpha_distance == math.inf
    assert r.beta_fused
    assert est.rejected == 1
    assert np.all(np.isfinite(est.kalman_filter.x))
    assert est.position[0] == pytest.approx(0.1, abs=1e-12)


# ----------------------------------------------------------------------------- gate


def test_spike_is_rejected_and_the_estimate_barely_moves(cfg: EstimatorConfig) -> None:
    rng = np.random.default_rng(3)
    sd = cfg.measurement_std_rad
    est = Estimator(cfg, DT)
    spike_at = 500
    for i in range(1000):
        t = i * DT
        a, _, _, b, _, _ = truth(t)
        za = a + sd * rng.standard_normal()
        zb = b + sd * rng.standard_normal()
        if i == spike_at:
            before = est.position
            r = est.update(za + 0.05, zb)
            assert r.alpha_rejected and not r.alpha_fused
            assert r.alpha_distance > 100.0
            assert r.beta_fused and not r.beta_rejected
            assert est.rejected == 1
            # alpha only predicted: it moved by its ~0.63 mrad per cycle, not 0.05 rad
            assert abs(est.position[0] - a) < 4.0 * sd
            assert abs(est.position[0] - before[0]) < 1e-3
        else:
            r = est.update(za, zb)
            assert not (r.alpha_rejected or r.beta_rejected)
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)
        est.predict(add, bdd)
    assert est.rejected == 1
    assert est.valid


def test_no_rejections_over_a_long_clean_run(cfg: EstimatorConfig) -> None:
    assert cfg.gate_sigma == 6.0
    est, pos_err, _ = run_trajectory(cfg, 10.0, seed=11)
    assert est.rejected == 0
    assert est.fused == 2 * 10_001
    assert est.predict_only_cycles == 0
    assert np.all(rms(pos_err) < 0.8 * cfg.measurement_std_rad)


def test_first_sample_is_never_gated(cfg: EstimatorConfig) -> None:
    tight = dataclasses.replace(cfg, gate_sigma=0.1)
    est = Estimator(tight, DT)
    r = est.update(0.7, -0.6)
    assert r.alpha_fused and r.beta_fused and not (r.alpha_rejected or r.beta_rejected)
    assert est.rejected == 0 and est.fused == 2


# -------------------------------------------------------------------------- dropouts


def test_short_dropout_is_ridden_through(cfg: EstimatorConfig) -> None:
    rng = np.random.default_rng(5)
    sd = cfg.measurement_std_rad
    est = Estimator(cfg, DT)
    for i in range(600):
        t = i * DT
        a, _, _, b, _, _ = truth(t)
        dropped = 300 <= i < 305
        za = None if dropped else a + sd * rng.standard_normal()
        r = est.update(za, b + sd * rng.standard_normal())
        if dropped:
            assert not r.alpha_fused and not r.alpha_rejected and r.beta_fused
            assert est.valid, est.invalid_reason
            # predicted forward with u: the truth moves 0.63 mrad per cycle here
            assert abs(est.position[0] - a) < 4.0 * sd
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)
        est.predict(add, bdd)
    assert est.valid
    assert est.predict_only_cycles == 0  # beta was fused in every cycle
    assert est.rejected == 0


def test_long_dropout_invalidates_and_recovers(cfg: EstimatorConfig) -> None:
    assert cfg.max_prediction_s == pytest.approx(0.02)
    sd = cfg.measurement_std_rad
    est = Estimator(cfg, DT)
    rng = np.random.default_rng(9)

    def cycle(t: float, alpha_present: bool, beta_present: bool) -> None:
        a, _, _, b, _, _ = truth(t)
        est.update(
            a + sd * rng.standard_normal() if alpha_present else None,
            b + sd * rng.standard_normal() if beta_present else None,
        )
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)
        est.predict(add, bdd)

    i = 0
    for i in range(300):
        cycle(i * DT, True, True)
    # both silent: predict-only cycles; 20 missing samples (20 ms) are still valid
    for k in range(1, 31):
        i += 1
        a, _, _, b, _, _ = truth(i * DT)
        est.update(None, None)
        if k <= 20:
            assert est.valid, (k, est.invalid_reason)
            assert est.invalid_reason is None
        else:
            assert not est.valid
            reason = est.invalid_reason
            assert reason is not None and "alpha" in reason and "beta" in reason
            assert f"{k * DT:.3f} s" in reason
        # the prediction with the true u stays on the trajectory, drifting only with the
        # velocity error at the start of the dropout (at most 0.06 rad/s, measured)
        bound = 4.0 * sd + 0.06 * k * DT
        assert abs(est.position[0] - a) < bound and abs(est.position[1] - b) < bound
        _, _, add, _, _, bdd = truth(i * DT + 0.5 * DT)
        est.predict(add, bdd)
    assert est.predict_only_cycles == 30

    # only beta comes back: alpha is still named, beta no longer
    i += 1
    a, _, _, b, _, _ = truth(i * DT)
    r = est.update(None, b + sd * rng.standard_normal())
    assert r.beta_fused and not est.valid
    assert est.invalid_reason is not None
    assert "alpha" in est.invalid_reason and "beta" not in est.invalid_reason
    _, _, add, _, _, bdd = truth(i * DT + 0.5 * DT)
    est.predict(add, bdd)

    i += 1
    a, _, _, b, _, _ = truth(i * DT)
    r = est.update(a + sd * rng.standard_normal(), b + sd * rng.standard_normal())
    assert r.alpha_fused and r.beta_fused  # the widened gate takes them back
    assert est.valid and est.invalid_reason is None
    assert est.time_since_fused_s == (0.0, 0.0)
    assert est.rejected == 0


def test_rejected_samples_do_not_keep_the_estimate_valid(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    est.update(0.0, 0.0)
    for _ in range(21):
        est.predict(0.0, 0.0)
        r = est.update(0.0, 0.5)  # beta stuck far off: refused every cycle
        assert r.beta_rejected
    assert not est.valid
    assert est.invalid_reason is not None and est.invalid_reason.startswith("beta:")
    assert est.rejected == 21


# -------------------------------------------------------------------- initialisation


def test_initialises_from_the_first_sample_of_each_axis(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    assert not est.initialised and not est.valid
    assert est.invalid_reason == "alpha: no measurement yet; beta: no measurement yet"

    est.predict(0.0, 0.0)
    r = est.update(0.4, None)
    assert r.alpha_fused and math.isnan(r.alpha_distance)
    assert est.axis_initialised == (True, False)
    assert not est.initialised and not est.valid
    assert est.invalid_reason == "beta: no measurement yet"
    assert est.position[0] == 0.4  # the sample itself, no pull towards the prior 0
    assert est.velocity[0] == 0.0
    var = est.covariance_diagonal
    assert var[0] == pytest.approx(cfg.measurement_std_rad**2)
    assert var[1] == pytest.approx(3.0**2)

    est.predict(0.0, 0.0)
    est.update(0.4, -0.3)
    assert est.initialised and est.valid
    assert est.position[1] == -0.3
    assert est.position[0] == pytest.approx(0.4, abs=1e-12)

    # the following samples are fused, and nothing drags the estimate towards 0
    for _ in range(100):
        est.predict(0.0, 0.0)
        est.update(0.4, -0.3)
    assert est.position == pytest.approx((0.4, -0.3), abs=1e-9)
    assert est.velocity == pytest.approx((0.0, 0.0), abs=1e-6)
    assert est.rejected == 0


def test_reset_forgets_everything(cfg: EstimatorConfig) -> None:
    est = Estimator(cfg, DT)
    est.update(0.2, 0.1)
    est.predict(0.0, 0.0)
    est.update(0.5, None)  # rejected
    est.predict(0.0, 0.0)
    est.update(None, None)
    assert (est.fused, est.rejected, est.predict_only_cycles) == (2, 1, 2)
    est.reset()
    assert not est.initialised and not est.valid
    assert (est.fused, est.rejected, est.predict_only_cycles) == (0, 0, 0)
    est.update(-0.25, 0.35)  # initialises again, no blend with the old state
    assert est.position == (-0.25, 0.35)
    assert est.velocity == (0.0, 0.0)


# ------------------------------------------------------------------- re-acquisition

LSB_RAD = 2.0 * math.pi / 65536  # the transducers' 16 bits over one turn


def quantised(angle: float) -> float:
    return round(angle / LSB_RAD) * LSB_RAD


def settled(cfg: EstimatorConfig, **kwargs: float) -> Estimator:
    """An estimator that has fused 200 noise-free samples of both axes at rest at 0 (its
    rate no longer has the 3 rad/s uncertainty of a first sample)."""
    est = Estimator(cfg, DT, **kwargs)
    est.update(0.0, 0.0)
    for _ in range(199):
        est.predict(0.0, 0.0)
        est.update(0.0, 0.0)
    return est


def test_a_step_in_the_measurement_is_reacquired_on_its_third_sample(
    cfg: EstimatorConfig,
) -> None:
    """A persistent 1.5 mrad offset on alpha (25 sigma of the innovation) while the axes
    move: its first two samples are rejected like a spike, the third re-acquires alpha,
    and the estimate is back on the (offset) measurement with the rate undisturbed.

    The gate alone (before re-acquisition) refused 6 samples of this step, then fused
    it with the grown covariance: a rate error of 0.25 rad/s (measured, same seed)."""
    rng = np.random.default_rng(21)
    sd = cfg.measurement_std_rad
    step, at = 1.5e-3, 500
    est = Estimator(cfg, DT)
    for i in range(1000):
        t = i * DT
        a, ad, _, b, _, _ = truth(t)
        offset = step if i >= at else 0.0
        r = est.update(a + offset + sd * rng.standard_normal(), b + sd * rng.standard_normal())
        assert r.beta_fused and not r.beta_rejected and not r.beta_reacquired
        if i in (at, at + 1):
            assert r.alpha_rejected and not r.alpha_fused and not r.alpha_reacquired
            assert r.alpha_distance > cfg.gate_sigma
        elif i == at + 2:
            assert r.alpha_reacquired and r.alpha_fused and not r.alpha_rejected
            assert r.alpha_distance > cfg.gate_sigma
            # re-initialised on the sample: within the sample's own noise of the truth
            assert abs(est.position[0] - (a + step)) < 4.0 * sd
        else:
            assert r.alpha_fused and not (r.alpha_rejected or r.alpha_reacquired), i
        assert est.valid, (i, est.invalid_reason)
        if i >= at:
            # the rate is kept through the step, not kicked by it
            assert abs(est.velocity[0] - ad) < 0.08, i
        if i >= at + 20:  # converged on the new measurement
            assert abs(est.position[0] - (a + step)) < 4.0 * sd, i
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)
        est.predict(add, bdd)
    assert est.rejected == 2
    assert est.reacquired == 1
    assert est.predict_only_cycles == 0


def test_a_frozen_then_released_transducer_is_reacquired(cfg: EstimatorConfig) -> None:
    """The lockstep's frozen_sensor event replayed as measurements (16-bit counts, noise):
    alpha holds at 3 deg, its transducer freezes for 100 ms while the platform creeps
    up 1.1 mrad (the controller runs open loop on the frozen count), then is released.

    The frozen counts look like a platform at rest and are fused (the gate cannot tell);
    the release is a 1.1 mrad step (12 sigma): re-acquired on its third sample, the
    estimate on the platform from then on, valid throughout. (The gate alone: 4 samples
    refused, then a 0.20 rad/s rate kick; measured, same seed.)"""
    rng = np.random.default_rng(8)
    sd = 5.0e-5  # the simulator's transducer noise
    hold = math.radians(3.0)
    freeze, release = 300, 400
    creep = 0.011  # rad/s, the platform under the frozen transducer (lockstep: 1.07 mrad)
    est = Estimator(cfg, DT)
    frozen = None
    reacquired_at = None
    for i in range(600):
        true = hold + creep * DT * min(max(i - freeze, 0), release - freeze)
        z = quantised(true + sd * rng.standard_normal())
        if freeze <= i < release:
            frozen = z if frozen is None else frozen
            z = frozen
        r = est.update(z, -0.03)
        assert est.valid, (i, est.invalid_reason)
        if freeze <= i < release:
            assert r.alpha_fused  # the frozen counts are fused: nothing here can tell
        if r.alpha_reacquired:
            assert reacquired_at is None
            reacquired_at = i
        if i >= release + 10:
            assert abs(est.position[0] - true) < 2.0 * LSB_RAD, i
            assert abs(est.velocity[0]) < 0.08, i
        est.predict(0.0, 0.0)
    assert true - frozen > 1.0e-3  # the release is a step of more than 1 mrad
    assert reacquired_at == release + 2
    assert est.rejected == 2 and est.reacquired == 1


@pytest.mark.parametrize("amplitude", [1.5e-3, 0.05], ids=["1.5mrad", "50mrad"])
@pytest.mark.parametrize("count", [1, 2])
def test_a_spike_of_one_or_two_samples_is_still_rejected(
    cfg: EstimatorConfig, count: int, amplitude: float
) -> None:
    rng = np.random.default_rng(13)
    sd = cfg.measurement_std_rad
    est = Estimator(cfg, DT)
    at = 400
    for i in range(700):
        t = i * DT
        a, _, _, b, _, _ = truth(t)
        spike = amplitude if at <= i < at + count else 0.0
        r = est.update(a + spike + sd * rng.standard_normal(), b + sd * rng.standard_normal())
        if spike:
            assert r.alpha_rejected and not r.alpha_fused and not r.alpha_reacquired
        else:
            assert r.alpha_fused and not r.alpha_rejected, i
        # predicted through the spike: never pulled towards it
        assert abs(est.position[0] - a) < 4.0 * sd, i
        assert est.valid
        _, _, add, _, _, bdd = truth(t + 0.5 * DT)
        est.predict(add, bdd)
    assert est.rejected == count
    assert est.reacquired == 0


def test_samples_that_disagree_with_each_other_are_not_reacquired(
    cfg: EstimatorConfig,
) -> None:
    """Far-off samples scattered +-1.5 mrad about 20 mrad (noise, not a step; the step
    bound widened so that only their disagreement stops them): rejected every cycle,
    never re-acquired, invalid after max_prediction_s with the rejections named."""
    est = settled(cfg, max_step_rad=0.05)
    for k in range(1, 31):
        est.predict(0.0, 0.0)
        r = est.update(20e-3 + (1.5e-3 if k % 2 else -1.5e-3), 0.0)
        assert r.alpha_rejected and not r.alpha_reacquired, k
        assert est.valid == (k <= 20), k
    assert est.reacquired == 0 and est.rejected == 30
    reason = est.invalid_reason
    assert reason is not None and reason.startswith("alpha: no fused measurement for 0.030 s")
    assert "30 samples rejected" in reason


def test_a_step_larger_than_max_step_stays_rejected(cfg: EstimatorConfig) -> None:
    """A jump of 20 mrad (beyond max_step_rad, 10 mrad) is a sensor fault, not motion."""
    est = settled(cfg)
    for _ in range(21):
        est.predict(0.0, 0.0)
        r = est.update(0.0, 0.02)
        assert r.beta_rejected and not r.beta_fused and not r.beta_reacquired
    assert not est.valid and est.reacquired == 0
    # the same jump with a larger max_step_rad is re-acquired on its third sample
    wide = settled(cfg, max_step_rad=0.05)
    flags = []
    for _ in range(5):
        wide.predict(0.0, 0.0)
        flags.append(wide.update(0.0, 0.02).beta_reacquired)
    assert flags == [False, False, True, False, False]
    assert wide.position[1] == 0.02 and wide.valid


def test_a_transducer_frozen_while_moving_is_not_reacquired(cfg: EstimatorConfig) -> None:
    """Frozen at 1 rad/s, the innovations grow by 1 mrad a sample: they do not agree with
    each other (and the rate is never taken from them, so the frozen value is never
    taken for a platform at rest): rejected until invalid, as without re-acquisition."""
    rng = np.random.default_rng(17)
    sd = cfg.measurement_std_rad
    rate = 1.0
    est = Estimator(cfg, DT)
    frozen = None
    for i in range(300):
        z = rate * i * DT + sd * rng.standard_normal()
        if i >= 200:
            frozen = z if frozen is None else frozen
            z = frozen
        est.update(z, 0.0)
        est.predict(0.0, 0.0)
    assert est.reacquired == 0
    assert not est.valid and est.invalid_reason is not None
    assert est.invalid_reason.startswith("alpha:")
    assert est.velocity[0] == pytest.approx(rate, abs=0.05)  # still the rate before


def test_a_second_step_within_the_holdoff_is_not_reacquired(cfg: EstimatorConfig) -> None:
    """Two 3 mrad steps 30 ms apart: the first is re-acquired on its third sample; the
    second, inside the 100 ms hold-off, is left to the gate, which takes it only once
    the predicted covariance has grown (10 samples for 3 mrad); one after the hold-off
    is re-acquired again."""
    est = settled(cfg)
    log = []
    for i in range(1, 200):
        est.predict(0.0, 0.0)
        z = 3e-3 * ((i >= 10) + (i >= 40) + (i >= 150))
        r = est.update(z, 0.0)
        log.append("R" if r.alpha_reacquired else "F" if r.alpha_fused else "x")
    text = "".join(log)
    assert text.count("R") == 2 and est.reacquired == 2
    assert text[9:13] == "xxRF"  # the step at 10 (index 9) re-acquired on its third sample
    first_fused = text.index("F", 39)  # the step at 40 (index 39), inside the hold-off
    assert first_fused - 39 == 10 and text[39:first_fused] == "x" * 10
    assert text[149:153] == "xxRF"  # the step at 150, after the hold-off
    assert est.valid


def test_reacquisition_parameters_are_checked(cfg: EstimatorConfig) -> None:
    for bad in (2, 0, 3.0, True):
        with pytest.raises(ValueError, match="reacquire_samples"):
            Estimator(cfg, DT, reacquire_samples=bad)
    for bad in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_step_rad"):
            Estimator(cfg, DT, max_step_rad=bad)
    with pytest.raises(ValueError, match="reacquire_holdoff_s"):
        Estimator(cfg, DT, reacquire_holdoff_s=cfg.max_prediction_s)
    # more samples: a step waits for them (and a 3-sample excursion is a spike)
    est = settled(cfg, reacquire_samples=5)
    flags = []
    for _ in range(6):
        est.predict(0.0, 0.0)
        flags.append(est.update(1.5e-3, 0.0).alpha_reacquired)
    assert flags == [False, False, False, False, True, False]


def test_reset_forgets_runs_and_reacquisitions(cfg: EstimatorConfig) -> None:
    est = settled(cfg)
    for _ in range(3):
        est.predict(0.0, 0.0)
        est.update(2e-3, 0.0)
    assert est.reacquired == 1
    for _ in range(2):  # a new run of two, then reset: it must not carry over
        est.predict(0.0, 0.0)
        est.update(-2e-3, 0.0)
    est.reset()
    assert est.reacquired == 0 and est.rejected == 0
    est.update(0.0, 0.0)
    for _ in range(199):
        est.predict(0.0, 0.0)
        est.update(0.0, 0.0)
    flags = []
    for _ in range(3):  # no hold-off left from before, no run of two either
        est.predict(0.0, 0.0)
        flags.append(est.update(2e-3, 0.0).alpha_reacquired)
    assert flags == [False, False, True]


def test_any_valid_max_prediction_gives_a_valid_reacquire_holdoff(config) -> None:
    """The hold-off follows max_prediction_s (5x): a configuration that check-config
    accepts with a long prediction (0.25 s) once crashed `rigctl run` here."""
    long = dataclasses.replace(config.controller.estimator, max_prediction_s=0.25)
    estimator = Estimator(long, 0.001)
    assert estimator._holdoff_cycles == 1250
    shipped = Estimator(config.controller.estimator, 0.001)
    assert shipped._holdoff_cycles == 100  # 0.1 s, as before


def test_an_estimate_beyond_the_platforms_reach_is_not_believed(cfg: EstimatorConfig) -> None:
    """Bounded at +-0.5 rad: a first sample beyond it is not believed (invalid, the bound
    named, the estimate held at the bound); an estimate predicted out past it (a rate of
    20 rad/s after a dropout) is held there and starts over from the next sample."""
    est = Estimator(cfg, DT, angle_bound_rad=(0.5, 0.5))
    est.update(0.7, 0.0)
    assert not est.valid and est.position == (0.5, 0.0) and est.velocity[0] == 0.0
    reason = est.invalid_reason
    assert (
        reason
        == "alpha: estimate 0.700 rad beyond the platform's reach +-0.500 rad (not believed; starts over)"
    )
    est.predict(0.0, 0.0)
    est.update(0.2, 0.0)  # back within: the axis starts over from it
    assert est.valid and est.position[0] == 0.2

    est.kalman_filter.x[1, 0] = 20.0  # as if a false rate had been fused
    for _ in range(30):
        est.predict(0.0, 0.0)
        est.update(None, 0.0)
        assert abs(est.position[0]) <= 0.5
    assert not est.valid and est.position[0] == 0.5 and est.velocity[0] == 0.0
    assert est.invalid_reason is not None and "beyond the platform's reach" in est.invalid_reason
    est.update(-0.6, 0.0)  # a sample beyond the bound is not believed either
    assert not est.valid and est.position[0] == -0.5
    est.update(0.1, 0.0)
    assert est.valid and est.position[0] == 0.1


def test_a_late_sample_is_carried_forward_at_the_estimated_rate(cfg: EstimatorConfig) -> None:
    """Cycle by cycle at 1 ms: 200 fresh samples of a ramp at 0.5 rad/s, then alpha's
    sample comes one SYNC late, 3 periods older (deadlines skipped): `cycle` fuses it
    shifted by rate x age, the same as `update` with that value; a fresh one wins."""
    est, twin = Estimator(cfg, DT), Estimator(cfg, DT)
    for k in range(200):
        for e in (est, twin):
            e.cycle((0.5 * k * DT, 0.0), (None, None), DT, (0.0, 0.0), 1)
    rate = est.velocity
    late_age_s = 3 * DT
    fused = est.cycle((None, 0.0), (0.099, 0.5), late_age_s, (0.0, 0.0), 1)
    assert fused == (0.099 + rate[0] * late_age_s, 0.0)  # beta's fresh sample won
    twin.update(0.099 + rate[0] * late_age_s, 0.0)
    twin.predict(0.0, 0.0)
    assert est.position == twin.position and est.velocity == twin.velocity
    # nothing late and nothing fresh: predict only
    assert est.cycle((None, None), (None, None), DT, (0.0, 0.0), 2) == (None, None)


def test_after_a_null_the_estimate_follows_the_samples_until_they_settle(
    cfg: EstimatorConfig,
) -> None:
    """At 1 ms: after `follow_samples` the prediction uses the uncontrolled process
    noise for at least 50 ms; samples steady within 0.3 mrad end it at 50 ms, samples
    ringing at 1 mrad keep it on up to 1 s, and a missing sample holds it on."""
    est = Estimator(cfg, DT)
    for _ in range(100):
        est.cycle((0.0, 0.0), (None, None), DT, (0.0, 0.0), 1)
    assert not est.following_samples
    est.follow_samples()
    cycles = 0
    while est.following_samples:
        est.cycle((0.0, 0.0), (None, None), DT, (0.0, 0.0), 1)
        cycles += 1
    assert cycles == 50
    est.follow_samples()
    ringing = [1e-3 * (-1) ** k for k in range(2000)]
    cycles = 0
    while est.following_samples:
        est.cycle((ringing[cycles], 0.0), (None, None), DT, (0.0, 0.0), 1)
        cycles += 1
    assert cycles == 1000
    est.follow_samples()
    for k in range(60):
        est.cycle((0.0, None if k == 40 else 0.0), (None, None), DT, (0.0, 0.0), 1)
    assert est.following_samples  # beta's gap at 40 ms is inside the last 20 ms
    est.cycle((0.0, 0.0), (None, None), DT, (0.0, 0.0), 1)
    assert not est.following_samples  # 20 ms of whole samples after it
