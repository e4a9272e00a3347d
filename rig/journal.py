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

A line is told apart by the first of the kinds' key fields it has, in the order of
`_EVENT_FIELDS` (the end line has a `lost` field too, so `end` comes before `lost`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

JOURNAL_VERSION = 1


@dataclass(frozen=True, slots=True)
class Header:
    """The first line: what the controller was (its config, the run's kind, ...)."""

    can_log: str  # the log's file name
    fields: Mapping[str, Any] = field(default_factory=dict)  # run, config, config_hash, ...
    version: int = JOURNAL_VERSION

    def get(self, name: str, default: Any = None) -> Any:
        return self.fields.get(name, default)


@dataclass(frozen=True, slots=True)
class CycleMark:
    cycle: int  # the node's cycle count
    k: int  # its deadline's index
    t: float  # its time, s


@dataclass(frozen=True, slots=True)
class Call:
    """A call on the node between cycles (arm, target, program, start_checked, ...)."""

    after: int  # the cycles stepped before it
    cmd: str
    refusal: str | None
    details: Mapping[str, Any] = field(default_factory=dict)  # items, start, cause, ...


@dataclass(frozen=True, slots=True)
class FaultLatched:
    after: int
    t: float
    fault: str  # "KIND: cause"
    kind: str = ""
    reaction: str = ""


@dataclass(frozen=True, slots=True)
class SendFailed:
    send_failed: int  # the sends before it
    error: str = ""


@dataclass(frozen=True, slots=True)
class RecvFailed:
    recv_failed: int  # the sends before it
    error: str


@dataclass(frozen=True, slots=True)
class Lost:
    lost: int  # frames of a batch that could not be written
    after_frames: int  # frames written before it
    error: str


@dataclass(frozen=True, slots=True)
class Order:
    # (position in the file, place in the order the controller read and sent them)
    order: tuple[tuple[int, int], ...]


@dataclass(frozen=True, slots=True)
class Retimed:
    retimed: tuple[tuple[int, float], ...]  # (position in the file, the frame's own time)


@dataclass(frozen=True, slots=True)
class End:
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


def encode(event: Event) -> dict[str, Any]:
    """The event's line, as a JSON object (the journal's wire format)."""
    match event:
        case Header():
            return {"journal": event.version, "can_log": event.can_log, **event.fields}
        case CycleMark():
            return {"cycle": event.cycle, "k": event.k, "t": event.t}
        case Call():
            details = event.details
            return {"after": event.after, "cmd": event.cmd, **details, "refusal": event.refusal}
        case FaultLatched():
            return {
                "after": event.after, "t": event.t, "fault": event.fault,
                "kind": event.kind, "reaction": event.reaction,
            }  # fmt: skip
        case SendFailed():
            return {"send_failed": event.send_failed, "error": event.error}
        case RecvFailed():
            return {"recv_failed": event.recv_failed, "error": event.error}
        case Lost():
            return {"lost": event.lost, "after_frames": event.after_frames, "error": event.error}
        case Order():
            return {"order": [list(pair) for pair in event.order]}
        case Retimed():
            return {"retimed": [list(pair) for pair in event.retimed]}
        case End():
            return {
                "end": event.end, "frames": event.frames, "lost": event.lost,
                "restamped": event.restamped, "retimed": event.retimed,
                "journal_lost": event.journal_lost,
            }  # fmt: skip
    raise TypeError(f"not a journal event: {event!r}")


def decode_header(line: Mapping[str, Any]) -> Header:
    fields = {k: v for k, v in line.items() if k not in ("journal", "can_log")}
    return Header(str(line.get("can_log", "")), fields, int(line["journal"]))


def decode(line: Mapping[str, Any]) -> Event:
    """A line after the header, as its event; `problem(line)` must have said None."""
    kind = kind_of(line)
    if kind == "end":
        return End(
            str(line["end"]), int(line["frames"]), int(line.get("lost", 0)),
            int(line.get("restamped", 0)), int(line.get("retimed", 0)),
            int(line.get("journal_lost", 0)),
        )  # fmt: skip
    if kind == "send_failed":
        return SendFailed(int(line["send_failed"]), str(line.get("error", "")))
    if kind == "recv_failed":
        return RecvFailed(int(line["recv_failed"]), str(line["error"]))
    if kind == "lost":
        return Lost(int(line["lost"]), int(line["after_frames"]), str(line["error"]))
    if kind == "cycle":
        return CycleMark(int(line["cycle"]), int(line["k"]), float(line["t"]))
    if kind == "cmd":
        details = {k: v for k, v in line.items() if k not in ("after", "cmd", "refusal")}
        refusal = line.get("refusal")
        return Call(int(line["after"]), str(line["cmd"]), refusal, details)
    if kind == "fault":
        return FaultLatched(
            int(line["after"]), float(line["t"]), str(line["fault"]),
            str(line.get("kind", "")), str(line.get("reaction", "")),
        )  # fmt: skip
    if kind == "order":
        return Order(tuple((int(p), int(q)) for p, q in line["order"]))
    if kind == "retimed":
        return Retimed(tuple((int(p), float(t)) for p, t in line["retimed"]))
    raise ValueError(f"not a journal event: {dict(line)!r}")


# the kinds in the order they are told apart (the end line has a "lost" field too),
# and the fields each must have, with their types
_EVENT_FIELDS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "send_failed": {"send_failed": int},
    "recv_failed": {"recv_failed": int, "error": str},
    "end": {"end": str, "frames": int},
    "lost": {"lost": int, "after_frames": int, "error": str},
    "cycle": {"cycle": int, "k": int, "t": (int, float)},
    "cmd": {"after": int, "cmd": str},
    "fault": {"after": int, "fault": str, "t": (int, float)},
    "order": {"order": list},
    "retimed": {"retimed": list},
}
# the pairs of a list-valued event: [position, place] / [position, own timestamp]
_PAIR_KINDS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "order": (int, "[position, place] pairs of integers"),
    "retimed": ((int, float), "[position, timestamp] pairs of numbers"),
}
# fields a journal of an earlier version lacks: checked when present
_OPTIONAL_FIELDS: dict[str, dict[str, type]] = {
    "end": {"lost": int, "restamped": int, "retimed": int, "journal_lost": int},
}
# what a call must carry for the replay to repeat it
_COMMAND_FIELDS: dict[str, dict[str, type]] = {
    "program": {"items": list},
    "start_checked": {"items": list, "start": list},
    "internal_fault": {"cause": str},
}


def kind_of(line: Mapping[str, Any]) -> str | None:
    """The kind of a line after the header (a key of `_EVENT_FIELDS`), or None."""
    return next((k for k in _EVENT_FIELDS if k in line), None)


def problem(line: object) -> str | None:
    """Why a journal line after the header is not an event replay can use, or None."""
    if not isinstance(line, dict):
        return "expected a JSON object"
    kind = kind_of(line)
    if kind is None:
        return f"expected one of the fields {', '.join(_EVENT_FIELDS)}"
    fields = dict(_EVENT_FIELDS[kind])
    if kind == "cmd":
        fields.update(_COMMAND_FIELDS.get(str(line.get("cmd")), {}))
    optional = _OPTIONAL_FIELDS.get(kind, {})
    fields.update((name, kind_of_) for name, kind_of_ in optional.items() if name in line)
    for name, kind_of_ in fields.items():
        value = line.get(name)
        if not isinstance(value, kind_of_) or isinstance(value, bool):
            return f"{name!r}: expected {getattr(kind_of_, '__name__', 'a number')}, got {value!r}"
    if kind in _PAIR_KINDS:
        second, expected = _PAIR_KINDS[kind]
        for pair in line[kind]:
            if not (
                isinstance(pair, list) and len(pair) == 2
                and type(pair[0]) is int and pair[0] >= 0
                and isinstance(pair[1], second) and not isinstance(pair[1], bool)
            ):  # fmt: skip
                return f"{kind!r}: expected {expected}, got {pair!r}"
    return None
