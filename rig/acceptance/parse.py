"""An acceptance procedure's file, parsed: its tests in order, each with its limits.

The file is TOML (README, "Acceptance tests"):

    name = "TVC rig acceptance"
    description = "..."
    rig_id = "tvc"                  # optional: the rig it is written for

    [[test]]
    name = "fr_alpha"               # unique; letters, digits and _ . + -
    kind = "frequency_response"     # or step, slew, hysteresis, drift
    axis = "alpha"                  # alpha or beta (not for drift)
    amplitudes_mrad = [0.5, 5.0]
    frequencies_hz = [1, 2, 5, 10]
    settle_cycles = 2               # default 2
    measure_cycles = 4              # default 4
    check_at_hz = [1, 10]           # default: every frequency
    limits = { min_bandwidth_hz = 10.0, max_gain_error_db = 1.0 }

Each kind's keys and defaults are `_KEYS` below; its limits are `min_NAME` or
`max_NAME` for a figure NAME of `rig.acceptance.verdict.FIGURES[kind]`, one or more.
Every error names its key (`test[2].limits.max_overshoot_pct`), the value found and
what was expected, and all of a file's errors are reported at once (`ConfigError`, as a
configuration's and a campaign's). Parsing is pure; whether the rig can run a test's
program is the trajectory generator's check, made by the command before anything moves.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.acceptance.model import (
    AcceptanceTest,
    Axis,
    Bound,
    DriftTest,
    FrequencyResponseTest,
    HysteresisTest,
    Limit,
    Parameters,
    Procedure,
    SlewTest,
    StepTest,
    TestKind,
)
from rig.acceptance.verdict import FIGURES
from rig.config import ConfigError, ConfigIssue, IssueKind, parse_toml, read_toml_file

_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")
_NAME_EXPECTED = "a name of letters, digits and _ . + - (it names the test's figures)"
_TOP_LEVEL = ("name", "description", "rig_id", "test")
_COMMON = ("name", "kind", "axis", "limits")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True, slots=True)
class _Key:
    """One parameter: its check (the raw value -> the value, or None when bad), what a
    message says was expected, its default (None: required)."""

    read: Callable[[Any], Any]
    expected: str
    default: Any = None


def _number(check: Callable[[float], bool]) -> Callable[[Any], float | None]:
    return lambda v: float(v) if _is_number(v) and check(v) else None


def _whole(least: int) -> Callable[[Any], int | None]:
    return lambda v: v if isinstance(v, int) and not isinstance(v, bool) and v >= least else None


def _numbers(check: Callable[[float], bool]) -> Callable[[Any], tuple[float, ...] | None]:
    def read(v: Any) -> tuple[float, ...] | None:
        if not isinstance(v, list) or not v or not all(_is_number(x) and check(x) for x in v):
            return None
        if len(set(v)) != len(v):
            return None
        return tuple(float(x) for x in v)

    return read


_POSITIVE = _number(lambda v: v > 0)
_KEYS: dict[TestKind, dict[str, _Key]] = {
    TestKind.FREQUENCY_RESPONSE: {
        "amplitudes_mrad": _Key(
            _numbers(lambda v: v > 0), "a list of amplitudes > 0 (mrad), each once"
        ),
        "frequencies_hz": _Key(
            _numbers(lambda v: v > 0), "a list of frequencies > 0 (Hz), each once"
        ),
        "settle_cycles": _Key(_whole(0), "a whole number of cycles >= 0", 2),
        "measure_cycles": _Key(_whole(1), "a whole number of cycles >= 1", 4),
        "check_at_hz": _Key(
            _numbers(lambda v: v > 0), "a list of frequencies_hz (Hz), each once", ()
        ),
    },
    TestKind.STEP: {
        "sizes_mrad": _Key(
            _numbers(lambda v: v != 0), "a list of non-zero step sizes (mrad), each once"
        ),
        "hold_s": _Key(_POSITIVE, "a hold > 0 (s)", 1.0),
        "band_pct": _Key(_number(lambda v: 0 < v < 100), "a settling band in (0, 100) (%)", 2.0),
    },
    TestKind.SLEW: {
        "amplitude_mrad": _Key(_POSITIVE, "an amplitude > 0 (mrad)"),
        "rate_rad_s": _Key(_POSITIVE, "a rate > 0 (rad/s)"),
        "cycles": _Key(_whole(1), "a whole number of cycles >= 1", 2),
    },
    TestKind.HYSTERESIS: {
        "amplitude_mrad": _Key(_POSITIVE, "an amplitude > 0 (mrad)"),
        "rate_rad_s": _Key(_POSITIVE, "a rate > 0 (rad/s)"),
        "cycles": _Key(_whole(1), "a whole number of cycles >= 1", 2),
        "levels": _Key(_whole(4), "a whole number of levels >= 4", 20),
    },
    TestKind.DRIFT: {
        "alpha_mrad": _Key(_number(lambda v: True), "an angle (mrad)", 0.0),
        "beta_mrad": _Key(_number(lambda v: True), "an angle (mrad)", 0.0),
        "duration_s": _Key(_POSITIVE, "a hold > 0 (s)"),
        "settle_s": _Key(_number(lambda v: v >= 0), "a time >= 0 (s), under duration_s", 0.5),
    },
}
"""Each kind's parameters (besides name, kind, axis and limits)."""

_BUILD: dict[TestKind, Callable[..., Parameters]] = {
    TestKind.FREQUENCY_RESPONSE: FrequencyResponseTest,
    TestKind.STEP: StepTest,
    TestKind.SLEW: SlewTest,
    TestKind.HYSTERESIS: HysteresisTest,
    TestKind.DRIFT: DriftTest,
}
_KINDS = ", ".join(k.value for k in TestKind)


def load_procedure(path: str | Path) -> Procedure:
    """Read and validate a procedure file; raise ConfigError listing every problem."""
    path = Path(path)
    return procedure_from_mapping(read_toml_file(path), path)


def parse_procedure(text: str, source: Path) -> Procedure:
    """`load_procedure` of a text."""
    return procedure_from_mapping(parse_toml(text, str(source)), source)


def procedure_from_mapping(data: dict[str, Any], source: Path) -> Procedure:
    issues: list[ConfigIssue] = []
    for key in data:
        if key not in _TOP_LEVEL:
            issues.append(ConfigIssue.unknown(key, data[key], _TOP_LEVEL))
    name = _text(data, "name", source.stem, issues)
    description = _text(data, "description", "", issues)
    rig_id = data.get("rig_id")
    if rig_id is not None and (not isinstance(rig_id, str) or not rig_id):
        issues.append(ConfigIssue("rig_id", rig_id, "the rig's id, a non-empty string"))
        rig_id = None
    raw_tests = data.get("test")
    tests: list[AcceptanceTest] = []
    if raw_tests is None:
        issues.append(ConfigIssue("test", None, "one or more [[test]] tables", IssueKind.MISSING))
    elif not isinstance(raw_tests, list) or not raw_tests:
        issues.append(ConfigIssue("test", raw_tests, "one or more [[test]] tables"))
    else:
        names: set[str] = set()
        for i, raw in enumerate(raw_tests):
            test = _test(raw, i, issues)
            if test is None:
                continue
            if test.name in names:
                issues.append(ConfigIssue(f"test[{i}].name", test.name, "a name no other test has"))
            names.add(test.name)
            tests.append(test)
    if issues:
        raise ConfigError(str(source), issues)
    return Procedure(name, description, source, rig_id, tuple(tests))


def _text(data: dict[str, Any], key: str, default: str, issues: list[ConfigIssue]) -> str:
    value = data.get(key, default)
    if not isinstance(value, str):
        issues.append(ConfigIssue(key, value, "a string"))
        return default
    return value


def _test(raw: Any, i: int, issues: list[ConfigIssue]) -> AcceptanceTest | None:
    where = f"test[{i}]"
    if not isinstance(raw, dict):
        issues.append(ConfigIssue(where, raw, "a table"))
        return None
    before = len(issues)
    name = raw.get("name", f"test{i}")
    if not isinstance(name, str) or not _NAME.match(name):
        issues.append(ConfigIssue(f"{where}.name", name, _NAME_EXPECTED))
    kind_text = raw.get("kind")
    kind = next((k for k in TestKind if k.value == kind_text), None)
    if kind is None:
        missing = kind_text is None
        issues.append(
            ConfigIssue(
                f"{where}.kind", kind_text, f"one of {_KINDS}",
                IssueKind.MISSING if missing else IssueKind.INVALID,
            )
        )  # fmt: skip
        return None  # without a kind, its other keys cannot be judged
    keys = _KEYS[kind]
    allowed = (*_COMMON, *keys) if kind is not TestKind.DRIFT else ("name", "kind", "limits", *keys)
    for key in raw:
        if key not in allowed:
            issues.append(ConfigIssue.unknown(f"{where}.{key}", raw[key], allowed))
    axis = None
    if kind is not TestKind.DRIFT:
        axis_text = raw.get("axis")
        axis = next((a for a in Axis if a.value == axis_text), None)
        if axis is None:
            issues.append(
                ConfigIssue(
                    f"{where}.axis", axis_text, "alpha or beta",
                    IssueKind.MISSING if axis_text is None else IssueKind.INVALID,
                )
            )  # fmt: skip
    values: dict[str, Any] = {}
    for key, spec in keys.items():
        if key not in raw:
            if spec.default is None:
                issues.append(ConfigIssue(f"{where}.{key}", None, spec.expected, IssueKind.MISSING))
            values[key] = spec.default
            continue
        value = spec.read(raw[key])
        if value is None:
            issues.append(ConfigIssue(f"{where}.{key}", raw[key], spec.expected))
        values[key] = value
    _check_across(kind, values, raw, where, issues)
    limits = _limits(kind, raw.get("limits"), f"{where}.limits", issues)
    if len(issues) > before:
        return None
    return AcceptanceTest(i, name, kind, axis, _BUILD[kind](**values), limits)


def _check_across(
    kind: TestKind, values: dict[str, Any], raw: dict[str, Any], where: str,
    issues: list[ConfigIssue],
) -> None:  # fmt: skip
    """What one key says of another (only where both are valid)."""
    if kind is TestKind.FREQUENCY_RESPONSE:
        at, frequencies = values["check_at_hz"], values["frequencies_hz"]
        if at and frequencies:
            for j, f in enumerate(at):
                if f not in frequencies:
                    issues.append(
                        ConfigIssue(
                            f"{where}.check_at_hz[{j}]", raw["check_at_hz"][j],
                            f"one of frequencies_hz ({', '.join(f'{x:g}' for x in frequencies)})",
                        )
                    )  # fmt: skip
        elif at == () and frequencies:
            values["check_at_hz"] = tuple(frequencies)
        if values["check_at_hz"] is None:
            values["check_at_hz"] = ()
    if kind is TestKind.DRIFT:
        settle, duration = values["settle_s"], values["duration_s"]
        if settle is not None and duration is not None and settle >= duration:
            issues.append(
                ConfigIssue(f"{where}.settle_s", raw.get("settle_s", settle),
                            f"a time under duration_s ({duration:g} s)")
            )  # fmt: skip


def _limits(kind: TestKind, raw: Any, where: str, issues: list[ConfigIssue]) -> tuple[Limit, ...]:
    figures = FIGURES[kind]
    names = [f"{b.value}_{f}" for f in figures for b in Bound]
    expected = f"a table of one or more of {', '.join(names)}"
    if raw is None:
        issues.append(ConfigIssue(where, None, expected, IssueKind.MISSING))
        return ()
    if not isinstance(raw, dict) or not raw:
        issues.append(ConfigIssue(where, raw, expected))
        return ()
    limits = []
    for key, value in raw.items():
        bound_text, _, figure = str(key).partition("_")
        bound = next((b for b in Bound if b.value == bound_text), None)
        if bound is None or figure not in figures:
            issues.append(ConfigIssue.unknown(f"{where}.{key}", value, names))
            continue
        if not _is_number(value):
            unit = figures[figure].unit
            issues.append(ConfigIssue(f"{where}.{key}", value, f"a number ({unit})"))
            continue
        limits.append(Limit(figure, bound, float(value), f"{where}.{key}"))
    return tuple(limits)
