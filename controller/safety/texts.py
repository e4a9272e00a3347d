"""The fault texts: the sentence a fault latches with (its cause), and the one that
says why a cause persists or an arming is refused.

Pure functions of the values they name. They run only when a fault latches, a reset
or an arming is refused, never in a normal cycle: the checks test cheap conditions
and call these for the words.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from controller.safety.config import Pair, SafetyConfig, following_error_limit
from controller.safety.inputs import SafetyInputs
from controller.safety.streams import AXES, STREAMS, TIME_EPS_S
from rig.protocol import HpuState, ValveState, message_name

if TYPE_CHECKING:
    from controller.oscillation import OscillationDetector

__all__ = [
    "angle_text",
    "bus_error_text",
    "deadline_text",
    "e2e_text",
    "estimate_text",
    "following_text",
    "foreign_text",
    "motion_text",
    "non_finite_text",
    "oscillation_text",
    "saturation_text",
    "stale_text",
    "stroke_text",
    "supply_text",
    "trajectory_text",
    "valve_text",
]


def stale_text(
    t_s: float, streams: tuple[int, ...], last_seen: Sequence[float], timeouts: Sequence[float]
) -> str | None:
    """Each of `streams` (indices into STREAMS) without a fresh frame, or None."""
    parts = []
    for s in streams:
        timeout = timeouts[s]
        age = t_s - last_seen[s]
        if not age <= timeout + TIME_EPS_S:
            if math.isinf(age):
                parts.append(f"{STREAMS[s]}: never received")
            else:
                parts.append(
                    f"{STREAMS[s]}: no valid frame for {age * 1e3:.1f} ms"
                    f" (timeout {timeout * 1e3:.1f} ms)"
                )
    return "; ".join(parts) if parts else None


def oscillation_text(cfg: SafetyConfig, detectors: Sequence[OscillationDetector]) -> str:
    low, high = cfg.oscillation_band_hz
    parts = [
        f"{AXES[i]} {d.amplitude_rad * 1e3:.1f} mrad at {d.frequency_hz:.0f} Hz"
        f" for {d.duration_s * 1e3:.0f} ms"
        for i, d in enumerate(detectors)
        if d.oscillating
    ]
    return (
        "; ".join(parts) + f" (the tracking error in {low:g}-{high:g} Hz; limit"
        f" {cfg.oscillation_amplitude_rad * 1e3:g} mrad for"
        f" {cfg.oscillation_time_s * 1e3:g} ms)"
    )


def valve_text(states: Sequence[ValveState | None], bad: tuple[ValveState, ...]) -> str | None:
    parts = [
        f"VALVE_STATUS_{i + 1} reports {state.name}"
        for i, state in enumerate(states)
        if state in bad
    ]
    return "; ".join(parts) if parts else None


def supply_text(cfg: SafetyConfig, state: HpuState | None, p: float) -> str | None:
    """The HPU's state or supply pressure when it is loss of supply, else None."""
    minimum = cfg.min_supply_pressure_pa
    if state is None:
        return None  # never heard: the heartbeat check says so
    if state is not HpuState.RUNNING:
        return f"HPU reports {state.name} (supply {p / 1e5:.1f} bar)"
    if not p >= minimum:  # also NaN
        return f"supply pressure {p / 1e5:.1f} bar below the minimum {minimum / 1e5:.1f} bar"
    return None


def e2e_text(cfg: SafetyConfig, span_s: float) -> str:
    return (
        f"{cfg.e2e_error_limit + 1} E2E errors (bad CRC, length or range, repeated"
        f" counters) within {span_s * 1e3:.1f} ms (limit {cfg.e2e_error_limit}"
        f" in {cfg.e2e_window_s * 1e3:.0f} ms)"
    )


def bus_error_text(cfg: SafetyConfig, span_s: float) -> str:
    return (
        f"{cfg.bus_error_limit + 1} bus errors (error frames, malformed frames or"
        f" lines, failed sends) within {span_s * 1e3:.1f} ms"
        f" (limit {cfg.bus_error_limit} in {cfg.bus_error_window_s * 1e3:.0f} ms)"
    )


def foreign_text(ident: int, age_s: float) -> str:
    """A frame with id `ident` we did not send, `age_s` ago."""
    name = message_name(ident) or "unknown"
    when = "this cycle" if age_s <= TIME_EPS_S else f"{age_s * 1e3:.1f} ms ago"
    return (
        f"a {name} frame (id 0x{ident:03X}) we did not send, {when}: another commander on the bus"
    )


def deadline_text(cfg: SafetyConfig, run: int) -> str:
    return f"{run} consecutive missed deadlines (limit {cfg.max_consecutive_missed_deadlines})"


def estimate_text(x: SafetyInputs) -> str:
    return f"estimate invalid: {x.estimate_reason or 'no reason given'}"


def trajectory_text(x: SafetyInputs) -> str:
    return f"trajectory: {x.trajectory_fault}"


def stroke_text(cfg: SafetyConfig, d: Pair, band: list[float] | None = None) -> str | None:
    """Each actuator outside its stroke limits (`band`: the recovery's), or None."""
    low = cfg.stroke_min_m + cfg.stroke_margin_m
    high = cfg.stroke_max_m - cfg.stroke_margin_m
    if band is not None:
        lows, highs = (band[0], band[2]), (band[1], band[3])
    else:
        lows, highs = (low, low), (high, high)
    if lows[0] <= d[0] <= highs[0] and lows[1] <= d[1] <= highs[1]:
        return None
    parts = []
    for i in (0, 1):
        if band is not None and not lows[i] <= d[i] <= highs[i]:
            parts.append(
                f"actuator {i + 1} length {d[i] * 1e3:.2f} mm moved farther out than"
                f" the recovery allows ({lows[i] * 1e3:.2f} to {highs[i] * 1e3:.2f} mm)"
            )
        elif d[i] < low:
            parts.append(
                f"actuator {i + 1} length {d[i] * 1e3:.2f} mm below the stroke minimum"
                f" {cfg.stroke_min_m * 1e3:.1f} mm + margin {cfg.stroke_margin_m * 1e3:.1f} mm"
            )
        elif d[i] > high:
            parts.append(
                f"actuator {i + 1} length {d[i] * 1e3:.2f} mm above the stroke maximum"
                f" {cfg.stroke_max_m * 1e3:.1f} mm - margin {cfg.stroke_margin_m * 1e3:.1f} mm"
            )
    return "; ".join(parts)


def angle_text(cfg: SafetyConfig, q: Pair, band: list[float] | None = None) -> str | None:
    """Each angle beyond its limit (`band`: the recovery's), or None."""
    lim = cfg.max_angle_rad if band is None else band
    if abs(q[0]) <= lim[0] and abs(q[1]) <= lim[1]:
        return None
    return "; ".join(
        f"{AXES[i]} {math.degrees(q[i]):.2f} deg beyond the limit ±{math.degrees(lim[i]):.2f} deg"
        for i in (0, 1)
        if not abs(q[i]) <= lim[i]
    )


def following_text(cfg: SafetyConfig, x: SafetyInputs, factor: float) -> str | None:
    """Each axis whose following error exceeds `factor` times its limit, or None."""
    lo, hi, vmax = (
        cfg.min_following_error_rad,
        cfg.max_following_error_rad,
        cfg.max_velocity_rad_s,
    )
    q, r, rd = x.q_est, x.q_ref, x.qd_ref
    e0, e1 = abs(r[0] - q[0]), abs(r[1] - q[1])
    l0 = factor * following_error_limit(lo, hi, rd[0], vmax[0])
    l1 = factor * following_error_limit(lo, hi, rd[1], vmax[1])
    if e0 <= l0 and e1 <= l1:
        return None
    parts = []
    for i, e, lim in ((0, e0, l0), (1, e1, l1)):
        if e > lim:
            scale = f"{factor:g} x " if factor != 1.0 else ""
            parts.append(
                f"{AXES[i]} following error {e * 1e3:.2f} mrad exceeds {scale}the limit"
                f" {lim / factor * 1e3:.2f} mrad at reference speed {abs(rd[i]):.3f} rad/s"
            )
    return "; ".join(parts)


def saturation_text(cfg: SafetyConfig, t_s: float, sat_since: Sequence[float], spool: Pair) -> str:
    """Each spool saturated (since `sat_since`, NaN: not) for longer than the limit."""
    limit = cfg.saturation_time_s
    parts = []
    for i in (0, 1):
        since = sat_since[i]
        if t_s - since > limit + TIME_EPS_S:
            parts.append(
                f"actuator {i + 1} spool saturated ({spool[i]:+.2f}) for"
                f" {(t_s - since) * 1e3:.1f} ms (limit {limit * 1e3:.1f} ms)"
            )
    return "; ".join(parts)


def motion_text(cfg: SafetyConfig, x: SafetyInputs) -> str:
    v = cfg.rest_velocity_rad_s
    return (
        f"alpha_dot {x.qd_est[0]:+.3f} rad/s, beta_dot {x.qd_est[1]:+.3f} rad/s,"
        f" reference {x.qd_ref[0]:+.3f}, {x.qd_ref[1]:+.3f} rad/s (rest: below {v:g} rad/s)"
    )


def non_finite_text(x: SafetyInputs) -> str:
    names = []
    if x.non_finite is not None:
        names.append(x.non_finite)
    for field_name in ("q_est", "qd_est", "q_ref", "qd_ref", "spool", "d_m"):
        pair = getattr(x, field_name)
        for i in (0, 1):
            if not math.isfinite(pair[i]):
                names.append(f"{field_name}[{i}] = {pair[i]!r}")
    return "non-finite value: " + ", ".join(names)
