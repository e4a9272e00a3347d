"""The recording's format: its constants (encodings, schema and metadata names, chunk
size) and the JSON Schemas of its channels, the state's derived from
`rig.telemetry.STATE_FIELDS`."""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any

from rig import telemetry

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
STATE_SCHEMA_NAME = "rig.State"
STATUS_SCHEMA_NAME = "rig.Status"
ALIVE_SCHEMA_NAME = "rig.Alive"
OTHER_SCHEMA_NAME = "rig.Message"
METADATA_NAME = "rig"
MODES = telemetry.MODES
# what a killed recorder can lose: the open chunk. 64 KB is ~0.2 s of 1 kHz state
# (~340 bytes a sample); zstd compresses it as well as 256 KB chunks (ratio ~4)
CHUNK_SIZE = 64 * 1024
MAX_CHUNK_AGE_S = 1.0  # a chunk that fills slowly (status, liveliness) ends at this age
RECOVERY_METADATA_NAME = "rig.recovery"
SEQUENCE_MODULUS = 2**32  # MCAP's sequence field is a uint32

PAIR_FIELDS = telemetry.PAIR_FIELDS
"""State fields that are pairs: [alpha, beta] or per actuator [1, 2]."""

_NULL_NOTE = "; null when not finite"
_NULLABLE_COMMENT = (
    "Fields that may be null are under patternProperties (each its exact name): there"
    " JSON Schema validates them as a type or null, and Foxglove's reader, which reads"
    " properties only and refuses a field with a list of types, passes them over."
)


# --- schemas ------------------------------------------------------------------------


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _integer(description: str) -> dict[str, Any]:
    return {"type": "integer", "description": description}


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    """`schema` (of one type) that also takes null: `_object` puts it where Foxglove's
    reader does not look (see _NULLABLE_COMMENT)."""
    return {**schema, "type": [schema["type"], "null"]}


def _pair(description: str, nullable: bool = True) -> dict[str, Any]:
    """Two numbers. Their types are in prefixItems (a number, or null too when
    nullable): what JSON Schema validates them by. "items" applies to elements past
    those two, of which there are none (maxItems); it is there for Foxglove's reader,
    which takes an array's element type from it and knows no prefixItems."""
    element = {"type": ["number", "null"]} if nullable else {"type": "number"}
    return {
        "type": "array",
        "prefixItems": [element, element],
        "items": {"type": "number"},
        "minItems": 2,
        "maxItems": 2,
        "description": description,
    }


def _strings(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "string"}, "description": description}


def _object(
    title: str,
    description: str,
    properties: Mapping[str, Any],
    required: Iterable[str] = (),
    *,
    root: bool = False,
) -> dict[str, Any]:
    """An object's schema; a property of more than one type (`_nullable`) goes to
    patternProperties, under its exact name (see _NULLABLE_COMMENT)."""
    schema: dict[str, Any] = {}
    if root:
        schema["$schema"] = SCHEMA_DIALECT
        schema["$id"] = f"urn:rig:schema:{title}:v{telemetry.SCHEMA_VERSION}"
    typed = {name: sub for name, sub in properties.items() if isinstance(sub["type"], str)}
    nullable = {name: sub for name, sub in properties.items() if name not in typed}
    schema.update(
        title=title,
        description=description,
        type="object",
        properties=typed,
        # extended, never renamed (docs/design.md): a newer controller's extra fields are fine
        additionalProperties=True,
    )
    if nullable:
        schema["$comment"] = _NULLABLE_COMMENT
        schema["patternProperties"] = {
            f"^{re.escape(name)}$": sub for name, sub in nullable.items()
        }
    required = list(required)
    if required:
        schema["required"] = required
    return schema


_JSON_TYPES = {
    telemetry.FieldKind.INTEGER: "integer",
    telemetry.FieldKind.NUMBER: "number",
    telemetry.FieldKind.STRING: "string",
}


def _state_field_schema(spec: telemetry.StateField) -> dict[str, Any]:
    nullable = spec.null is not None
    if spec.kind is telemetry.FieldKind.PAIR:
        return _pair(spec.description, nullable)
    if spec.kind is telemetry.FieldKind.STRINGS:
        schema = _strings(spec.description)
    else:
        schema = {"type": _JSON_TYPES[spec.kind], "description": spec.description}
    return _nullable(schema) if nullable else schema


def state_schema() -> dict[str, Any]:
    """JSON Schema of a state sample, from its definition (`rig.telemetry.STATE_FIELDS`:
    what `state_payload` writes), units in the descriptions."""
    return _object(
        STATE_SCHEMA_NAME,
        "One control cycle of the TVC rig's controller, SI units; pairs are [alpha, beta]"
        " or per actuator [1, 2]. JSON has no NaN: each field's description says when it"
        " is null.",
        {spec.name: _state_field_schema(spec) for spec in telemetry.STATE_FIELDS},
        (spec.name for spec in telemetry.STATE_FIELDS if spec.required),
        root=True,
    )


def status_schema() -> dict[str, Any]:
    """JSON Schema of a status message (`rig.telemetry.status_payload`)."""
    timing = _object(
        "timing",
        "loop timing statistics since the start (empty in lockstep)",
        {
            "cycles": _integer("cycles run"),
            "missed": _integer("deadlines missed"),
            "longest_miss_run": _integer("most deadlines missed in a row"),
            # null before the first cycle, or when not finite
            **{
                name: _nullable(_number(text + _NULL_NOTE))
                for name, text in (
                    ("lateness_p50_us", "median wake-up lateness, us"),
                    ("lateness_p99_us", "99th percentile wake-up lateness, us"),
                    ("compute_p50_us", "median cycle compute time, us"),
                    ("compute_p99_us", "99th percentile cycle compute time, us"),
                    ("compute_max_us", "longest cycle compute time, us"),
                )
            },
        },
    )
    counters = _object(
        "counters",
        "estimator and bus counts since the start",
        {
            name: _integer(text)
            for name, text in (
                ("fused", "transducer samples fused by the estimator"),
                ("outliers_rejected", "samples rejected as outliers"),
                ("predict_only_cycles", "cycles with no sample fused (prediction only)"),
                ("reacquired", "times the estimate was reacquired"),
                ("bad_frames", "CAN frames that failed to decode"),
                ("frames_rejected", "CAN frames rejected by the E2E checks"),
                ("frames_lost", "CAN frames lost (alive counter jumps)"),
                ("late_samples_used", "samples used one SYNC late"),
                ("e2e_errors", "E2E errors (CRC, length, range, repeated counter)"),
                ("bus_errors", "bus errors (error frames, malformed lines, failed sends)"),
                ("link_errors", "reads of the bus that failed (cycles with the link lost)"),
                ("foreign_frames", "SYNCs and valve commands another node sent"),
            )
        },
    )
    bus = _object(
        "bus",
        "the CAN link as the last cycle found it",
        {
            "link": {"type": "string", "description": "up, or lost"},
            "link_error": _nullable(
                {"type": "string", "description": "the failed read's error; null while up"}
            ),
        },
    )
    failed = _object(
        "flight record not written",
        "a flight record the recorder could not write",
        {
            "path": {"type": "string", "description": "where it was to be written"},
            "error": {"type": "string", "description": "why it was not"},
        },
    )
    evidence = _object(
        "evidence",
        "what went wrong with the run's evidence, when it did",
        {
            "flight_records_failed": {
                "type": "array",
                "items": failed,
                "description": "the last 5 flight records that could not be written",
            },
            "can_log": _object(
                "can_log",
                "the CAN log (rigctl run --can-log)",
                {
                    "path": {"type": "string", "description": "the log's file"},
                    "frames": _integer("frames written"),
                    "lost": _integer("frames lost to write errors"),
                    "errors": _integer("write errors said so far"),
                    "first_error": _nullable(
                        {"type": "string", "description": "the first; null when none"}
                    ),
                },
            ),
        },
    )
    return _object(
        STATUS_SCHEMA_NAME,
        "The TVC rig controller's status: on change of mode, faults or stop, after every"
        " command, and every status period. JSON has no NaN: the figures that may not be"
        " finite (the timing's) are null then, and the texts that may be absent null too.",
        {
            "v": _integer(f"schema version ({telemetry.SCHEMA_VERSION})"),
            "mode": {"type": "string", "description": "mode: " + ", ".join(MODES)},
            "faults": _strings('the latched faults, "KIND: cause" each'),
            "timing": timing,
            "rig_id": {"type": "string", "description": "the rig id (key chunk of rig/<id>/)"},
            "seq": _integer("seq of the last cycle"),
            "t": _number("controller time of the last cycle, s"),
            "stopping": {"type": "boolean", "description": "a jerk-limited stop is running"},
            "faults_since_start": _strings("the last 20 faults latched since the start"),
            "counters": counters,
            "flight_records": _strings("paths of the last 5 flight records written"),
            "bus": bus,
            "evidence": evidence,
        },
        ("v", "mode", "faults", "timing"),
        root=True,
    )


def alive_schema() -> dict[str, Any]:
    """JSON Schema of a liveliness event (written by the recorder, not sent by the rig)."""
    return _object(
        ALIVE_SCHEMA_NAME,
        "The controller's liveliness token rig/<id>/alive, as the recorder saw it: true"
        " when it appeared (or was there when recording started), false when withdrawn"
        " (the controller stopped, or the connection to it was lost).",
        {"alive": {"type": "boolean", "description": "the token is held"}},
        ("alive",),
        root=True,
    )


def other_schema() -> dict[str, Any]:
    """A permissive schema for any other JSON object under rig/<id>/."""
    return _object(
        OTHER_SCHEMA_NAME,
        "A JSON object published under rig/<id>/ that this recorder has no schema for.",
        {},
        root=True,
    )
