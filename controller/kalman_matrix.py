"""The estimator's filter on the cycles the scalar fast path does not take: filterpy's
`KalmanFilter.predict` and `update`, the same equations as the same numpy operations
in the same order, so each gives filterpy's floats bit for bit.

Why not filterpy's class itself, on the controller's path: importing `filterpy.kalman`
costs ~1.0 s of CPU (1.0-1.6 s of wall time on a 2-core host) for the thirty lines
used here, as the package imports every filter it has and `filterpy.stats` imports
scipy.stats. That was about 85 % of the controller's import (1.17 s of CPU in all),
paid by every `rigctl run`, every checker process and every lockstep run in a process
of its own, before the loop could start. filterpy stays the model and the reference:
`Estimator(..., fast_path=False)` runs every cycle through filterpy's own
`KalmanFilter`, which tests/test_estimator_fast.py holds this filter and the scalar
fast path to, and tests/test_kalman_matrix.py holds `MatrixKalman` to bit for bit over
random predictions and one- and two-axis updates.

Only what the estimator uses is here: F, B and Q fixed at construction, an optional
Q per prediction, and updates with an explicit R and H and a column z (the estimator
never relies on filterpy's defaults there: module docstring of `controller.estimator`).
filterpy's fading-memory factor is 1 (its `alpha_sq`): a multiplication by 1.0, which
changes no float, is left out.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["MatrixKalman"]


class MatrixKalman:
    """x (n, 1), P (n, n) and the last update's y, S and K, under filterpy's names
    (x_prior / P_prior after a prediction, x_post / P_post after an update, as filterpy
    keeps them), so a reader of either filter reads the same attributes."""

    __slots__ = ("B", "F", "K", "P", "P_post", "P_prior", "Q", "S", "_I", "inv", "x",
                 "x_post", "x_prior", "y")  # fmt: skip

    def __init__(
        self,
        F: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        inv: Callable[[np.ndarray], np.ndarray],
    ) -> None:
        n = F.shape[0]
        self.F = F
        self.B = B
        self.Q = Q
        self.inv = inv
        self._I = np.eye(n)
        self.x = np.zeros((n, 1))
        self.P = np.eye(n)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self.y = np.zeros((0, 1))
        self.S = np.zeros((0, 0))
        self.K = np.zeros((n, 0))

    def predict(self, u: np.ndarray, Q: np.ndarray | None = None) -> None:
        """x = F x + B u; P = F P F' + Q (Q: this prediction's, else the filter's)."""
        F = self.F
        self.x = np.dot(F, self.x) + np.dot(self.B, u)
        self.P = np.dot(np.dot(F, self.P), F.T) + (self.Q if Q is None else Q)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        """Fuse the column z (m, 1) measured through H (m, n) with noise R (m, m), in
        Joseph form: P = (I - K H) P (I - K H)' + K R K'."""
        self.y = z - np.dot(H, self.x)
        PHT = np.dot(self.P, H.T)
        self.S = np.dot(H, PHT) + R
        K = self.K = np.dot(PHT, self.inv(self.S))
        self.x = self.x + np.dot(K, self.y)
        I_KH = self._I - np.dot(K, H)
        self.P = np.dot(np.dot(I_KH, self.P), I_KH.T) + np.dot(np.dot(K, R), K.T)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
