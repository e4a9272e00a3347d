"""config/rig.toml is the one source of the rig's limits: code keeps no competing default.

The rule: a field of a typed configuration that carries a value config/rig.toml sets
has no default in code, so that a value can only come from the file (a key missing
from the file is then a config error naming it) and no test or caller runs with a
figure the rig does not use. A default that happens to equal the file's value still
competes (the two drift apart the day one of them is edited), so equality is not
enough: no type is exempt but the reviewed ones, whose field only shares a name.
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
    "rig.recording.seq.SeqReport": "samples: a count of samples read, not paper.simulation2",
    "controller.bus_io.Inbox": "samples: this cycle's transducer frames, not a setting",
    "controller.os_realtime._Saved": "switch_interval_s: the OS value saved to restore it",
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
    like a key of config/rig.toml, except the reviewed ones (REVIEWED: another meaning);
    a new one fails here until it takes its value from the file (or is reviewed, with
    its reason)."""
    competing = {}
    for name, cls in _project_dataclasses():
        if name in REVIEWED:
            continue
        found = [
            f"{f.name} = {_default(f)!r} (the file's {', '.join(FILE_KEYS[f.name])})"
            for f in dataclasses.fields(cls)
            if f.name in FILE_KEYS and _default(f) is not _MISSING
        ]
        if found:
            competing[name] = found
    assert not competing, competing


def test_the_zenoh_service_and_its_session_take_every_value_from_the_file():
    """ServiceConfig.from_rig without overrides (what `rigctl run` builds, before its
    command line) holds the [zenoh] and [commands] values, each of them ("" there is
    None in the session), and its session and access types have no default for any:
    the session setup clients share and the service's own fields compete with nothing."""
    from controller.zenoh_config import ServiceConfig
    from rig.zenoh_session import Access, ZenohConfig

    built = ServiceConfig.from_rig(load_config())
    zenoh, commands = FILE["zenoh"], FILE["commands"]
    renamed = {  # the file's key -> where the session holds it
        "tls_certificate_file": "tls_certificate",
        "tls_private_key_file": "tls_private_key",
        "tls_root_ca_file": "tls_root_ca",
    }
    parts = (built, built.session, built.access)
    checked = set()
    for key, value in [*zenoh.items(), *commands.items()]:
        name = renamed.get(key, key)
        holders = [part for part in parts if name in {f.name for f in dataclasses.fields(part)}]
        if key == "max_per_cycle":  # the loop's, not the service's (controller.node)
            assert not holders
            continue
        assert len(holders) == 1, key
        expected = tuple(value) if isinstance(value, list) else (value or None)
        if isinstance(value, int | float) and not isinstance(value, bool):
            expected = value
        assert getattr(holders[0], name) == expected, key
        checked.add(key)
    assert checked == (set(zenoh) | set(commands)) - {"max_per_cycle"}
    names = set(zenoh) | set(commands) | set(renamed.values())
    for cls in (ServiceConfig, ZenohConfig, Access):
        with_default = [
            f.name
            for f in dataclasses.fields(cls)
            if f.name in names and _default(f) is not _MISSING
        ]
        assert not with_default, f"{cls.__name__}: defaults for {with_default}"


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
