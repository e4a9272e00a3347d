"""The state sample (`STATE_FIELDS`, its one definition, and `state_payload`, built
every cycle by orjson, held to `state_body` and json.dumps) and the status message
(`status_payload`)."""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import orjson

from rig.modes import Mode
from rig.telemetry.contract import SCHEMA_VERSION

AXES = ("alpha", "beta")
"""The elements of an angle pair, in order."""
ACTUATORS = ("1", "2")
"""The elements of a per-actuator pair, in order."""
MODES = tuple(mode.value for mode in Mode)
"""The controller's modes as the samples name them (`rig.modes.Mode`'s values)."""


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

# One orjson.dumps of a dict the record fills: ~2 us a sample on this host, against
# ~5.5 for one %-template with 9-digit numbers (what this replaced) and ~13 for
# json.dumps of the same dict (`rigctl bench telemetry`). What it writes is what
# json.dumps writes of `state_body` (the reference, which tests hold it to), parsed:
# each float is its shortest repr, so the receiver parses back the very float sent
# (only the spelling of an exponent differs, 1e-05 as 0.00001); a NaN or an infinity
# is null (the schema's "null when not finite"), None is null, a tuple a list, an Enum
# its value; text is UTF-8 where json.dumps writes \u escapes. A value it refuses (a
# type it does not know) takes json.dumps of `state_body`, which converts everything.
_dumps = orjson.dumps
_NUMPY = orjson.OPT_SERIALIZE_NUMPY  # numpy floats and arrays, as Python's
_MODE_TYPE = Mode


def _number(x: Any) -> float | None:
    """A JSON number: a finite float, or None (null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def state_body(record: Any, late_us: float = math.nan, compute_us: float = math.nan) -> dict:
    """The state sample as plain JSON values, from `STATE_FIELDS` (the reference that
    `state_payload` writes: the same keys in the same order, the same values parsed)."""
    timing = {"late_us": late_us, "compute_us": compute_us}
    body: dict[str, Any] = {}
    for spec in STATE_FIELDS:
        if spec.attribute is None:
            value = SCHEMA_VERSION if spec.name == "v" else timing[spec.name]
        else:
            value = getattr(record, spec.attribute)
        kind = spec.kind
        if kind is FieldKind.PAIR:
            body[spec.name] = [_number(value[0]), _number(value[1])]
        elif kind is FieldKind.NUMBER:
            body[spec.name] = _number(value)
        elif kind is FieldKind.STRING:
            body[spec.name] = mode_name(value)
        elif kind is FieldKind.STRINGS:
            body[spec.name] = [str(x) for x in value]
        else:
            body[spec.name] = int(value)
    return body


def state_payload(record: Any, late_us: float = math.nan, compute_us: float = math.nan) -> bytes:
    """One state sample as JSON bytes, from a `controller.service.CycleRecord`.

    Duck-typed on the record's fields (seq, t_s, mode, segment, q_meas, q_est, qd_est,
    q_ref, qd_ref, force_n, spool, d_m, faults); mode may be an Enum (its value is
    sent) or a string. late_us / compute_us: the cycle's timing (us; NaN, sent as null,
    when not measured). Runs every cycle: one orjson call (see above).
    """
    r = record
    mode = r.mode
    segment = r.segment
    # what orjson would write otherwise than mode_name (an int Enum, None, an object)
    # goes the reference's way; a Mode and a str are what the loop sends
    if (type(mode) is _MODE_TYPE or type(mode) is str) and type(segment) is str:
        try:
            return _dumps(
                {
                    "v": SCHEMA_VERSION,
                    "seq": r.seq,
                    "t": r.t_s,
                    "mode": mode,
                    "segment": segment,
                    "q_meas": r.q_meas,
                    "q_est": r.q_est,
                    "qd_est": r.qd_est,
                    "q_ref": r.q_ref,
                    "qd_ref": r.qd_ref,
                    "force": r.force_n,
                    "spool": r.spool,
                    "d": r.d_m,
                    "faults": r.faults,
                    "late_us": late_us,
                    "compute_us": compute_us,
                },
                option=_NUMPY,
            )
        except TypeError:  # orjson.JSONEncodeError: a value of a type it does not take
            pass
    body = state_body(record, late_us, compute_us)
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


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
        return json.dumps(sanitize(body), separators=(",", ":"), allow_nan=False).encode()


def sanitize(value: Any) -> Any:
    """A JSON body's non-finite floats as None (null), everywhere in it."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: sanitize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [sanitize(v) for v in value]
    return value
