"""The monitor's reading of a state sample (rig/cli/monitor_feed.StateSample) against
the state sample's one definition (rig.telemetry.STATE_FIELDS), as the JSON payload,
the MCAP schema and the flight record's columns are held to it (tests/test_telemetry.py,
tests/test_recording.py, tests/test_recorder.py): the same fields, in the same order
(the wire's `v` aside: the monitor reads a sample, not its version), and a payload the
controller writes read back field for field."""

from __future__ import annotations

import dataclasses
import json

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
