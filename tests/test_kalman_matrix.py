"""`controller.kalman_matrix.MatrixKalman` held to filterpy's `KalmanFilter`, bit for bit.

The estimator's matrix cycles (start-up, one axis fused, dropouts, rejections) run on
`MatrixKalman` so that the controller need not import filterpy (~1 s of every start);
filterpy's own filter is the reference. No clock: each test drives both filters with the
same predictions and updates and compares every float's bits after each step.
"""

from __future__ import annotations

import random
import subprocess
import sys

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from controller.kalman_matrix import MatrixKalman
from controller.kalman_model import (
    control_matrix,
    inverse_small,
    measurement_matrix,
    process_noise,
    transition,
)

DT = 1e-3


def _pair(seed: int) -> tuple[MatrixKalman, KalmanFilter]:
    f, b, q = transition(DT), control_matrix(DT), process_noise(DT, 20.0)
    ours = MatrixKalman(f, b, q, inverse_small)
    ref = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
    ref.F, ref.B, ref.Q, ref.inv = f, b, q, inverse_small
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 0.01, (4, 1))
    a = rng.normal(0.0, 1e-3, (4, 4))
    p = a @ a.T + np.diag([1e-8, 1e-4, 1e-8, 1e-4])
    for kf in (ours, ref):
        kf.x, kf.P = x.copy(), p.copy()
    return ours, ref


def _same_bits(ours: MatrixKalman, ref: KalmanFilter, names: tuple[str, ...]) -> None:
    for name in names:
        a, b = getattr(ours, name), getattr(ref, name)
        assert a.shape == b.shape, name
        assert a.tobytes() == b.tobytes(), f"{name} differs: {a!r} against {b!r}"


@pytest.mark.parametrize("seed", range(6))
def test_every_prediction_and_update_is_filterpys_bit_for_bit(seed: int) -> None:
    """2000 steps in a seeded random order: predictions with the filter's Q or another
    (the estimator's uncontrolled one), and updates of alpha alone, beta alone or both
    (explicit R and H, a column z, as the estimator makes them), with writes into x and
    P between them as the estimator's re-acquisition and bound make."""
    ours, ref = _pair(seed)
    rng = random.Random(seed)
    q_other = process_noise(DT, 300.0)
    h = (measurement_matrix(True, False), measurement_matrix(False, True))
    h2 = measurement_matrix(True, True)
    r = 1e-4**2
    for step in range(2000):
        kind = rng.randrange(5)
        if kind <= 1:
            u = np.array([[rng.gauss(0.0, 5.0)], [rng.gauss(0.0, 5.0)]])
            q = q_other if kind == 1 else None
            ours.predict(u=u, Q=q)
            ref.predict(u=u, Q=q)
            _same_bits(ours, ref, ("x", "P", "x_prior", "P_prior"))
        elif kind <= 3:
            axis = rng.randrange(2)
            z = np.array([[float(ours.x[2 * axis, 0]) + rng.gauss(0.0, 1e-4)]])
            rr = np.full((1, 1), r)
            ours.update(z, rr, h[axis])
            ref.update(z, rr, h[axis])
            _same_bits(ours, ref, ("x", "P", "x_post", "P_post", "y", "S", "K"))
        else:
            z = ours.x[[0, 2], :] + np.array([[rng.gauss(0.0, 1e-4)], [rng.gauss(0.0, 1e-4)]])
            rr = np.eye(2) * r
            ours.update(z, rr, h2)
            ref.update(z, rr, h2)
            _same_bits(ours, ref, ("x", "P", "x_post", "P_post", "y", "S", "K"))
        if step % 97 == 0:  # a re-acquisition's write: angle taken, its covariances 0
            for kf in (ours, ref):
                kf.x[0, 0] += 1e-3
                kf.P[0, :] = 0.0
                kf.P[:, 0] = 0.0
                kf.P[0, 0] = r
    assert np.all(np.isfinite(ours.P))


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_controller_imports_neither_filterpy_nor_scipy() -> None:
    """What `rigctl run` imports before its loop starts (`rig.cli.run.import_controller`'s
    modules) pulls in neither filterpy nor scipy: that import was ~1 s of CPU of every
    controller's start. Read in a fresh interpreter (a child process, waited for with a
    timeout: hence realtime; no loop runs)."""
    code = (
        "import sys\n"
        "import controller.node, controller.os_realtime, controller.rate_loop\n"
        "import controller.recorder, controller.service, controller.zenoh_service\n"
        "import controller.program_checker\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'filterpy', 'scipy'}))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "[]", done.stdout
