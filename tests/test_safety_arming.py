"""The safety layer (controller/safety/) driven with synthetic inputs on simulated time
(the bench: tests/safety_bench.py): the arming interlocks, and the limits taken from the config file alone.

Each test breaks one thing and checks the cycle, kind, cause text and reaction of the
fault it raises, or the refusal and its reason."""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.safety import (
    Mode,
    SafetyConfig,
)
from rig.config import load_config
from rig.protocol import HpuState, ValveState
from tests.safety_bench import E2E_FAULT, LIMITS, RIG, TIMEOUT_CYCLES, TIMEOUT_MS, Bench, armed

# --- arming interlocks ---------------------------------------------------------------


def test_arm_refused_until_timing_has_been_healthy():
    b = Bench()
    b.run(50)
    assert b.sup.arm(b.t) == (
        "timing: 50 cycles since the last missed deadline or start (needs 100)"
    )
    b.run(50)
    b.step(missed_deadlines=1)
    b.run(10)
    assert b.sup.arm(b.t) == (
        "timing: 10 cycles since the last missed deadline or start (needs 100)"
    )
    b.run(90)
    assert b.sup.arm(b.t) is None
    assert b.sup.mode is Mode.ARMED


def _idle_bench() -> Bench:
    b = Bench()
    b.run(150)
    return b


def test_arm_refused_when_a_transducer_is_stale():
    b = _idle_bench()
    b.run(TIMEOUT_CYCLES + 2, alpha_sample=False)
    assert b.sup.mode is Mode.INIT
    assert b.sup.arm(b.t) == (
        f"TRANSDUCER_ALPHA: no valid frame for {TIMEOUT_MS + 3:.1f} ms"
        f" (timeout {TIMEOUT_MS:.1f} ms)"
    )


def test_arm_refused_when_the_estimate_is_invalid():
    b = _idle_bench()
    b.step(estimate_valid=False, estimate_reason="beta: no measurement yet")
    assert b.sup.arm(b.t) == "estimate invalid: beta: no measurement yet"


def test_arm_refused_without_valve_heartbeats():
    b = Bench()
    b.run(150, valve_1=None)
    assert b.sup.arm(b.t) == "VALVE_STATUS_1: never received"


@pytest.mark.parametrize("state", [ValveState.FAILSAFE, ValveState.FAULT, ValveState.BOOT])
def test_arm_refused_when_a_valve_node_is_not_ready(state):
    b = _idle_bench()
    b.valve_state = state
    b.run(10)
    assert b.sup.arm(b.t) == (
        f"VALVE_STATUS_1 reports {state.name} (needs READY or ACTIVE);"
        f" VALVE_STATUS_2 reports {state.name} (needs READY or ACTIVE)"
    )


def test_arm_refused_without_the_hpu_or_its_pressure():
    b = Bench()
    b.run(150, hpu_state=None)
    assert b.sup.arm(b.t) == "HPU_STATUS: never received"
    b = _idle_bench()
    b.run(10, hpu_state=HpuState.OFF)
    assert b.sup.arm(b.t).startswith("HPU reports OFF (supply")
    b = _idle_bench()
    b.noise = False
    b.supply_pa = 3.5e6
    b.run(10)
    assert b.sup.arm(b.t) == "supply pressure 35.0 bar below the minimum 40.0 bar"


def test_arm_refused_with_too_many_e2e_errors():
    b = _idle_bench()
    b.step(e2e_errors=E2E_FAULT + 1)
    assert b.sup.arm(b.t).startswith(
        f"{E2E_FAULT} E2E errors (bad CRC, length or range, repeated counters)"
    )
    b.run(100)
    assert b.sup.arm(b.t) is None


def test_arm_outside_the_workspace_only_at_rest_and_in_recovery():
    b = _idle_bench()
    b.step(d_m=(0.25, 0.297), qd_est=(0.2, 0.0))
    assert b.sup.arm(b.t) == (
        "actuator 2 length 297.00 mm above the stroke maximum 298.0 mm - margin 2.0 mm,"
        " and moving: alpha_dot +0.200 rad/s, beta_dot +0.000 rad/s, reference +0.000,"
        " +0.000 rad/s (rest: below 0.05 rad/s)"
    )
    b.step(d_m=(0.25, 0.297))
    assert b.sup.arm(b.t) is None and b.sup.recovering


def test_arm_refused_with_a_latched_fault_and_lists_every_reason():
    b = armed()
    b.step(estimate_valid=False, estimate_reason="alpha: lost")
    assert (
        b.sup.arm(b.t)
        == "FAULT: latched ESTIMATE_INVALID: estimate invalid: alpha: lost; reset first"
    )
    b = Bench()
    b.run(150, valve_2=None, hpu_state=None)
    assert b.sup.arm(b.t) == "VALVE_STATUS_2: never received; HPU_STATUS: never received"


def test_the_limits_are_the_config_files_and_nothing_else():
    """SafetyConfig has no values of its own: built without the file it is refused,
    and from_rig takes every field from config/rig.toml ([safety], the strokes of
    [actuators], the velocity limits of [controller.limits], [controller] rate_hz)."""
    with pytest.raises(TypeError, match="transducer_timeout_s"):
        SafetyConfig()  # type: ignore[call-arg]
    section = {f.name: getattr(RIG.safety, f.name) for f in dataclasses.fields(RIG.safety)}
    derived = {
        "stroke_min_m": RIG.actuators.stroke_min_m,
        "stroke_max_m": RIG.actuators.stroke_max_m,
        "max_velocity_rad_s": RIG.controller.limits.velocity_rad_s,
        "loop_rate_hz": RIG.controller.rate_hz,
    }
    assert {f.name: getattr(LIMITS, f.name) for f in dataclasses.fields(LIMITS)} == (
        section | derived
    )


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("oscillation_band_hz", (200.0, 25.0), "expected \\(low, high\\) with 0 < low < high"),
        ("oscillation_band_hz", (25.0, 600.0), "the loop's Nyquist rate 500 Hz"),
        ("oscillation_amplitude_rad", 0.0, "expected a positive number"),
        ("oscillation_time_s", math.nan, "expected a positive number"),
        ("pressure_timeout_s", -1.0, "expected a positive number"),
    ],
)
def test_bad_oscillation_and_pressure_settings_are_named(field, value, message):
    with pytest.raises(ValueError, match=f"SafetyConfig.{field} = .*{message}"):
        dataclasses.replace(LIMITS, **{field: value})


def test_arm_is_idempotent_and_from_rig_config():
    b = armed()
    assert b.sup.arm(b.t) is None
    cfg = SafetyConfig.from_rig(load_config(), transducer_timeout_s=0.004)
    assert cfg.stroke_min_m == 0.198 and cfg.stroke_max_m == 0.298
    assert cfg.max_velocity_rad_s == (3.0, 3.0) and cfg.transducer_timeout_s == 0.004
    with pytest.raises(ValueError, match="transducer_timeout_s"):
        SafetyConfig.from_rig(RIG, transducer_timeout_s=0.0)
