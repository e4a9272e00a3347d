"""Scenario files: timed faults for the plant simulator, and plant/model mismatch.

A scenario is a TOML file:

    name = "alpha dropout"
    description = "TRANSDUCER_ALPHA silent for 30 frames at t = 1 s"

    [mismatch]                       # optional; overrides [plant.mismatch] key by key
    load_mass_factor = 1.1
    offset_alpha_rad = 0.001         # extra mounting offset of a transducer

    [[event]]
    at_s = 1.0
    fault = "drop_frames"
    message = "TRANSDUCER_ALPHA"
    count = 30

Each event injects one fault into the plant or its bus: its kind (`InjectionKind`,
the event's `fault` key) has its own keys (the dataclasses below, `INJECTION_SCHEMAS`);
as in the config, every key is required and an unknown key is an error that names it.
What the controller latches in return is another type: the safety layer's `FaultKind`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.config import (
    ConfigError,
    ConfigIssue,
    IssueKind,
    MismatchConfig,
    build_table,
    parse_toml,
    read_toml_file,
)
from rig.protocol import LAYOUTS


class PlantMessage(enum.Enum):
    """The frames the plant sends; values are the DBC's message names."""

    TRANSDUCER_ALPHA = "TRANSDUCER_ALPHA"
    TRANSDUCER_BETA = "TRANSDUCER_BETA"
    VALVE_PRESSURE_1 = "VALVE_PRESSURE_1"
    VALVE_PRESSURE_2 = "VALVE_PRESSURE_2"
    VALVE_STATUS_1 = "VALVE_STATUS_1"
    VALVE_STATUS_2 = "VALVE_STATUS_2"
    HPU_STATUS = "HPU_STATUS"


class SensorAxis(enum.Enum):
    ALPHA = "alpha"
    BETA = "beta"


class InjectionKind(enum.Enum):
    """What a scenario's event does to the plant or its bus; values are the scenario
    file's `fault = "..."` names."""

    DROP_FRAMES = "drop_frames"  # the next `count` frames of a message are lost
    BURST_LOSS = "burst_loss"  # every frame the plant sends is lost for a while
    FROZEN_SENSOR = "frozen_sensor"  # a transducer repeats its last value (counter moves on)
    REPEATED_COUNTER = "repeated_counter"  # frames carry the previous alive counter again
    STALE_FRAME = "stale_frame"  # the last frame is sent again, bytes and all
    BAD_CRC = "bad_crc"
    WRONG_LENGTH = "wrong_length"
    OUT_OF_RANGE_ANGLE = "out_of_range_angle"  # a transducer reports an impossible angle
    SENSOR_OFFSET_STEP = "sensor_offset_step"  # a transducer's offset jumps and stays
    SILENT_VALVE_NODE = "silent_valve_node"  # a valve node drops off the bus (powered off)
    SILENT_BUS = "silent_bus"  # nothing crosses the bus either way
    SUPPLY_LOSS = "supply_loss"  # supply pressure falls to tank pressure
    NOISE_SPIKE = "noise_spike"  # a transducer's next samples carry a large error
    TRANSDUCER_ERROR = "transducer_error"  # a transducer reports its ERROR status
    PRESSURE_SENSOR_ERROR = "pressure_sensor_error"  # a valve node's pressures report ERROR


def _at() -> Any:
    return field(metadata={"unit": "s", "check": lambda v: v >= 0, "expected": "a time >= 0"})


def _count() -> Any:
    return field(
        metadata={"unit": "frames", "check": lambda v: v >= 1, "expected": "an integer >= 1"}
    )


def _duration() -> Any:
    return field(
        metadata={"unit": "s", "check": lambda v: v > 0, "expected": "a positive duration"}
    )


def _plain(unit: str) -> Any:
    return field(metadata={"unit": unit, "check": None, "expected": ""})


@dataclass(frozen=True, slots=True)
class DropFrames:
    at_s: float = _at()
    message: PlantMessage = _plain("")
    count: int = _count()


@dataclass(frozen=True, slots=True)
class BurstLoss:
    at_s: float = _at()
    duration_s: float = _duration()


@dataclass(frozen=True, slots=True)
class FrozenSensor:
    at_s: float = _at()
    axis: SensorAxis = _plain("")
    duration_s: float = _duration()


@dataclass(frozen=True, slots=True)
class RepeatedCounter:
    at_s: float = _at()
    message: PlantMessage = _plain("")
    count: int = _count()


@dataclass(frozen=True, slots=True)
class StaleFrame:
    at_s: float = _at()
    message: PlantMessage = _plain("")
    count: int = _count()


@dataclass(frozen=True, slots=True)
class BadCrc:
    at_s: float = _at()
    message: PlantMessage = _plain("")
    count: int = _count()


@dataclass(frozen=True, slots=True)
class WrongLength:
    at_s: float = _at()
    message: PlantMessage = _plain("")
    count: int = _count()
    # any classic CAN length but the message's own (8, or 7 for VALVE_PRESSURE_1/2):
    # checked against the message once the event is built (`_cross_check`)
    dlc: int = field(
        metadata={
            "unit": "bytes",
            "check": lambda v: 0 <= v <= 8,
            "expected": "an integer 0..8",
        }
    )


@dataclass(frozen=True, slots=True)
class OutOfRangeAngle:
    at_s: float = _at()
    axis: SensorAxis = _plain("")
    count: int = _count()
    # beyond the DBC's +-pi/2 (so the frame is out of range) but within the field's +-pi
    angle_rad: float = field(
        metadata={
            "unit": "rad",
            "check": lambda v: math.pi / 2 < abs(v) < math.pi,
            "expected": "an angle with pi/2 < |angle| < pi",
        }
    )


@dataclass(frozen=True, slots=True)
class SensorOffsetStep:
    at_s: float = _at()
    axis: SensorAxis = _plain("")
    offset_rad: float = _plain("rad")


@dataclass(frozen=True, slots=True)
class SilentValveNode:
    at_s: float = _at()
    valve: int = field(metadata={"unit": "", "check": lambda v: v in (1, 2), "expected": "1 or 2"})
    duration_s: float = _duration()


@dataclass(frozen=True, slots=True)
class PressureSensorError:
    """A valve node's chamber-pressure transducers fail: its VALVE_PRESSURE frames say
    ERROR (still sent, counters moving) for the window; its heartbeat is unchanged."""

    at_s: float = _at()
    valve: int = field(metadata={"unit": "", "check": lambda v: v in (1, 2), "expected": "1 or 2"})
    duration_s: float = _duration()


@dataclass(frozen=True, slots=True)
class SilentBus:
    at_s: float = _at()
    duration_s: float = _duration()


@dataclass(frozen=True, slots=True)
class SupplyLoss:
    at_s: float = _at()
    ramp_s: float = _duration()  # from rated supply down to tank pressure


@dataclass(frozen=True, slots=True)
class NoiseSpike:
    at_s: float = _at()
    axis: SensorAxis = _plain("")
    count: int = _count()
    amplitude_rad: float = _plain("rad")


@dataclass(frozen=True, slots=True)
class TransducerError:
    at_s: float = _at()
    axis: SensorAxis = _plain("")
    duration_s: float = _duration()


# one timed injection of a scenario: an event of any kind above
Injection = (
    DropFrames
    | BurstLoss
    | FrozenSensor
    | RepeatedCounter
    | StaleFrame
    | BadCrc
    | WrongLength
    | OutOfRangeAngle
    | SensorOffsetStep
    | SilentValveNode
    | SilentBus
    | SupplyLoss
    | NoiseSpike
    | TransducerError
    | PressureSensorError
)

INJECTION_SCHEMAS: dict[InjectionKind, type] = {
    InjectionKind.DROP_FRAMES: DropFrames,
    InjectionKind.BURST_LOSS: BurstLoss,
    InjectionKind.FROZEN_SENSOR: FrozenSensor,
    InjectionKind.REPEATED_COUNTER: RepeatedCounter,
    InjectionKind.STALE_FRAME: StaleFrame,
    InjectionKind.BAD_CRC: BadCrc,
    InjectionKind.WRONG_LENGTH: WrongLength,
    InjectionKind.OUT_OF_RANGE_ANGLE: OutOfRangeAngle,
    InjectionKind.SENSOR_OFFSET_STEP: SensorOffsetStep,
    InjectionKind.SILENT_VALVE_NODE: SilentValveNode,
    InjectionKind.SILENT_BUS: SilentBus,
    InjectionKind.SUPPLY_LOSS: SupplyLoss,
    InjectionKind.NOISE_SPIKE: NoiseSpike,
    InjectionKind.TRANSDUCER_ERROR: TransducerError,
    InjectionKind.PRESSURE_SENSOR_ERROR: PressureSensorError,
}


@dataclass(frozen=True, slots=True)
class Mismatch:
    """Plant parameters relative to the nominal ones, and extra sensor offsets."""

    factors: MismatchConfig | None = None  # None: keep the config's [plant.mismatch]
    offset_alpha_rad: float = 0.0
    offset_beta_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    events: tuple[Injection, ...]  # sorted by time
    mismatch: Mismatch = Mismatch()


NO_FAULTS = Scenario("nominal", "no faults", ())

_TOP_LEVEL = ("name", "description", "mismatch", "event")


def load_scenario(path: str | Path, base: MismatchConfig) -> Scenario:
    """Read and validate a scenario file; raise ConfigError listing every problem.

    `base` is the config's [plant.mismatch], which the scenario's [mismatch] overrides.
    """
    return scenario_from_mapping(read_toml_file(path), base, str(path))


def parse_scenario(text: str, base: MismatchConfig, source: str = "<scenario>") -> Scenario:
    return scenario_from_mapping(parse_toml(text, source), base, source)


def scenario_from_mapping(data: dict[str, Any], base: MismatchConfig, source: str) -> Scenario:
    issues: list[ConfigIssue] = []
    for key in data:
        if key not in _TOP_LEVEL:
            issues.append(
                ConfigIssue(key, data[key], f"one of {', '.join(_TOP_LEVEL)}", IssueKind.UNKNOWN)
            )
    name, description = data.get("name", Path(source).stem), data.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            issues.append(ConfigIssue(key, value, "a string"))
    mismatch = _parse_mismatch(data.get("mismatch", {}), base, issues)
    events = []
    raw_events = data.get("event", [])
    if not isinstance(raw_events, list):
        issues.append(ConfigIssue("event", raw_events, "an array of tables, [[event]]"))
        raw_events = []
    for i, raw in enumerate(raw_events):
        prefix = f"event[{i}]."
        if not isinstance(raw, dict):
            issues.append(ConfigIssue(f"event[{i}]", raw, "a table"))
            continue
        kind_name = raw.get("fault")
        kind = next((k for k in InjectionKind if k.value == kind_name), None)
        if kind is None:
            issues.append(
                ConfigIssue(
                    f"{prefix}fault",
                    kind_name,
                    "one of " + ", ".join(repr(k.value) for k in InjectionKind),
                    IssueKind.MISSING if kind_name is None else IssueKind.INVALID,
                )
            )
            continue
        fields = {k: v for k, v in raw.items() if k != "fault"}
        event = build_table(INJECTION_SCHEMAS[kind], fields, prefix, issues)
        if event is not None and _cross_check(event, prefix, issues):
            events.append(event)
    if issues:
        raise ConfigError(source, issues)
    events.sort(key=lambda e: e.at_s)
    return Scenario(name, description, tuple(events), mismatch)


def _cross_check(event: Injection, prefix: str, issues: list[ConfigIssue]) -> bool:
    """What one key cannot say alone; False (and an issue) when the event is wrong."""
    if isinstance(event, WrongLength):
        own = LAYOUTS[event.message.value].length
        if event.dlc == own:
            issues.append(
                ConfigIssue(
                    f"{prefix}dlc",
                    event.dlc,
                    f"a length other than {event.message.value}'s own {own} (0..8)",
                )
            )
            return False
    return True


def _parse_mismatch(raw: Any, base: MismatchConfig, issues: list[ConfigIssue]) -> Mismatch:
    if not isinstance(raw, dict):
        issues.append(ConfigIssue("mismatch", raw, "a table"))
        return Mismatch()
    offsets = {k: raw[k] for k in ("offset_alpha_rad", "offset_beta_rad") if k in raw}
    factors = {k: v for k, v in raw.items() if k not in offsets}
    for key, value in offsets.items():
        if (
            not isinstance(value, int | float)
            or isinstance(value, bool)
            or not math.isfinite(value)
        ):
            issues.append(ConfigIssue(f"mismatch.{key}", value, "a finite number (rad)"))
            offsets[key] = 0.0
    # the base as TOML would give it (lists, not the config's tuples)
    plain = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(base).items()}
    merged = {**plain, **factors}
    built = build_table(MismatchConfig, merged, "mismatch.", issues) if factors else None
    return Mismatch(
        factors=built,
        offset_alpha_rad=float(offsets.get("offset_alpha_rad", 0.0)),
        offset_beta_rad=float(offsets.get("offset_beta_rad", 0.0)),
    )


def injection_kind(event: Injection) -> InjectionKind:
    return next(k for k, schema in INJECTION_SCHEMAS.items() if isinstance(event, schema))
