"""Loading: TOML into the typed schema (every key required, unknown keys refused,
every problem collected and reported at once), and back to a mapping and its hash."""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rig import shipped
from rig.config.fields import ConfigError, ConfigIssue, IssueKind
from rig.config.schema import RigConfig

# --- loading --------------------------------------------------------------------


DEFAULT_CONFIG_PATH: Path = shipped.CONFIG
"""What a command reads without --config: the clone's config/rig.toml, or the installed copy."""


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
            issues.append(ConfigIssue.unknown(f"{prefix}{key}", data[key], fields))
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
