"""Stability of the hold (lockstep, simulated time, seeded noise).

At standstill a critically lapped valve at null has no flow-pressure coefficient, so
the actuators' oil-spring mode (52-54 Hz at the hold below, damping ratio 0.013 from
b_a and leakage alone) is damped only by the seal friction. Its tanh law is steep
below friction_velocity (1 mm/s: 5000 N s/m per actuator, damping ratio ~0.5) and
gives almost nothing beyond it (describing function 4 F_c / (pi V)). A disturbance
that drives the actuators well past 1 mm/s, or a plant with less friction, leaves
the 60 1/s position loop around an undamped 50 Hz resonance: it grows (~48 Hz) until
the estimator's gate rejects the samples and the estimate goes invalid.

These tests hold the rig still at (3 deg, -2 deg), disturb it, and ask that the true
angle settles: peak-to-peak of true alpha over the last 0.3 s below 0.25 mrad. The
undisturbed hold, with sensor noise and 96 urad quantization, shows 0.05-0.09 mrad;
the limit cycle is several mrad.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.trajectory import Target
from plant_sim.scenario import parse_scenario
from rig.cli.run import run_lockstep

HOLD = Target(math.radians(3.0), math.radians(-2.0), 5.0)

# Known and open (see the README, "Known limits"): the law gets no signal that could
# damp the oil-spring mode (60-90 deg of lag at 50 Hz through valve, sample delay and
# filter; a slower estimator damps it but then faults on a 3 mrad step). Strict: when a
# fix lands (pressure feedback, an oil-spring state in the estimator), these pass and
# the marks must go.
KNOWN_LIMIT_CYCLE = pytest.mark.xfail(
    strict=True,
    reason="hydraulic mode at ~50 Hz undamped at the hold when seal friction is low",
)
SETTLED_PP_RAD = 0.25e-3  # quiet hold: 0.05-0.09 mrad peak-to-peak
DURATION_S = 1.5  # armed at ~0.1 s, at rest at the target by ~0.3 s, disturbed at 0.5 s
TAIL_S = 0.3


def with_friction(config, factor):
    mm = dataclasses.replace(config.plant.mismatch, friction_factor=factor)
    return dataclasses.replace(config, plant=dataclasses.replace(config.plant, mismatch=mm))


def offset_step(config, offset_rad):
    text = (
        ""
        if offset_rad == 0.0
        else f"""
[[event]]
at_s = 0.5
fault = "sensor_offset_step"
axis = "alpha"
offset_rad = {offset_rad!r}
"""
    )
    return parse_scenario(text, config.plant.mismatch)


def hold_tail_pp(config, offset_rad):
    result = run_lockstep(config, [HOLD], DURATION_S, offset_step(config, offset_rad))
    n = round(TAIL_S * config.controller.rate_hz)
    alpha = [a for a, _ in result.truth[-n:]]
    return max(alpha) - min(alpha), result


@pytest.mark.parametrize(
    ("friction", "offset_rad"),
    [
        (1.0, 1.2e-3),  # the frozen-then-released transducer's step, nominal plant
        (1.0, 3.0e-3),
        pytest.param(0.5, 1.2e-3, marks=KNOWN_LIMIT_CYCLE),  # grows to ESTIMATE_INVALID
        (0.5, 0.0),
        pytest.param(0.01, 0.0, marks=KNOWN_LIMIT_CYCLE),  # oscillates from noise alone
    ],
)
def test_hold_settles_after_a_disturbance(config, friction, offset_rad):
    cfg = with_friction(config, friction)
    pp, result = hold_tail_pp(cfg, offset_rad)
    assert not result.faults, result.faults
    assert pp < SETTLED_PP_RAD, f"true alpha {pp * 1e3:.3f} mrad peak-to-peak at the end"
