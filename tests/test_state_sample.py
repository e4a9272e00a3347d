"""The monitor's reading of a state sample (rig/cli/monitor_feed.StateSample) against
the state sample's one definition (rig.telemetry.STATE_FIELDS), as the JSON payload,
the MCAP schema and the flight record's columns are held to it (tests/test_telemetry.py,
tests/test_recording.py, tests/test_recorder.py): the same fields, in the same order
(the wire's `v` aside: the monitor reads a sample, not its version), and a payload the
controller writes read back field for field."""

from __future__ import annotations

import dataclasses
import json

import pytest

from rig import telemetry
from rig.cli.monitor_feed import StateSample
from tests.test_telemetry import _record


def test_the_monitors_sample_has_the_definitions_fields():
    names = [f.name for f in telemetry.STATE_FIELDS if f.name != "v"]
    assert [f.name for f in dataclasses.fields(StateSample)] == names


def test_the_monitor_reads_what_the_controller_writes():
    record = _record(q_meas=(None, -0.05))
    body = json.loads(telemetry.state_payload(record, 1.5, 2.5))
    sample = StateSample.from_json(body)
    for spec in telemetry.STATE_FIELDS:
        if spec.name == "v":
            continue
        got, sent = getattr(sample, spec.name), body[spec.name]
        if spec.kind is telemetry.FieldKind.PAIR or spec.kind is telemetry.FieldKind.STRINGS:
            assert list(got) == sent, spec.name
        else:
            assert got == sent, spec.name


def test_every_derived_schema_is_the_definitions():
    """One place holds all of them to STATE_FIELDS: the MCAP JSON Schema has its fields
    in its order, required as it says, a pair as two numbers, nullable exactly where
    the definition says when it is null, its unit in the description; the flight
    record's columns are its fields flattened (pairs as <name>_<element>, in order,
    with the mode, segment and faults as codes and a count); a payload the controller
    writes validates, and a null where the definition allows none does not."""
    import jsonschema

    from controller.flight_record import COLUMNS, NOT_RECORDED
    from rig.recording import state_schema

    schema = state_schema()
    fields = telemetry.STATE_FIELDS
    # a scalar that may be null sits in patternProperties, under ^its exact name$
    # (Foxglove's schema reader takes one type per property: rig.recording.schemas)
    props = dict(schema["properties"])
    props |= {k[1:-1]: v for k, v in schema.get("patternProperties", {}).items()}
    assert sorted(props) == sorted(f.name for f in fields)
    assert [n for n in schema["properties"]] == [
        f.name for f in fields if f.name in schema["properties"]
    ]
    assert set(schema["required"]) == {f.name for f in fields if f.required}
    for spec in fields:
        prop = props[spec.name]
        assert spec.description in _descriptions(prop), spec.name  # meaning, unit, null
        nulls = '"null"' in json.dumps(prop)
        assert nulls == (spec.null is not None), f"{spec.name}: nullable {nulls}"
        if spec.kind is telemetry.FieldKind.PAIR:
            assert prop["minItems"] == prop["maxItems"] == 2, spec.name
    own = {"mode": ["mode_code"], "segment": ["segment_code"], "faults": ["n_faults"]}
    flattened = [
        c for f in fields if f.name not in NOT_RECORDED for c in own.get(f.name, f.columns)
    ]
    assert [name for name, _, _, _ in COLUMNS] == flattened
    units = {c: f.unit for f in fields for c in f.columns}
    assert all(unit == units.get(name, "") for name, _, unit, _ in COLUMNS)

    body = json.loads(telemetry.state_payload(_record(q_meas=(None, -0.05)), 1.5, 2.5))
    jsonschema.validate(body, schema)
    never_null = next(
        f.name for f in fields if f.null is None and f.kind is telemetry.FieldKind.NUMBER
    )
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**body, never_null: None}, schema)


def _descriptions(schema: object) -> list[str]:
    """Every description in a (sub)schema."""
    if isinstance(schema, dict):
        own = [schema["description"]] if isinstance(schema.get("description"), str) else []
        return own + [d for value in schema.values() for d in _descriptions(value)]
    if isinstance(schema, list):
        return [d for value in schema for d in _descriptions(value)]
    return []
