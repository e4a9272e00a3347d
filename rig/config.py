"""Typed configuration of the rig, loaded from TOML into frozen dataclasses.

Every key of a section is required and an unknown key is an error, so that a typo
in a file that drives hydraulics is never silently replaced by a default. Errors are
collected, not raised one by one: a broken file reports everything wrong with it at
once, each naming the key, the value found and what was expected.

Three layers of checks:

- per key (type, range), in the schema's field metadata;
- across keys, on every load: a section's `cross_check` (strokes, pressures of
  [hydraulics], a fail-safe spool off null, listeners beyond loopback without
  authentication, TLS listeners without a certificate), and `RigConfig.check_across`
  over sections (the minimum supply pressure between tank and supply);
- this machine, only when the configuration is to be used here (`rigctl check-config`,
  `rigctl run`): `environment_issues` (the files it names are readable, the flight
  recorder fits in memory, a program's size is bounded) and `environment_notes`.
  A journal replayed elsewhere carries its configuration but not that machine's files.

`RigConfig.notes()` lists what is legal but surprising or exposed (an impossible
inertia, passwords and commands in clear text beyond loopback).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import hashlib
import ipaddress
import json
import math
import os
import re
import stat
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig import shipped

Vec3 = tuple[float, float, float]

DEFAULT_CONFIG_PATH: Path = shipped.CONFIG
"""What a command reads without --config: the clone's config/rig.toml, or the installed copy."""


class IssueKind(enum.Enum):
    INVALID = "invalid"  # present, but of the wrong type or out of range
    MISSING = "missing"
    UNKNOWN = "unknown"  # not part of the schema: a typo, or a key of another version


@dataclass(frozen=True, slots=True)
class ConfigIssue:
    """One thing wrong with a configuration: where, what was found, what was expected."""

    key: str
    value: Any
    expected: str
    kind: IssueKind = IssueKind.INVALID

    def __str__(self) -> str:
        if self.kind is IssueKind.MISSING:
            return f"{self.key}: missing (required, no default); expected {self.expected}"
        if self.kind is IssueKind.UNKNOWN:
            return f"{self.key} = {_show(self.value)}: unknown key; expected {self.expected}"
        return f"{self.key} = {_show(self.value)}: expected {self.expected}"


class ConfigError(ValueError):
    """A configuration file that cannot be used; `issues` lists every problem found."""

    def __init__(self, source: str, issues: list[ConfigIssue]) -> None:
        self.source = source
        self.issues = issues
        lines = "\n".join(f"  {issue}" for issue in issues)
        super().__init__(f"{source}: {len(issues)} error(s)\n{lines}")


# --- field specifications -------------------------------------------------------

Check = Callable[[Any], bool]


def _spec(unit: str, check: Check | None = None, expected: str = "") -> dict[str, Any]:
    return {"unit": unit, "check": check, "expected": expected}


def _positive(unit: str) -> Any:
    return field(metadata=_spec(unit, lambda v: v > 0, "a positive number"))


def _nonnegative(unit: str) -> Any:
    return field(metadata=_spec(unit, lambda v: v >= 0, "a number >= 0"))


def _in_range(unit: str, low: float, high: float) -> Any:
    return field(
        metadata=_spec(
            unit, lambda v: low < v < high, f"a number strictly between {low} and {high}"
        )
    )


def _count_at_least(minimum: int, unit: str = "") -> Any:
    return field(metadata=_spec(unit, lambda v: v >= minimum, f"an integer >= {minimum}"))


def _count_within(minimum: int, maximum: int, unit: str, why: str) -> Any:
    return field(
        metadata=_spec(
            unit, lambda v: minimum <= v <= maximum,
            f"an integer from {minimum} to {maximum}: {why}",
        )
    )  # fmt: skip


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
    mismatch: MismatchConfig


class ControlLaw(enum.Enum):
    # computed torque with pressure feedback, a feedback low-pass, the valve inverted at
    # the measured load and its flow gain adapted (controller.control): the rig's law
    ROBUST = "robust"
    COMPUTED_TORQUE = "computed_torque"  # the law before it: nominal model only
    PD = "pd"  # the baseline: feedback only, no trajectory or dynamics feedforward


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


_RIG_ID_CHARS = "/*$?# "

_ENDPOINT_PROTOCOLS = ("tcp", "udp", "quic", "tls", "unixsock-stream")
# zenoh's quic link takes its certificate and key from the same transport/link/tls keys
_TLS_PROTOCOLS = frozenset({"tls", "quic"})
TLS_PROTOCOLS = _TLS_PROTOCOLS
"""The `endpoint_protocol`s whose listeners need a certificate and a key."""


def endpoint_protocol(endpoint: str) -> str:
    """The protocol of a zenoh endpoint: 'tcp' of 'tcp/127.0.0.1:7447' ('' if none)."""
    protocol, slash, _ = endpoint.partition("/")
    return protocol if slash else ""


def endpoint_is_loopback(endpoint: str) -> bool:
    """True when a zenoh endpoint cannot be reached from another machine.

    Loopback means an address in 127.0.0.0/8 or ::1 (also as ::ffff:127.x.y.z), the
    name `localhost`, or a unix socket (a file of this machine). Anything else is
    taken as reachable: the wildcards 0.0.0.0 and :: (every interface), any other
    address, any other host name (it may resolve to anything), and whatever cannot be
    parsed. Zenoh's `?metadata` and `#config` suffixes are ignored. Never raises.
    """
    protocol = endpoint_protocol(endpoint)
    if not protocol:
        return False
    address = re.split(r"[?#]", endpoint[len(protocol) + 1 :], maxsplit=1)[0]
    if protocol.startswith("unixsock"):
        return True
    if address.startswith("["):
        host, bracket, _ = address[1:].partition("]")
        if not bracket:
            return False
    elif address.count(":") == 1:
        host = address.partition(":")[0]
    else:
        host = address  # no port, or a bare IPv6 address
    if host.lower().rstrip(".") == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False  # a host name, or nonsense
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped.is_loopback
    return ip.is_loopback


def _endpoints() -> Any:
    return field(
        metadata=_spec(
            "zenoh endpoints",
            lambda v: all(endpoint_protocol(e) in _ENDPOINT_PROTOCOLS for e in v),
            "a list of zenoh endpoints like 'tcp/127.0.0.1:7447'",
        )
    )


_NEEDS_AUTHENTICATION = (
    "a loopback endpoint (127.0.0.1, [::1], localhost) or a dictionary_file: a listener"
    " beyond loopback needs authentication: set dictionary_file and operators"
)


@dataclass(frozen=True, slots=True)
class ZenohSectionConfig:
    """How the controller joins Zenoh (controller.zenoh_service; docs/design.md contract)."""

    rig_id: str = field(
        metadata=_spec(
            "", lambda v: bool(v) and not set(v) & set(_RIG_ID_CHARS),
            "a non-empty key chunk without '/', '*', '$', '?', '#' or spaces",
        )
    )  # fmt: skip
    listen: tuple[str, ...] = _endpoints()
    connect: tuple[str, ...] = _endpoints()
    state_decimation: int = _count_at_least(1)
    status_period_s: float = _positive("s")
    dictionary_file: str = field(metadata=_spec("path, '' = no authentication"))
    user: str = field(metadata=_spec("'' = none"))
    password: str = field(metadata=_spec("'' = none"))
    operators: tuple[str, ...] = field(metadata=_spec("user names"))
    tls_certificate_file: str = field(metadata=_spec("path to a PEM file, '' = none"))
    tls_private_key_file: str = field(metadata=_spec("path to a PEM file, '' = none"))
    tls_root_ca_file: str = field(metadata=_spec("path to a PEM file, '' = none"))

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        issues = []
        if bool(self.user) != bool(self.password):
            issues.append(
                ConfigIssue(
                    f"{prefix}password", "(hidden)", "user and password both set or both ''"
                )
            )
        if self.operators and not self.dictionary_file:
            issues.append(
                ConfigIssue(
                    f"{prefix}operators",
                    list(self.operators),
                    "a dictionary_file too: operators are authenticated users",
                )
            )
        if not self.dictionary_file:
            issues.extend(
                ConfigIssue(f"{prefix}listen", e, _NEEDS_AUTHENTICATION)
                for e in self.listen
                if not endpoint_is_loopback(e)
            )
        certificate, key = self.tls_certificate_file, self.tls_private_key_file
        if bool(certificate) != bool(key):
            missing, other = (
                ("tls_private_key_file", "tls_certificate_file")
                if certificate
                else ("tls_certificate_file", "tls_private_key_file")
            )
            issues.append(
                ConfigIssue(
                    f"{prefix}{missing}",
                    "",
                    f"a PEM file, since {other} is set: tls_certificate_file and"
                    " tls_private_key_file are both set or both ''",
                )
            )
        elif not certificate:
            issues.extend(
                ConfigIssue(
                    f"{prefix}listen",
                    e,
                    "tls_certificate_file and tls_private_key_file set too: a TLS listener"
                    " presents the controller's certificate and proves it with the key",
                )
                for e in self.listen
                if endpoint_protocol(e) in _TLS_PROTOCOLS
            )
        return issues

    def notes(self, prefix: str) -> list[str]:
        """Legal but exposed: what crosses a network in clear text, who may command."""
        found = []
        beyond = [e for e in self.listen if not endpoint_is_loopback(e)]
        for e in beyond:
            if endpoint_protocol(e) not in _TLS_PROTOCOLS:
                found.append(
                    f"{prefix}listen = {e!r} is reachable beyond loopback without TLS:"
                    " passwords and commands cross the network in clear text (a tls/"
                    " endpoint with tls_certificate_file and tls_private_key_file encrypts"
                    " them)"
                )
        if beyond and self.dictionary_file and not self.operators:
            found.append(
                f"{prefix}operators = []: every user in dictionary_file may command the rig"
                " from beyond loopback (list the operators to let the others only watch)"
            )
        for e in self.connect:
            if not endpoint_is_loopback(e) and endpoint_protocol(e) not in _TLS_PROTOCOLS:
                found.append(
                    f"{prefix}connect = {e!r} leaves this machine without TLS: telemetry,"
                    " commands and any credentials cross the network in clear text"
                )
        if self.tls_certificate_file and not any(
            endpoint_protocol(e) in _TLS_PROTOCOLS for e in self.listen
        ):
            found.append(
                f"{prefix}tls_certificate_file is set but no listen endpoint is tls/ or"
                " quic/: nothing is encrypted"
            )
        return found


MAX_PROGRAM_ITEMS = 1_000_000
"""The largest [commands] max_program_items: beyond, one program command could hold the
controller for long (kept in memory whole, checked item by item before it is taken)."""
MAX_PAYLOAD_BYTES = 64 << 20
"""The largest [commands] max_payload_bytes."""


@dataclass(frozen=True, slots=True)
class CommandsConfig:
    """Operator commands over Zenoh: how big, how many, how often (controller.service)."""

    max_program_items: int = _count_within(
        1, MAX_PROGRAM_ITEMS, "items",
        "a program is held in memory whole and checked item by item before it is accepted,"
        " so this bounds the memory and the time one command may take",
    )  # fmt: skip
    max_payload_bytes: int = _count_within(
        64, MAX_PAYLOAD_BYTES, "bytes",
        "every payload up to this size is read and decoded before it is judged",
    )  # fmt: skip
    max_per_cycle: int = _count_at_least(1, "commands")
    rate_per_session_hz: float = _positive("Hz")
    burst_per_session: int = _count_at_least(1, "commands")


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


# --- this machine ---------------------------------------------------------------
# Checked by `rigctl check-config` and `rigctl run`, not by every load: a journal
# replayed on another machine carries its configuration, not that machine's files.

#: bytes of one flight-recorder row: controller.recorder's packed numpy row (23
#: columns); tests/test_config_environment.py holds the two equal
RECORDER_BYTES_PER_ROW = 167
#: the recorder preallocates (and touches) its ring and one spare a dump copies into
RECORDER_BUFFERS = 2

_FILE_KEYS = ("dictionary_file", "tls_certificate_file", "tls_private_key_file", "tls_root_ca_file")
_PEM_MARKERS = {
    "tls_certificate_file": "-----BEGIN CERTIFICATE-----",
    "tls_root_ca_file": "-----BEGIN CERTIFICATE-----",
    "tls_private_key_file": "PRIVATE KEY-----",
}
_SECRET_FILES = (
    ("dictionary_file", "the passwords"),
    ("tls_private_key_file", "the controller's private key"),
)
_PEM_READ_LIMIT = 1 << 20  # a certificate chain is kilobytes; never read a huge file whole


def recorder_buffer_bytes(capacity_cycles: int) -> int:
    """The memory the flight recorder preallocates for `capacity_cycles` rows."""
    return RECORDER_BUFFERS * RECORDER_BYTES_PER_ROW * capacity_cycles


def physical_memory_bytes() -> int | None:
    """This machine's physical memory, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def environment_issues(
    config: RigConfig, *, memory: Callable[[], int | None] = physical_memory_bytes
) -> list[ConfigIssue]:
    """What makes `config` unusable on this machine, every problem at once.

    The zenoh files that are set (dictionary_file, tls_*) must be readable regular
    files, the TLS ones PEM of the right kind; the flight recorder's buffers must fit
    in half of the physical memory (`memory()`: this machine's; None, unknown: not
    checked).
    """
    issues: list[ConfigIssue] = []
    for name in _FILE_KEYS:
        path = getattr(config.zenoh, name)
        if path:
            problem = file_problem(path, _PEM_MARKERS.get(name))
            if problem is not None:
                issues.append(ConfigIssue(f"zenoh.{name}", path, problem))
    memory_bytes = memory()
    capacity = config.recorder.capacity_cycles
    needed = recorder_buffer_bytes(capacity)
    if memory_bytes is not None and needed > memory_bytes // 2:
        most = memory_bytes // 2 // (RECORDER_BUFFERS * RECORDER_BYTES_PER_ROW)
        issues.append(
            ConfigIssue(
                "recorder.capacity_cycles",
                capacity,
                f"at most {most} cycles here: the flight recorder preallocates {needed} bytes"
                f" ({_format_bytes(needed)}: {RECORDER_BUFFERS} buffers of"
                f" {RECORDER_BYTES_PER_ROW} bytes a cycle), more than half of this machine's"
                f" {_format_bytes(memory_bytes)} of physical memory",
            )
        )
    return issues


def environment_notes(config: RigConfig) -> list[str]:
    """Legal on this machine but worth the operator's eye: a secret file that other
    users may read or write, operators that the dictionary file does not list."""
    found = []
    for name, holds in _SECRET_FILES:
        path = getattr(config.zenoh, name)
        try:
            mode = os.stat(path).st_mode if path else 0
        except (OSError, ValueError):
            continue  # environment_issues reports it
        exposed = mode & 0o066
        if stat.S_ISREG(mode) and exposed:
            found.append(
                f"zenoh.{name} = {path!r} (mode {stat.S_IMODE(mode):#o}) is"
                f" {_exposure(exposed)}: it holds {holds} (chmod 600)"
            )
    path = config.zenoh.dictionary_file
    users = _dictionary_users(path) if path else None
    unknown = [u for u in config.zenoh.operators if users is not None and u not in users]
    if unknown:
        found.append(
            f"zenoh.operators {unknown} are not in dictionary_file = {path!r}: they cannot log in"
        )
    return found


def file_problem(path: str, pem_marker: str | None) -> str | None:
    """What keeps `path` from being used as a readable file (None: nothing)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return "a readable file (not a regular file)"  # a FIFO would block the open
        with open(path, "rb") as file:
            head = file.read(_PEM_READ_LIMIT) if pem_marker else b""
    except OSError as exc:
        return f"a readable file ({exc.strerror})"
    except ValueError as exc:  # a NUL in the path
        return f"a readable file ({exc})"
    if pem_marker is not None and pem_marker.encode() not in head:
        return f"a PEM file with a '{pem_marker}' block (none in the file)"
    return None


def _dictionary_users(path: str) -> set[str] | None:
    """The user names of a zenoh dictionary file (lines user:password), or None."""
    try:
        with open(path, "rb") as file:
            text = file.read(_PEM_READ_LIMIT).decode("utf-8", errors="replace")
    except (OSError, ValueError):
        return None
    return {line.partition(":")[0].strip() for line in text.splitlines() if ":" in line}


def _exposure(bits: int) -> str:
    who = [
        f"{verb} by {whom}"
        for verb, whom, bit in (
            ("readable", "group", 0o040),
            ("writable", "group", 0o020),
            ("readable", "others", 0o004),
            ("writable", "others", 0o002),
        )
        if bits & bit
    ]
    return ", ".join(who)


def _format_bytes(count: int) -> str:
    """A byte count for people: 16700000000000 -> '15.2 TiB'."""
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB")
    power = 0
    while power + 1 < len(units) and count >= 1024 ** (power + 1):
        power += 1
    return f"{count} B" if power == 0 else f"{count / 1024**power:.1f} {units[power]}"


# --- loading --------------------------------------------------------------------


def config_to_mapping(config: RigConfig) -> dict[str, Any]:
    """The configuration as plain JSON-able tables (enums by value, tuples as lists):
    what `config_from_mapping` reads back to an equal RigConfig (the replay journal
    keeps the configuration a run used this way)."""
    import dataclasses
    import enum

    def plain(value: Any) -> Any:
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        return value

    tables = plain(dataclasses.asdict(config))
    return {name: table for name, table in tables.items() if table is not None}


REDACTED = "(redacted)"
"""What a secret of the configuration is written as where it is copied off the rig."""


def redact_secrets(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration's tables (`config_to_mapping`) with its secrets (the Zenoh
    password, when one is set) as REDACTED: a copy, for files passed on (the replay
    journal) and the config hash. Tables it does not recognise are left as they are."""
    zenoh = mapping.get("zenoh")
    if not isinstance(zenoh, Mapping) or not zenoh.get("password"):
        return dict(mapping)
    return {**mapping, "zenoh": {**zenoh, "password": REDACTED}}


def config_hash(config: RigConfig | Mapping[str, Any]) -> str:
    """The configuration's identity: the SHA-256 (hex) of its canonical JSON, the
    tables of `config_to_mapping` with the secrets redacted (`redact_secrets`: a hash
    of a password helps to guess it), keys sorted, no spaces.

    The same configuration hashes alike wherever it is loaded from (a file, a journal's
    header); a change of any value changes it. A RigConfig or its tables (a journal's
    `config`, already redacted) give the same hash."""
    mapping = config_to_mapping(config) if isinstance(config, RigConfig) else config
    text = json.dumps(
        redact_secrets(mapping), sort_keys=True, separators=(",", ":"), allow_nan=False
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def load_config(path: str | Path = DEFAULT_CONFIG_PATH) -> RigConfig:
    """Read and validate a configuration file; raise ConfigError listing every problem."""
    return config_from_mapping(read_toml_file(path), str(path))


def parse_config(text: str, source: str = "<string>") -> RigConfig:
    """Validate TOML text; raise ConfigError listing every problem."""
    return config_from_mapping(parse_toml(text, source), source)


def read_toml_file(path: str | Path) -> dict[str, Any]:
    """A TOML file's tables; an unreadable file or bad syntax is a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(
            str(path), [ConfigIssue("(file)", str(path), f"a readable file ({exc.strerror})")]
        ) from None
    except UnicodeDecodeError as exc:
        bad = exc.object[exc.start]
        raise ConfigError(
            str(path),
            [
                ConfigIssue(
                    "(file)",
                    str(path),
                    f"a UTF-8 text file (byte 0x{bad:02x} at position {exc.start} is not UTF-8)",
                )
            ],
        ) from None
    return parse_toml(text, str(path))


def parse_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, [ConfigIssue("(syntax)", str(exc), "valid TOML")]) from None


def config_from_mapping(data: Mapping[str, Any], source: str = "<mapping>") -> RigConfig:
    issues: list[ConfigIssue] = []
    config = _build(RigConfig, data, "", issues)
    if issues or config is None:
        raise ConfigError(source, issues)
    return config


def build_table(cls: type, data: Any, prefix: str, issues: list[ConfigIssue]) -> Any:
    """Validate a TOML table against a frozen-dataclass schema, the way the config is.

    Appends every problem to `issues` (keys named with `prefix`) and returns the
    instance, or None when the table is not valid. Other files with their own schema
    (scenarios) use it so that their errors read like config errors.
    """
    return _build(cls, data, prefix, issues)


def _build(cls: type, data: Any, prefix: str, issues: list[ConfigIssue]) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    section = prefix.rstrip(".") or "(top level)"
    if not isinstance(data, Mapping):
        issues.append(ConfigIssue(section, data, "a table"))
        return None
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(str(key), fields, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            issues.append(
                ConfigIssue(
                    f"{prefix}{key}",
                    data[key],
                    f"one of {', '.join(fields)}{hint}",
                    IssueKind.UNKNOWN,
                )
            )
    values: dict[str, Any] = {}
    before = len(issues)
    for name, spec in fields.items():
        key = f"{prefix}{name}"
        kind = hints[name]
        if name not in data or (spec.metadata.get("optional_section") and data[name] is None):
            if spec.metadata.get("optional_section"):
                values[name] = None  # an optional section left out
                continue
            issues.append(ConfigIssue(key, None, _describe(kind, spec), IssueKind.MISSING))
            continue
        if spec.metadata.get("optional_section"):
            kind = next(a for a in typing.get_args(kind) if a is not type(None))
        values[name] = _convert(kind, spec, data[name], key, issues)
    check_across = getattr(cls, "check_across", None)
    if check_across is not None:  # over the valid parts, even when others are not
        valid = {name: value for name, value in values.items() if value is not None}
        issues.extend(check_across(valid, prefix))
    if len(issues) > before:
        return None
    instance = cls(**values)
    cross_check = getattr(instance, "cross_check", None)
    if cross_check is not None:
        issues.extend(cross_check(prefix))
    return None if len(issues) > before else instance


def _describe(kind: Any, spec: dataclasses.Field[Any]) -> str:
    if dataclasses.is_dataclass(kind):
        return "a table"
    unit = spec.metadata.get("unit", "")
    expected = spec.metadata.get("expected") or _kind_name(kind)
    return f"{expected} ({unit})" if unit else expected


def _kind_name(kind: Any) -> str:
    if kind is float:
        return "a number"
    if kind is int:
        return "an integer"
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if args == (str, Ellipsis):
            return "a list of strings"
        return f"a list of {len(args)} numbers"
    if kind is str:
        return "a string"
    if kind is bool:
        return "true or false"
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in kind)
    return str(kind)


def _convert(
    kind: Any, spec: dataclasses.Field[Any], raw: Any, key: str, issues: list[ConfigIssue]
) -> Any:
    if dataclasses.is_dataclass(kind):
        return _build(kind, raw, f"{key}.", issues)
    expected = _describe(kind, spec)
    value = _coerce(kind, raw)
    if value is None:
        issues.append(ConfigIssue(key, raw, f"{expected}, got {_type_name(raw)}"))
        return None
    check = spec.metadata.get("check")
    if check is not None and not check(value):
        issues.append(ConfigIssue(key, raw, expected))
        return None
    return value


def _is_number(raw: Any) -> bool:
    return isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw)


def _coerce(kind: Any, raw: Any) -> Any:
    """The value as `kind`, or None when it is not one (the caller reports it)."""
    if kind is float:
        return float(raw) if _is_number(raw) else None
    if kind is int:
        return raw if isinstance(raw, int) and not isinstance(raw, bool) else None
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if args == (str, Ellipsis):
            if isinstance(raw, list) and all(isinstance(x, str) and x for x in raw):
                return tuple(raw)
            return None
        if isinstance(raw, list) and len(raw) == len(args) and all(_is_number(x) for x in raw):
            return tuple(float(x) for x in raw)
        return None
    if kind is str:
        return raw if isinstance(raw, str) else None
    if kind is bool:
        return raw if isinstance(raw, bool) else None
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return next((m for m in kind if m.value == raw), None)
    raise TypeError(f"config schema uses unsupported type {kind!r}")


def _type_name(raw: Any) -> str:
    if isinstance(raw, bool):
        return "a boolean"
    if isinstance(raw, str):
        return "a string"
    if isinstance(raw, int | float):
        return "a non-finite number" if not math.isfinite(raw) else "a number"
    if isinstance(raw, list):
        return f"a list of {len(raw)}"
    if isinstance(raw, Mapping):
        return "a table"
    return type(raw).__name__


def _show(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "{...}"
    return str(value)
