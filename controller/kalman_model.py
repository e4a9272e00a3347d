"""The estimator's model: the Kalman filter's matrices as pure functions of the period.

State [alpha, alpha_dot, beta, beta_dot] (rad, rad/s), two decoupled double
integrators driven by the commanded accelerations u = [alpha_ddot, beta_ddot]
(rad/s^2) and a piecewise-constant white acceleration disturbance; the transducers
measure the angles. `controller.estimator.Estimator` builds filterpy's filter from
these once; a fast path (or a test) builds the same matrices from the same functions.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ALPHA",
    "BETA",
    "POSITION_ROWS",
    "VELOCITY_ROWS",
    "control_matrix",
    "inverse_small",
    "measurement_matrix",
    "process_noise",
    "transition",
]

ALPHA = 0
"""Axis index of alpha (state rows 0, 1)."""
BETA = 1
"""Axis index of beta (state rows 2, 3)."""

POSITION_ROWS = (0, 2)  # state row of each axis's angle
VELOCITY_ROWS = (1, 3)  # state row of each axis's rate


def transition(dt: float) -> np.ndarray:
    """State transition F (4x4) of two decoupled double integrators over ``dt`` seconds."""
    f = np.eye(4)
    f[0, 1] = dt
    f[2, 3] = dt
    return f


def control_matrix(dt: float) -> np.ndarray:
    """Control matrix B (4x2): how an acceleration held for ``dt`` moves the state.

    Columns are u = [alpha_ddot, beta_ddot]; each adds dt^2/2 to its angle and dt to
    its rate (exact for an acceleration constant over the period).
    """
    b = np.zeros((4, 2))
    b[0, 0] = b[2, 1] = 0.5 * dt * dt
    b[1, 0] = b[3, 1] = dt
    return b


def process_noise(dt: float, accel_std: float) -> np.ndarray:
    """Process noise Q (4x4) of a piecewise-constant white acceleration per axis.

    The disturbance enters like the control input: Q = sigma^2 * G G^T per axis with
    G = [dt^2/2, dt], i.e. sigma^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]], the axes
    uncorrelated. ``accel_std`` is sigma in rad/s^2.
    """
    g = control_matrix(dt)
    return (accel_std * accel_std) * (g @ g.T)


def measurement_matrix(alpha: bool, beta: bool) -> np.ndarray:
    """Measurement matrix H (m x 4) selecting the measured angles, alpha first.

    ``m`` is the number of axes measured (1 or 2); raises ``ValueError`` for none.
    """
    rows = [r for r, on in ((POSITION_ROWS[ALPHA], alpha), (POSITION_ROWS[BETA], beta)) if on]
    if not rows:
        raise ValueError("measurement_matrix: at least one axis must be measured")
    return np.eye(4)[rows]


def inverse_small(s: np.ndarray) -> np.ndarray:
    """Inverse of a 1x1 or 2x2 matrix in closed form (np.linalg.inv for others)."""
    n = s.shape[0]
    if n == 1:
        return 1.0 / s
    if n == 2:
        a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
        det = a * d - b * c
        return np.array([[d / det, -b / det], [-c / det, a / det]])
    return np.linalg.inv(s)
