"""The safety layer's test bench (tests/test_safety_*.py): a `Bench` plays a 1 kHz
cycle on simulated time: both transducers every cycle, valve status every 10 ms (valve
2 offset by 5 ms), HPU status every 10 ms at 70 bar, an estimate a little off a
reference with realistic noise; the limits are the rig's own (config/rig.toml)."""

from __future__ import annotations

import math
import random

from controller.safety import (
    FaultKind,
    Mode,
    Reaction,
    SafetyConfig,
    SafetyDecision,
    SafetyInputs,
    SafetySupervisor,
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


def following_error_stop(b: Bench) -> None:
    b.noise = False
    b.motion = lambda t: ((0.0, 0.0), (0.5, 0.0))
    d = b.step(q_est=(-0.02, 0.0), qd_est=(0.5, 0.0))  # limit 10 mrad at 0.5 rad/s
    assert only(d).kind is FaultKind.FOLLOWING_ERROR
    assert d.reaction is Reaction.HOLD_STOP and d.stopping and d.mode is Mode.FAULT
