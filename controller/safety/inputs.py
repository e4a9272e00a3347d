"""What one cycle tells the safety layer (`SafetyInputs`)."""

from __future__ import annotations

from typing import NamedTuple

from controller.safety.config import Pair
from rig.protocol import HpuState, ValveState

__all__ = ["SafetyInputs"]


class SafetyInputs(NamedTuple):
    """What one cycle knows, gathered by the Controller after its control law ran.

    `controller.safety.checks` unpacks it by position, once a cycle: a field is added
    at the end, and its unpacks with it (tests/test_safety_steady.py holds the order).

    Pairs are [alpha, beta] (rad, rad/s) or [actuator 1, actuator 2].
    """

    alpha_sample: bool
    """A valid, fresh TRANSDUCER_ALPHA sample arrived this cycle (E2E, status OK, SYNC)."""
    beta_sample: bool
    valve_1: ValveState | None
    """The state in this cycle's VALVE_STATUS_1 frame; None when none arrived."""
    valve_2: ValveState | None
    hpu_state: HpuState | None
    """The state in this cycle's HPU_STATUS frame; None when none arrived."""
    supply_pressure_pa: float
    """Supply pressure of this cycle's HPU_STATUS frame (ignored when hpu_state is None)."""
    e2e_errors: int
    """New E2E errors this cycle: bad CRC and other undecodable frames, repeated
    counters (not lost or late frames: the watchdogs see those)."""
    bus_errors: int
    """New bus errors this cycle: CAN error frames (a malformed frame or socketcand line
    arrives as one), failed sends."""
    link_error: str | None
    """Why this cycle's read of the bus failed (the connection is gone or was reset);
    None when it did not."""
    foreign_frame: int | None
    """The id of a frame on one of the controller's own ids (SYNC, a valve command) that
    arrived this cycle: another commander on the bus. None when none came."""
    estimate_valid: bool
    estimate_reason: str | None
    """The estimator's invalid_reason (None when valid)."""
    q_est: Pair
    qd_est: Pair
    q_ref: Pair
    """This cycle's reference (the estimate itself when no reference is followed)."""
    qd_ref: Pair
    spool: Pair
    """The spools the control law computed this cycle (0 when it did not run)."""
    saturated: tuple[bool, bool]
    """ControlOutput.saturated_1/2: the law asked for more than full opening."""
    d_m: Pair
    """Actuator lengths at q_est, m."""
    missed_deadlines: int
    """Deadlines skipped just before this cycle (k - k_previous - 1); 0 when on time."""
    trajectory_fault: str | None
    """The trajectory's fault message this cycle, None when it stepped fine."""
    non_finite: str | None
    """The name of a non-finite value the Controller found elsewhere (e.g. a force)."""
    q_meas: tuple[float | None, float | None] = (None, None)
    """This cycle's transducer samples as the estimator took them (None: none fused or
    offered for that axis), rad: what the oscillation check watches against q_ref."""
    pressure_samples: tuple[bool, bool] | None = None
    """A valid, fresh VALVE_PRESSURE_1/2 sample arrived this cycle; None when the law
    does not use the chamber pressures (nothing to watch)."""
