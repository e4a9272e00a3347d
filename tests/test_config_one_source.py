"""config/rig.toml is the one source of the rig's limits: code keeps no competing default.

The rule: a field of a typed configuration that carries a value config/rig.toml sets
has no default in code, so that a value can only come from the file (a key missing
from the file is then a config error naming it) and no test or caller runs with a
figure the rig does not use. A default that happens to equal the file's value still
competes (the two drift apart the day one of them is edited), so equality is not
enough; the few such defaults not yet removed are listed in PENDING, with the reason,
and held equal to the file meanwhile.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import tomllib
import typing
from collections.abc import Iterator
from typing import Any

import pytest

from controller.safety import SafetyConfig
from rig import shipped
from rig.config import RigConfig, load_config

_MISSING = dataclasses.MISSING
FILE = tomllib.loads(shipped.CONFIG.read_text(encoding="utf-8"))


def _leaves(table: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


FILE_KEYS: dict[str, list[str]] = {}
"""Each key name of the file (its last part) -> the dotted keys that set it."""
for _dotted, _ in _leaves(FILE):
    FILE_KEYS.setdefault(_dotted.rpartition(".")[2], []).append(_dotted)

REVIEWED: dict[str, str] = {
    # name: why its default is not one of the file's values
    "rig.cli.bench_robustness.Plant": "an envelope cell relative to the nominal plant:"
    " factor 1.0 and no bias are what 'nominal' means, not [plant.mismatch]'s values",
    "plant_sim.scenario.Mismatch": "a scenario's extra sensor offsets, added to"
    " [transducers]' own: 0.0 is 'none extra'",
    "rig.cli.monitor_feed.MonitorView": "samples: a count of samples received, not paper.simulation2",
    "rig.recording.SeqReport": "samples: a count of samples read, not paper.simulation2",
    "controller.bus_io.Inbox": "samples: this cycle's transducer frames, not a setting",
    "controller.os_realtime._Saved": "switch_interval_s: the OS value saved to restore it",
}
PENDING: dict[str, str] = {
    # name: why its defaults are still there (each equal to the file's value meanwhile)
    "rig.zenoh_session.ZenohConfig": "the session setup of the service and of every"
    " client (clients take only the [zenoh] section), and the service's fields (state"
    " decimation, status period, command intake limits) need a type of their own first",
}

_SECTION_OF = {  # the file's section each pending type mirrors, where names are ambiguous
    "rig.zenoh_session.ZenohConfig": ("zenoh", "commands"),
}


def _schema(cls: type) -> Iterator[type]:
    """`cls` and every dataclass its fields hold, recursively."""
    yield cls
    for kind in typing.get_type_hints(cls).values():
        if dataclasses.is_dataclass(kind):
            yield from _schema(kind)


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _project_dataclasses() -> Iterator[tuple[str, type]]:
    for package in ("rig", "controller", "plant_sim"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            module = importlib.import_module(info.name)
            for name, obj in vars(module).items():
                if (
                    inspect.isclass(obj)
                    and dataclasses.is_dataclass(obj)
                    and obj.__module__ == info.name
                ):
                    yield f"{info.name}.{name}", obj


def test_the_config_schema_has_no_defaults():
    """No dataclass of the file's schema (RigConfig and every section in it) has a
    default: every key is read from the file, or the file is refused. The one kind of
    exception: an optional section (metadata `optional_section`, default None: left
    out, it is not used; `[paper]`, which only `rigctl paper` reads), which has no
    value to compete with."""
    for cls in set(_schema(RigConfig)):
        with_default = [
            f.name
            for f in dataclasses.fields(cls)
            if _default(f) is not _MISSING
            and not (f.metadata.get("optional_section") and _default(f) is None)
        ]
        assert not with_default, f"{cls.__name__}: defaults for {with_default}"


def test_safety_config_has_no_defaults_and_every_value_from_the_file():
    """SafetyConfig, the safety layer's limits, has no default at all: each of its
    fields is a [safety] key or one of the four the file sets elsewhere."""
    with_default = [f.name for f in dataclasses.fields(SafetyConfig) if _default(f) is not _MISSING]
    assert not with_default
    elsewhere = {"stroke_min_m", "stroke_max_m", "max_velocity_rad_s", "loop_rate_hz"}
    assert {f.name for f in dataclasses.fields(SafetyConfig)} == set(FILE["safety"]) | elsewhere


def test_no_dataclass_competes_with_the_file():
    """No dataclass of rig/, controller/ or plant_sim/ gives a default to a field named
    like a key of config/rig.toml, except the reviewed ones (REVIEWED: another meaning)
    and the PENDING ones; a new one fails here until it takes its value from the file
    (or is reviewed, with its reason)."""
    competing = {}
    for name, cls in _project_dataclasses():
        if name in REVIEWED or name in PENDING:
            continue
        found = [
            f"{f.name} = {_default(f)!r} (the file's {', '.join(FILE_KEYS[f.name])})"
            for f in dataclasses.fields(cls)
            if f.name in FILE_KEYS and _default(f) is not _MISSING
        ]
        if found:
            competing[name] = found
    assert not competing, competing


@pytest.mark.parametrize("name", sorted(PENDING))
def test_the_pending_defaults_equal_the_file_meanwhile(name):
    """Until they go, the PENDING types' defaults for keys of the file are its values
    (the sections they mirror), so that no caller of theirs runs with another figure."""
    module, _, qualname = name.rpartition(".")
    cls = getattr(importlib.import_module(module), qualname)
    sections = _SECTION_OF[name]
    values = {
        dotted.rpartition(".")[2]: value
        for dotted, value in _leaves(FILE)
        if dotted.partition(".")[0] in sections
    }
    checked = 0
    for f in dataclasses.fields(cls):
        default = _default(f)
        if f.name not in values or default is _MISSING:
            continue
        expected = values[f.name]
        if isinstance(expected, list):
            expected = tuple(expected)
        if expected == "" and default is None:  # the session's "none" for the file's ""
            expected = None
        assert default == expected, f"{name}.{f.name}: {default!r}, the file {expected!r}"
        checked += 1
    assert checked  # the pairing found the fields it is there for


def test_the_rig_runs_with_the_files_safety_limits():
    """SafetyConfig.from_rig without overrides (what the Controller builds) holds the
    file's [safety] values, among them those the old code defaults differed from
    (transducer timeout 5 ms against 15 ms, E2E limit 10 against 20)."""
    config = load_config()
    built = SafetyConfig.from_rig(config)
    assert built.transducer_timeout_s == FILE["safety"]["transducer_timeout_s"]
    assert built.e2e_error_limit == FILE["safety"]["e2e_error_limit"]
    for key, value in FILE["safety"].items():
        assert getattr(built, key) == (tuple(value) if isinstance(value, list) else value), key
