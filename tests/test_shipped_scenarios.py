"""The scenario files shipped in config/scenarios load and cover the fault kinds."""

from __future__ import annotations

from plant_sim.scenario import load_scenario
from rig.shipped import SCENARIOS


def test_every_shipped_scenario_loads(config):
    files = sorted(SCENARIOS.glob("*.toml"))
    assert len(files) >= 5
    kinds = set()
    for path in files:
        scenario = load_scenario(path, config.plant.mismatch)
        kinds.update(type(e).__name__ for e in scenario.events)
    assert len(kinds) >= 10  # between them they exercise most fault kinds
