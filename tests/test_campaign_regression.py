"""The regression campaign's small form (config/campaigns/regression_fast.toml), what
CI runs: every shipped scenario once with its expected outcome to the cycle, two
envelope corners in the cone and disturbed hold; in this process, every case passes
(its full form, regression.toml, is for people to run before a rig session: README,
"Test campaigns")."""

from __future__ import annotations

import json

import pytest

from rig import shipped
from rig.cli import main


@pytest.mark.lockstep
def test_the_fast_regression_campaign_passes(tmp_path, capfd):
    out = tmp_path / "report"
    path = shipped.CAMPAIGNS / "regression_fast.toml"
    status = main(["campaign", str(path), "--workers", "1", "--out", str(out)])
    stdout = capfd.readouterr().out
    assert status == 0, stdout[-3000:]
    document = json.loads((out / "cases.json").read_text())
    assert (document["passed"], document["failed"]) == (13, 0)
    by_scenario = {c["scenario"]: c for c in document["cases"] if c["matrix"] != "envelope"}
    # the faults expected, each in the cycle the fault tests find it in (tests/
    # test_faults_link.py, _sensor.py, _supply.py; faults at 2 s, 1 kHz); weak valves:
    # the demo's first step (armed at 0.1 s) falls behind
    assert {s: (c["first_fault"], c["fault_cycle"]) for s, c in by_scenario.items()} == {
        "nominal": ("", None),
        "bad_crc": ("", None),
        "sensor_dropout_short": ("", None),
        "mismatch": ("", None),
        "weak_valves": ("FOLLOWING_ERROR", 191),
        "sensor_dropout_long": ("SENSOR_TIMEOUT", 2016),
        "silent_bus": ("SENSOR_TIMEOUT", 2016),
        "silent_valve_node": ("PRESSURE_TIMEOUT", 2016),
        "pressure_faults": ("PRESSURE_TIMEOUT", 2016),
        "supply_loss": ("SUPPLY_LOST", 2000),
        "sensor_faults": ("SENSOR_TIMEOUT", 2516),
    }
