"""The schema of config/rig.toml: one frozen dataclass per section, with each key's
unit and check in its field's metadata and each section's checks across its keys
(`cross_check`); `RigConfig`, the whole file, and its checks across sections. The
[zenoh] and [commands] sections are `rig.config.zenoh_section`'s."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rig.config.fields import (
    ConfigIssue,
    _count_at_least,
    _in_range,
    _nonnegative,
    _positive,
    _spec,
)
from rig.config.zenoh_section import CommandsConfig, ZenohSectionConfig

Vec3 = tuple[float, float, float]


# --- the schema -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LoadConfig:
    """A rigid body carried by the platform, its centre of mass on the z'' axis."""

    cm_distance_m: float = _positive("m")
    mass_kg: float = _positive("kg")
    inertia_transverse_kg_m2: float = _positive("kg*m^2")
    inertia_axial_kg_m2: float = _positive("kg*m^2")


@dataclass(frozen=True, slots=True)
class PlatformConfig(LoadConfig):
    """The moving platform: a body like the load, plus where its top centre C is."""

    top_centre_distance_m: float = _positive("m")


@dataclass(frozen=True, slots=True)
class ActuatorsConfig:
    """Geometry and passive damping of the two linear actuators."""

    damping_n_s_per_m: float = _nonnegative("N*s/m")
    stroke_min_m: float = _positive("m")
    stroke_max_m: float = _positive("m")
    platform_joint_1_m: Vec3 = field(metadata=_spec("m"))
    base_joint_1_m: Vec3 = field(metadata=_spec("m"))
    platform_joint_2_m: Vec3 = field(metadata=_spec("m"))
    base_joint_2_m: Vec3 = field(metadata=_spec("m"))

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        if self.stroke_min_m >= self.stroke_max_m:
            return [
                ConfigIssue(
                    f"{prefix}stroke_max_m",
                    self.stroke_max_m,
                    f"a length greater than stroke_min_m = {self.stroke_min_m}",
                )
            ]
        return []


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    gravity_m_s2: Vec3 = field(metadata=_spec("m/s^2"))


@dataclass(frozen=True, slots=True)
class Simulation1Config:
    """The paper's direct-dynamics simulation: constant forces from rest."""

    force_1_n: float = field(metadata=_spec("N"))
    force_2_n: float = field(metadata=_spec("N"))
    step_s: float = _positive("s")
    max_duration_s: float = _positive("s")


@dataclass(frozen=True, slots=True)
class Simulation2Config:
    """The paper's inverse-dynamics simulation: a cone at constant phi rate."""

    theta_deg: float = _in_range("deg", 0.0, 90.0)
    phi_rate_rad_s: float = _positive("rad/s")
    samples: int = _count_at_least(2)


@dataclass(frozen=True, slots=True)
class PaperConfig:
    simulation1: Simulation1Config
    simulation2: Simulation2Config


@dataclass(frozen=True, slots=True)
class HydraulicsConfig:
    """One actuator's cylinder and servovalve (both actuators alike); see rig.hydraulics."""

    supply_pressure_pa: float = _positive("Pa, absolute")
    tank_pressure_pa: float = _positive("Pa, absolute")
    cavitation_pressure_pa: float = _positive("Pa, absolute")
    relief_pressure_pa: float = _positive("Pa, absolute")
    bulk_modulus_pa: float = _positive("Pa")
    piston_area_m2: float = _positive("m^2")
    dead_volume_m3: float = _positive("m^3")
    leakage_m3_s_per_pa: float = _nonnegative("m^3/(s*Pa)")
    valve_flow_gain_m3_s_per_sqrt_pa: float = _positive("m^3/(s*sqrt(Pa))")
    valve_laminar_transition_pa: float = _positive("Pa")
    valve_natural_frequency_hz: float = _positive("Hz")
    valve_damping_ratio: float = _positive("")
    coulomb_friction_n: float = _nonnegative("N")
    friction_velocity_m_s: float = _positive("m/s")
    end_stop_stiffness_n_per_m: float = _positive("N/m")
    end_stop_damping_n_s_per_m2: float = _nonnegative("N*s/m^2")

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        issues = []
        if not self.cavitation_pressure_pa < self.tank_pressure_pa:
            issues.append(
                ConfigIssue(
                    f"{prefix}cavitation_pressure_pa",
                    self.cavitation_pressure_pa,
                    f"a pressure below tank_pressure_pa = {self.tank_pressure_pa}",
                )
            )
        if not self.tank_pressure_pa < self.supply_pressure_pa:
            issues.append(
                ConfigIssue(
                    f"{prefix}supply_pressure_pa",
                    self.supply_pressure_pa,
                    f"a pressure above tank_pressure_pa = {self.tank_pressure_pa}",
                )
            )
        if not self.supply_pressure_pa <= self.relief_pressure_pa:
            issues.append(
                ConfigIssue(
                    f"{prefix}relief_pressure_pa",
                    self.relief_pressure_pa,
                    f"a pressure at or above supply_pressure_pa = {self.supply_pressure_pa}",
                )
            )
        return issues


class SamplingMode(enum.Enum):
    SYNC = "sync"  # one sample per SYNC frame from the controller
    FREE_RUNNING = "free_running"  # samples at a fixed rate, whatever the controller does


@dataclass(frozen=True, slots=True)
class TransducersConfig:
    """The two angle transducers on the joint forks."""

    resolution_bits: int = field(
        metadata=_spec("bits per turn", lambda v: 8 <= v <= 31, "an integer from 8 to 31")
    )
    noise_std_rad: float = _nonnegative("rad")
    offset_alpha_rad: float = field(metadata=_spec("rad"))
    offset_beta_rad: float = field(metadata=_spec("rad"))
    latency_s: float = _nonnegative("s")
    sampling: SamplingMode = field(metadata=_spec(""))
    free_running_rate_hz: float = _positive("Hz")


@dataclass(frozen=True, slots=True)
class ValveNodesConfig:
    """The servovalves' CAN nodes (drive electronics)."""

    command_timeout_s: float = _positive("s")
    fail_safe_spool: float = field(
        metadata=_spec(
            "fraction of full opening", lambda v: -1.0 <= v <= 1.0, "a number in [-1, 1]"
        )
    )
    status_period_s: float = _positive("s")
    fail_safe_spool_off_null_allowed: bool = field(metadata=_spec(""))
    pressure_latency_s: float = _nonnegative("s")
    pressure_noise_std_pa: float = _nonnegative("Pa")

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        if self.fail_safe_spool == 0.0 or self.fail_safe_spool_off_null_allowed:
            return []
        return [
            ConfigIssue(
                f"{prefix}fail_safe_spool",
                self.fail_safe_spool,
                "0.0 (null), unless fail_safe_spool_off_null_allowed = true: the fail-safe"
                " position is where a node puts its spool when it loses the controller, and"
                " off null it drives the actuator with no one in control",
            )
        ]


@dataclass(frozen=True, slots=True)
class HpuConfig:
    """The hydraulic power unit's CAN node."""

    status_period_s: float = _positive("s")
    oil_temperature_c: float = _in_range("degC", -40.0, 215.0)


Vec2 = tuple[float, float]


@dataclass(frozen=True, slots=True)
class MismatchConfig:
    """Plant parameter divided by the controller's nominal one."""

    load_mass_factor: float = _positive("")
    inertia_factor: float = _positive("")
    friction_factor: float = _nonnegative("")
    bulk_modulus_factor: float = _positive("")
    valve_gain_factor: float = _positive("")
    valve_null_bias: Vec2 = field(
        metadata=_spec(
            "fraction of full opening",
            lambda v: all(-1.0 < x < 1.0 for x in v),
            "a list of 2 numbers strictly between -1 and 1 (valves 1 and 2)",
        )
    )


@dataclass(frozen=True, slots=True)
class PlantConfig:
    step_s: float = _positive("s")
    seed: int = field(metadata=_spec("", lambda v: v >= 0, "an integer >= 0"))
    # the simulator's process (rigctl sim, and the one rigctl run --sim starts): pinned
    # to this CPU, apart from the controller's ([controller.realtime] cpu)
    cpu: int = field(metadata=_spec("", lambda v: v >= -1, "a CPU number, or -1 for any"))
    mismatch: MismatchConfig


class ControlLaw(enum.Enum):
    # computed torque with pressure feedback, a feedback low-pass, the valve inverted at
    # the measured load and its flow gain adapted (controller.control): the rig's law
    ROBUST = "robust"
    COMPUTED_TORQUE = "computed_torque"  # the law before it: nominal model only
    PD = "pd"  # the baseline: feedback only, no trajectory or dynamics feedforward


class LawKernel(enum.Enum):
    # how the robust law's per-cycle arithmetic (controller.control.robust_law_kernel)
    # runs; the other laws are plain Python either way
    COMPILED = "compiled"  # compiled by numba (controller.compiled_law), bit for bit the reference
    PYTHON = "python"  # the plain-Python reference it is held to


def _positive_pair(unit: str) -> Any:
    return field(
        metadata=_spec(unit, lambda v: all(x > 0 for x in v), "a list of 2 positive numbers")
    )


@dataclass(frozen=True, slots=True)
class ControllerLimitsConfig:
    """Per axis [alpha, beta]: the trajectory generator's kinematic limits."""

    velocity_rad_s: Vec2 = _positive_pair("rad/s")
    acceleration_rad_s2: Vec2 = _positive_pair("rad/s^2")
    jerk_rad_s3: Vec2 = _positive_pair("rad/s^3")


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    measurement_std_rad: float = _positive("rad")
    acceleration_std_rad_s2: float = _positive("rad/s^2")
    gate_sigma: float = _positive("")
    max_prediction_s: float = _positive("s")


@dataclass(frozen=True, slots=True)
class RealtimeConfig:
    priority: int = field(metadata=_spec("", lambda v: 0 <= v <= 99, "an integer 0..99"))
    cpu: int = field(metadata=_spec("", lambda v: v >= -1, "a CPU number, or -1 for any"))
    lock_memory: bool = field(metadata=_spec(""))
    spin_margin_s: float = _nonnegative("s")
    switch_interval_s: float = _positive("s")
    # keep the loop's CPU out of idle between cycles (controller.idle_poll): a halted
    # CPU wakes the loop with cold caches
    idle_poll: bool = field(metadata=_spec(""))


@dataclass(frozen=True, slots=True)
class PressureFeedbackConfig:
    """The robust law's stabilization input from the valve nodes' chamber pressures."""

    damping_ratio: float = field(
        metadata=_spec("", lambda v: 0.0 <= v <= 1.0, "a damping ratio in [0, 1]")
    )
    highpass_hz: float = _positive("Hz")
    lead_periods: float = field(
        metadata=_spec("periods", lambda v: 0.0 <= v <= 2.0, "a number of periods in [0, 2]")
    )


@dataclass(frozen=True, slots=True)
class ValveAdaptationConfig:
    """The robust law's online estimate of each valve's flow gain and null."""

    enabled: bool = field(metadata=_spec(""))
    time_constant_s: float = _positive("s")
    filter_hz: float = _positive("Hz")
    min_velocity_m_s: float = _positive("m/s")
    gain_bounds: Vec2 = field(
        metadata=_spec(
            "",
            lambda v: 0.0 < v[0] <= 1.0 <= v[1],
            "[low, high] with 0 < low <= 1 <= high (factors on the model's flow gain)",
        )
    )
    max_null: float = field(
        metadata=_spec("", lambda v: 0.0 <= v <= 0.5, "a fraction of spool travel in [0, 0.5]")
    )


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    rate_hz: float = field(
        metadata=_spec("Hz", lambda v: 250.0 <= v <= 2000.0, "a rate from 250 to 2000")
    )
    law: ControlLaw = field(metadata=_spec(""))
    law_kernel: LawKernel = field(metadata=_spec(""))
    kp_per_s2: float = _nonnegative("1/s^2")
    kd_per_s: float = _nonnegative("1/s")
    integral_limit_rad_s: float = _nonnegative("rad/s")
    valve_lead_s: float = _nonnegative("s")
    min_valve_drop_pa: float = _positive("Pa")
    coulomb_compensation: bool = field(metadata=_spec(""))
    feedback_lowpass_hz: float = _nonnegative("Hz")
    workspace_margin_m: float = _nonnegative("m")
    max_force_share: float = field(
        metadata=_spec("", lambda v: 0.0 < v <= 1.0, "a number in (0, 1]")
    )
    pressure_feedback: PressureFeedbackConfig
    valve_adaptation: ValveAdaptationConfig
    limits: ControllerLimitsConfig
    estimator: EstimatorConfig
    realtime: RealtimeConfig


@dataclass(frozen=True, slots=True)
class SafetyLimitsConfig:
    """The safety layer's watchdogs, limits and thresholds (controller.safety)."""

    transducer_timeout_s: float = _positive("s")
    valve_status_timeout_s: float = _positive("s")
    hpu_status_timeout_s: float = _positive("s")
    e2e_error_limit: int = _count_at_least(1)
    e2e_window_s: float = _positive("s")
    min_following_error_rad: float = _positive("rad")
    max_following_error_rad: float = _positive("rad")
    following_error_escalation_factor: float = field(
        metadata=_spec("", lambda v: v >= 1.0, "a number >= 1")
    )
    stroke_margin_m: float = _nonnegative("m")
    max_angle_rad: Vec2 = _positive_pair("rad")
    saturation_time_s: float = _positive("s")
    max_consecutive_missed_deadlines: int = _count_at_least(1)
    arm_healthy_cycles: int = _count_at_least(1)
    min_supply_pressure_pa: float = _positive("Pa")
    hold_stop_timeout_s: float = _positive("s")
    rest_velocity_rad_s: float = _positive("rad/s")
    bus_error_limit: int = _count_at_least(1)
    bus_error_window_s: float = _positive("s")
    foreign_frame_hold_s: float = _positive("s")
    pressure_timeout_s: float = _positive("s")
    oscillation_amplitude_rad: float = _positive("rad")
    oscillation_time_s: float = _positive("s")
    oscillation_band_hz: Vec2 = _positive_pair("Hz")

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        if self.max_following_error_rad < self.min_following_error_rad:
            return [
                ConfigIssue(
                    f"{prefix}max_following_error_rad",
                    self.max_following_error_rad,
                    f"a number >= min_following_error_rad = {self.min_following_error_rad}",
                )
            ]
        return []


@dataclass(frozen=True, slots=True)
class BusConfig:
    """The CAN bus itself."""

    bitrate_bit_s: float = _positive("bit/s")


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """The flight recorder: the last cycles, dumped to a file when a fault latches."""

    capacity_cycles: int = _count_at_least(1)
    directory: str = field(
        metadata=_spec("path, relative to the working directory", bool, "a non-empty path")
    )


@dataclass(frozen=True, slots=True)
class RigConfig:
    """The whole configuration file."""

    platform: PlatformConfig
    load: LoadConfig
    actuators: ActuatorsConfig
    environment: EnvironmentConfig
    hydraulics: HydraulicsConfig
    transducers: TransducersConfig
    valve_nodes: ValveNodesConfig
    hpu: HpuConfig
    bus: BusConfig
    plant: PlantConfig
    controller: ControllerConfig
    safety: SafetyLimitsConfig
    zenoh: ZenohSectionConfig
    commands: CommandsConfig
    recorder: RecorderConfig
    # the seed paper's simulation inputs: `rigctl paper` needs them, running the rig
    # does not (an optional section: absent, None; there is no value to compete with)
    paper: PaperConfig | None = field(default=None, metadata={"optional_section": True})

    @staticmethod
    def check_across(sections: Mapping[str, Any], prefix: str) -> list[ConfigIssue]:
        """Checks across sections. Each runs when the sections it reads are valid on
        their own, whatever else is wrong, so that its issue is reported with the rest."""
        if "hydraulics" in sections and "safety" in sections:
            return _supply_pressure_order(sections["hydraulics"], sections["safety"], prefix)
        return []

    def notes(self) -> list[str]:
        """Things that are legal but surprising or exposed, for the operator to see."""
        found = []
        for name in ("platform", "load"):
            body = getattr(self, name)
            transverse, axial = body.inertia_transverse_kg_m2, body.inertia_axial_kg_m2
            if axial > 2 * transverse:
                found.append(
                    f"{name}.inertia_axial_kg_m2 = {axial} exceeds 2 * inertia_transverse_kg_m2"
                    f" = {2 * transverse:g}: no rigid body has these principal inertias"
                    " (triangle inequality); used as given"
                )
        found.extend(self.zenoh.notes("zenoh."))
        return found


def _supply_pressure_order(
    hydraulics: HydraulicsConfig, safety: SafetyLimitsConfig, prefix: str
) -> list[ConfigIssue]:
    tank, supply = hydraulics.tank_pressure_pa, hydraulics.supply_pressure_pa
    minimum = safety.min_supply_pressure_pa
    if tank < minimum < supply:
        return []
    why = (
        "a minimum at or above the supply could never be met: arming would always be"
        " refused or fault with SUPPLY_LOST"
        if minimum >= supply
        else "a minimum at or below tank pressure would never notice a lost supply"
    )
    return [
        ConfigIssue(
            f"{prefix}safety.min_supply_pressure_pa",
            minimum,
            f"a pressure strictly between hydraulics.tank_pressure_pa = {tank} and"
            f" hydraulics.supply_pressure_pa = {supply} ({why})",
        )
    ]
