"""State estimator: a Kalman filter on [alpha, alpha_dot, beta, beta_dot].

One block at this size (~980 lines, a sixth of them this docstring): the gate, re-acquisition,
starting over, the bound and the settling after a null all read and write the one
filter's state and covariance in the same cycle, so they stay with it; its model's
matrices are apart, in `controller.kalman_model`.

The model per axis is a double integrator driven by the commanded acceleration
(the control input u = [alpha_ddot, beta_ddot]) plus a piecewise-constant white
acceleration disturbance of standard deviation ``acceleration_std_rad_s2``: over
one period the true acceleration is u + w, w ~ N(0, sigma^2), constant within the
period. The two transducers measure alpha and beta directly, with noise
``measurement_std_rad``.

The numerics are pure functions of explicit parameters (``transition``,
``control_matrix``, ``process_noise``, ``measurement_matrix``); :class:`Estimator` is
a thin wrapper around filterpy's :class:`~filterpy.kalman.KalmanFilter` (its equations:
`controller.kalman_matrix`, below) that adds what
the loop needs: initialisation from the first sample of each axis, a per-axis
innovation gate, re-acquisition of an axis after a step in its measurement,
predict-only cycles through dropouts and a validity flag.

Gate and re-acquisition, per axis (see :meth:`Estimator.update`):

- a sample whose innovation exceeds ``gate_sigma`` is rejected: a spike of one or two
  samples never reaches the estimate;
- ``reacquire_samples`` (3) consecutive rejected samples that agree with each other
  (each earlier innovation within the gate of the newest one, allowing for the
  filter's rate uncertainty and the acceleration noise over the gap) and whose step is
  at most ``max_step_rad`` are a step in the measurement: the axis is re-acquired on
  the newest of them, as on a first sample but keeping its rate (angle = the sample,
  variance R, angle-rate covariance 0). Without this, a true step (the platform moved
  while its transducer was frozen and the transducer is released: ~1.2 mrad after
  config/scenarios/sensor_faults.toml's frozen_sensor event) was refused until the
  predicted covariance had grown enough (4 samples for 1.2 mrad, 10 for 3 mrad, and
  beyond ~8 mrad past ``max_prediction_s``: invalid), then fused with that inflated
  covariance, whose angle-rate correlation turned the step into a false rate
  (0.23 rad/s for 1.2 mrad at rest);
- the rate is never taken from the rejected samples: a transducer frozen while the
  platform moves gives innovations that lie on a line of slope -rate, and a line fit
  would re-acquire it as a platform at rest and then fuse the frozen value for ever;
  with the rate kept, a transducer frozen at 1 rad/s keeps being rejected and goes
  invalid, as without re-acquisition (one frozen below ~0.3 rad/s is not rejected at
  all: the filter takes it for a platform coming to rest, with or without this);
- a larger jump, samples that do not agree with each other, or a second step within
  ``reacquire_holdoff_s`` of the axis's last re-acquisition stay rejected, and the
  axis goes invalid after ``max_prediction_s`` as for a dropout (its reason then counts
  the samples rejected since the last fused one). The hold-off keeps a sustained
  disagreement between model and measurements (the loop oscillating far beyond
  ``acceleration_std_rad_s2``, say) from being re-acquired over and over while the
  estimate stays valid.

Starting over, per axis: an axis that went invalid for want of fused samples (longer
than ``max_prediction_s``) starts over from the first sample the gate lets through,
as on a first sample (rate 0: the spools have been at null since it went invalid, so
the actuators are locked on their oil). Fused instead, with the covariance grown over
the gap, such a sample's distance from the prediction turned into a false rate (a
0.3 rad offset became 10 rad/s).

Bound, per axis: an angle beyond ``angle_bound_rad`` (the platform's reach within its
strokes, `rig.kinematics.reachable_angle_bounds`) is not the platform's. The axis is
uninitialised again (invalid, its reason naming the bound), its estimate held at the
bound at rest, and it starts over from its next sample, which is believed only if it
lies within the bound. Without it, a
transducer's sustained false reading (rejected by the gate, the axis invalid and
predicted on at its last rate) ran the estimate out to 19.9 rad at 10 rad/s.

Fast path: filterpy's predict + update cost ~100 us per cycle, mostly numpy's overhead
per call on 4x4 matrices. The model never couples the axes, so on a cycle whose two
samples both pass the gate the update and the following predictions run per axis in
scalar math (`controller.kalman_fast`: the same equations in filterpy's order). The
estimator's update + predict then cost about a sixth of what they cost through filterpy
(~5 us against ~31 us, measured side by side); a steady cycle (both samples through
the gate, one period, no estimate beyond the bound) runs in one pass in `Estimator.cycle`
with `controller.kalman_fast.fuse_and_predict_pair`'s two parts (~2.9 us against ~4.6 us
warm, side by side), the covariance part (`covariance_pair`) reused from the last cycle
while the covariances sit at their fixed point (the same floats: the same result).
filterpy's equations on 4x4 matrices stay the model and the
reference: they run every other cycle (start-up and starting over, one axis or none
fused, rejections, re-acquisition, the bound), and ``fast_path=False`` runs them on all
(tests/test_estimator_fast.py holds the two to each other within 1e-12; they differ in
the last bits, as OpenBLAS's products use fused multiply-adds and Python's float math
does not). On the controller's path those matrix cycles are
`controller.kalman_matrix.MatrixKalman`, filterpy's predict and update as the same
numpy operations (bit for bit: tests/test_kalman_matrix.py), because importing
filterpy costs ~1 s of every start (it imports scipy.stats); with ``fast_path=False``
they are filterpy's own `KalmanFilter`. One of the two holds the state at a time: the
fast path takes it over from the matrices' x and P on its first steady cycle and hands
it back (written into them) on the first cycle that is not, or when
`Estimator.kalman_filter` is read. While the fast path runs, the matrices' x and P are
not updated, nor the other attributes (x_prior, K, S, ...); writing them every cycle
would cost ~2 us for no reader (only tests read them).

filterpy quirks handled here:

- ``B = None`` (filterpy's default) silently ignores u in ``predict``; B is set
  explicitly.
- ``update`` with an explicit H and a 1-D z broadcasts ``z - H x`` into a matrix and
  corrupts the shape of x; z is always passed as a preallocated column vector of
  shape (m, 1) with an (m, 4) H.
- ``KalmanFilter.inv`` (``np.linalg.inv``) costs ~5 us for a 1x1 or 2x2 S; it is
  replaced by a closed-form inverse for those sizes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from controller.kalman_fast import (
    AxisGains,
    AxisState,
    advance_pair,
    covariance_pair,
    joint_inverse_variances,
    predict_axis,
    update_axis,
)
from controller.kalman_matrix import MatrixKalman
from controller.kalman_model import (
    ALPHA,
    BETA,
    POSITION_ROWS,
    VELOCITY_ROWS,
    control_matrix,
    inverse_small,
    measurement_matrix,
    process_noise,
    transition,
)
from rig.config import EstimatorConfig

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

UNCONTROLLED_ACCELERATION_STD_RAD_S2 = 300.0
"""Process noise while the platform is not under control (spools just nulled)."""

# after a null in motion the platform rings on its oil springs for up to a few hundred
# ms: the estimate follows the samples (`Estimator.follow_samples`) for at least
# SETTLE_MIN_S, until the last SETTLE_WINDOW_S of samples of each axis lie within
# SETTLE_SPREAD_RAD, at most SETTLE_MAX_S
SETTLE_MIN_S = 0.05
SETTLE_WINDOW_S = 0.02
SETTLE_MAX_S = 1.0
SETTLE_SPREAD_RAD = 0.3e-3

__all__ = [
    "ALPHA",
    "BETA",
    "SETTLE_MAX_S",
    "SETTLE_MIN_S",
    "SETTLE_SPREAD_RAD",
    "SETTLE_WINDOW_S",
    "Estimator",
    "UpdateResult",
    "control_matrix",
    "measurement_matrix",
    "process_noise",
    "transition",
]

_AXIS_NAMES = ("alpha", "beta")
_sqrt = math.sqrt  # the steady cycle's, looked up once
_isfinite = math.isfinite
_POS = POSITION_ROWS
_VEL = VELOCITY_ROWS

# Prior of an axis that has not been measured yet. It is never blended with a
# measurement: the first sample of an axis replaces it (see Estimator.update).
_PRIOR_POSITION_STD_RAD = math.pi
_PRIOR_VELOCITY_STD_RAD_S = 10.0


class UpdateResult(NamedTuple):
    """What one :meth:`Estimator.update` did with each axis's sample.

    ``*_fused``: the sample went into the estimate (an initialising or re-acquiring
    sample counts as fused). ``*_rejected``: a sample was there but the gate refused it
    (or it was not finite). ``*_distance``: Mahalanobis distance |y| / sqrt(S) of the
    innovation, NaN when no sample was gated (no sample, or the axis's first sample),
    inf for a non-finite sample. ``*_reacquired``: the sample completed a step and the
    axis was re-acquired on it (then also fused, with its distance above the gate).
    """

    alpha_fused: bool
    beta_fused: bool
    alpha_rejected: bool
    beta_rejected: bool
    alpha_distance: float
    beta_distance: float
    alpha_reacquired: bool = False
    beta_reacquired: bool = False


class Estimator:
    """Kalman filter on [alpha, alpha_dot, beta, beta_dot] (rad, rad/s) for the loop.

    Call :meth:`predict` then :meth:`update` once per control cycle. Nothing is
    parsed or recomputed per cycle: F, B, Q, the H and R of each measurement set and
    the z and u buffers are built once here.

    Parameters
    ----------
    config:
        ``[controller.estimator]``: measurement noise, acceleration noise, gate and
        longest prediction.
    period_s:
        The control period (the time one :meth:`predict` advances).
    initial_velocity_std_rad_s:
        Standard deviation of the rate when an axis is initialised from its first
        sample (the rate is unknown then; 3 rad/s covers the rig falling freely).
    reacquire_samples:
        Consecutive rejected samples of one axis, agreeing with each other, that
        re-acquire it (at least 3: a spike of one or two samples is always rejected).
        A step is fused ``reacquire_samples - 1`` periods after it arrives.
    max_step_rad:
        The largest step re-acquired (rad). 10 mrad is the safety layer's standstill
        following-error limit: a bigger jump is not believed to be motion (a transducer
        stuck far off), it stays rejected and the axis goes invalid.
    reacquire_holdoff_s:
        Shortest time between two re-acquisitions of one axis (s); longer than
        ``max_prediction_s``, so that rejections that go on are not re-acquired forever.
        None: 5 * max_prediction_s (0.1 s with the shipped 20 ms), so that any valid
        configuration has a valid hold-off.
    angle_bound_rad:
        (alpha, beta), rad: no estimate beyond +-this is believed (module docstring);
        None: unbounded.
    fast_path:
        Run the cycles on which both axes' samples pass the gate in scalar math
        (`controller.kalman_fast`, the same equations as filterpy's) and the others in
        `controller.kalman_matrix` (filterpy's, bit for bit, without its import);
        False: every cycle through filterpy's own filter (the reference both are
        tested against).
    """

    def __init__(
        self,
        config: EstimatorConfig,
        period_s: float,
        *,
        initial_velocity_std_rad_s: float = 3.0,
        reacquire_samples: int = 3,
        max_step_rad: float = 0.01,
        reacquire_holdoff_s: float | None = None,
        angle_bound_rad: tuple[float, float] | None = None,
        fast_path: bool = True,
    ) -> None:
        if reacquire_holdoff_s is None:
            reacquire_holdoff_s = 5.0 * config.max_prediction_s
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s = {period_s!r}: expected a positive number (s)")
        if not (math.isfinite(initial_velocity_std_rad_s) and initial_velocity_std_rad_s > 0.0):
            raise ValueError(
                f"initial_velocity_std_rad_s = {initial_velocity_std_rad_s!r}: "
                "expected a positive number (rad/s)"
            )
        if isinstance(reacquire_samples, bool) or not (
            isinstance(reacquire_samples, int) and reacquire_samples >= 3
        ):
            raise ValueError(
                f"reacquire_samples = {reacquire_samples!r}: expected an integer >= 3 "
                "(a spike of one or two samples must stay rejected)"
            )
        if not (math.isfinite(max_step_rad) and max_step_rad > 0.0):
            raise ValueError(f"max_step_rad = {max_step_rad!r}: expected a positive number (rad)")
        if not (
            math.isfinite(reacquire_holdoff_s) and reacquire_holdoff_s > config.max_prediction_s
        ):
            raise ValueError(
                f"reacquire_holdoff_s = {reacquire_holdoff_s!r}: expected a time (s) longer "
                f"than max_prediction_s = {config.max_prediction_s!r}"
            )
        if angle_bound_rad is not None and not (
            len(angle_bound_rad) == 2
            and all(
                isinstance(b, int | float) and math.isfinite(b) and b > 0 for b in angle_bound_rad
            )
        ):
            raise ValueError(
                f"angle_bound_rad = {angle_bound_rad!r}: expected two positive numbers (rad)"
            )
        self._config = config
        self._bound = (math.inf, math.inf) if angle_bound_rad is None else tuple(angle_bound_rad)
        self._period_s = float(period_s)
        self._gate = float(config.gate_sigma)
        self._r = float(config.measurement_std_rad) ** 2
        self._init_vel_var = float(initial_velocity_std_rad_s) ** 2
        # valid while (cycles since the last fused sample) * period <= max_prediction_s
        self._max_cycles = math.floor(config.max_prediction_s / self._period_s + 1e-9)

        f = transition(self._period_s)
        b = control_matrix(self._period_s)
        q = process_noise(self._period_s, config.acceleration_std_rad_s2)
        kf: KalmanFilter | MatrixKalman
        if fast_path:
            kf = MatrixKalman(f, b, q, inverse_small)
        else:
            # the reference: filterpy's own filter (its import is the one that costs)
            from filterpy.kalman import KalmanFilter

            kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
            kf.F = f
            kf.B = b  # never None: filterpy would ignore u
            kf.Q = q
            kf.R = np.eye(2) * self._r
            kf.H = measurement_matrix(True, True)
            kf.inv = inverse_small
        # spools just nulled in motion: the actuators lock hydraulically and the platform
        # rings on the oil springs (~50 Hz, 4 mrad after 1.5 rad/s: ~400 rad/s^2), an
        # acceleration no command describes: the filter must follow the samples then
        self._q_uncontrolled = process_noise(self._period_s, UNCONTROLLED_ACCELERATION_STD_RAD_S2)
        self._kf = kf

        # the fast path (module docstring): per axis, B's column and Q's block as Python
        # floats (numpy scalars make the arithmetic several times slower)
        self._fast_path = bool(fast_path)
        rows = tuple((_POS[axis], _VEL[axis]) for axis in (ALPHA, BETA))
        self._b_axis = tuple(
            (float(kf.B[k, axis]), float(kf.B[v, axis])) for axis, (k, v) in enumerate(rows)
        )
        self._q_axis = tuple(
            tuple((float(q[k, k]), float(q[k, v]), float(q[v, k]), float(q[v, v])) for k, v in rows)
            for q in (kf.Q, self._q_uncontrolled)
        )  # [uncontrolled][axis]
        # the state while the fast path holds it (`_scalars` True): per axis an AxisState
        self._axes: list[AxisState] = [(0.0,) * 6, (0.0,) * 6]  # type: ignore[list-item]
        self._scalars = False
        # the steady cycle's last `covariance_pair`, by what it was computed from (the two
        # covariance blocks and Q's pair; R and the period are the estimator's own): on a
        # steady run the covariances stay at a fixed point, the same floats every cycle
        # (99.5 % of the demo's steady cycles), and the same inputs give the same result.
        # Kept only for covariances all finite and non-zero, where equal floats are the
        # same bits (0.0 == -0.0 would not be). None: none kept
        self._gains_memo: (
            tuple[tuple[float, ...], tuple[float, ...], object, AxisGains, AxisGains] | None
        ) = None

        # measurement sets, indexed by axis for one axis; z buffers are columns
        self._h1 = (measurement_matrix(True, False), measurement_matrix(False, True))
        self._r1 = np.full((1, 1), self._r)
        self._z1 = np.zeros((1, 1))
        self._h2 = measurement_matrix(True, True)
        self._r2 = np.eye(2) * self._r
        self._z2 = np.zeros((2, 1))
        self._u = np.zeros((2, 1))

        # re-acquisition: of the last n rejected innovations y_j (j = n - 1 the newest),
        # y_j - y_newest = (rate error) t_j + noise, with t_j = (j - (n - 1)) dt and a
        # noise variance of 2 R plus the unmodelled acceleration's displacement over
        # k = n - 1 - j periods of piecewise-constant white acceleration,
        # sigma_a^2 dt^4 (k^3 / 3 - k / 12). The rate error's share, P_vv t_j^2, is
        # added in each check from the live covariance; the rest is fixed.
        n = reacquire_samples
        dt = self._period_s
        accel_var = (config.acceleration_std_rad_s2 * dt * dt) ** 2
        g2 = self._gate * self._gate
        base, t2 = [], []
        for j in range(n - 1):
            k = n - 1 - j
            base.append(g2 * (2.0 * self._r + accel_var * (k**3 / 3.0 - k / 12.0)))
            t2.append(g2 * (k * dt) ** 2)
        self._agree_base = tuple(base)  # gate^2 x (noise + acceleration) variance
        self._agree_t2 = tuple(t2)  # gate^2 x t_j^2
        self._reacquire_n = n
        self._holdoff_cycles = math.ceil(reacquire_holdoff_s / dt - 1e-9)
        self._max_step = float(max_step_rad)
        # per axis: ring of the innovations of the current run of rejected samples
        self._run_y = ([0.0] * n, [0.0] * n)

        # following the samples after a null in motion (`follow_samples`): cycles left,
        # and a ring of the last SETTLE_WINDOW_S of samples, alpha's then beta's
        self._lock_min_cycles = max(1, round(SETTLE_MIN_S / dt))
        self._lock_max_cycles = max(1, round(SETTLE_MAX_S / dt))
        self._uncontrolled_cycles = 0
        self._settle_ring = [math.nan] * (2 * max(2, round(SETTLE_WINDOW_S / dt)))
        self._settle_next = 0

        self.reset()

    # ------------------------------------------------------------------ cycle

    def reset(self) -> None:
        """Forget everything: uninitialised, prior state, counters, ages and runs at zero."""
        kf = self._kf
        kf.x = np.zeros((4, 1))
        kf.P = np.diag(
            [
                _PRIOR_POSITION_STD_RAD**2,
                _PRIOR_VELOCITY_STD_RAD_S**2,
                _PRIOR_POSITION_STD_RAD**2,
                _PRIOR_VELOCITY_STD_RAD_S**2,
            ]
        )
        kf.x_prior = kf.x.copy()
        kf.P_prior = kf.P.copy()
        kf.x_post = kf.x.copy()
        kf.P_post = kf.P.copy()
        self._scalars = False  # the matrices hold the state
        self._initialised = [False, False]
        self._beyond: list[float | None] = [None, None]  # the angle that left the bound
        self._since_fused = [0, 0]  # cycles since each axis's last fused sample
        self._run_len = [0, 0]  # consecutive rejected samples of each axis, just before now
        self._rejected_since_fused = [0, 0]
        # cycles since each axis's last re-acquisition (none yet: as if long ago)
        self._since_reacquired = [self._holdoff_cycles, self._holdoff_cycles]
        self._fused = 0
        self._rejected = 0
        self._reacquired = 0
        self._predict_only = 0
        self._fast_updates = 0

    def cycle(
        self,
        fresh: tuple[float | None, float | None],
        late: tuple[float | None, float | None],
        late_age_s: float,
        accel: tuple[float, float],
        periods: int,
    ) -> tuple[float | None, float | None]:
        """One control cycle: fuse the samples that answer the last SYNC, then predict
        to the instant of this cycle's SYNC, which the next samples answer.

        fresh: each axis's angle (rad) answering the last SYNC, None where none came.
        late: each axis's angle one SYNC older (the host was slow to deliver it), used
        only for an axis with no fresh one: it is carried forward at the estimated rate
        over late_age_s (s, between the two SYNCs; the error, acceleration x period^2,
        is under the sensor's noise). accel: the accelerations commanded over the
        coming periods (rad/s^2). periods: how many periods to predict (one, plus every
        deadline the loop skipped). While following the samples after a null
        (`follow_samples`) the prediction lets the samples lead, and the ringing is
        watched until it settled. Returns the angles fused (None: none for that axis).
        """
        alpha, beta = fresh
        if self._scalars and periods == 1 and alpha is not None and beta is not None:
            # the steady cycle, in one pass on the fast path's state: what `update`
            # (its `_update_steady`) and one `predict` do when both samples pass the
            # gate and no estimate leaves the bound; any other cycle, or that one if a
            # check fails here, runs the whole way below from the unchanged state
            initialised, since = self._initialised, self._since_fused
            m = self._max_cycles
            state_alpha, state_beta = axes = self._axes
            r = self._r
            s_alpha = state_alpha[2] + r  # S = H P H^T + R, as the gate in `update`
            s_beta = state_beta[2] + r
            gate = self._gate
            if (
                initialised[ALPHA]
                and initialised[BETA]
                and since[ALPHA] <= m
                and since[BETA] <= m
                and abs(alpha - state_alpha[0]) / _sqrt(s_alpha) <= gate  # NaN: not <=
                and abs(beta - state_beta[0]) / _sqrt(s_beta) <= gate
            ):
                ua, ub = accel
                if not _isfinite(ua):
                    ua = 0.0
                if not _isfinite(ub):
                    ub = 0.0
                uncontrolled = self._uncontrolled_cycles > 0
                q = self._q_axis[uncontrolled]
                b = self._b_axis
                dt = self._period_s
                # `kalman_fast.fuse_and_predict_pair`, its covariance part reused when
                # computed from the same floats last (`_gains_memo`)
                p_alpha = state_alpha[2:]
                p_beta = state_beta[2:]
                memo = self._gains_memo
                if memo is not None and memo[2] is q and memo[0] == p_alpha and memo[1] == p_beta:
                    gains_alpha, gains_beta = memo[3], memo[4]
                else:
                    gains_alpha, gains_beta = covariance_pair(
                        state_alpha, state_beta, r, s_alpha, s_beta, dt, q[ALPHA], q[BETA]
                    )
                    key = p_alpha + p_beta
                    self._gains_memo = (
                        (p_alpha, p_beta, q, gains_alpha, gains_beta)
                        if 0.0 not in key and _isfinite(sum(key))
                        else None
                    )
                new_alpha, new_beta, fused_alpha, fused_beta = advance_pair(
                    state_alpha, state_beta, alpha, beta, ua, ub, dt, b[ALPHA], b[BETA],
                    gains_alpha, gains_beta,
                )  # fmt: skip
                bound_alpha, bound_beta = self._bound
                if (
                    abs(fused_alpha) <= bound_alpha
                    and abs(fused_beta) <= bound_beta
                    and abs(new_alpha[0]) <= bound_alpha
                    and abs(new_beta[0]) <= bound_beta
                ):
                    axes[ALPHA] = new_alpha
                    axes[BETA] = new_beta
                    # the bookkeeping of `update` for two fused samples and of one
                    # `predict` (an initialised axis has no `_beyond` to clear)
                    self._fast_updates += 1
                    self._fused += 2
                    since[ALPHA] = since[BETA] = 1
                    run_len = self._run_len
                    run_len[ALPHA] = run_len[BETA] = 0
                    refused = self._rejected_since_fused
                    refused[ALPHA] = refused[BETA] = 0
                    reacquired = self._since_reacquired
                    reacquired[ALPHA] += 1
                    reacquired[BETA] += 1
                    if uncontrolled:
                        self._uncontrolled_cycles -= 1
                        self._watch_settling(alpha, beta)
                    return fresh
        if alpha is None or beta is None:
            late_alpha, late_beta = late
            if late_alpha is not None or late_beta is not None:
                rate = self.velocity
                if alpha is None and late_alpha is not None:
                    alpha = late_alpha + rate[0] * late_age_s
                if beta is None and late_beta is not None:
                    beta = late_beta + rate[1] * late_age_s
        self.update(alpha, beta)
        uncontrolled = self._uncontrolled_cycles > 0
        for _ in range(periods):
            self.predict(accel[0], accel[1], uncontrolled=uncontrolled)
        if uncontrolled:
            self._uncontrolled_cycles -= 1
            self._watch_settling(alpha, beta)
        return alpha, beta

    def follow_samples(self) -> None:
        """The spools were just nulled in motion: the platform brakes on its locked oil
        and rings on it, an acceleration no command describes. From now the estimate
        follows the samples (`predict(uncontrolled=True)`) until the ringing settled
        (SETTLE_MIN_S .. SETTLE_MAX_S; see the constants)."""
        self._uncontrolled_cycles = self._lock_max_cycles
        self._settle_ring[:] = [math.nan] * len(self._settle_ring)

    @property
    def following_samples(self) -> bool:
        """Whether the estimate still follows the samples after a null (`follow_samples`)."""
        return self._uncontrolled_cycles > 0

    def _watch_settling(self, alpha: float | None, beta: float | None) -> None:
        """Settled: the last SETTLE_WINDOW_S of samples of each axis within
        SETTLE_SPREAD_RAD (and at least SETTLE_MIN_S past): the model holds again."""
        ring = self._settle_ring
        n = len(ring) // 2
        i = self._settle_next
        self._settle_next = (i + 1) % n
        ring[i] = alpha if alpha is not None else math.nan
        ring[n + i] = beta if beta is not None else math.nan
        if self._lock_max_cycles - self._uncontrolled_cycles < self._lock_min_cycles:
            return
        alphas, betas = ring[:n], ring[n:]
        if any(x != x for x in ring):  # a NaN: a missing sample, or not yet filled
            return
        if max(alphas) - min(alphas) < SETTLE_SPREAD_RAD and (
            max(betas) - min(betas) < SETTLE_SPREAD_RAD
        ):
            self._uncontrolled_cycles = 0

    def predict(
        self, accel_cmd_alpha: float, accel_cmd_beta: float, uncontrolled: bool = False
    ) -> None:
        """Advance the estimate by one period with u = the commanded accelerations.

        A non-finite command is taken as 0 (it must not poison the state; the loop's
        own checks report it). uncontrolled: the acceleration is not what was
        commanded (just after the spools were nulled in motion): the process noise is
        `UNCONTROLLED_ACCELERATION_STD_RAD_S2`, so the samples, not the model, lead.
        """
        ua = accel_cmd_alpha if math.isfinite(accel_cmd_alpha) else 0.0
        ub = accel_cmd_beta if math.isfinite(accel_cmd_beta) else 0.0
        if self._scalars:
            dt = self._period_s
            b = self._b_axis
            q = self._q_axis[1 if uncontrolled else 0]
            axes = self._axes
            axes[ALPHA] = predict_axis(axes[ALPHA], ua, dt, b[ALPHA], q[ALPHA])
            axes[BETA] = predict_axis(axes[BETA], ub, dt, b[BETA], q[BETA])
        else:
            u = self._u
            u[0, 0] = ua
            u[1, 0] = ub
            if uncontrolled:
                self._kf.predict(u=u, Q=self._q_uncontrolled)
            else:
                self._kf.predict(u=u)
        since = self._since_fused
        since[0] += 1
        since[1] += 1
        self._enforce_bound()
        since = self._since_reacquired
        since[0] += 1
        since[1] += 1

    def update(self, alpha_rad: float | None, beta_rad: float | None) -> UpdateResult:
        """Fuse this cycle's samples; ``None`` = no valid fresh frame for that axis.

        An axis's first sample initialises it: angle = sample, rate 0, variances R and
        ``initial_velocity_std_rad_s``^2, cross-covariances 0; it is not gated and not
        blended with the prior. Later samples are gated one axis at a time on the
        prior: d = |z - x_angle| / sqrt(S) with S = H P H^T + R (for the selector H
        of one axis, P[angle, angle] + R); d > ``gate_sigma`` rejects the sample
        (counted, not fused). The accepted samples are fused in one filterpy update.
        Both ``None`` (or nothing accepted) makes a predict-only cycle.

        A rejected sample that ends a run of ``reacquire_samples`` consecutive rejected
        samples of its axis (no gap, no non-finite sample, nothing accepted between)
        re-acquires the axis when its innovation y is at most ``max_step_rad``, the
        axis's last re-acquisition is ``reacquire_holdoff_s`` or more ago, and every
        earlier innovation y_j of the run agrees with it: (y_j - y)^2 <= gate^2 (2 R +
        P_vv t_j^2 + acceleration noise over t_j), t_j its age. The angle becomes the
        sample, its variance R and its covariance with the rate 0; the rate and its
        variance are kept. That sample counts as fused and re-acquired, the run's earlier
        samples stay counted as rejected.
        """
        if self._scalars:
            steady = self._update_steady(alpha_rad, beta_rad)
            if steady is not None:
                return steady
        kf = self._kf
        x = kf.x
        p = kf.P
        fused = [False, False]
        rejected = [False, False]
        reacquired = [False, False]
        dist = [math.nan, math.nan]
        accept = [False, False]
        run_len = self._run_len
        for axis, z in ((ALPHA, alpha_rad), (BETA, beta_rad)):
            if z is None:
                run_len[axis] = 0
                continue
            if not math.isfinite(z):
                rejected[axis] = True
                dist[axis] = math.inf
                run_len[axis] = 0
                continue
            k = _POS[axis]
            if not self._initialised[axis]:
                self._initialise_axis(axis, z)
                fused[axis] = True
                continue
            if self._scalars:
                state = self._axes[axis]
                y = z - state[0]
                d = abs(y) / math.sqrt(state[2] + self._r)
            else:
                y = z - x[k, 0]
                d = abs(y) / math.sqrt(p[k, k] + self._r)
            dist[axis] = d
            if d <= self._gate:
                accept[axis] = True
                run_len[axis] = 0
                continue
            ring = self._run_y[axis]
            n = run_len[axis]
            ring[n % self._reacquire_n] = y
            run_len[axis] = n + 1
            if (
                n + 1 >= self._reacquire_n
                and self._since_reacquired[axis] >= self._holdoff_cycles
                and self._reacquire(axis, n + 1)
            ):
                reacquired[axis] = fused[axis] = True
                run_len[axis] = 0
            else:
                rejected[axis] = True

        # an axis invalid for want of fused samples starts over from the first one the
        # gate lets through, at rest (module docstring), instead of fusing it
        m = self._max_cycles
        for axis, z in ((ALPHA, alpha_rad), (BETA, beta_rad)):
            if accept[axis] and self._since_fused[axis] > m:
                self._initialise_axis(axis, z)  # type: ignore[arg-type]
                accept[axis] = False
                fused[axis] = True
        if accept[ALPHA] and accept[BETA] and self._fast_path:
            # steady: both axes' samples passed the gate; filterpy's joint update in
            # scalar math (controller.kalman_fast)
            self._to_scalars()
            axes = self._axes
            r = self._r
            s_alpha, s_beta = joint_inverse_variances(axes[ALPHA][2] + r, axes[BETA][2] + r)
            axes[ALPHA] = update_axis(axes[ALPHA], alpha_rad, r, s_alpha)  # type: ignore[arg-type]
            axes[BETA] = update_axis(axes[BETA], beta_rad, r, s_beta)  # type: ignore[arg-type]
            fused[ALPHA] = fused[BETA] = True
            self._fast_updates += 1
        elif accept[ALPHA] and accept[BETA]:
            z2 = self._z2
            z2[0, 0] = alpha_rad
            z2[1, 0] = beta_rad
            kf.update(z2, self._r2, self._h2)
            fused[ALPHA] = fused[BETA] = True
        elif accept[ALPHA] or accept[BETA]:
            self._to_matrices()
            axis = ALPHA if accept[ALPHA] else BETA
            self._z1[0, 0] = alpha_rad if axis == ALPHA else beta_rad
            kf.update(self._z1, self._r1, self._h1[axis])
            fused[axis] = True
        else:
            self._to_matrices()  # a dropout or rejection: the matrices predict through it

        since = self._since_fused
        refused = self._rejected_since_fused
        n_fused = 0
        for axis in (ALPHA, BETA):
            if fused[axis]:
                since[axis] = 0
                refused[axis] = 0
                n_fused += 1
            elif rejected[axis]:
                refused[axis] += 1
            if reacquired[axis]:
                self._since_reacquired[axis] = 0
        for axis in (ALPHA, BETA):
            if fused[axis]:
                self._beyond[axis] = None
        self._enforce_bound()
        self._fused += n_fused
        self._rejected += rejected[ALPHA] + rejected[BETA]
        self._reacquired += reacquired[ALPHA] + reacquired[BETA]
        if n_fused == 0:
            self._predict_only += 1
        return UpdateResult(
            fused[0], fused[1], rejected[0], rejected[1], dist[0], dist[1],
            reacquired[0], reacquired[1],
        )  # fmt: skip

    def _update_steady(
        self, alpha_rad: float | None, beta_rad: float | None
    ) -> UpdateResult | None:
        """`update` on the fast path's state for a steady cycle: both axes initialised and
        fused recently, both samples passing the gate; they are fused in scalar math
        (`controller.kalman_fast`). None (nothing changed) for any other cycle, which
        `update` then runs as a whole. What it decides and computes is what `update`
        would (tests/test_estimator_fast.py holds it to ``fast_path=False``)."""
        if alpha_rad is None or beta_rad is None:
            return None
        initialised, since = self._initialised, self._since_fused
        m = self._max_cycles
        if not (
            initialised[ALPHA] and initialised[BETA] and since[ALPHA] <= m and since[BETA] <= m
        ):
            return None
        axes = self._axes
        state_alpha, state_beta = axes
        r = self._r
        s_alpha = state_alpha[2] + r  # S = H P H^T + R, as the gate in `update`
        s_beta = state_beta[2] + r
        d_alpha = abs(alpha_rad - state_alpha[0]) / math.sqrt(s_alpha)
        d_beta = abs(beta_rad - state_beta[0]) / math.sqrt(s_beta)
        gate = self._gate
        if not (d_alpha <= gate and d_beta <= gate):  # (a NaN or inf sample: not <=)
            return None
        inverse_alpha, inverse_beta = joint_inverse_variances(s_alpha, s_beta)
        axes[ALPHA] = update_axis(state_alpha, alpha_rad, r, inverse_alpha)
        axes[BETA] = update_axis(state_beta, beta_rad, r, inverse_beta)
        self._fast_updates += 1
        # the bookkeeping of `update` for two fused samples
        self._run_len[ALPHA] = self._run_len[BETA] = 0
        since[ALPHA] = since[BETA] = 0
        refused = self._rejected_since_fused
        refused[ALPHA] = refused[BETA] = 0
        self._beyond[ALPHA] = self._beyond[BETA] = None
        self._enforce_bound()
        self._fused += 2
        return UpdateResult(True, True, False, False, d_alpha, d_beta, False, False)

    def _enforce_bound(self) -> None:
        """An axis estimated beyond the platform's reach (fused or predicted there) is
        not the platform's: held at the bound, at rest, until its next sample starts it
        over (module docstring). Two scalar reads and comparisons when all is well."""
        if self._scalars:
            alpha, beta = self._axes[ALPHA][0], self._axes[BETA][0]
        else:
            x = self._kf.x  # predict and update rebind it: fetched here
            alpha, beta = x[0, 0], x[2, 0]
        bound_alpha, bound_beta = self._bound
        if abs(alpha) <= bound_alpha and abs(beta) <= bound_beta:
            return
        self._to_matrices()
        x = self._kf.x
        for axis, angle, bound in ((ALPHA, alpha, bound_alpha), (BETA, beta, bound_beta)):
            if self._initialised[axis] and not abs(angle) <= bound:
                self._initialised[axis] = False
                self._beyond[axis] = float(angle)
                x[_POS[axis], 0] = math.copysign(bound, angle) if angle == angle else 0.0
                x[_VEL[axis], 0] = 0.0

    def _reacquire(self, axis: int, run_len: int) -> bool:
        """Re-acquire ``axis`` on its newest sample if its last rejected samples agree
        with each other and the step is small enough; False (nothing changed) otherwise.
        """
        n = self._reacquire_n
        ring = self._run_y[axis]
        newest = ring[(run_len - 1) % n]
        if abs(newest) > self._max_step:
            return False
        k, v = _POS[axis], _VEL[axis]
        p_vv = self._axes[axis][5] if self._scalars else self._kf.P[v, v]
        first = run_len - n  # ring index of the oldest of the last n
        base, t2 = self._agree_base, self._agree_t2
        for j in range(n - 1):
            e = ring[(first + j) % n] - newest
            if e * e > base[j] + t2[j] * p_vv:
                return False
        self._to_matrices()
        x, p = self._kf.x, self._kf.P
        x[k, 0] += newest  # = the sample: the prior plus its innovation
        p[k, :] = 0.0
        p[:, k] = 0.0
        p[k, k] = self._r
        return True

    def _to_scalars(self) -> None:
        """The fast path takes the state over from the matrices (module docstring)."""
        if self._scalars:
            return
        x = self._kf.x[:, 0].tolist()
        p = self._kf.P.tolist()
        for axis in (ALPHA, BETA):
            k, v = _POS[axis], _VEL[axis]
            self._axes[axis] = (x[k], x[v], p[k][k], p[k][v], p[v][k], p[v][v])
        self._scalars = True

    def _to_matrices(self) -> None:
        """The matrices take the state back from the fast path (module docstring);
        the cross-axis covariance, exactly zero, is left as it is."""
        if not self._scalars:
            return
        x, p = self._kf.x, self._kf.P
        for axis in (ALPHA, BETA):
            k, v = _POS[axis], _VEL[axis]
            x[k, 0], x[v, 0], p[k, k], p[k, v], p[v, k], p[v, v] = self._axes[axis]
        self._scalars = False

    def _initialise_axis(self, axis: int, angle: float) -> None:
        self._to_matrices()
        kf = self._kf
        k, v = _POS[axis], _VEL[axis]
        kf.x[k, 0] = angle
        kf.x[v, 0] = 0.0
        p = kf.P
        p[k : v + 1, :] = 0.0
        p[:, k : v + 1] = 0.0
        p[k, k] = self._r
        p[v, v] = self._init_vel_var
        self._initialised[axis] = True

    # -------------------------------------------------------------- accessors

    @property
    def period_s(self) -> float:
        """The period one :meth:`predict` advances (s)."""
        return self._period_s

    @property
    def initialised(self) -> bool:
        """True once both axes have had a first valid sample."""
        return self._initialised[0] and self._initialised[1]

    @property
    def axis_initialised(self) -> tuple[bool, bool]:
        """(alpha, beta): whether each axis has had a first valid sample."""
        return (self._initialised[0], self._initialised[1])

    @property
    def valid(self) -> bool:
        """True if initialised and no axis has gone longer than ``max_prediction_s``
        without a fused sample (predict-only through shorter dropouts)."""
        return self.estimate()[2]

    def estimate(self) -> tuple[tuple[float, float], tuple[float, float], bool]:
        """(:attr:`position`, :attr:`velocity`, :attr:`valid`) in one call: what the
        control cycle reads after :meth:`cycle` (three properties are three Python
        calls, every cycle)."""
        m = self._max_cycles
        initialised, since = self._initialised, self._since_fused
        valid = initialised[0] and initialised[1] and since[0] <= m and since[1] <= m
        if self._scalars:
            state_alpha, state_beta = self._axes
            return (state_alpha[0], state_beta[0]), (state_alpha[1], state_beta[1]), valid
        return self.position, self.velocity, valid

    @property
    def invalid_reason(self) -> str | None:
        """Why :attr:`valid` is False, naming the axis (None when valid)."""
        reasons = []
        for axis in (ALPHA, BETA):
            name = _AXIS_NAMES[axis]
            beyond = self._beyond[axis]
            if not self._initialised[axis] and beyond is not None:
                what = f"{beyond:.3f} rad" if math.isfinite(beyond) else f"{beyond!r} (not finite)"
                reasons.append(
                    f"{name}: estimate {what} beyond the platform's reach"
                    f" +-{self._bound[axis]:.3f} rad (not believed; starts over)"
                )
            elif not self._initialised[axis]:
                reasons.append(f"{name}: no measurement yet")
            elif self._since_fused[axis] > self._max_cycles:
                age = self._since_fused[axis] * self._period_s
                refused = self._rejected_since_fused[axis]
                why = f", {refused} samples rejected" if refused else ""
                reasons.append(
                    f"{name}: no fused measurement for {age:.3f} s "
                    f"(limit {self._config.max_prediction_s:g} s{why})"
                )
        return "; ".join(reasons) if reasons else None

    @property
    def time_since_fused_s(self) -> tuple[float, float]:
        """(alpha, beta): time since each axis's last fused sample (s)."""
        return (self._since_fused[0] * self._period_s, self._since_fused[1] * self._period_s)

    @property
    def position(self) -> tuple[float, float]:
        """Estimated (alpha, beta), rad."""
        if self._scalars:
            return (self._axes[ALPHA][0], self._axes[BETA][0])
        x = self._kf.x
        return (float(x[0, 0]), float(x[2, 0]))

    @property
    def velocity(self) -> tuple[float, float]:
        """Estimated (alpha_dot, beta_dot), rad/s."""
        if self._scalars:
            return (self._axes[ALPHA][1], self._axes[BETA][1])
        x = self._kf.x
        return (float(x[1, 0]), float(x[3, 0]))

    @property
    def covariance_diagonal(self) -> tuple[float, float, float, float]:
        """Variances of [alpha, alpha_dot, beta, beta_dot] (rad^2, rad^2/s^2)."""
        if self._scalars:
            a, b = self._axes
            return (a[2], a[5], b[2], b[5])
        p = self._kf.P
        return (float(p[0, 0]), float(p[1, 1]), float(p[2, 2]), float(p[3, 3]))

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the 4x4 covariance of [alpha, alpha_dot, beta, beta_dot], from
        whichever holds the state (the matrices' P or the fast path's)."""
        if not self._scalars:
            return self._kf.P.copy()
        p = np.zeros((4, 4))
        for axis in (ALPHA, BETA):
            k, v = _POS[axis], _VEL[axis]
            _, _, p[k, k], p[k, v], p[v, k], p[v, v] = self._axes[axis]
        return p

    @property
    def fast_updates(self) -> int:
        """Updates run on the fast path (both samples passed the gate; module docstring)."""
        return self._fast_updates

    @property
    def fused(self) -> int:
        """Samples fused so far, both axes together (initialising samples included)."""
        return self._fused

    @property
    def rejected(self) -> int:
        """Samples refused by the gate (or not finite) so far, both axes together (the
        first ``reacquire_samples - 1`` samples of a re-acquired step included)."""
        return self._rejected

    @property
    def reacquired(self) -> int:
        """Steps re-acquired so far, both axes together (see :meth:`update`): each is a
        run of ``reacquire_samples`` rejected samples whose last one was fused."""
        return self._reacquired

    @property
    def predict_only_cycles(self) -> int:
        """Updates in which no sample was fused (none arrived, or all were rejected)."""
        return self._predict_only

    @property
    def kalman_filter(self) -> KalmanFilter | MatrixKalman:
        """The underlying filter (for diagnostics and tests): filterpy's own with
        ``fast_path=False``, else `controller.kalman_matrix.MatrixKalman`, which computes
        filterpy's floats under filterpy's names. Its x and P are the estimate's: fetch
        it again after a cycle (the fast path may have held the state).
        """
        self._to_matrices()
        return self._kf
