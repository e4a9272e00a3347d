"""The safety layer's limits and timeouts (`SafetyConfig`, built from the rig's
configuration file) and the velocity-scaled following-error limit."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.config import RigConfig

__all__ = ["Pair", "SafetyConfig", "following_error_limit"]

Pair = tuple[float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyConfig:
    """Limits and timeouts of the safety layer (SI units, named in each field).

    No field has a default: every value comes from the configuration file, through
    `from_rig` (config/rig.toml's [safety] says why each value is what it is), so that
    the supervisor never runs, nor is tested, with limits the rig does not use. Tests
    replace single fields with `from_rig(config, name=value)`.
    """

    # watchdogs: time since the stream's last valid frame
    transducer_timeout_s: float
    valve_status_timeout_s: float
    hpu_status_timeout_s: float
    # E2E errors: a fault when more than `e2e_error_limit` fall within `e2e_window_s`
    e2e_error_limit: int
    e2e_window_s: float
    # bus errors (error frames, malformed frames or lines, failed sends): a fault when
    # more than `bus_error_limit` fall within `bus_error_window_s`
    bus_error_limit: int
    bus_error_window_s: float
    # FOREIGN_COMMANDER: reset (and arming) refused until no foreign frame for this long
    foreign_frame_hold_s: float
    # following error, per axis, as LinuxCNC's FERROR / MIN_FERROR (see
    # `following_error_limit`): the limit is max_following_error_rad at
    # max_velocity_rad_s, scaled down with the reference speed, never below
    # min_following_error_rad
    min_following_error_rad: float
    max_following_error_rad: float
    max_velocity_rad_s: Pair  # the trajectory's limits ([controller.limits])
    following_error_escalation_factor: float  # during its HOLD_STOP
    # strokes: fault outside [stroke_min_m + margin, stroke_max_m - margin] (the strokes
    # of [actuators]); targets keep [controller] workspace_margin_m inside, more than
    # this margin, which leaves the difference for overshoot
    stroke_min_m: float
    stroke_max_m: float
    stroke_margin_m: float
    # angles: |alpha|, |beta| at most this
    max_angle_rad: Pair
    # a spool saturated (the law asked for more than full opening) longer than this
    saturation_time_s: float
    # consecutive missed deadlines
    max_consecutive_missed_deadlines: int
    # arming needs this many cycles in a row without a missed deadline
    arm_healthy_cycles: int
    # supply pressure below this (or the HPU not RUNNING) is loss of supply
    min_supply_pressure_pa: float
    # HOLD_STOP: rest is |qd_est| <= rest_velocity_rad_s and |qd_ref| <= that / 10
    hold_stop_timeout_s: float
    rest_velocity_rad_s: float
    # chamber pressures (VALVE_PRESSURE_1/2, sampled on every SYNC), watched while the
    # law uses them
    pressure_timeout_s: float
    # OSCILLATION: the tracking error (sample - reference), band-passed to
    # oscillation_band_hz, in alternating half-waves of at least
    # oscillation_amplitude_rad for at least oscillation_time_s (and at least
    # controller.oscillation.MIN_HALF_WAVES of them); the figures behind the rig's
    # values are in controller/oscillation.py's docstring
    oscillation_amplitude_rad: float
    oscillation_time_s: float
    oscillation_band_hz: Pair
    # the control loop's rate ([controller] rate_hz): the band lies below its Nyquist rate
    loop_rate_hz: float

    def __post_init__(self) -> None:
        positive = (
            "transducer_timeout_s",
            "valve_status_timeout_s",
            "hpu_status_timeout_s",
            "e2e_window_s",
            "bus_error_window_s",
            "foreign_frame_hold_s",
            "min_following_error_rad",
            "max_following_error_rad",
            "saturation_time_s",
            "min_supply_pressure_pa",
            "hold_stop_timeout_s",
            "rest_velocity_rad_s",
            "following_error_escalation_factor",
            "pressure_timeout_s",
            "oscillation_amplitude_rad",
            "oscillation_time_s",
            "loop_rate_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected a positive number")
        integers = (
            "e2e_error_limit",
            "bus_error_limit",
            "max_consecutive_missed_deadlines",
            "arm_healthy_cycles",
        )
        for name in integers:
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected an integer >= 1")
        for name in ("max_velocity_rad_s", "max_angle_rad"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(v) and v > 0 for v in value):
                raise ValueError(f"SafetyConfig.{name} = {value!r}: expected two positive numbers")
        band = self.oscillation_band_hz
        nyquist = self.loop_rate_hz / 2.0
        if not (
            len(band) == 2
            and all(isinstance(v, int | float) and math.isfinite(v) for v in band)
            and 0.0 < band[0] < band[1] < nyquist
        ):
            raise ValueError(
                f"SafetyConfig.oscillation_band_hz = {band!r}: expected (low, high) with"
                f" 0 < low < high < the loop's Nyquist rate {nyquist:g} Hz (loop_rate_hz / 2)"
            )
        if not 0.0 <= self.stroke_margin_m < (self.stroke_max_m - self.stroke_min_m) / 2:
            raise ValueError(
                f"SafetyConfig.stroke_margin_m = {self.stroke_margin_m!r}: expected"
                " 0 <= margin < half the stroke range"
            )

    @classmethod
    def from_rig(cls, config: RigConfig, **overrides: object) -> SafetyConfig:
        """The rig's [safety] section, its stroke limits, the trajectory's velocity
        limits and the loop's rate; `overrides` replace single fields (tests,
        scenarios). Raises ValueError naming the field when a value is not usable."""
        section = {
            f.name: getattr(config.safety, f.name) for f in dataclasses.fields(config.safety)
        }
        values = {
            "stroke_min_m": config.actuators.stroke_min_m,
            "stroke_max_m": config.actuators.stroke_max_m,
            "max_velocity_rad_s": tuple(config.controller.limits.velocity_rad_s),
            "loop_rate_hz": config.controller.rate_hz,
            **section,
            **overrides,
        }
        # built once, with the overrides: a rig value an override replaces is never checked
        return cls(**values)  # type: ignore[arg-type]


def following_error_limit(
    min_error_rad: float, max_error_rad: float, velocity_rad_s: float, max_velocity_rad_s: float
) -> float:
    """The following error allowed at the reference speed `velocity_rad_s`.

    LinuxCNC's rule (src/emc/motion/control.c, process_inputs(): ``ferror_limit =
    max_ferror * vel_cmd / vel_limit``, raised to ``min_ferror`` when below; the INI
    keys are [JOINT_n] FERROR and MIN_FERROR): FERROR applies at the axis's maximum
    velocity and scales with the commanded speed, so half speed allows half the error,
    and MIN_FERROR keeps slow moves and standstill from faulting on noise.
    """
    scaled = max_error_rad * abs(velocity_rad_s) / max_velocity_rad_s
    return scaled if scaled > min_error_rad else min_error_rad
