"""Telemetry schema, key expressions and command payloads of the Zenoh contract (docs/design.md).

Pure: no zenoh import, nothing here talks to the network. `controller.zenoh_service`
serves what this module builds and parses.

Keys (`keys(rig_id)`, default rig id `tvc`)::

    rig/<id>/state        one sample per control cycle (or decimated)
    rig/<id>/status       mode, latched faults, timing; on change and at 1 Hz
    rig/<id>/alive        liveliness token while the controller runs
    rig/<id>/cmd/<name>   queryables: arm, disarm, estop, reset, target, program

Every payload is JSON (encoding `application/json`) and carries `"v"`, the schema
version (`SCHEMA_VERSION`). JSON has no NaN or infinity: a non-finite number in a
state sample is sent as `null` (a finite sample costs no check beyond one sum).

State sample (`state_payload`), SI units, pairs are `[alpha, beta]` or per actuator
`[1, 2]`; its fields are defined once, in `STATE_FIELDS`, which the recordings' JSON
Schema (`rig.recording.state_schema`) and the flight record's columns
(`controller.recorder`) follow::

    {"v": 1, "seq": 1234, "t": 1.234, "mode": "running", "segment": "0 move",
     "q_meas": [0.1, -0.05],        # rad, null for a missing sample
     "q_est": [..], "qd_est": [..], # rad, rad/s
     "q_ref": [..], "qd_ref": [..], # rad, rad/s
     "force": [..],                 # N, per actuator
     "spool": [..],                 # fraction of full opening, [-1, 1]
     "d": [..],                     # actuator lengths, m
     "faults": ["..."],             # names (reasons) of the latched faults
     "late_us": 12.5,               # this cycle's wake-up after its deadline, us
                                    # (null with no wall-clock deadline: lockstep)
     "compute_us": 410.0}           # this cycle's read..write in the controller, us

Commands (queries on `rig/<id>/cmd/<name>`, payload JSON; a `"v"` field is optional
in every command and, when given, must equal `SCHEMA_VERSION`):

- `arm`, `disarm`, `estop`, `reset`: empty payload or `{}` (`parse_empty`).
- `target`: `{"alpha": 0.1, "beta": -0.05}`, rad (`parse_target`: a `rig.program.Target`).
- `program`: a JSON list of items, or `{"v": 1, "items": [...]}` (`parse_program`: the
  `rig.program` items, `Target` and `ConeSweep`). An item is exactly one of::

      {"target": {"alpha": rad, "beta": rad}, "dwell_s": s}      # dwell_s optional, 0
      {"cone": {"theta": rad, "phi_rate": rad/s, "turns": n,     # phi_start optional, 0
                "phi_start": rad}}

  Example, a step, a 2 s dwell, then two turns of a 10 degree cone at 1 rad/s::

      [{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 2.0},
       {"cone": {"theta": 0.1745, "phi_rate": 1.0, "turns": 2}}]

Validation here is of form only: unknown or duplicate fields, wrong types (a bool is
not a number), NaN/inf (including the literals `NaN` and `Infinity` that Python's
json accepts, and overflows such as `1e999`), angles outside `MAX_ANGLE_RAD`, cone
parameters outside their domain. Each error is a `CommandError` naming the field (with
the program item's index) and the value. Workspace, path and limit checks are the
trajectory generator's: the loop replies with its refusal.
"""

from __future__ import annotations

import enum
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rig.program import ConeSweep, ProgramItem, Target

SCHEMA_VERSION = 1
KEY_ROOT = "rig"
DEFAULT_RIG_ID = "tvc"
COMMANDS = ("arm", "disarm", "estop", "reset", "target", "program")

MAX_ANGLE_RAD = 0.5 * math.pi  # |alpha|, |beta| and theta: a sanity bound, not the workspace
MAX_DWELL_S = 3600.0
MAX_TURNS = 10000.0
MAX_PROGRAM_ITEMS = 10000  # the defaults of [commands] max_program_items, max_payload_bytes
MAX_COMMAND_BYTES = 1 << 20

_FORBIDDEN_IN_ID = set("/*$?#")


# --- key expressions ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one rig, as strings."""

    rig_id: str
    prefix: str  # rig/<id>
    state: str
    status: str
    alive: str
    cmd_prefix: str  # rig/<id>/cmd
    arm: str
    disarm: str
    estop: str
    reset: str
    target: str
    program: str

    @property
    def commands(self) -> dict[str, str]:
        """Command name -> its key expression, for every command in COMMANDS."""
        return {name: getattr(self, name) for name in COMMANDS}


def keys(rig_id: str = DEFAULT_RIG_ID) -> Keys:
    """The key expressions under rig/<rig_id>/; rig_id must be one plain key chunk."""
    if not isinstance(rig_id, str) or not rig_id or _FORBIDDEN_IN_ID & set(rig_id):
        raise ValueError(
            f"rig id {rig_id!r}: expected a non-empty key chunk without '/', '*', '$', '?', '#'"
        )
    prefix = f"{KEY_ROOT}/{rig_id}"
    cmd = f"{prefix}/cmd"
    return Keys(
        rig_id=rig_id,
        prefix=prefix,
        state=f"{prefix}/state",
        status=f"{prefix}/status",
        alive=f"{prefix}/alive",
        cmd_prefix=cmd,
        **{name: f"{cmd}/{name}" for name in COMMANDS},
    )


# --- the state sample's fields ----------------------------------------------------

AXES = ("alpha", "beta")
"""The elements of an angle pair, in order."""
ACTUATORS = ("1", "2")
"""The elements of a per-actuator pair, in order."""
MODES = ("init", "idle", "armed", "running", "fault", "estop")
"""The controller's modes as the samples name them (`controller.safety.Mode`'s values)."""


class FieldKind(enum.Enum):
    """What a state field holds, in JSON."""

    INTEGER = "integer"
    NUMBER = "number"
    STRING = "string"
    STRINGS = "strings"  # a list of strings
    PAIR = "pair"  # two numbers: [alpha, beta] or per actuator [1, 2]


@dataclass(frozen=True, slots=True)
class StateField:
    """One field of the state sample: the definition the payload (`state_payload`), its
    JSON Schema (`rig.recording.state_schema`) and the flight record's columns
    (`controller.recorder`) follow.

    attribute: the `controller.service.CycleRecord` attribute it comes from (None: not
    from the record: the schema version, or the cycle's timing, given beside it).
    null: when it is (a pair: when an element is) null, or None when it never is; JSON
    has no NaN, so a number that is not finite is sent as null.
    """

    name: str
    kind: FieldKind
    meaning: str
    unit: str = ""
    attribute: str | None = None
    elements: tuple[str, ...] = ()
    null: str | None = None
    required: bool = True

    @property
    def columns(self) -> tuple[str, ...]:
        """Its name as flat columns: a pair's elements each `<name>_<element>`
        (`q_meas_alpha`, `force_1`), any other field its name."""
        if self.kind is FieldKind.PAIR:
            return tuple(f"{self.name}_{element}" for element in self.elements)
        return (self.name,)

    @property
    def description(self) -> str:
        """Meaning, elements, unit and when it is null, in one line."""
        text = self.meaning
        if self.elements:
            text += f" [{', '.join(self.elements)}]"
        if self.unit:
            text += f", {self.unit}"
        if self.null is not None:
            text += f"; null {self.null}"
        return text


_NOT_FINITE = "when not finite"
STATE_FIELDS: tuple[StateField, ...] = (
    StateField("v", FieldKind.INTEGER, f"schema version ({SCHEMA_VERSION})"),
    StateField(
        "seq", FieldKind.INTEGER, "cycle counter, from 1 at the controller's start, increasing",
        attribute="seq",
    ),
    # never null: the loop's time is k / rate (a null t is a broken sample)
    StateField("t", FieldKind.NUMBER, "controller time", "s", attribute="t_s"),
    StateField("mode", FieldKind.STRING, "mode: " + ", ".join(MODES), attribute="mode"),
    StateField(
        "segment", FieldKind.STRING,
        'program item and phase, e.g. "4 cone_sweep", or idle, hold, stop',
        attribute="segment", required=False,
    ),
    StateField(
        "q_meas", FieldKind.PAIR, "this cycle's measured angles", "rad", "q_meas", AXES,
        "when no valid sample arrived",
    ),
    StateField(
        "q_est", FieldKind.PAIR, "estimated angles (Kalman filter)", "rad", "q_est", AXES,
        _NOT_FINITE,
    ),
    StateField(
        "qd_est", FieldKind.PAIR, "estimated angular rates", "rad/s", "qd_est", AXES, _NOT_FINITE
    ),
    StateField(
        "q_ref", FieldKind.PAIR, "reference angles (the estimate when none is followed)",
        "rad", "q_ref", AXES, _NOT_FINITE,
    ),
    StateField(
        "qd_ref", FieldKind.PAIR, "reference angular rates", "rad/s", "qd_ref", AXES, _NOT_FINITE
    ),
    StateField(
        "force", FieldKind.PAIR, "demanded actuator forces", "N", "force_n", ACTUATORS,
        _NOT_FINITE,
    ),
    StateField(
        "spool", FieldKind.PAIR,
        "spool commands, fraction of full opening in [-1, 1] (0 when null)", "",
        "spool", ACTUATORS, _NOT_FINITE,
    ),
    StateField(
        "d", FieldKind.PAIR, "actuator lengths at the estimate", "m", "d_m", ACTUATORS,
        _NOT_FINITE,
    ),
    StateField("faults", FieldKind.STRINGS, 'the latched faults, "KIND: cause" each',
               attribute="faults"),
    StateField(
        "late_us", FieldKind.NUMBER, "this cycle's wake-up after its deadline", "us",
        null="when not measured (no wall-clock deadline: lockstep, replay)", required=False,
    ),
    StateField(
        "compute_us", FieldKind.NUMBER, "this cycle's read -> write in the controller", "us",
        null="when not measured", required=False,
    ),
)  # fmt: skip
"""The state sample's fields, in the order `state_payload` writes them."""

PAIR_FIELDS = tuple(f.name for f in STATE_FIELDS if f.kind is FieldKind.PAIR)
"""State fields that are pairs: [alpha, beta] or per actuator [1, 2]."""


def mode_name(mode: object) -> str:
    """A mode as the samples name it: an Enum's value (`running`), or the text given."""
    return str(getattr(mode, "value", mode))


# --- state and status payloads -----------------------------------------------------

# Built by %-formatting one precomputed template, numbers with a fixed number of
# significant digits: '%.9g' costs a third of float's shortest repr (which json.dumps
# uses) on this machine; `python3 -m rig.telemetry` prints both. 9 digits resolve
# 1e-10 rad at 0.1 rad and 1e-9 m on an actuator length; t gets 12 (1 us at 1e6 s);
# seq is exact. Non-finite numbers take a second template that formats each one.
NUMBER_FORMAT = "%.9g"
TIME_FORMAT = "%.12g"
TIMING_FORMAT = "%.6g"  # us: 0.1 us up to 10 s
_STATE_SKELETON = (
    '{"v":' + str(SCHEMA_VERSION) + ',"seq":%d,"t":{T},"mode":%s,"segment":%s,'
    '"q_meas":[%s,%s],"q_est":[{N},{N}],"qd_est":[{N},{N}],"q_ref":[{N},{N}],'
    '"qd_ref":[{N},{N}],"force":[{N},{N}],"spool":[{N},{N}],"d":[{N},{N}],"faults":%s,'
    '"late_us":%s,"compute_us":%s}'
)
_STATE_TEMPLATE = _STATE_SKELETON.replace("{T}", TIME_FORMAT).replace("{N}", NUMBER_FORMAT)
_STATE_TEMPLATE_CHECKED = _STATE_SKELETON.replace("{T}", "%s").replace("{N}", "%s")
_JSON_STRINGS: dict[object, str] = {}  # mode / segment -> its JSON string
_JSON_FAULTS: dict[tuple, str] = {}  # faults tuple -> its JSON list
_CACHE_LIMIT = 256
_NULL = "null"


def _json_string(value: object) -> str:
    cached = _JSON_STRINGS.get(value)
    if cached is None:
        if len(_JSON_STRINGS) >= _CACHE_LIMIT:
            _JSON_STRINGS.clear()
        cached = json.dumps(mode_name(value))
        _JSON_STRINGS[value] = cached
    return cached


def _json_faults(faults: tuple) -> str:
    cached = _JSON_FAULTS.get(faults)
    if cached is None:
        if len(_JSON_FAULTS) >= _CACHE_LIMIT:
            _JSON_FAULTS.clear()
        cached = json.dumps([str(f) for f in faults], separators=(",", ":"))
        _JSON_FAULTS[faults] = cached
    return cached


def _measured(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return _NULL
    return NUMBER_FORMAT % x


def _checked(x: float, fmt: str = NUMBER_FORMAT) -> str:
    return fmt % x if math.isfinite(x) else _NULL


def state_payload(record: Any, late_us: float = math.nan, compute_us: float = math.nan) -> bytes:
    """One state sample as JSON bytes, from a `controller.service.CycleRecord`.

    Duck-typed on the record's fields (seq, t_s, mode, segment, q_meas, q_est, qd_est,
    q_ref, qd_ref, force_n, spool, d_m, faults); mode may be an Enum (its value is
    sent) or a string. late_us / compute_us: the cycle's timing (us; NaN, sent as null,
    when not measured). Runs every cycle: mode, segment and faults strings are cached.
    """
    r = record
    qe, qde, qr, qdr = r.q_est, r.qd_est, r.q_ref, r.qd_ref
    f, s, d = r.force_n, r.spool, r.d_m
    t = r.t_s
    qm = r.q_meas
    values = (
        r.seq,
        t,
        _json_string(r.mode),
        _json_string(r.segment),
        _measured(qm[0]),
        _measured(qm[1]),
        qe[0], qe[1], qde[0], qde[1], qr[0], qr[1], qdr[0], qdr[1],
        f[0], f[1], s[0], s[1], d[0], d[1],
        _json_faults(r.faults),
        _checked(late_us, TIMING_FORMAT),
        _checked(compute_us, TIMING_FORMAT),
    )  # fmt: skip
    # one sum tells whether every number is finite (NaN and inf propagate; a sum that
    # overflows only takes the slow path, which checks each number)
    if math.isfinite(
        t + qe[0] + qe[1] + qde[0] + qde[1] + qr[0] + qr[1] + qdr[0] + qdr[1]
        + f[0] + f[1] + s[0] + s[1] + d[0] + d[1]
    ):  # fmt: skip
        return (_STATE_TEMPLATE % values).encode()
    values = (
        values[0], _checked(t, TIME_FORMAT), *values[2:6], *map(_checked, values[6:20]),
        *values[20:],
    )  # fmt: skip
    return (_STATE_TEMPLATE_CHECKED % values).encode()


def status_payload(
    mode: object,
    faults: tuple[str, ...] | list[str] = (),
    timing: Mapping[str, float] | None = None,
    **fields: Any,
) -> bytes:
    """The status message as JSON bytes: {"v", "mode", "faults", "timing", **fields}.

    mode: an Enum (its value is sent) or a string; faults: the latched faults' names;
    timing: loop statistics (e.g. {"cycles": n, "missed": n, "lateness_p99_us": x});
    fields: anything else JSON-serializable (e.g. rig_id, seq, t, armed). Non-finite
    numbers become null. Not for every cycle: on change and at the status period.
    """
    body: dict[str, Any] = {
        "v": SCHEMA_VERSION,
        "mode": mode_name(mode),
        "faults": [str(x) for x in faults],
        "timing": dict(timing) if timing is not None else {},
    }
    for name, value in fields.items():
        if name in body:
            raise ValueError(f"status field {name!r} is reserved")
        body[name] = value
    try:
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_sanitize(body), separators=(",", ":"), allow_nan=False).encode()


def _sanitize(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _sanitize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_sanitize(v) for v in value]
    return value


_REPLY_OK = b'{"v":%d,"ok":true}' % SCHEMA_VERSION
_REPLY_ERROR = b'{"v":%d,"ok":false}' % SCHEMA_VERSION


def reply_payload(ok: bool, **fields: Any) -> bytes:
    """A command reply: {"v": 1, "ok": ok, **fields} as JSON bytes (non-finite -> null)."""
    if not fields:
        return _REPLY_OK if ok else _REPLY_ERROR
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "ok": bool(ok)}
    body.update(fields)
    try:
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_sanitize(body), separators=(",", ":")).encode()


# --- command payloads --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CommandError:
    """Why a command payload was refused. field: where (e.g. 'program[2].cone.theta')."""

    reason: str
    field: str | None = None

    def __str__(self) -> str:
        return self.reason

    def payload(self) -> bytes:
        """The error reply's JSON body."""
        return reply_payload(False, error=self.reason, field=self.field)


class _Invalid(Exception):
    def __init__(self, field: str | None, reason: str) -> None:
        super().__init__(reason)
        self.field = field
        self.reason = reason


def _show(value: Any) -> str:
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Invalid(key, f"duplicate field {key!r}")
        out[key] = value
    return out


def _text(payload: bytes | bytearray | memoryview | str | None, max_bytes: int) -> str | None:
    """A payload's text (None: empty), refused beyond max_bytes or when not UTF-8."""
    if payload is None:
        return None
    if isinstance(payload, str):
        text = payload
    else:
        raw = bytes(payload)
        if len(raw) > max_bytes:
            raise _Invalid(
                None, f"payload of {len(raw)} bytes, more than max_payload_bytes = {max_bytes}"
            )
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _Invalid(None, f"payload is not UTF-8 text ({exc})") from None
    return text if text.strip() else None


def _load(
    payload: bytes | bytearray | memoryview | str | None, max_bytes: int = MAX_COMMAND_BYTES
) -> Any:
    """JSON from a payload; NaN/Infinity literals become floats, caught as not finite."""
    text = _text(payload, max_bytes)
    if text is None:
        return None
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise _Invalid(None, f"payload is not JSON: {exc}") from None
    except RecursionError:
        raise _Invalid(None, "payload is not JSON: nested too deeply") from None


_DECODER = json.JSONDecoder()
_WHOLE_ITEM = json.JSONDecoder(object_pairs_hook=_no_duplicates)
_ITEM_CHARS = 512  # a program item is ~60 characters; decoding this many is ~2 us
_SPACE = re.compile(r"[ \t\n\r]*")
_MAX_DEPTH = 64  # a program nests 3 deep: deeper is not a program


class _TooMany(Exception):
    """The program's list has more items than allowed (decoding stopped there)."""


def _program_values(text: str, max_items: int) -> tuple[Any, str]:
    """A program payload's JSON, and where its list sat ("" or "items").

    Decoded by a small recursive descent in which only short pieces go to json's C
    decoder: each item of the program's list whole if it ends within `_ITEM_CHARS`
    characters (one C call over at most that many), else piece by piece, scalars only
    (a number, a string, true, false, null): the GIL can change hands between any
    two. A single json.loads of a 1000-item program held it
    1.4 ms (of 10000 items, 15-24 ms; of a MiB, 32 ms), and the control loop's thread
    waited as long, wherever the parsing ran. The program's list stops being decoded at
    its (max_items + 1)-th item (_TooMany). Raises _Invalid (not JSON) like `_load`.
    """
    try:
        i = _SPACE.match(text).end()  # type: ignore[union-attr]
        top_list = text.startswith("[", i)
        value, i = _value(text, i, 0, max_items)
        if _SPACE.match(text, i).end() != len(text):  # type: ignore[union-attr]
            raise ValueError(f"extra data at {i}")
    except _TooMany:
        raise
    except RecursionError:
        raise _Invalid(None, "payload is not JSON: nested too deeply") from None
    except ValueError as exc:  # json.JSONDecodeError is one
        raise _Invalid(None, f"payload is not JSON: {exc}") from None
    return value, ("" if top_list or not isinstance(value, dict) else "items")


def _value(text: str, i: int, depth: int, max_items: int = -1) -> tuple[Any, int]:
    """The JSON value at text[i] (no leading space) and the index after it. max_items
    (-1: none) limits the items of the list at depth 0, or of the depth-0 object's
    "items": the program's list."""
    if depth > _MAX_DEPTH:
        raise ValueError("nested too deeply")
    if text.startswith("[", i):
        items: list[Any] = []
        i = _SPACE.match(text, i + 1).end()  # type: ignore[union-attr]
        if text.startswith("]", i):
            return items, i + 1
        while True:
            if 0 <= max_items <= len(items):
                raise _TooMany
            chunk = text[i : i + _ITEM_CHARS]
            try:  # the common case: an item short enough to decode in one short call
                value, length = _WHOLE_ITEM.raw_decode(chunk)
                if length == len(chunk) and i + length < len(text):
                    raise ValueError("cut by the chunk (a long number)")
                i += length
            except ValueError:  # longer, or not JSON: piece by piece, which says where
                value, i = _value(text, i, depth + 1)
            items.append(value)
            i = _SPACE.match(text, i).end()  # type: ignore[union-attr]
            if text.startswith(",", i):
                i = _SPACE.match(text, i + 1).end()  # type: ignore[union-attr]
            elif text.startswith("]", i):
                return items, i + 1
            else:
                raise ValueError(f"',' or ']' expected at {i}")
    if text.startswith("{", i):
        obj: dict[str, Any] = {}
        i = _SPACE.match(text, i + 1).end()  # type: ignore[union-attr]
        if text.startswith("}", i):
            return obj, i + 1
        while True:
            if not text.startswith('"', i):
                raise ValueError(f"a field name expected at {i}")
            key, i = _DECODER.raw_decode(text, i)
            i = _SPACE.match(text, i).end()  # type: ignore[union-attr]
            if not text.startswith(":", i):
                raise ValueError(f"':' expected at {i}")
            i = _SPACE.match(text, i + 1).end()  # type: ignore[union-attr]
            limit = max_items if depth == 0 and key == "items" else -1
            value, i = _value(text, i, depth + 1, limit)
            if key in obj:
                raise _Invalid(key, f"duplicate field {key!r}")
            obj[key] = value
            i = _SPACE.match(text, i).end()  # type: ignore[union-attr]
            if text.startswith(",", i):
                i = _SPACE.match(text, i + 1).end()  # type: ignore[union-attr]
            elif text.startswith("}", i):
                return obj, i + 1
            else:
                raise ValueError(f"',' or '}}' expected at {i}")
    return _DECODER.raw_decode(text, i)


def _object(value: Any, where: str, allowed: tuple[str, ...], required: tuple[str, ...]):
    label = where or "payload"
    if not isinstance(value, dict):
        raise _Invalid(where or None, f"{label}: expected a JSON object, got {_show(value)}")
    for name in value:
        if name not in allowed:
            raise _Invalid(
                _join(where, name),
                f"{label}: unknown field {name!r} (allowed: {', '.join(allowed)})",
            )
    for name in required:
        if name not in value:
            raise _Invalid(_join(where, name), f"{label}: missing field {name!r}")
    if "v" in value:
        v = value["v"]
        if type(v) is not int or v != SCHEMA_VERSION:
            raise _Invalid(
                _join(where, "v"),
                f"{_join(where, 'v')} = {_show(v)}: schema version {SCHEMA_VERSION} expected",
            )
    return value


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _number(obj: dict, where: str, name: str, unit: str, default: float | None = None) -> float:
    field = _join(where, name)
    if name not in obj:
        if default is None:
            raise _Invalid(field, f"{field}: missing ({unit})")
        return default
    value = obj[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Invalid(field, f"{field} = {_show(value)}: expected a number ({unit})")
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise _Invalid(field, f"{field} = {_show(value)}: not a finite number ({unit})")
    return x


def _angle(obj: dict, where: str, name: str, limit: float) -> float:
    x = _number(obj, where, name, "rad")
    if not abs(x) <= limit:
        field = _join(where, name)
        raise _Invalid(field, f"{field} = {x!r} rad: outside [-{limit:.6g}, {limit:.6g}] rad")
    return x


def _error(exc: _Invalid) -> CommandError:
    return CommandError(exc.reason, exc.field)


def named_reason(command: str, reason: str) -> str:
    """A parse error's reason as a command's refusal says it: the command named once
    (a program's reasons already start with "program")."""
    return reason if reason.startswith(command) else f"{command}: {reason}"


@dataclass(frozen=True, slots=True)
class RawMotion:
    """A target's or program's payload handed on unread (controller.zenoh_service, one
    over `parse_motion_up_to_bytes`), for the controller's checker process to parse
    with `parse_target` / `parse_program`."""

    payload: bytes


def parse_empty(payload: bytes | None, max_bytes: int = MAX_COMMAND_BYTES) -> CommandError | None:
    """arm, disarm, estop, reset: an empty payload, `{}` or `{"v": 1}`; else an error."""
    try:
        value = _load(payload, max_bytes)
        if value is not None:
            _object(value, "", ("v",), ())
    except _Invalid as exc:
        return _error(exc)
    except (OverflowError, ValueError) as exc:
        return CommandError(f"payload: {exc}")
    return None


def parse_target(
    payload: bytes | None,
    *,
    max_angle_rad: float = MAX_ANGLE_RAD,
    max_bytes: int = MAX_COMMAND_BYTES,
) -> Target | CommandError:
    """`{"alpha": rad, "beta": rad}` -> a `rig.program.Target` (no dwell) or a CommandError."""
    try:
        obj = _object(_load(payload, max_bytes), "", ("v", "alpha", "beta"), ("alpha", "beta"))
        return Target(_angle(obj, "", "alpha", max_angle_rad),
                      _angle(obj, "", "beta", max_angle_rad))  # fmt: skip
    except _Invalid as exc:
        return _error(exc)
    except (OverflowError, ValueError) as exc:
        return CommandError(f"payload: {exc}")


def parse_program(
    payload: bytes | None,
    *,
    max_angle_rad: float = MAX_ANGLE_RAD,
    max_items: int = MAX_PROGRAM_ITEMS,
    max_bytes: int = MAX_COMMAND_BYTES,
) -> list[ProgramItem] | CommandError:
    """A program (see the module docstring) -> its `rig.program` items (Target, ConeSweep).

    Errors name the item, e.g. `program[1].cone.turns = -1: not positive`. The service
    passes the limits of `[commands]`: a payload over max_bytes is refused unread, one of more
    than max_items items before any item is looked at. Decoded an item at a time
    (`_program_values`: never one long hold of the GIL).
    """
    where = ""
    try:
        text = _text(payload, max_bytes)
        try:
            value, where = (None, "") if text is None else _program_values(text, max_items)
        except _TooMany:
            raise _Invalid(
                None, f"program: more than max_program_items = {max_items} items"
            ) from None
        if where:
            value = _object(value, "", ("v", "items"), ("items",))["items"]
        if not isinstance(value, list):
            raise _Invalid(None, f"program: expected a JSON list of items, got {_show(value)}")
        if not value:
            raise _Invalid(None, "program: no items")
        items = []
        for i, item in enumerate(value):
            at = f"program[{i}]"
            if not isinstance(item, dict):
                raise _Invalid(at, f"{at}: expected an object, got {_show(item)}")
            if "target" in item:
                _object(item, at, ("target", "dwell_s"), ("target",))
                t = _object(item["target"], f"{at}.target", ("alpha", "beta"), ("alpha", "beta"))
                alpha = _angle(t, f"{at}.target", "alpha", max_angle_rad)
                beta = _angle(t, f"{at}.target", "beta", max_angle_rad)
                dwell = _number(item, at, "dwell_s", "s", 0.0)
                if not 0.0 <= dwell <= MAX_DWELL_S:
                    raise _Invalid(
                        f"{at}.dwell_s",
                        f"{at}.dwell_s = {dwell!r} s: outside [0, {MAX_DWELL_S:g}] s",
                    )
                items.append(Target(alpha, beta, dwell))
            elif "cone" in item:
                _object(item, at, ("cone",), ("cone",))
                cw = f"{at}.cone"
                c = _object(
                    item["cone"], cw, ("theta", "phi_rate", "turns", "phi_start"),
                    ("theta", "phi_rate", "turns"),
                )  # fmt: skip
                theta = _number(c, cw, "theta", "rad")
                if not 0.0 < theta < max_angle_rad:
                    raise _Invalid(
                        f"{cw}.theta",
                        f"{cw}.theta = {theta!r} rad: outside (0, {max_angle_rad:.6g}) rad",
                    )
                rate = _number(c, cw, "phi_rate", "rad/s")
                if rate == 0.0:
                    raise _Invalid(f"{cw}.phi_rate", f"{cw}.phi_rate = 0 rad/s: must not be 0")
                turns = _number(c, cw, "turns", "turns")
                if not 0.0 < turns <= MAX_TURNS:
                    raise _Invalid(
                        f"{cw}.turns", f"{cw}.turns = {turns!r}: outside (0, {MAX_TURNS:g}]"
                    )
                phi_start = _number(c, cw, "phi_start", "rad", 0.0)
                items.append(ConeSweep(theta, rate, turns, phi_start))
            else:
                raise _Invalid(at, f"{at}: expected a 'target' or a 'cone' item, got {_show(item)}")
        return items
    except _Invalid as exc:
        if where and exc.field is None:
            exc.field = where
        return _error(exc)
    except (OverflowError, ValueError) as exc:
        return CommandError(f"program: {exc}")


def program_items(items: Iterable[ProgramItem]) -> list[dict[str, Any]]:
    """Program items (`rig.program`'s Target / ConeSweep) as the JSON `parse_program`
    reads: parse_program(json.dumps(program_items(items))) gives them back exactly
    (floats round-trip through JSON's shortest repr)."""
    out: list[dict[str, Any]] = []
    for item in items:
        if isinstance(item, ConeSweep):
            out.append(
                {"cone": {"theta": item.theta_rad, "phi_rate": item.phi_rate_rad_s,
                          "turns": item.turns, "phi_start": item.phi_start_rad}}
            )  # fmt: skip
        else:
            out.append(
                {"target": {"alpha": item.alpha_rad, "beta": item.beta_rad},
                 "dwell_s": item.dwell_s}
            )  # fmt: skip
    return out


# --- cost ------------------------------------------------------------------------


def benchmark(number: int = 20000) -> dict[str, tuple[float, float, float]]:
    """state_payload against json.dumps of the same dict, us: (mean, p50, p99) per call.

    Printed by `python3 -m rig.telemetry`; never asserted (shared, noisy machines).
    """
    import enum
    import time
    from types import SimpleNamespace

    class _Mode(enum.Enum):
        RUNNING = "running"

    record = SimpleNamespace(
        seq=123456, t_s=123.456, mode=_Mode.RUNNING, segment="3 cone_sweep",
        q_meas=(0.1234567, -0.0456789), q_est=(0.12345678912, -0.0456789123),
        qd_est=(0.523456789, -1.23456789), q_ref=(0.1234, -0.0456), qd_ref=(0.52, -1.23),
        force_n=(18.2345678, -15.123456), spool=(0.123456, -0.0987654),
        d_m=(0.2481234567, 0.2479876543), faults=(),
    )  # fmt: skip

    def as_dict() -> bytes:
        r = record
        return json.dumps(
            {"v": SCHEMA_VERSION, "seq": r.seq, "t": r.t_s, "mode": r.mode.value,
             "segment": r.segment, "q_meas": r.q_meas, "q_est": r.q_est,
             "qd_est": r.qd_est, "q_ref": r.q_ref, "qd_ref": r.qd_ref, "force": r.force_n,
             "spool": r.spool, "d": r.d_m, "faults": r.faults},
            separators=(",", ":"),
        ).encode()  # fmt: skip

    def measure(call: Callable[[], object]) -> tuple[float, float, float]:
        clock = time.perf_counter_ns
        samples = []
        t0 = clock()
        for _ in range(number):
            call()
        mean = (clock() - t0) / number / 1e3
        for _ in range(number):
            a = clock()
            call()
            samples.append(clock() - a)
        samples.sort()
        return mean, samples[number // 2] / 1e3, samples[number * 99 // 100] / 1e3

    results = {
        "state_payload (template)": measure(lambda: state_payload(record)),
        "baseline: json.dumps of a dict": measure(as_dict),
        "baseline: empty call": measure(lambda: None),
    }
    record.q_meas = (None, 0.1)
    results["state_payload, a missing sample"] = measure(lambda: state_payload(record))
    record.q_est = (float("nan"), 0.1)
    results["state_payload, a NaN estimate"] = measure(lambda: state_payload(record))
    return results


if __name__ == "__main__":
    print(f"{'':34s} {'mean':>8s} {'p50':>8s} {'p99':>8s}  (us)")
    for name, (mean, p50, p99) in benchmark().items():
        print(f"{name:34s} {mean:8.2f} {p50:8.2f} {p99:8.2f}")
