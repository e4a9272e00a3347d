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

The package: `fields` (what a problem is, how a field states its check), `schema` (one
dataclass per section, `RigConfig`), `zenoh_section` ([zenoh], [commands], endpoints),
`environment` (this machine's checks), `loading` (TOML in, mapping and hash out). Every
name is re-exported here: `rig.config` is the import path.
"""

from __future__ import annotations

from rig.config.environment import (
    RECORDER_BUFFERS,
    RECORDER_BYTES_PER_ROW,
    environment_issues,
    environment_notes,
    file_problem,
    physical_memory_bytes,
    recorder_buffer_bytes,
)
from rig.config.fields import (
    ConfigError,
    ConfigIssue,
    IssueKind,
)
from rig.config.loading import (
    DEFAULT_CONFIG_PATH,
    REDACTED,
    build_table,
    config_from_mapping,
    config_hash,
    config_to_mapping,
    load_config,
    parse_config,
    parse_toml,
    read_toml_file,
    redact_secrets,
)
from rig.config.schema import (
    ActuatorsConfig,
    BusConfig,
    ControlLaw,
    ControllerConfig,
    ControllerLimitsConfig,
    EnvironmentConfig,
    EstimatorConfig,
    HpuConfig,
    HydraulicsConfig,
    LawKernel,
    LoadConfig,
    MismatchConfig,
    PaperConfig,
    PlantConfig,
    PlatformConfig,
    PressureFeedbackConfig,
    RealtimeConfig,
    RecorderConfig,
    RigConfig,
    SafetyLimitsConfig,
    SamplingMode,
    Simulation1Config,
    Simulation2Config,
    TransducersConfig,
    ValveAdaptationConfig,
    ValveNodesConfig,
    Vec2,
    Vec3,
)
from rig.config.zenoh_section import (
    MAX_PAYLOAD_BYTES,
    MAX_PROGRAM_ITEMS,
    TLS_PROTOCOLS,
    CommandsConfig,
    ZenohSectionConfig,
    endpoint_is_loopback,
    endpoint_protocol,
)

__all__ = [
    "DEFAULT_CONFIG_PATH",
    "MAX_PAYLOAD_BYTES",
    "MAX_PROGRAM_ITEMS",
    "RECORDER_BUFFERS",
    "RECORDER_BYTES_PER_ROW",
    "REDACTED",
    "TLS_PROTOCOLS",
    "ActuatorsConfig",
    "BusConfig",
    "CommandsConfig",
    "ConfigError",
    "ConfigIssue",
    "ControlLaw",
    "ControllerConfig",
    "ControllerLimitsConfig",
    "EnvironmentConfig",
    "EstimatorConfig",
    "HpuConfig",
    "HydraulicsConfig",
    "IssueKind",
    "LawKernel",
    "LoadConfig",
    "MismatchConfig",
    "PaperConfig",
    "PlantConfig",
    "PlatformConfig",
    "PressureFeedbackConfig",
    "RealtimeConfig",
    "RecorderConfig",
    "RigConfig",
    "SafetyLimitsConfig",
    "SamplingMode",
    "Simulation1Config",
    "Simulation2Config",
    "TransducersConfig",
    "ValveAdaptationConfig",
    "ValveNodesConfig",
    "Vec2",
    "Vec3",
    "ZenohSectionConfig",
    "build_table",
    "config_from_mapping",
    "config_hash",
    "config_to_mapping",
    "endpoint_is_loopback",
    "endpoint_protocol",
    "environment_issues",
    "environment_notes",
    "file_problem",
    "load_config",
    "parse_config",
    "parse_toml",
    "physical_memory_bytes",
    "read_toml_file",
    "recorder_buffer_bytes",
    "redact_secrets",
]
