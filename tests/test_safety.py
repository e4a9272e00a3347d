"""The safety layer (controller/safety.py) driven with synthetic inputs on simulated time.

A `Bench` plays a 1 kHz cycle: both transducers every cycle, valve status every 10 ms
(valve 2 offset by 5 ms), HPU status every 10 ms at 70 bar, an estimate a little off a
reference with realistic noise. Each test then breaks one thing and checks the cycle,
kind, cause text and reaction of the fault it raises.
"""

from __future__ import annotations

import dataclasses
import math
import random
import re

import pytest

from controller.safety import (
    REACTION,
    FaultKind,
    Mode,
    Reaction,
    SafetyConfig,
    SafetyDecision,
    SafetyInputs,
    SafetySupervisor,
    following_error_limit,
)
from rig.config import load_config
from rig.kinematics import actuator_lengths
from rig.model import RigModel
from rig.protocol import HpuState, ValveState

PERIOD_S = 1e-3
RIG = load_config()
MODEL = RigModel.from_config(RIG)
LIMITS = SafetyConfig.from_rig(RIG)
"""The limits the rig runs with; a test that needs another passes
`SafetyConfig.from_rig(RIG, name=value)`."""
TIMEOUT_CYCLES = round(LIMITS.transducer_timeout_s / PERIOD_S)
"""Cycles a transducer may miss and still be fresh: its age then equals the timeout."""
TIMEOUT_MS = LIMITS.transducer_timeout_s * 1e3
E2E_FAULT = LIMITS.e2e_error_limit + 1
"""E2E errors in one cycle that are one more than the limit: a fault in that cycle."""


class Bench:
    """One supervisor and a nominal rig around it; `step(**overrides)` runs one cycle."""

    def __init__(self, config: SafetyConfig = LIMITS, seed: int = 1) -> None:
        self.sup = SafetySupervisor(config)
        self.k = 0
        self.rng = random.Random(seed)
        self.pose = (0.05, -0.03)
        self.motion = None  # t -> (q_ref, qd_ref); None: at rest at self.pose
        self.valve_state = ValveState.READY
        self.supply_pa = 7.0e6
        self.noise = True

    @property
    def t(self) -> float:
        return self.k * PERIOD_S

    def inputs(self, **over: object) -> SafetyInputs:
        t, k = self.t, self.k
        if self.motion is None:
            q_ref, qd_ref = self.pose, (0.0, 0.0)
        else:
            q_ref, qd_ref = self.motion(t)
        g = self.rng.gauss if self.noise else (lambda mu, sigma: mu)
        q_est = (q_ref[0] + g(0.0, 1e-4), q_ref[1] + g(0.0, 1e-4))
        qd_est = (qd_ref[0] + g(0.0, 5e-3), qd_ref[1] + g(0.0, 5e-3))
        if "q_est" in over:
            q_est = over["q_est"]  # type: ignore[assignment]
        fields = {
            "alpha_sample": True,
            "beta_sample": True,
            "valve_1": self.valve_state if k % 10 == 0 else None,
            "valve_2": self.valve_state if k % 10 == 5 else None,
            "hpu_state": HpuState.RUNNING if k % 10 == 0 else None,
            "supply_pressure_pa": self.supply_pa + g(0.0, 2e4),
            "e2e_errors": 0,
            "bus_errors": 0,
            "link_error": None,
            "foreign_frame": None,
            "estimate_valid": True,
            "estimate_reason": None,
            "q_est": q_est,
            "qd_est": qd_est,
            "q_ref": q_ref,
            "qd_ref": qd_ref,
            "spool": (0.1 * qd_ref[0], 0.1 * qd_ref[1]),
            "saturated": (False, False),
            "d_m": actuator_lengths(MODEL, *q_est),
            "missed_deadlines": 0,
            "trajectory_fault": None,
            "non_finite": None,
        }
        fields.update(over)
        return SafetyInputs(**fields)  # type: ignore[arg-type]

    def step(self, **over: object) -> SafetyDecision:
        d = self.sup.update(self.t, self.inputs(**over))
        self.k += 1
        return d

    def run(self, n: int, **over: object) -> list[SafetyDecision]:
        return [self.step(**over) for _ in range(n)]

    def run_until_fault(self, limit: int, **over: object) -> tuple[int, SafetyDecision]:
        """Cycles until the first decision with a new fault: (its cycle k, decision)."""
        for _ in range(limit):
            k = self.k
            d = self.step(**over)
            if d.new_faults:
                return k, d
        raise AssertionError(f"no fault within {limit} cycles (mode {self.sup.mode})")


def armed(config: SafetyConfig = LIMITS, *, running: bool = True) -> Bench:
    b = Bench(config)
    b.run(150)
    assert b.sup.mode is Mode.IDLE
    assert b.sup.arm(b.t) is None
    b.valve_state = ValveState.ACTIVE
    if running:
        assert b.sup.start_motion() is None
        assert b.sup.mode is Mode.RUNNING
    return b


def cone(amplitude: float = 0.25, freq_hz: float = 1.0):
    w = 2 * math.pi * freq_hz

    def motion(t: float):
        q = (amplitude * math.sin(w * t), amplitude * math.cos(w * t))
        qd = (amplitude * w * math.cos(w * t), -amplitude * w * math.sin(w * t))
        return q, qd

    return motion


def only(d: SafetyDecision):
    assert len(d.new_faults) == 1, d.new_faults
    return d.new_faults[0]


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


# --- one test per check -------------------------------------------------------------


def test_sensor_timeout_after_the_timeout_a_shorter_dropout_ridden_through():
    """A dropout one frame shorter than [safety] transducer_timeout_s rides through; a
    longer one faults in the first cycle whose sample is older than the timeout."""
    b = armed()
    lost = TIMEOUT_CYCLES - 1
    assert not any(d.new_faults for d in b.run(lost, alpha_sample=False))
    b.run(10)
    last = b.k - 1  # the last beta sample
    k, d = b.run_until_fault(TIMEOUT_CYCLES + 10, beta_sample=False)
    assert k == last + TIMEOUT_CYCLES + 1  # older than the timeout; at it still fresh
    f = only(d)
    assert f.kind is FaultKind.SENSOR_TIMEOUT and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == (
        f"TRANSDUCER_BETA: no valid frame for {TIMEOUT_MS + 1:.1f} ms (timeout {TIMEOUT_MS:.1f} ms)"
    )
    assert f.t_s == pytest.approx(k * PERIOD_S)
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and d.mode is Mode.FAULT


def test_valve_heartbeat_lost():
    b = armed()
    b.run(20)
    last = max(k for k in range(b.k) if k % 10 == 5)
    k, d = b.run_until_fault(100, valve_2=None)
    assert k == last + 51
    f = only(d)
    assert f.kind is FaultKind.VALVE_HEARTBEAT_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "VALVE_STATUS_2: no valid frame for 51.0 ms (timeout 50.0 ms)"
    assert not d.motion_allowed


def test_chamber_pressures_are_not_watched_when_the_law_does_not_use_them():
    b = armed()
    assert not any(d.new_faults for d in b.run(100))  # pressure_samples None
    assert not any(d.new_faults for d in b.run(100, pressure_samples=(True, True)))
    # the law stops using them: not watched from this cycle on
    assert not any(d.new_faults for d in b.run(100, pressure_samples=None))


def test_pressure_timeout_after_15_ms_and_a_stop():
    b = armed()
    b.run(10, pressure_samples=(True, True))
    last = b.k - 1
    assert not any(d.new_faults for d in b.run(5, pressure_samples=(False, True)))
    b.run(1, pressure_samples=(True, True))
    last = b.k - 1
    k, d = b.run_until_fault(30, pressure_samples=(True, False))
    assert k == last + 16  # 16 ms > 15 ms
    f = only(d)
    assert f.kind is FaultKind.PRESSURE_TIMEOUT and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed


def test_pressure_timeout_reset_waits_for_the_pressures_or_a_law_without_them():
    b = armed()
    b.run(10, pressure_samples=(True, True))
    b.run_until_fault(30, pressure_samples=(False, False))
    d = b.step(pressure_samples=(False, False))  # at rest: the stop is over
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping
    assert b.sup.reset(b.t) == (
        "cause persists: PRESSURE_TIMEOUT: VALVE_PRESSURE_1: no valid frame for 18.0 ms"
        " (timeout 15.0 ms); VALVE_PRESSURE_2: no valid frame for 18.0 ms (timeout 15.0 ms)"
    )
    b.step(pressure_samples=(True, True))
    assert b.sup.reset(b.t) is None and b.sup.mode is Mode.IDLE
    # again, and this time the law gives the pressures up (None): nothing to wait for
    assert b.sup.arm(b.t) is None
    b.run(10, pressure_samples=(True, True))
    b.run_until_fault(30, pressure_samples=(True, False))
    b.step(pressure_samples=None)
    assert b.sup.reset(b.t) is None


def test_arm_refused_while_a_pressure_stream_is_stale():
    b = Bench()
    b.run(150, pressure_samples=(False, False))
    assert b.sup.arm(b.t) == "VALVE_PRESSURE_1: never received; VALVE_PRESSURE_2: never received"
    b.run(5, pressure_samples=(True, True))
    b.run(15, pressure_samples=(True, False))
    assert b.sup.arm(b.t) == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    b.step(pressure_samples=(True, True))
    assert b.sup.arm(b.t) is None
    # a law that does not use them arms without them
    b = Bench()
    b.run(150, pressure_samples=None)
    assert b.sup.arm(b.t) is None


@pytest.mark.parametrize("state", [ValveState.FAILSAFE, ValveState.FAULT, ValveState.BOOT])
def test_valve_failsafe_in_the_same_cycle(state):
    b = armed()
    b.run(10 + (5 - b.k) % 10)
    assert b.k % 10 == 5
    d = b.step(valve_2=state)
    f = only(d)
    assert f.kind is FaultKind.VALVE_FAILSAFE and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == f"VALVE_STATUS_2 reports {state.name}"
    assert not d.motion_allowed


def test_hpu_heartbeat_lost():
    b = armed()
    b.run(20)
    last = max(k for k in range(b.k) if k % 10 == 0)
    k, d = b.run_until_fault(100, hpu_state=None)
    assert k == last + 51
    f = only(d)
    assert f.kind is FaultKind.HPU_HEARTBEAT_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "HPU_STATUS: no valid frame for 51.0 ms (timeout 50.0 ms)"


def test_supply_lost_on_a_pressure_ramp():
    """70 bar to 2 bar over 0.2 s (the supply_loss scenario): the first HPU frame below
    40 bar faults."""
    b = armed()
    b.noise = False
    b.run(10)
    k0 = b.k
    for _ in range(300):
        b.supply_pa = max(2e5, 7.0e6 - (b.k - k0) * PERIOD_S * (6.8e6 / 0.2))
        k = b.k
        d = b.step()
        if d.new_faults:
            break
    f = only(d)
    assert f.kind is FaultKind.SUPPLY_LOST and f.reaction is Reaction.NULL_SPOOLS
    assert k % 10 == 0  # an HPU frame's cycle
    p_bar = b.supply_pa / 1e5
    assert p_bar < 40.0 < p_bar + 10 * PERIOD_S * 6.8e6 / 0.2 / 1e5  # the first below 40
    assert f.cause == f"supply pressure {p_bar:.1f} bar below the minimum 40.0 bar"


def test_supply_lost_when_the_hpu_stops():
    b = armed()
    b.run(10)
    d = b.step(hpu_state=HpuState.FAULT, supply_pressure_pa=6.9e6)
    f = only(d)
    assert f.kind is FaultKind.SUPPLY_LOST
    assert f.cause == "HPU reports FAULT (supply 69.0 bar)"


def test_e2e_errors_counted_over_a_sliding_window():
    """Up to [safety] e2e_error_limit errors within e2e_window_s are counted, not a
    fault, however fast they come; the next one within the window faults in its cycle."""
    limit, window_ms = LIMITS.e2e_error_limit, LIMITS.e2e_window_s * 1e3
    assert window_ms / 20 <= limit  # one every 20 ms (below) stays within the limit
    b = armed()
    # the limit's count, one a cycle (as the bad_crc scenario): counted, no fault
    assert not any(d.new_faults for d in b.run(limit, e2e_errors=1))
    b.run(100)
    # one every 20 ms for a second: never more than window / 20 ms within the window
    for i in range(1000):
        assert not b.step(e2e_errors=1 if i % 20 == 0 else 0).new_faults
    b.run(100)
    pairs, single = divmod(limit, 2)  # the limit's count in half as many cycles
    assert not any(d.new_faults for d in b.run(pairs, e2e_errors=2))
    assert not any(d.new_faults for d in b.run(single, e2e_errors=1))
    k0 = b.k
    k, d = b.run_until_fault(3, e2e_errors=1)
    assert k == k0  # the one beyond the limit faults in its own cycle
    f = only(d)
    assert f.kind is FaultKind.E2E_ERRORS and f.reaction is Reaction.HOLD_STOP
    span_ms = (pairs + single) * PERIOD_S * 1e3  # from the first of them to this cycle
    assert f.cause == (
        f"{limit + 1} E2E errors (bad CRC, length or range, repeated counters) within"
        f" {span_ms:.1f} ms (limit {limit} in {window_ms:.0f} ms)"
    )
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.motion_allowed


def test_following_error_limit_is_velocity_scaled_as_linuxcnc():
    assert following_error_limit(0.01, 0.06, 0.0, 3.0) == 0.01  # MIN_FERROR at rest
    assert following_error_limit(0.01, 0.06, 0.3, 3.0) == 0.01  # the floor holds
    assert following_error_limit(0.01, 0.06, -1.5, 3.0) == pytest.approx(0.03)
    assert following_error_limit(0.01, 0.06, 3.0, 3.0) == pytest.approx(0.06)  # FERROR


def test_following_error_small_at_rest():
    b = armed(running=False)
    b.noise = False
    q = b.pose
    assert not b.step(q_est=(q[0] + 0.0099, q[1])).new_faults
    d = b.step(q_est=(q[0] + 0.011, q[1]))
    f = only(d)
    assert f.kind is FaultKind.FOLLOWING_ERROR and f.reaction is Reaction.HOLD_STOP
    assert f.cause == (
        "alpha following error 11.00 mrad exceeds the limit 10.00 mrad at reference speed"
        " 0.000 rad/s"
    )


def test_following_error_larger_allowed_at_speed():
    b = armed()
    b.noise = False
    b.motion = lambda t: ((0.0, 0.1), (0.0, -1.5))  # beta at 1.5 rad/s: limit 30 mrad
    assert not any(d.new_faults for d in b.run(10, q_est=(0.0, 0.1 + 0.025)))
    d = b.step(q_est=(0.0, 0.1 - 0.031))
    f = only(d)
    assert f.kind is FaultKind.FOLLOWING_ERROR
    assert f.cause == (
        "beta following error 31.00 mrad exceeds the limit 30.00 mrad at reference speed"
        " 1.500 rad/s"
    )


def test_stroke_limit():
    b = armed()
    assert not b.step(d_m=(0.25, 0.2959)).new_faults
    d = b.step(d_m=(0.25, 0.2965))
    f = only(d)
    assert f.kind is FaultKind.STROKE_LIMIT and f.reaction is Reaction.NULL_SPOOLS
    assert (
        f.cause == "actuator 2 length 296.50 mm above the stroke maximum 298.0 mm - margin 2.0 mm"
    )
    b2 = armed()
    f = only(b2.step(d_m=(0.1995, 0.25)))
    assert (
        f.cause == "actuator 1 length 199.50 mm below the stroke minimum 198.0 mm + margin 2.0 mm"
    )


def test_angle_limit():
    b = armed()
    b.noise = False
    b.pose = (0.61, 0.0)  # reference there too: no following error
    d = b.step(d_m=(0.25, 0.25))
    f = only(d)
    assert f.kind is FaultKind.ANGLE_LIMIT and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "alpha 34.95 deg beyond the limit ±34.38 deg"


def test_saturation_that_persists():
    b = armed()
    # saturated 40 ms, a cycle off, 40 ms again: the timer restarts, no fault
    assert not any(d.new_faults for d in b.run(40, saturated=(False, True)))
    b.step()
    assert not any(d.new_faults for d in b.run(40, saturated=(False, True)))
    b.step()
    k0 = b.k
    k, d = b.run_until_fault(100, saturated=(False, True), spool=(0.3, -1.0))
    assert k == k0 + 51  # saturated for 51 ms > 50 ms
    f = only(d)
    assert f.kind is FaultKind.SATURATION and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "actuator 2 spool saturated (-1.00) for 51.0 ms (limit 50.0 ms)"


def test_non_finite_anywhere():
    b = armed()
    d = b.step(q_ref=(math.nan, 0.0))
    f = only(d)
    assert f.kind is FaultKind.NON_FINITE and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "non-finite value: q_ref[0] = nan"
    assert not d.motion_allowed
    b2 = armed()
    f = only(b2.step(non_finite="force_1_n = inf", spool=(math.inf, 0.0)))
    assert f.cause == "non-finite value: force_1_n = inf, spool[0] = inf"


def test_consecutive_missed_deadlines():
    b = armed()
    assert not b.step(missed_deadlines=19).new_faults
    assert not b.step().new_faults  # an on-time cycle ends the run
    assert not b.step(missed_deadlines=10).new_faults
    d = b.step(missed_deadlines=10)  # no on-time cycle between: a run of 20
    f = only(d)
    assert f.kind is FaultKind.DEADLINE_MISSES and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == "20 consecutive missed deadlines (limit 20)"


def test_estimate_invalid():
    b = armed()
    reason = "beta: no fused measurement for 0.021 s (limit 0.02 s)"
    d = b.step(estimate_valid=False, estimate_reason=reason)
    f = only(d)
    assert f.kind is FaultKind.ESTIMATE_INVALID and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == f"estimate invalid: {reason}"


def test_trajectory_fault_holds_stop():
    b = armed()
    d = b.step(trajectory_fault="execution_time_calculation (ruckig)")
    f = only(d)
    assert f.kind is FaultKind.TRAJECTORY_FAULT and f.reaction is Reaction.HOLD_STOP
    assert f.cause == "trajectory: execution_time_calculation (ruckig)"


def test_hold_stop_downgraded_when_a_sensor_is_lost_in_the_same_cycle():
    b = armed()
    b.run(10)
    b.run(TIMEOUT_CYCLES, beta_sample=False)
    d = b.step(beta_sample=False, e2e_errors=E2E_FAULT)
    kinds = {f.kind for f in d.new_faults}
    assert kinds == {FaultKind.SENSOR_TIMEOUT, FaultKind.E2E_ERRORS}
    assert all(f.reaction is Reaction.NULL_SPOOLS for f in d.new_faults)
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping


def test_every_kind_has_a_reaction():
    assert set(REACTION) == set(FaultKind)


# --- HOLD_STOP: convergence and escalation --------------------------------------------


def _following_error_stop(b: Bench) -> None:
    b.noise = False
    b.motion = lambda t: ((0.0, 0.0), (0.5, 0.0))
    d = b.step(q_est=(-0.02, 0.0), qd_est=(0.5, 0.0))  # limit 10 mrad at 0.5 rad/s
    assert only(d).kind is FaultKind.FOLLOWING_ERROR
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.mode is Mode.FAULT


def test_hold_stop_that_reaches_rest_nulls_the_spools():
    b = armed()
    _following_error_stop(b)
    for i in range(100):
        v = max(0.0, 0.5 * (1 - (i + 1) / 80))
        d = b.step(q_est=(-0.015, 0.0), qd_est=(v, 0.0), qd_ref=(v, 0.0))
        assert not d.new_faults
        if not d.stopping:
            break
        assert d.motion_allowed and d.reaction is None and d.mode is Mode.FAULT
    assert i == 79  # the reference at rest, the estimate below 0.05 rad/s
    assert d.reaction is Reaction.NULL_SPOOLS and not d.stopping and not d.motion_allowed
    assert d.mode is Mode.FAULT and not d.new_faults


def test_hold_stop_that_does_not_converge_escalates():
    b = armed()
    _following_error_stop(b)
    k0 = b.k - 1
    k, d = b.run_until_fault(1000, q_est=(-0.015, 0.0), qd_est=(0.5, 0.0), qd_ref=(0.0, 0.0))
    assert k == k0 + 501  # 501 ms > 500 ms
    f = only(d)
    assert f.kind is FaultKind.STOP_FAILED and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause.startswith(
        "HOLD_STOP not at rest after 501.0 ms (timeout 500.0 ms): alpha_dot +0.500 rad/s"
    )
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and not d.stopping


def test_hold_stop_escalates_when_the_following_error_grows():
    b = armed()
    _following_error_stop(b)
    assert not b.step(q_est=(-0.019, 0.0), qd_est=(0.4, 0.0), qd_ref=(0.4, 0.0)).new_faults
    d = b.step(q_est=(-0.021, 0.0), qd_est=(0.4, 0.0), qd_ref=(0.4, 0.0))
    f = only(d)
    assert f.kind is FaultKind.STOP_FAILED and f.reaction is Reaction.NULL_SPOOLS
    assert f.cause == (
        "during the HOLD_STOP, alpha following error 21.00 mrad exceeds 2 x the limit"
        " 10.00 mrad at reference speed 0.400 rad/s"
    )


def test_a_second_fault_during_a_hold_stop_escalates():
    b = armed()
    d = b.step(e2e_errors=E2E_FAULT)
    assert only(d).reaction is Reaction.HOLD_STOP
    d = b.step(trajectory_fault="error")  # itself a HOLD_STOP kind
    f = only(d)
    assert f.kind is FaultKind.TRAJECTORY_FAULT and f.reaction is Reaction.NULL_SPOOLS
    assert d.reaction is Reaction.NULL_SPOOLS and not d.motion_allowed and not d.stopping


# --- e-stop --------------------------------------------------------------------------


def _bench_in(mode: str) -> Bench:
    if mode == "INIT":
        b = Bench()
        b.step(estimate_valid=False, estimate_reason="no measurement yet")
    elif mode == "IDLE":
        b = Bench()
        b.run(10)
    elif mode == "ARMED":
        b = armed(running=False)
    elif mode == "RUNNING":
        b = armed()
    elif mode == "FAULT":
        b = armed()
        b.step(estimate_valid=False, estimate_reason="x")
    elif mode == "FAULT stopping":
        b = armed()
        b.step(e2e_errors=E2E_FAULT)
        assert b.sup.stopping
    elif mode == "ARMED disarming":
        b = armed()
        b.motion = cone()
        b.run(100)
        b.sup.disarm()
        b.step()
        assert b.sup.stopping
    else:
        b = armed()
        b.sup.estop(b.t)
        b.step()
    return b


@pytest.mark.parametrize(
    "mode",
    ["INIT", "IDLE", "ARMED", "RUNNING", "FAULT", "FAULT stopping", "ARMED disarming", "ESTOP"],
)
def test_estop_from_every_mode_nulls_the_spools_in_the_same_cycle(mode):
    b = _bench_in(mode)
    assert b.sup.mode.name == mode.split()[0]
    b.sup.estop(b.t)
    assert b.sup.mode is Mode.ESTOP and not b.sup.motion_allowed
    d = b.step()
    assert d.mode is Mode.ESTOP and not d.motion_allowed and not d.stopping
    if mode == "ESTOP":
        assert d.reaction is None and not d.new_faults  # already null
    else:
        assert d.reaction is Reaction.NULL_SPOOLS
        f = only(d)
        assert f.kind is FaultKind.ESTOP and f.cause == "e-stop commanded"
        assert f.reaction is Reaction.NULL_SPOOLS
    assert b.sup.arm(b.t).startswith("ESTOP: latched")
    assert b.step().mode is Mode.ESTOP


def test_estop_released_by_reset():
    b = armed()
    b.sup.estop(b.t)
    b.step()
    assert b.sup.reset(b.t) is None
    assert b.step().mode is Mode.IDLE
    assert not b.sup.latched_faults


# --- reset ---------------------------------------------------------------------------


def test_reset_refused_while_a_sensor_is_lost_then_accepted():
    b = armed()
    b.run(10)
    b.run_until_fault(TIMEOUT_CYCLES + 10, beta_sample=False)
    b.run(10, beta_sample=False)
    reason = b.sup.reset(b.t)
    assert reason == (  # the fault at timeout + 1 ms, 10 cycles more, now one later
        "cause persists: SENSOR_TIMEOUT: TRANSDUCER_BETA: no valid frame for"
        f" {TIMEOUT_MS + 12:.1f} ms (timeout {TIMEOUT_MS:.1f} ms)"
    )
    assert b.sup.mode is Mode.FAULT
    b.run(3)
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.IDLE and not b.sup.latched_faults
    assert b.step().mode is Mode.IDLE


def test_reset_refused_while_supply_is_low():
    b = armed()
    b.run(10)
    b.supply_pa = 2e5
    b.noise = False
    b.run_until_fault(20)
    assert b.sup.reset(b.t) == (
        "cause persists: SUPPLY_LOST: supply pressure 2.0 bar below the minimum 40.0 bar"
    )
    b.supply_pa = 7e6
    b.run(10)
    assert b.sup.reset(b.t) is None


def test_a_limit_fault_resets_at_rest_and_arms_in_recovery():
    """Null spools lock the platform where the limit check failed, maybe beyond the
    margin; reset needs it at rest, and arming there allows only the way back in."""
    b = armed()
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert b.sup.mode is Mode.FAULT
    assert b.sup.latched_faults[0].cause == (
        "actuator 2 length 296.50 mm above the stroke maximum 298.0 mm - margin 2.0 mm"
    )
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert b.sup.reset(b.t).startswith("cause persists: STROKE_LIMIT: still moving")
    b.run(150, d_m=(0.25, 0.2965))  # at rest where it locked, and timing healthy again
    assert b.sup.reset(b.t) is None and b.sup.mode is Mode.IDLE
    # arming out there while moving is refused; at rest it arms in recovery
    b.step(d_m=(0.25, 0.2965), qd_est=(0.3, 0.0))
    assert "and moving" in b.sup.arm(b.t)
    b.step(d_m=(0.25, 0.2965))
    assert b.sup.arm(b.t) is None and b.sup.recovering
    b.step(d_m=(0.25, 0.2966))  # within the recovery's 0.5 mm
    assert b.sup.mode is Mode.ARMED
    for d2 in (0.2964, 0.2962):  # back in, not yet inside 296 mm: the limit follows
        b.step(d_m=(0.25, d2))
    assert b.sup.recovering and b.sup.mode is Mode.ARMED
    b.step(d_m=(0.25, 0.2969))  # out again, 0.7 mm past where it came back to
    assert b.sup.mode is Mode.FAULT
    assert "farther out than the recovery allows" in b.sup.latched_faults[0].cause


def test_recovery_ends_inside_the_limits():
    b = armed()
    b.step(d_m=(0.25, 0.2965))
    b.run(150, d_m=(0.25, 0.2965))
    assert b.sup.reset(b.t) is None and b.sup.arm(b.t) is None and b.sup.recovering
    b.step(d_m=(0.25, 0.2900))
    assert not b.sup.recovering and b.sup.mode is Mode.ARMED
    b.step(d_m=(0.25, 0.2965))  # the normal limit again
    assert b.sup.mode is Mode.FAULT


def test_reset_refused_during_a_stop_and_while_moving():
    b = armed()
    _following_error_stop(b)
    assert b.sup.reset(b.t) == "a HOLD_STOP is still running; reset once the rig is at rest"
    b.run_until_fault(1000, q_est=(-0.015, 0.0), qd_est=(0.5, 0.0), qd_ref=(0.0, 0.0))
    reason = b.sup.reset(b.t)
    assert reason.startswith(
        "cause persists: FOLLOWING_ERROR: still moving: alpha_dot +0.500 rad/s"
    )
    assert "; STOP_FAILED: still moving" in reason
    b.step(qd_est=(0.0, 0.0), qd_ref=(0.0, 0.0), q_est=(0.0, 0.0))
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.IDLE


def test_reset_with_nothing_latched_is_a_no_op():
    b = armed()
    assert b.sup.reset(b.t) is None
    assert b.sup.mode is Mode.RUNNING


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
