"""The estimator's fast path (`controller.kalman_fast`) held to filterpy's filter.

Every test runs cycles of 1 ms: the estimator with its fast path and the same estimator
with ``fast_path=False`` (every cycle through filterpy's KalmanFilter, the reference)
are given the same samples and commands, and compared after every cycle.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from controller.estimator import Estimator
from controller.kalman_fast import (
    advance_pair,
    covariance_pair,
    fuse_and_predict_pair,
    joint_inverse_variances,
    predict_axis,
    update_axis,
)
from controller.kalman_model import control_matrix, inverse_small, process_noise
from rig.config import EstimatorConfig, RigConfig

DT = 1e-3
CYCLES = 20_000
TOLERANCE = 1e-12

# events of the long run, in cycles (1 ms each)
ALPHA_DROPOUT = range(2_000, 2_005)  # shorter than max_prediction_s: predicted through
BOTH_DROPOUT = range(3_000, 3_010)
BETA_SPIKE = 4_000  # one sample 5 mrad off: rejected
BETA_LONG_DROPOUT = range(5_000, 5_040)  # 40 ms > max_prediction_s: invalid, starts over
ALPHA_STEP = 6_000  # the transducer reads 1.2 mrad more from here on: re-acquired
ALPHA_NOT_FINITE = 8_000
NULL = 10_000  # spools nulled in motion: follow_samples, the platform rings on its oil
RESUME = 12_000  # moving again under control
BETA_LATE = range(13_000, 13_003)  # beta's sample a SYNC late: carried forward
SKIPPED_DEADLINE = 14_000  # two periods predicted
BOTH_LONG_DROPOUT = range(15_000, 15_030)


@pytest.fixture
def cfg(config: RigConfig) -> EstimatorConfig:
    return config.controller.estimator


def motion(i: int) -> tuple[float, float, float, float]:
    """The platform's (alpha, beta) (rad) and their accelerations (rad/s^2) at cycle i:
    sines under control, a 50 Hz ring decaying in 30 ms after the null (held then, at
    rest), then a new sine from rest."""
    t = i * DT
    w1, w2 = 2.0 * math.pi * 0.5, 2.0 * math.pi * 0.7

    def sines(t: float) -> tuple[float, float, float, float]:
        return (
            0.1 * math.sin(w1 * t),
            0.05 * math.sin(w2 * t + 1.0),
            -0.1 * w1 * w1 * math.sin(w1 * t),
            -0.05 * w2 * w2 * math.sin(w2 * t + 1.0),
        )

    if i < NULL:
        return sines(t)
    hold_alpha, hold_beta, _, _ = sines(NULL * DT)
    if i < RESUME:
        tau = (i - NULL) * DT
        ring = 4e-3 * math.exp(-tau / 0.03) * math.sin(2.0 * math.pi * 50.0 * tau)
        return (hold_alpha + ring, hold_beta - 0.5 * ring, 0.0, 0.0)
    tau = (i - RESUME) * DT
    w = 2.0 * math.pi * 0.5
    return (
        hold_alpha + 0.05 * (1.0 - math.cos(w * tau)),
        hold_beta,
        0.05 * w * w * math.cos(w * tau),
        0.0,
    )


def inputs(cfg: EstimatorConfig, seed: int) -> Iterator[tuple]:
    """Per cycle: (fresh, late, late_age_s, accel, periods, null) for `Estimator.cycle`,
    the samples noisy with the configured measurement noise and the commands off the
    true accelerations by the configured acceleration noise."""
    rng = np.random.default_rng(seed)
    sd = cfg.measurement_std_rad
    sa = cfg.acceleration_std_rad_s2
    previous_beta = None
    for i in range(CYCLES):
        alpha, beta, accel_alpha, accel_beta = motion(i)
        za = alpha + sd * rng.standard_normal() + (1.2e-3 if i >= ALPHA_STEP else 0.0)
        zb = beta + sd * rng.standard_normal()
        fresh_alpha: float | None = za
        fresh_beta: float | None = zb
        late: tuple[float | None, float | None] = (None, None)
        if i in ALPHA_DROPOUT:
            fresh_alpha = None
        if i in BOTH_DROPOUT or i in BOTH_LONG_DROPOUT:
            fresh_alpha = fresh_beta = None
        if i == BETA_SPIKE:
            fresh_beta = zb + 5e-3
        if i in BETA_LONG_DROPOUT:
            fresh_beta = None
        if i == ALPHA_NOT_FINITE:
            fresh_alpha = math.nan
        if i in BETA_LATE:
            fresh_beta = None
            late = (None, previous_beta)
        previous_beta = zb
        uncontrolled = NULL <= i < RESUME
        accel = (
            (0.0, 0.0)
            if uncontrolled
            else (
                accel_alpha + sa * rng.standard_normal(),
                accel_beta + sa * rng.standard_normal(),
            )
        )
        periods = 2 if i == SKIPPED_DEADLINE else 1
        yield (fresh_alpha, fresh_beta), late, DT, accel, periods, i == NULL


def decisions(est: Estimator) -> tuple:
    """What the gate, re-acquisition and validity decided so far (exact)."""
    return (
        est.fused,
        est.rejected,
        est.reacquired,
        est.predict_only_cycles,
        est.time_since_fused_s,
        est.axis_initialised,
        est.valid,
        est.invalid_reason,
        est.following_samples,
    )


def assert_same_estimate(fast: Estimator, reference: Estimator, cycle: int) -> None:
    for got, want in zip(
        fast.position + fast.velocity, reference.position + reference.velocity, strict=True
    ):
        assert abs(got - want) <= TOLERANCE * max(1.0, abs(want)), (cycle, got, want)
    p_fast, p_ref = fast.covariance, reference.covariance
    scale = np.sqrt(np.outer(np.diag(p_ref), np.diag(p_ref)))  # the entries' own scale
    assert np.all(np.abs(p_fast - p_ref) <= TOLERANCE * scale), (cycle, p_fast, p_ref)


def test_fast_path_computes_filterpys_equations_over_a_long_run(cfg: EstimatorConfig) -> None:
    """20 000 cycles at 1 ms (one predict per cycle, two at the skipped deadline) with
    dropouts of one axis and both (short, and past max_prediction_s), a spike, a
    non-finite sample, a re-acquired step, late samples and a null-and-ring: after
    every cycle the fast estimator's angles, rates and covariance are filterpy's within
    1e-12 (relative for values above 1; a covariance entry relative to its own scale
    sqrt(P_ii P_jj)), and every decision of the gate, re-acquisition, validity and
    settling is the same; `estimate()` is (position, velocity, valid) on both."""
    fast = Estimator(cfg, DT, angle_bound_rad=(0.5, 0.5))
    reference = Estimator(cfg, DT, angle_bound_rad=(0.5, 0.5), fast_path=False)
    seen_invalid = seen_following = 0
    worst = 0.0
    for cycle, (fresh, late, age_s, accel, periods, null) in enumerate(inputs(cfg, seed=15)):
        if null:
            fast.follow_samples()
            reference.follow_samples()
        got = fast.cycle(fresh, late, age_s, accel, periods)
        want = reference.cycle(fresh, late, age_s, accel, periods)
        assert got == want, cycle  # the same angles fused (a late one carried forward)
        assert decisions(fast) == decisions(reference), cycle
        assert_same_estimate(fast, reference, cycle)
        for est in (fast, reference):  # the cycle's one call: the three properties
            assert est.estimate() == (est.position, est.velocity, est.valid), cycle
        # the reference's P: the axes never coupled (what the fast path relies on)
        p = reference.kalman_filter.P
        assert not np.any(p[0:2, 2:4]) and not np.any(p[2:4, 0:2]), cycle
        worst = max(worst, abs(fast.position[0] - reference.position[0]))
        seen_invalid += not fast.valid
        seen_following += fast.following_samples
    # the run went through what it was meant to
    assert fast.reacquired == 1
    assert fast.rejected >= 1 + 2 + 1  # the spike, the step's first two, the NaN
    assert seen_invalid > 0 and seen_following >= 50
    assert fast.fast_updates > 0.99 * CYCLES
    assert reference.fast_updates == 0


def test_handing_the_state_back_and_forth_keeps_it(cfg: EstimatorConfig) -> None:
    """1 ms cycles: reading `kalman_filter` hands the state to filterpy's arrays (and a
    write there is what the next cycle starts from) without changing the estimate."""
    fast = Estimator(cfg, DT)
    reference = Estimator(cfg, DT, fast_path=False)
    for cycle, (fresh, late, age_s, accel, periods, _) in enumerate(inputs(cfg, seed=3)):
        if cycle == 1_000:
            break
        for est in (fast, reference):
            est.cycle(fresh, late, age_s, accel, periods)
            if cycle % 7 == 0:
                est.kalman_filter.x[1, 0] += 1e-3  # as if a rate error had been fused
        assert_same_estimate(fast, reference, cycle)
        assert decisions(fast) == decisions(reference), cycle
    assert fast.fast_updates > 900


def test_one_axis_update_and_predict_are_filterpys(cfg: EstimatorConfig) -> None:
    """One 1 ms predict and one update of one axis, from a correlated covariance: the
    scalar functions give filterpy's numbers (the joint update's inverse is
    `inverse_small`'s)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.F = np.array([[1.0, DT], [0.0, 1.0]])
    kf.B = control_matrix(DT)[0:2, 0:1]
    kf.Q = process_noise(DT, 20.0)[0:2, 0:2]
    kf.H = np.array([[1.0, 0.0]])
    r = 3.6e-9
    kf.R = np.array([[r]])
    kf.x = np.array([[0.1], [-0.4]])
    kf.P = np.array([[4e-9, 3e-7], [3e-7, 2e-4]])
    state = (0.1, -0.4, 4e-9, 3e-7, 3e-7, 2e-4)
    kf.predict(u=np.array([[7.0]]))
    q = kf.Q
    state = predict_axis(state, 7.0, DT, (kf.B[0, 0], kf.B[1, 0]), tuple(q.ravel().tolist()))
    assert np.allclose(state[2:], kf.P.ravel(), rtol=TOLERANCE, atol=0.0)
    kf.update(np.array([[0.1001]]))
    state = update_axis(state, 0.1001, r, 1.0 / (state[2] + r))
    assert np.allclose(state[:2], kf.x.ravel(), rtol=TOLERANCE, atol=0.0)
    assert np.allclose(state[2:], kf.P.ravel(), rtol=TOLERANCE, atol=0.0)
    s = np.diag([2e-9, 5e-9])
    assert joint_inverse_variances(2e-9, 5e-9) == (inverse_small(s)[0, 0], inverse_small(s)[1, 1])


def test_the_steady_cycles_one_call_is_the_functions_it_joins() -> None:
    """`fuse_and_predict_pair` (the steady cycle's one call, 1 ms predict) gives bit for
    bit what `joint_inverse_variances`, `update_axis` on each axis and `predict_axis` on
    each give, over seeded random states, samples and accelerations, correlated
    covariances and both process noises included."""
    rng = np.random.default_rng(11)
    b = control_matrix(DT)
    b_axis = ((float(b[0, 0]), float(b[1, 0])), (float(b[2, 1]), float(b[3, 1])))
    for accel_std in (20.0, 300.0):
        q = process_noise(DT, accel_std)
        q_axis = (
            (float(q[0, 0]), float(q[0, 1]), float(q[1, 0]), float(q[1, 1])),
            (float(q[2, 2]), float(q[2, 3]), float(q[3, 2]), float(q[3, 3])),
        )
        for _ in range(2_000):
            states = []
            for _axis in range(2):
                paa, prr = 10.0 ** rng.uniform(-10, -6), 10.0 ** rng.uniform(-6, -2)
                par = rng.uniform(-0.9, 0.9) * math.sqrt(paa * prr)
                pra = par * (1.0 + rng.uniform(-1e-15, 1e-15))  # Joseph's asymmetry
                states.append((rng.uniform(-0.3, 0.3), rng.uniform(-2, 2), paa, par, pra, prr))
            alpha, beta = states
            z = (alpha[0] + rng.normal(0, 1e-4), beta[0] + rng.normal(0, 1e-4))
            u = (rng.uniform(-50, 50), rng.uniform(-50, 50))
            r = 3.6e-9
            s_alpha, s_beta = alpha[2] + r, beta[2] + r
            inv_alpha, inv_beta = joint_inverse_variances(s_alpha, s_beta)
            fused_alpha = update_axis(alpha, z[0], r, inv_alpha)
            fused_beta = update_axis(beta, z[1], r, inv_beta)
            want = (
                predict_axis(fused_alpha, u[0], DT, b_axis[0], q_axis[0]),
                predict_axis(fused_beta, u[1], DT, b_axis[1], q_axis[1]),
                fused_alpha[0],
                fused_beta[0],
            )
            got = fuse_and_predict_pair(
                alpha, beta, z[0], z[1], r, s_alpha, s_beta, u[0], u[1], DT,
                b_axis[0], b_axis[1], q_axis[0], q_axis[1],
            )  # fmt: skip
            assert got == want


@pytest.mark.parametrize("where", ["fused", "predicted"])
def test_a_steady_cycle_that_leaves_the_bound_is_filterpys(
    cfg: EstimatorConfig, where: str
) -> None:
    """1 ms cycles at rest just inside a bound, then a sample pair that passes the gate
    but whose fused angle (predicted back inside) or, with a large acceleration, whose
    predicted one lies beyond it: the steady cycle gives way to the whole one, and the fast estimator
    decides and estimates as filterpy's (held at the bound, starting over)."""
    bound = 0.1
    fast = Estimator(cfg, DT, angle_bound_rad=(bound, bound))
    reference = Estimator(cfg, DT, angle_bound_rad=(bound, bound), fast_path=False)
    sd = cfg.measurement_std_rad
    pose = bound - sd  # sampled without noise: the estimate settles on it
    left = 0
    for cycle in range(400):
        z = pose
        accel = (0.0, 0.0)
        if cycle == 300 and where == "fused":
            z = pose + 5.0 * sd  # within the gate (sqrt(S) is 1.5 sd), fused 2.8 sd on
            accel = (-1e3, 0.0)  # and predicted back inside (0.5 mrad in one period)
        if cycle == 300 and where == "predicted":
            accel = (4e4, 0.0)  # 20 mrad in one period
        for est in (fast, reference):
            est.cycle((z, 0.0), (None, None), DT, accel, 1)
        assert decisions(fast) == decisions(reference), cycle
        assert_same_estimate(fast, reference, cycle)
        if fast.invalid_reason is not None and "beyond" in fast.invalid_reason:
            left += 1
            assert cycle == 300, cycle
    assert left == 1


def test_the_steady_cycles_kept_covariance_part_changes_no_bit(cfg: EstimatorConfig) -> None:
    """The long run's 20 000 cycles at 1 ms (dropouts, a spike, a NaN, a re-acquired
    step, late samples, a null-and-ring, a skipped deadline), two fast estimators side
    by side: one reusing its last `covariance_pair` while the covariances are the same
    floats (`_gains_memo`), one made to compute it every cycle. After every cycle both
    hold the same state, bit for bit (float.hex, so a zero's sign counts), and the
    same decisions; and the reuse is what most steady cycles did."""
    kept = Estimator(cfg, DT, angle_bound_rad=(0.5, 0.5))
    computed = Estimator(cfg, DT, angle_bound_rad=(0.5, 0.5))
    reused = 0
    for cycle, (fresh, late, age_s, accel, periods, null) in enumerate(inputs(cfg, seed=15)):
        if null:
            kept.follow_samples()
            computed.follow_samples()
        memo = kept._gains_memo
        steady_before = kept.fast_updates
        computed._gains_memo = None
        assert kept.cycle(fresh, late, age_s, accel, periods) == computed.cycle(
            fresh, late, age_s, accel, periods
        ), cycle
        reused += (
            memo is not None and kept._gains_memo is memo and kept.fast_updates > steady_before
        )
        assert [[x.hex() for x in axis] for axis in kept._axes] == [
            [x.hex() for x in axis] for axis in computed._axes
        ], cycle
        assert decisions(kept) == decisions(computed), cycle
        assert kept.estimate() == computed.estimate(), cycle
    assert kept.fast_updates == computed.fast_updates > 0.99 * CYCLES
    assert reused > 0.9 * CYCLES


def test_the_covariance_and_the_state_parts_are_the_pairs_call() -> None:
    """`covariance_pair` then `advance_pair` is `fuse_and_predict_pair`, bit for bit
    (float.hex), over seeded random states; `covariance_pair` reads no angle or rate."""
    rng = np.random.default_rng(12)
    b_axis = ((DT * DT / 2.0, DT), (DT * DT / 2.0, DT))
    q = process_noise(DT, 20.0)
    q_axis = (
        (float(q[0, 0]), float(q[0, 1]), float(q[1, 0]), float(q[1, 1])),
        (float(q[2, 2]), float(q[2, 3]), float(q[3, 2]), float(q[3, 3])),
    )
    r = 3.6e-9
    for _ in range(2_000):
        states = []
        for _axis in range(2):
            paa, prr = 10.0 ** rng.uniform(-10, -6), 10.0 ** rng.uniform(-6, -2)
            par = rng.uniform(-0.9, 0.9) * math.sqrt(paa * prr)
            states.append((rng.uniform(-0.3, 0.3), rng.uniform(-2, 2), paa, par, par, prr))
        alpha, beta = states
        z = (alpha[0] + rng.normal(0, 1e-4), beta[0] + rng.normal(0, 1e-4))
        u = (rng.uniform(-50, 50), rng.uniform(-50, 50))
        s_alpha, s_beta = alpha[2] + r, beta[2] + r
        want = fuse_and_predict_pair(
            alpha, beta, z[0], z[1], r, s_alpha, s_beta, u[0], u[1], DT,
            b_axis[0], b_axis[1], q_axis[0], q_axis[1],
        )  # fmt: skip
        gains = covariance_pair(alpha, beta, r, s_alpha, s_beta, DT, q_axis[0], q_axis[1])
        moved = ((9.0, 9.0, *alpha[2:]), (-9.0, 9.0, *beta[2:]))  # other angles, rates
        assert gains == covariance_pair(*moved, r, s_alpha, s_beta, DT, q_axis[0], q_axis[1])
        got = advance_pair(
            alpha, beta, z[0], z[1], u[0], u[1], DT, b_axis[0], b_axis[1], *gains
        )  # fmt: skip

        def bits(result):
            return [x.hex() for x in (*result[0], *result[1], result[2], result[3])]

        assert bits(got) == bits(want)
