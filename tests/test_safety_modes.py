"""The safety layer (controller/safety/) driven with synthetic inputs on simulated time
(the bench: tests/safety_bench.py): the state machine, a long nominal run with no false positive, and the oscillation check.

Each test breaks one thing and checks the cycle, kind, cause text and reaction of the
fault it raises, or the refusal and its reason."""

from __future__ import annotations

import math
import random
import re

import pytest

from controller.safety import (
    FaultKind,
    Mode,
    Reaction,
)
from tests.safety_bench import LIMITS, PERIOD_S, Bench, armed, cone, only

# --- the state machine -------------------------------------------------------------


def test_init_waits_for_valid_sensors_then_idle_and_back():
    b = Bench()
    d = b.step(estimate_valid=False, estimate_reason="alpha: no measurement yet", beta_sample=False)
    assert d.mode is Mode.INIT and not d.motion_allowed
    d = b.step(beta_sample=False)
    assert d.mode is Mode.INIT  # never had a beta sample
    d = b.step()
    assert d.mode is Mode.IDLE and not d.motion_allowed and not d.new_faults
    d = b.step(estimate_valid=False, estimate_reason="beta: no fused measurement")
    assert d.mode is Mode.INIT and not d.new_faults  # nothing commanded: no fault
    assert b.step().mode is Mode.IDLE


def test_arm_run_done_disarm_at_rest():
    b = armed(running=False)
    d = b.step()
    assert d.mode is Mode.ARMED and d.motion_allowed and d.reaction is None
    assert b.sup.start_motion() is None
    assert b.step().mode is Mode.RUNNING
    b.sup.motion_done()
    assert b.step().mode is Mode.ARMED
    assert b.sup.disarm() is None
    d = b.step()
    assert d.mode is Mode.IDLE and d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed
    assert b.step().reaction is None


def test_disarm_while_moving_stops_first_then_idle():
    b = armed()
    b.motion = cone()
    b.run(100)
    assert b.sup.disarm() is None
    d = b.step()
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed
    assert d.mode is Mode.ARMED
    assert b.sup.start_motion() == "a stop is running"
    # the stop brakes the reference to rest over 50 ms
    q0, qd0 = b.motion(b.t)
    b.motion = None
    b.pose = q0
    for i in range(50):
        f = max(0.0, 1.0 - (i + 1) / 45)
        d = b.step(qd_ref=(qd0[0] * f, qd0[1] * f), qd_est=(qd0[0] * f, qd0[1] * f))
        if not d.stopping:
            break
        assert d.mode is Mode.ARMED and d.motion_allowed and d.reaction is None
    assert i == 44  # at rest when the reference is
    assert d.mode is Mode.IDLE and d.reaction is Reaction.NULL_SPOOLS and not d.stopping
    assert not d.motion_allowed and not b.sup.latched_faults


def test_start_motion_refusals():
    b = Bench()
    b.run(150)
    assert b.sup.start_motion() == "not armed (mode IDLE); arm first"
    b.sup.estop(b.t)
    assert b.sup.start_motion().startswith("ESTOP: latched ESTOP: e-stop commanded")


def test_steady_decisions_are_reused():
    b = armed()
    d1, d2 = b.step(), b.step()
    assert d1 is d2  # no allocation per cycle in the steady state


# --- nominal run: no false positives ----------------------------------------------


def test_long_nominal_run_has_no_faults():
    """10 s of a 0.25 rad cone at 1 Hz (up to 1.6 rad/s) with sensor noise, tracking
    error, 3-frame dropouts, a few E2E errors, brief saturation and single missed
    deadlines: nothing faults. The tracking error is a cone's: slow (at the cone's
    frequency and below it) and several mrad, an offset with noise, under the 10 mrad
    floor; an error of the same size at 80 Hz is an oscillation (the test after)."""
    b = armed()
    b.motion = cone()
    rng = random.Random(7)
    for k in range(10_000):
        over: dict[str, object] = {}
        if k % 997 < 3:
            over["alpha_sample"] = False  # a short dropout, ridden through
        if k % 1499 < 2:
            over["beta_sample"] = False
        if k % 50 == 0:
            over["e2e_errors"] = rng.randint(0, 2)
        if k % 700 < 20:
            over["saturated"] = (True, False)  # 20 ms, below the 50 ms limit
        if k % 331 == 0:
            over["missed_deadlines"] = 1
        q_ref, _ = b.motion(b.t)
        t = b.t
        err = 1.5e-3 + 4e-3 * math.sin(2 * math.pi * t) + 2e-3 * math.sin(2 * math.pi * 0.3 * t)
        over["q_est"] = (q_ref[0] + err + rng.gauss(0, 6e-5), q_ref[1] - err + rng.gauss(0, 6e-5))
        d = b.step(**over)
        assert not d.new_faults, (k, d.new_faults)
        assert d.mode is Mode.RUNNING and d.motion_allowed
    assert not b.sup.latched_faults


def test_the_same_tracking_error_at_80_hz_is_an_oscillation():
    """The 1.5 mrad error of the run above, at 80 Hz (0.5 rad a cycle) instead: under
    the following-error floor, but a limit cycle: OSCILLATION, named with its axis,
    amplitude and frequency, within the configured time plus one half-wave."""
    cfg = LIMITS
    b = armed(cfg)
    b.motion = cone()
    rng = random.Random(7)
    k0 = b.k
    for _ in range(1000):
        q_ref, _ = b.motion(b.t)
        err = 1.5e-3 * math.sin(0.5 * (b.k - k0))
        q_est = (q_ref[0] + err + rng.gauss(0, 6e-5), q_ref[1] - err + rng.gauss(0, 6e-5))
        k = b.k
        d = b.step(q_est=q_est)
        if d.new_faults:
            break
    f = only(d)
    assert f.kind is FaultKind.OSCILLATION and f.reaction is Reaction.HOLD_STOP
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed
    assert d.mode is Mode.FAULT
    freq_hz = 0.5 / (2 * math.pi * PERIOD_S)  # 0.5 rad a sample at 1 kHz: 79.6 Hz
    after_s = (k - k0) * PERIOD_S
    assert cfg.oscillation_time_s <= after_s <= cfg.oscillation_time_s + 0.5 / freq_hz + 2e-3
    low, high = cfg.oscillation_band_hz
    limits = (
        f" (the tracking error in {low:g}-{high:g} Hz; limit"
        f" {cfg.oscillation_amplitude_rad * 1e3:g} mrad for {cfg.oscillation_time_s * 1e3:g} ms)"
    )
    assert f.cause.endswith(limits), f.cause
    parts = f.cause.removesuffix(limits).split("; ")
    axes = []
    for part in parts:  # one axis or both: whichever reached the time first
        m = re.fullmatch(r"(alpha|beta) (\d\.\d) mrad at (\d+) Hz for (\d+) ms", part)
        assert m, part
        axes.append(m.group(1))
        assert float(m.group(2)) == pytest.approx(1.5, abs=0.15)
        assert float(m.group(3)) == pytest.approx(freq_hz, abs=2.0)
        assert cfg.oscillation_time_s * 1e3 <= int(m.group(4)) <= after_s * 1e3 + 1
    assert axes in (["alpha"], ["beta"], ["alpha", "beta"])
    assert re.match(r"OSCILLATION: (alpha|beta) 1\.\d mrad at (79|8\d) Hz for", str(f))


def _oscillating_hold(b: Bench, amplitude: float = 2e-3, freq_hz: float = 48.0):
    """One cycle of the hold at b.pose whose samples oscillate (q_meas) while the
    estimate, lagging, does not: the check watches the samples."""
    w = 2 * math.pi * freq_hz
    t = b.t
    e = amplitude * math.sin(w * t)
    q_meas = (b.pose[0] + e + b.rng.gauss(0, 6e-5), b.pose[1] + b.rng.gauss(0, 6e-5))
    return b.step(q_meas=q_meas, qd_est=(amplitude * w * math.cos(w * t), 0.0))


def test_an_oscillation_at_the_hold_stops_then_nulls_once_the_reference_rests():
    """At the hold the stop's reference is at rest at once: the stop ends in the next
    cycle and nulls the spools, although the oscillation keeps the estimated rate far
    above rest (no STOP_FAILED); reset waits for the platform at rest."""
    b = armed(running=False)
    b.noise = False
    k0 = b.k
    for _ in range(500):
        d = _oscillating_hold(b)
        if d.new_faults:
            break
    f = only(d)
    assert f.kind is FaultKind.OSCILLATION and f.reaction is Reaction.HOLD_STOP
    assert f.cause.startswith("alpha 2.0 mrad at 48 Hz for ")
    assert "beta" not in f.cause.split(" (")[0]  # beta holds still
    time_cycles = round(LIMITS.oscillation_time_s / PERIOD_S)
    assert time_cycles <= b.k - k0 <= time_cycles + 11 + 2  # + a half-wave at 48 Hz
    d = _oscillating_hold(b)
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping and not d.motion_allowed
    assert d.mode is Mode.FAULT and not d.new_faults
    assert b.sup.reset(b.t).startswith("cause persists: OSCILLATION: still moving: alpha_dot")
    for _ in range(30):  # rung down on the locked oil
        assert not b.step().new_faults
    assert b.sup.reset(b.t) is None and b.sup.mode is Mode.IDLE


def test_an_oscillation_stop_while_moving_ends_when_its_reference_rests():
    b = armed()
    b.noise = False
    b.motion = lambda t: ((0.05 + 0.2 * t, -0.03), (0.2, 0.0))
    for _ in range(500):
        q_ref, _ = b.motion(b.t)
        b.pose = q_ref
        d = _oscillating_hold(b)
        if d.new_faults:
            break
    assert only(d).kind is FaultKind.OSCILLATION and d.reaction is Reaction.HOLD_STOP
    # the stop brakes the reference over 20 ms; the oscillation goes on meanwhile
    b.motion = None
    for i in range(40):
        v = max(0.0, 0.2 * (1 - (i + 1) / 20))
        d = b.step(qd_ref=(v, 0.0), qd_est=(0.6 * math.sin(0.3 * i), 0.0))
        assert not d.new_faults
        if not d.stopping:
            break
        assert d.motion_allowed and d.reaction is None
    assert i == 19  # the reference at rest; the estimate still swinging at 0.6 rad/s
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed


def test_the_oscillation_check_watches_the_samples_and_falls_back_to_the_estimate():
    # the estimate alone oscillating, no sample this cycle (None): the estimate is used
    b = armed(running=False)
    b.noise = False
    w = 2 * math.pi * 48.0
    for _ in range(300):
        e = 2e-3 * math.sin(w * b.t)
        d = b.step(q_est=(b.pose[0] + e, b.pose[1]), q_meas=(None, b.pose[1]))
        if d.new_faults:
            break
    assert only(d).kind is FaultKind.OSCILLATION
    # the estimate oscillating, the samples still: the samples are what counts
    b = armed(running=False)
    b.noise = False
    for _ in range(300):
        e = 2e-3 * math.sin(w * b.t)
        d = b.step(q_est=(b.pose[0] + e, b.pose[1]), q_meas=b.pose)
        assert not d.new_faults


def test_no_oscillation_check_while_idle_and_it_restarts_on_arming():
    b = Bench()
    b.noise = False
    for _ in range(300):  # INIT, IDLE: nothing commanded, nothing latched
        assert not _oscillating_hold(b).new_faults
    assert b.sup.mode is Mode.IDLE
    assert b.sup.arm(b.t) is None
    k0 = b.k
    for _ in range(200):
        d = _oscillating_hold(b)
        if d.new_faults:
            break
    assert only(d).kind is FaultKind.OSCILLATION
    assert b.k - k0 >= round(LIMITS.oscillation_time_s / PERIOD_S)  # what ran
    # before arming did not count


def test_a_sensor_step_and_a_spike_at_the_hold_are_not_oscillations():
    b = armed(running=False)
    step = (b.pose[0] + 3e-3, b.pose[1])
    for k in range(400):
        q_meas = step if k >= 50 else b.pose
        if k == 200:
            q_meas = (b.pose[0] - 8e-3, b.pose[1])  # one sample off
        assert not b.step(q_meas=q_meas).new_faults
