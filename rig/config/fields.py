"""What a configuration problem is (`ConfigIssue`, `ConfigError`) and how a schema
field states its unit and its check (the `_spec` metadata the loader reads)."""

from __future__ import annotations

import difflib
import enum
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any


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

    @classmethod
    def unknown(cls, key: str, value: Any, allowed: Iterable[str]) -> ConfigIssue:
        """`key` (dotted: its last part is the key as written) is not one of `allowed`:
        the issue lists them, and names the nearest when it looks like a typo. The one
        wording of an unknown key in every file the rig reads (its configuration,
        scenarios, campaigns, acceptance procedures)."""
        allowed = list(allowed)
        close = difflib.get_close_matches(str(key).rsplit(".", 1)[-1], allowed, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        return cls(key, value, f"one of {', '.join(allowed)}{hint}", IssueKind.UNKNOWN)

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


def _show(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "{...}"
    return str(value)
