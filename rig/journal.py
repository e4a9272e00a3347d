"""The replay journal's events: one frozen dataclass per kind, written and read here.

A CAN log's journal (`FILE.journal.jsonl`, rig/canlog.py) is one JSON object per line:
what the bus cannot show, so that `rigctl replay` can run the same controller again.
Every writer (the CAN log's thread, the controller's service, the bus wrapper) makes
one of these and `encode`s it; the reader `decode`s each line after `problem` found
nothing wrong with it. The wire format is the journal's, version `JOURNAL_VERSION`:

- `Header`, first, by the log: `{"journal": 1, "can_log": NAME, "run": …, "config": …,
  "config_hash": …}`;
- `CycleMark`, by the node, for a cycle off its predecessor's deadline and every
  1000th: `{"cycle": n, "k": deadline, "t": s}`;
- `Call`, by the node, for a call that changed (or could have changed) its state:
  `{"after": n, "cmd": NAME, …, "refusal": text or null}`;
- `FaultLatched`, by the node: `{"after": n, "t": s, "fault": text, "kind": …,
  "reaction": …}`;
- `SendFailed` and `RecvFailed`, by the bus wrapper: `{"send_failed": sends so far,
  "error": text}`, `{"recv_failed": …, "error": text}`;
- `Lost`, `Order` and `Retimed`, by the log's thread: `{"lost": frames, "after_frames":
  written before, "error": text}`, `{"order": [[position, place], …]}` (frames written
  ahead of their turn), `{"retimed": [[position, own timestamp], …]}`;
- `End`, last, by the log: `{"end": "closed", "frames": n, "lost": …, "restamped": …,
  "retimed": …, "journal_lost": …}`.

Each event's dataclass is its one definition: a line's keys are its fields' names (or
their `wire` names), in the fields' order (`rank` moves one ahead or behind); a `spread`
field's mapping is written inline; the fields without a default must be in a line, the
others are checked when present (an older journal lacks them), each against its type
hint. A line is told apart by the first of the kinds' `key` fields it has, in the order
of `_KINDS` (the end line has a `lost` field too, so `End` comes before `Lost`).
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

JOURNAL_VERSION = 1


def _wire(
    default: Any = dataclasses.MISSING,
    *,
    name: str | None = None,
    rank: int = 0,
    spread: bool = False,
    pairs: str | None = None,
) -> Any:
    """A field's place on the wire: `name` (default: the field's), `rank` (written
    before the fields of a higher rank: -1 first, 1 last), `spread` (a mapping written
    inline, its keys beside the fields'), `pairs` (a list of [position ≥ 0, value]
    pairs, described so in the line's problem)."""
    metadata = {"wire": name, "rank": rank, "spread": spread, "pairs": pairs}
    if spread:
        return field(default_factory=dict, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(frozen=True, slots=True)
class Header:
    """The first line: what the controller was (its config, the run's kind, ...)."""

    can_log: str  # the log's file name
    fields: Mapping[str, Any] = _wire(spread=True)  # run, config, config_hash, ...
    version: int = _wire(JOURNAL_VERSION, name="journal", rank=-1)

    def get(self, name: str, default: Any = None) -> Any:
        return self.fields.get(name, default)


@dataclass(frozen=True, slots=True)
class CycleMark:
    key: ClassVar[str] = "cycle"

    cycle: int  # the node's cycle count
    k: int  # its deadline's index
    t: float  # its time, s


@dataclass(frozen=True, slots=True)
class Call:
    """A call on the node between cycles (arm, target, program, start_checked, ...)."""

    key: ClassVar[str] = "cmd"

    after: int  # the cycles stepped before it
    cmd: str
    refusal: str | None = _wire(None, rank=1)  # written after the details
    details: Mapping[str, Any] = _wire(spread=True)  # items, start, cause, ...


@dataclass(frozen=True, slots=True)
class FaultLatched:
    key: ClassVar[str] = "fault"

    after: int
    t: float
    fault: str  # "KIND: cause"
    kind: str = ""
    reaction: str = ""


@dataclass(frozen=True, slots=True)
class SendFailed:
    key: ClassVar[str] = "send_failed"

    send_failed: int  # the sends before it
    error: str = ""


@dataclass(frozen=True, slots=True)
class RecvFailed:
    key: ClassVar[str] = "recv_failed"

    recv_failed: int  # the sends before it
    error: str


@dataclass(frozen=True, slots=True)
class Lost:
    key: ClassVar[str] = "lost"

    lost: int  # frames of a batch that could not be written
    after_frames: int  # frames written before it
    error: str


@dataclass(frozen=True, slots=True)
class Order:
    key: ClassVar[str] = "order"

    # (position in the file, place in the order the controller read and sent them)
    order: tuple[tuple[int, int], ...] = _wire(pairs="[position, place] pairs of integers")


@dataclass(frozen=True, slots=True)
class Retimed:
    key: ClassVar[str] = "retimed"

    # (position in the file, the frame's own time)
    retimed: tuple[tuple[int, float], ...] = _wire(pairs="[position, timestamp] pairs of numbers")


@dataclass(frozen=True, slots=True)
class End:
    key: ClassVar[str] = "end"

    end: str  # "closed"
    frames: int
    lost: int = 0
    restamped: int = 0
    retimed: int = 0
    journal_lost: int = 0


Event = (
    Header
    | CycleMark
    | Call
    | FaultLatched
    | SendFailed
    | RecvFailed
    | Lost
    | Order
    | Retimed
    | End
)

# the kinds after the header, in the order they are told apart (the end line has a
# "lost" field too)
_KINDS: tuple[type, ...] = (
    SendFailed, RecvFailed, End, Lost, CycleMark, Call, FaultLatched, Order, Retimed,
)  # fmt: skip
_KIND_BY_KEY: dict[str, type] = {kind.key: kind for kind in _KINDS}
# what a call must carry in its details for the replay to repeat it
_COMMAND_FIELDS: dict[str, dict[str, type]] = {
    "program": {"items": list},
    "start_checked": {"items": list, "start": list},
    "internal_fault": {"cause": str},
}


@dataclass(frozen=True, slots=True)
class _Field:
    """One field of an event as its line holds it, derived from the dataclass."""

    name: str  # the dataclass's
    wire: str  # the line's key
    accepts: type | tuple[type, ...]  # what isinstance takes (never a bool)
    convert: Any  # the JSON value to the field's (int, float, str, the pairs' tuple)
    required: bool  # no default: every line of the kind has it
    spread: bool
    pairs: str | None  # a list of pairs, and how its problem describes them
    pair_second: type | tuple[type, ...] = ()

    @property
    def expected(self) -> str:
        return _EXPECTED.get(self.accepts, "a number")


_EXPECTED: dict[Any, str] = {int: "int", str: "str", list: "list", (str, type(None)): "str or null"}
# a hint's scalar type: what JSON gives for it, and how it becomes the field's value
_SCALARS: dict[Any, tuple[type | tuple[type, ...], Any]] = {
    int: (int, int),
    float: ((int, float), float),
    str: (str, str),
}


def _accepts(hint: Any) -> tuple[type | tuple[type, ...], Any]:
    if hint in _SCALARS:
        return _SCALARS[hint]
    if isinstance(hint, types.UnionType) and type(None) in typing.get_args(hint):
        (inner,) = (arg for arg in typing.get_args(hint) if arg is not type(None))
        return (_SCALARS[inner][0], type(None)), lambda value: value
    raise TypeError(f"no journal encoding for the type {hint!r}")


@functools.cache
def _fields(kind: type) -> tuple[_Field, ...]:
    """The event class's fields in the order its line writes them."""
    hints = typing.get_type_hints(kind)
    out = []
    for f in dataclasses.fields(kind):
        meta, hint = f.metadata, hints[f.name]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        common = {"name": f.name, "wire": meta.get("wire") or f.name, "required": required}
        if meta.get("spread"):
            out.append(_Field(**common, accepts=dict, convert=dict, spread=True, pairs=None))
        elif meta.get("pairs"):
            pair_hint = typing.get_args(hint)[0]  # tuple[tuple[int, X], ...]: tuple[int, X]
            first, second = typing.get_args(pair_hint)
            second_accepts, second_convert = _accepts(second)
            first_convert = _accepts(first)[1]

            def convert(pairs: Any, a: Any = first_convert, b: Any = second_convert) -> Any:
                return tuple((a(p), b(q)) for p, q in pairs)

            out.append(
                _Field(
                    **common, accepts=list, convert=convert, spread=False,
                    pairs=meta["pairs"], pair_second=second_accepts,
                )
            )  # fmt: skip
        else:
            accepts, convert = _accepts(hint)
            out.append(_Field(**common, accepts=accepts, convert=convert, spread=False, pairs=None))
    ranks = {f.name: f.metadata.get("rank", 0) for f in dataclasses.fields(kind)}
    return tuple(sorted(out, key=lambda f: ranks[f.name]))


def _own_keys(kind: type) -> frozenset[str]:
    return frozenset(f.wire for f in _fields(kind) if not f.spread)


def encode(event: Event) -> dict[str, Any]:
    """The event's line, as a JSON object (the journal's wire format)."""
    if type(event) not in (Header, *_KINDS):
        raise TypeError(f"not a journal event: {event!r}")
    line: dict[str, Any] = {}
    for f in _fields(type(event)):
        value = getattr(event, f.name)
        if f.spread:
            line.update(value)
        elif f.pairs is not None:
            line[f.wire] = [list(pair) for pair in value]
        else:
            line[f.wire] = value
    return line


def _decode_as(kind: type, line: Mapping[str, Any]) -> Any:
    own = _own_keys(kind)
    values: dict[str, Any] = {}
    for f in _fields(kind):
        if f.spread:
            values[f.name] = {k: v for k, v in line.items() if k not in own}
        elif f.wire in line:
            values[f.name] = f.convert(line[f.wire])
    return kind(**values)


def decode_header(line: Mapping[str, Any]) -> Header:
    return _decode_as(Header, {"can_log": "", **line})  # (a header without a log's name)


def decode(line: Mapping[str, Any]) -> Event:
    """A line after the header, as its event; `problem(line)` must have said None."""
    kind = kind_of(line)
    if kind is None:
        raise ValueError(f"not a journal event: {dict(line)!r}")
    return _decode_as(_KIND_BY_KEY[kind], line)


def kind_of(line: Mapping[str, Any]) -> str | None:
    """The kind of a line after the header (its event class's `key`), or None."""
    return next((kind.key for kind in _KINDS if kind.key in line), None)


def problem(line: object) -> str | None:
    """Why a journal line after the header is not an event replay can use, or None."""
    if not isinstance(line, dict):
        return "expected a JSON object"
    key = kind_of(line)
    if key is None:
        return f"expected one of the fields {', '.join(kind.key for kind in _KINDS)}"
    for f in _fields(_KIND_BY_KEY[key]):
        if f.spread or (not f.required and f.wire not in line):
            continue
        value = line.get(f.wire)
        if not isinstance(value, f.accepts) or isinstance(value, bool):
            return f"{f.wire!r}: expected {f.expected}, got {value!r}"
        if f.pairs is not None and (bad := _bad_pair(value, f.pair_second)) is not None:
            return f"{f.wire!r}: expected {f.pairs}, got {bad!r}"
    if key == Call.key:
        for name, accepts in _COMMAND_FIELDS.get(str(line.get("cmd")), {}).items():
            value = line.get(name)
            if not isinstance(value, accepts) or isinstance(value, bool):
                return f"{name!r}: expected {_EXPECTED[accepts]}, got {value!r}"
    return None


def _bad_pair(pairs: list, second: type | tuple[type, ...]) -> object | None:
    """The first item of `pairs` that is not [position ≥ 0, value of `second`]."""
    for pair in pairs:
        if not (
            isinstance(pair, list) and len(pair) == 2
            and type(pair[0]) is int and pair[0] >= 0
            and isinstance(pair[1], second) and not isinstance(pair[1], bool)
        ):  # fmt: skip
            return pair
    return None
