"""The estimator's steady-state fast path: filterpy's predict and update, one axis at a
time, in scalar float math.

The model (`controller.kalman_model`) is block-diagonal: F, B, Q, H and R never couple
alpha and beta, and neither do the estimator's initialisation and re-acquisition, so the
cross-axis covariance of filterpy's 4-state filter stays exactly zero and each axis is
a 2-state filter of its own. Here one axis's state is a plain tuple

    (angle_rad, rate_rad_s, p_aa, p_ar, p_ra, p_rr)

(the angle and rate and the four entries of its 2x2 covariance block, kept as four
rather than three because filterpy's Joseph-form update does not keep P exactly
symmetric), and each function is the same sequence of float operations that filterpy's
``KalmanFilter.predict`` / ``update`` do on that block, with the terms that are exact
zeros in the matrix products left out. ``tests/test_estimator_fast.py`` holds these to
filterpy over a long run with dropouts, a re-acquired step and a null-and-ring.

Why: filterpy's predict + update cost ~100 us per cycle (numpy's per-call overhead on
4x4 matrices), this ~4 us. `controller.estimator.Estimator` uses it only on cycles
where both axes' samples passed the gate; every other cycle is filterpy's own.
"""

from __future__ import annotations

__all__ = [
    "AxisGains",
    "AxisState",
    "advance_pair",
    "covariance_pair",
    "fuse_and_predict_pair",
    "joint_inverse_variances",
    "predict_axis",
    "update_axis",
]

AxisState = tuple[float, float, float, float, float, float]
"""(angle_rad, rate_rad_s, p_aa, p_ar, p_ra, p_rr): one axis's state and covariance."""


def predict_axis(
    s: AxisState,
    accel_rad_s2: float,
    dt_s: float,
    b: tuple[float, float],
    q: tuple[float, float, float, float],
) -> AxisState:
    """filterpy's ``predict``: x = F x + B u, P = F P F^T + Q, for one axis.

    ``b``: the axis's column of B (dt^2/2, dt); ``q``: its block of Q, (q_aa, q_ar, q_ra,
    q_rr). The order of operations is filterpy's (F P first, then (F P) F^T, then + Q).
    """
    x, v, paa, par, pra, prr = s
    b_angle, b_rate = b
    q_aa, q_ar, q_ra, q_rr = q
    # F P: row 0 = P[0] + dt P[1], row 1 = P[1]
    fp00 = paa + dt_s * pra
    fp01 = par + dt_s * prr
    # (F P) F^T: column 0 = (F P)[:, 0] + dt (F P)[:, 1], column 1 = (F P)[:, 1]
    return (
        (x + dt_s * v) + b_angle * accel_rad_s2,
        v + b_rate * accel_rad_s2,
        (fp00 + dt_s * fp01) + q_aa,
        fp01 + q_ar,
        (pra + dt_s * prr) + q_ra,
        prr + q_rr,
    )


def joint_inverse_variances(s_alpha: float, s_beta: float) -> tuple[float, float]:
    """The diagonal of S^-1 for a diagonal 2x2 innovation covariance S, as
    `controller.kalman_model.inverse_small` computes it (d / det, a / det with
    det = a d): not exactly 1/a, 1/d, and filterpy's joint update uses these."""
    det = s_alpha * s_beta
    return s_beta / det, s_alpha / det


def update_axis(s: AxisState, z_rad: float, r_rad2: float, s_inverse: float) -> AxisState:
    """filterpy's ``update`` for one axis's angle measured: y = z - H x, K = P H^T S^-1,
    x += K y, and the Joseph form P = (I - K H) P (I - K H)^T + K R K^T.

    ``s_inverse``: this axis's entry of S^-1 (1 / (p_aa + R) for one axis measured,
    `joint_inverse_variances` for both).
    """
    x, v, paa, par, pra, prr = s
    y = z_rad - x
    k0 = paa * s_inverse
    k1 = pra * s_inverse
    i00 = 1.0 - k0  # I - K H: [[1 - k0, 0], [-k1, 1]]
    i10 = -k1
    # A = (I - K H) P
    a00 = i00 * paa
    a01 = i00 * par
    a10 = i10 * paa + pra
    a11 = i10 * par + prr
    # K R K^T
    kr0 = k0 * r_rad2
    kr1 = k1 * r_rad2
    return (
        x + k0 * y,
        v + k1 * y,
        a00 * i00 + kr0 * k0,
        (a00 * i10 + a01) + kr0 * k1,
        a10 * i00 + kr1 * k0,
        (a10 * i10 + a11) + kr1 * k1,
    )


AxisGains = tuple[float, float, float, float, float, float]
"""(k0, k1, p_aa, p_ar, p_ra, p_rr): one axis's Kalman gain for its angle measured (on
the angle, on the rate) and its covariance after that update and the predict after it:
what a steady cycle computes from the covariance alone (no sample, no state)."""


def fuse_and_predict_pair(
    alpha: AxisState,
    beta: AxisState,
    z_alpha_rad: float,
    z_beta_rad: float,
    r_rad2: float,
    s_alpha: float,
    s_beta: float,
    accel_alpha_rad_s2: float,
    accel_beta_rad_s2: float,
    dt_s: float,
    b_alpha: tuple[float, float],
    b_beta: tuple[float, float],
    q_alpha: tuple[float, float, float, float],
    q_beta: tuple[float, float, float, float],
) -> tuple[AxisState, AxisState, float, float]:
    """A steady cycle of both axes: `joint_inverse_variances` of the innovation
    variances ``s_alpha``, ``s_beta`` (p_aa + R of each), `update_axis` of each with its
    sample, then `predict_axis` of each with its acceleration: the same float operations
    in the same order (tests/test_estimator_fast.py holds them equal, bit for bit), as
    `covariance_pair` (what depends on the covariances only) then `advance_pair` (the
    angles and rates), instead of the five calls and four tuples between them.

    Returns the two predicted states and the two fused angles (before the prediction:
    the estimator's bound is checked on both).
    """
    gains_alpha, gains_beta = covariance_pair(
        alpha, beta, r_rad2, s_alpha, s_beta, dt_s, q_alpha, q_beta
    )
    return advance_pair(
        alpha, beta, z_alpha_rad, z_beta_rad, accel_alpha_rad_s2, accel_beta_rad_s2, dt_s,
        b_alpha, b_beta, gains_alpha, gains_beta,
    )  # fmt: skip


def covariance_pair(
    alpha: AxisState,
    beta: AxisState,
    r_rad2: float,
    s_alpha: float,
    s_beta: float,
    dt_s: float,
    q_alpha: tuple[float, float, float, float],
    q_beta: tuple[float, float, float, float],
) -> tuple[AxisGains, AxisGains]:
    """`fuse_and_predict_pair`'s part that reads the covariances only (and R, dt, Q):
    each axis's gains and its covariance after the update and the predict. A function
    of its inputs alone: on a steady run the covariances sit at a fixed point (the same
    floats cycle after cycle), so the estimator keeps the last result and reuses it
    while its inputs are the same (`controller.estimator`)."""
    det = s_alpha * s_beta
    return (
        _covariance_axis(alpha, r_rad2, s_beta / det, dt_s, q_alpha),
        _covariance_axis(beta, r_rad2, s_alpha / det, dt_s, q_beta),
    )


def _covariance_axis(
    state: AxisState,
    r_rad2: float,
    s_inverse: float,
    dt_s: float,
    q: tuple[float, float, float, float],
) -> AxisGains:
    """`update_axis`'s gain and Joseph-form covariance then `predict_axis`'s covariance,
    the same operations in the same order, for one axis."""
    _, _, paa, par, pra, prr = state
    k0 = paa * s_inverse
    k1 = pra * s_inverse
    i00 = 1.0 - k0
    i10 = -k1
    a00 = i00 * paa
    a01 = i00 * par
    a10 = i10 * paa + pra
    a11 = i10 * par + prr
    kr0 = k0 * r_rad2
    kr1 = k1 * r_rad2
    paa = a00 * i00 + kr0 * k0
    par = (a00 * i10 + a01) + kr0 * k1
    pra = a10 * i00 + kr1 * k0
    prr = (a10 * i10 + a11) + kr1 * k1
    q_aa, q_ar, q_ra, q_rr = q
    fp01 = par + dt_s * prr
    return (
        k0,
        k1,
        ((paa + dt_s * pra) + dt_s * fp01) + q_aa,
        fp01 + q_ar,
        (pra + dt_s * prr) + q_ra,
        prr + q_rr,
    )


def advance_pair(
    alpha: AxisState,
    beta: AxisState,
    z_alpha_rad: float,
    z_beta_rad: float,
    accel_alpha_rad_s2: float,
    accel_beta_rad_s2: float,
    dt_s: float,
    b_alpha: tuple[float, float],
    b_beta: tuple[float, float],
    gains_alpha: AxisGains,
    gains_beta: AxisGains,
) -> tuple[AxisState, AxisState, float, float]:
    """`fuse_and_predict_pair`'s part on the angles and rates, given `covariance_pair`'s
    gains and covariances: each axis's sample fused and predicted (`_advance_axis`).
    Returns the two predicted states and the two fused angles."""
    new_alpha, fused_alpha = _advance_axis(
        alpha, z_alpha_rad, accel_alpha_rad_s2, dt_s, b_alpha, gains_alpha
    )
    new_beta, fused_beta = _advance_axis(
        beta, z_beta_rad, accel_beta_rad_s2, dt_s, b_beta, gains_beta
    )
    return new_alpha, new_beta, fused_alpha, fused_beta


def _advance_axis(
    state: AxisState,
    z_rad: float,
    accel_rad_s2: float,
    dt_s: float,
    b: tuple[float, float],
    gains: AxisGains,
) -> tuple[AxisState, float]:
    """One axis's sample fused (x + k0 y, v + k1 y, `update_axis`'s) and the result
    predicted (x + dt v + b u, v + b u, `predict_axis`'s), with `gains`' covariance:
    the predicted state and the fused angle (before the prediction)."""
    k0, k1, paa, par, pra, prr = gains
    x, v = state[0], state[1]
    y = z_rad - x
    fused = x + k0 * y
    v = v + k1 * y
    b_angle, b_rate = b
    predicted = (
        (fused + dt_s * v) + b_angle * accel_rad_s2,
        v + b_rate * accel_rad_s2,
        paa,
        par,
        pra,
        prr,
    )
    return predicted, fused
