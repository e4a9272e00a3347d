"""Command payloads: their form checked and parsed (`parse_empty`, `parse_target`,
`parse_program` into `rig.program`'s items, each error a `CommandError` naming the
field), the program's JSON written back (`program_items`) and the replies
(`reply_payload`).

One thing at this size: the command payloads' one parser; every program item kind's
body is a few lines of it, sharing its field readers (`_number`, `_angle`, `_whole`)
and its error form."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from rig.program import (
    ConeSweep,
    Hold,
    ProgramItem,
    Sine,
    SteppedSine,
    SweepSpacing,
    SweptSine,
    Target,
    Triangle,
)
from rig.telemetry.contract import SCHEMA_VERSION
from rig.telemetry.state import sanitize

MAX_ANGLE_RAD = 0.5 * math.pi  # |alpha|, |beta| and theta: a sanity bound, not the workspace
MAX_DWELL_S = 3600.0
MAX_TURNS = 10000.0
MAX_SINE_HZ = 1000.0  # a sanity bound: the trajectory limits refuse far lower ones
MAX_SINE_CYCLES = 1_000_000
_SINE_FIELDS = (
    "alpha_amplitude", "beta_amplitude", "frequency_hz", "cycles",
    "alpha_offset", "beta_offset", "alpha_phase", "beta_phase",
)  # fmt: skip
MAX_STEPPED_FREQUENCIES = 1000
_STEPPED_SINE_FIELDS = (
    "alpha_amplitude", "beta_amplitude", "frequencies_hz", "settling_cycles",
    "measuring_cycles", "alpha_offset", "beta_offset", "alpha_phase", "beta_phase",
)  # fmt: skip
MAX_SWEEP_S = 3600.0
_SWEPT_SINE_FIELDS = (
    "alpha_amplitude", "beta_amplitude", "start_frequency_hz", "end_frequency_hz",
    "duration_s", "spacing", "alpha_offset", "beta_offset", "alpha_phase", "beta_phase",
)  # fmt: skip
MAX_TRIANGLE_RATE = 100.0  # rad/s: a sanity bound, the velocity limit refuses far lower
_TRIANGLE_FIELDS = (
    "alpha_amplitude", "beta_amplitude", "rate", "cycles", "alpha_offset", "beta_offset",
)  # fmt: skip
MAX_PROGRAM_ITEMS = 10000  # the defaults of [commands] max_program_items, max_payload_bytes
MAX_COMMAND_BYTES = 1 << 20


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
        return json.dumps(sanitize(body), separators=(",", ":")).encode()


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
    """A program (see the module docstring) -> its `rig.program` items (Target, ConeSweep,
    Sine).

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
                for key, parse in _ITEM_PARSERS.items():
                    if key in item:
                        _object(item, at, (key,), (key,))
                        items.append(parse(item[key], f"{at}.{key}", max_angle_rad))
                        break
                else:
                    kinds = ", ".join(f"'{k}'" for k in ("target", "cone", *_ITEM_PARSERS))
                    raise _Invalid(at, f"{at}: expected one of {kinds}, got {_show(item)}")
        return items
    except _Invalid as exc:
        if where and exc.field is None:
            exc.field = where
        return _error(exc)
    except (OverflowError, ValueError) as exc:
        return CommandError(f"program: {exc}")


def _sine(value: Any, sw: str, max_angle_rad: float) -> Sine:
    """A program item's `{"sine": {...}}` body -> a `rig.program.Sine` (form only)."""
    c = _object(value, sw, _SINE_FIELDS, ("frequency_hz", "cycles"))
    amplitudes = _amplitudes(c, sw, max_angle_rad)
    f = _frequency(c, sw, "frequency_hz")
    n = _whole(c, sw, "cycles", 1, MAX_SINE_CYCLES)
    return Sine(*amplitudes, f, n, *_offsets(c, sw, max_angle_rad), *_phases(c, sw))


def _stepped_sine(value: Any, sw: str, max_angle_rad: float) -> SteppedSine:
    """A program item's `{"stepped_sine": {...}}` body -> a `rig.program.SteppedSine`
    (form only): its frequencies a JSON list (a TOML array) of 1 to
    MAX_STEPPED_FREQUENCIES numbers, each named by its index when bad."""
    c = _object(value, sw, _STEPPED_SINE_FIELDS, ("frequencies_hz", "measuring_cycles"))
    amplitudes = _amplitudes(c, sw, max_angle_rad)
    listed = c["frequencies_hz"]
    field = f"{sw}.frequencies_hz"
    if not isinstance(listed, list) or not 1 <= len(listed) <= MAX_STEPPED_FREQUENCIES:
        raise _Invalid(
            field,
            f"{field} = {_show(listed)}: expected a list of 1 to {MAX_STEPPED_FREQUENCIES}"
            " frequencies (Hz)",
        )
    freqs = tuple(
        _frequency({f"frequencies_hz[{k}]": f}, sw, f"frequencies_hz[{k}]")
        for k, f in enumerate(listed)
    )
    settling = _whole(c, sw, "settling_cycles", 0, MAX_SINE_CYCLES, default=0)
    measuring = _whole(c, sw, "measuring_cycles", 1, MAX_SINE_CYCLES)
    return SteppedSine(*amplitudes, freqs, settling, measuring,
                       *_offsets(c, sw, max_angle_rad), *_phases(c, sw))  # fmt: skip


def _swept_sine(value: Any, sw: str, max_angle_rad: float) -> SweptSine:
    """A program item's `{"swept_sine": {...}}` body -> a `rig.program.SweptSine` (form
    only); spacing "linear" (the default) or "logarithmic"."""
    required = ("start_frequency_hz", "end_frequency_hz", "duration_s")
    c = _object(value, sw, _SWEPT_SINE_FIELDS, required)
    amplitudes = _amplitudes(c, sw, max_angle_rad)
    f0 = _frequency(c, sw, "start_frequency_hz")
    f1 = _frequency(c, sw, "end_frequency_hz")
    duration = _number(c, sw, "duration_s", "s")
    if not 0.0 < duration <= MAX_SWEEP_S:
        raise _Invalid(
            f"{sw}.duration_s", f"{sw}.duration_s = {duration!r} s: outside (0, {MAX_SWEEP_S:g}] s"
        )
    spacing = c.get("spacing", SweepSpacing.LINEAR.value)
    names = [x.value for x in SweepSpacing]
    if not isinstance(spacing, str) or spacing not in names:
        raise _Invalid(
            f"{sw}.spacing",
            f"{sw}.spacing = {_show(spacing)}: expected one of {', '.join(map(repr, names))}",
        )
    return SweptSine(*amplitudes, f0, f1, duration, SweepSpacing(spacing),
                     *_offsets(c, sw, max_angle_rad), *_phases(c, sw))  # fmt: skip


def _triangle(value: Any, tw: str, max_angle_rad: float) -> Triangle:
    """A program item's `{"triangle": {...}}` body -> a `rig.program.Triangle` (form
    only)."""
    c = _object(value, tw, _TRIANGLE_FIELDS, ("rate", "cycles"))
    amplitudes = _amplitudes(c, tw, max_angle_rad)
    rate = _number(c, tw, "rate", "rad/s")
    if not 0.0 < rate <= MAX_TRIANGLE_RATE:
        raise _Invalid(
            f"{tw}.rate", f"{tw}.rate = {rate!r} rad/s: outside (0, {MAX_TRIANGLE_RATE:g}] rad/s"
        )
    n = _whole(c, tw, "cycles", 1, MAX_SINE_CYCLES)
    return Triangle(*amplitudes, rate, n, *_offsets(c, tw, max_angle_rad))


def _amplitudes(c: dict, sw: str, max_angle_rad: float) -> tuple[float, float]:
    amplitudes = []
    for name in ("alpha_amplitude", "beta_amplitude"):
        x = _number(c, sw, name, "rad", 0.0)
        if not 0.0 <= x <= max_angle_rad:
            raise _Invalid(
                f"{sw}.{name}", f"{sw}.{name} = {x!r} rad: outside [0, {max_angle_rad:.6g}] rad"
            )
        amplitudes.append(x)
    if amplitudes == [0.0, 0.0]:
        raise _Invalid(sw, f"{sw}: alpha_amplitude and beta_amplitude both 0 (or missing)")
    return amplitudes[0], amplitudes[1]


def _frequency(c: dict, sw: str, name: str) -> float:
    f = _number(c, sw, name, "Hz")
    if not 0.0 < f <= MAX_SINE_HZ:
        raise _Invalid(f"{sw}.{name}", f"{sw}.{name} = {f!r} Hz: outside (0, {MAX_SINE_HZ:g}] Hz")
    return f


def _whole(c: dict, sw: str, name: str, low: int, high: int, default: int | None = None) -> int:
    if default is not None and name not in c:
        return default
    n = _number(c, sw, name, "cycles")
    if not (n == int(n) and low <= n <= high):
        raise _Invalid(
            f"{sw}.{name}", f"{sw}.{name} = {n!r}: expected a whole number in [{low}, {high}]"
        )
    return int(n)


def _offsets(c: dict, sw: str, max_angle_rad: float) -> list[float]:
    return [_angle(c, sw, name, max_angle_rad) if name in c else 0.0
            for name in ("alpha_offset", "beta_offset")]  # fmt: skip


def _phases(c: dict, sw: str) -> list[float]:
    return [_number(c, sw, name, "rad", 0.0) for name in ("alpha_phase", "beta_phase")]


def _hold(value: Any, hw: str, max_angle_rad: float) -> Hold:
    """A program item's `{"hold": {...}}` body -> a `rig.program.Hold` (form only)."""
    c = _object(value, hw, ("alpha", "beta", "duration_s"), ("alpha", "beta", "duration_s"))
    alpha = _angle(c, hw, "alpha", max_angle_rad)
    beta = _angle(c, hw, "beta", max_angle_rad)
    duration = _number(c, hw, "duration_s", "s")
    if not 0.0 < duration <= MAX_DWELL_S:
        raise _Invalid(
            f"{hw}.duration_s", f"{hw}.duration_s = {duration!r} s: outside (0, {MAX_DWELL_S:g}] s"
        )
    return Hold(alpha, beta, duration)


# the items after target and cone: their payload key -> their body's parser
_ITEM_PARSERS = {
    "sine": _sine, "stepped_sine": _stepped_sine, "swept_sine": _swept_sine,
    "triangle": _triangle, "hold": _hold,
}  # fmt: skip


def program_items(items: Iterable[ProgramItem]) -> list[dict[str, Any]]:
    """Program items (`rig.program`'s Target / ConeSweep / Sine) as the JSON `parse_program`
    reads: parse_program(json.dumps(program_items(items))) gives them back exactly
    (floats round-trip through JSON's shortest repr)."""
    out: list[dict[str, Any]] = []
    for item in items:
        if isinstance(item, Sine):
            out.append(
                {"sine": {"alpha_amplitude": item.alpha_amplitude_rad,
                          "beta_amplitude": item.beta_amplitude_rad,
                          "frequency_hz": item.frequency_hz, "cycles": item.cycles,
                          "alpha_offset": item.alpha_offset_rad,
                          "beta_offset": item.beta_offset_rad,
                          "alpha_phase": item.alpha_phase_rad,
                          "beta_phase": item.beta_phase_rad}}
            )  # fmt: skip
        elif isinstance(item, SweptSine):
            out.append(
                {"swept_sine": {"alpha_amplitude": item.alpha_amplitude_rad,
                                "beta_amplitude": item.beta_amplitude_rad,
                                "start_frequency_hz": item.start_frequency_hz,
                                "end_frequency_hz": item.end_frequency_hz,
                                "duration_s": item.duration_s,
                                "spacing": item.spacing.value,
                                "alpha_offset": item.alpha_offset_rad,
                                "beta_offset": item.beta_offset_rad,
                                "alpha_phase": item.alpha_phase_rad,
                                "beta_phase": item.beta_phase_rad}}
            )  # fmt: skip
        elif isinstance(item, Triangle):
            out.append(
                {"triangle": {"alpha_amplitude": item.alpha_amplitude_rad,
                              "beta_amplitude": item.beta_amplitude_rad,
                              "rate": item.rate_rad_s, "cycles": item.cycles,
                              "alpha_offset": item.alpha_offset_rad,
                              "beta_offset": item.beta_offset_rad}}
            )  # fmt: skip
        elif isinstance(item, SteppedSine):
            out.append(
                {"stepped_sine": {"alpha_amplitude": item.alpha_amplitude_rad,
                                  "beta_amplitude": item.beta_amplitude_rad,
                                  "frequencies_hz": list(item.frequencies_hz),
                                  "settling_cycles": item.settling_cycles,
                                  "measuring_cycles": item.measuring_cycles,
                                  "alpha_offset": item.alpha_offset_rad,
                                  "beta_offset": item.beta_offset_rad,
                                  "alpha_phase": item.alpha_phase_rad,
                                  "beta_phase": item.beta_phase_rad}}
            )  # fmt: skip
        elif isinstance(item, Hold):
            out.append(
                {"hold": {"alpha": item.alpha_rad, "beta": item.beta_rad,
                          "duration_s": item.duration_s}}
            )  # fmt: skip
        elif isinstance(item, ConeSweep):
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
