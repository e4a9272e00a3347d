from __future__ import annotations

import random

import pytest

from rig.config import RigConfig, load_config
from rig.kinematics import in_workspace
from rig.model import RigModel


@pytest.fixture(scope="session")
def config() -> RigConfig:
    return load_config()


@pytest.fixture(scope="session")
def model(config: RigConfig) -> RigModel:
    return RigModel.from_config(config)


def random_workspace_states(
    model: RigModel, count: int, seed: int, rate_rad_s: float = 3.0
) -> list[tuple[float, float, float, float]]:
    """Seeded random (alpha, beta, alpha_dot, beta_dot) with both strokes inside limits."""
    rng = random.Random(seed)
    states = []
    while len(states) < count:
        alpha, beta = rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7)
        if in_workspace(model, alpha, beta):
            states.append(
                (
                    alpha,
                    beta,
                    rng.uniform(-rate_rad_s, rate_rad_s),
                    rng.uniform(-rate_rad_s, rate_rad_s),
                )
            )
    return states
