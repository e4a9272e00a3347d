"""The state sample (`STATE_FIELDS`, its one definition, and `state_payload`, built
every cycle from a precomputed template) and the status message (`status_payload`)."""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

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

# Built by %-formatting one precomputed template, numbers with a fixed number of
# significant digits: '%.9g' costs a third of float's shortest repr (which json.dumps
# uses) on this machine; `rigctl bench telemetry` prints both. 9 digits resolve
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
