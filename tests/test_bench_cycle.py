"""`rigctl bench cycle`: every stage of a cycle gets figures, the timers leave nothing
behind. Lockstep: 0.3 s of warm-up then 0.4 s timed, 1 ms cycles of simulated time
(the demo program arms within the warm-up, so the moving stages run every timed cycle).
The figures themselves are never asserted: they are the host's."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

import rig.telemetry
from rig.cli.bench_cycle import (
    INSIDE,
    NESTED,
    TIMER,
    YARDSTICK,
    _on_instance,
    bench_cycle,
    figures_of,
)

STATE_PAYLOAD = rig.telemetry.state_payload

pytestmark = pytest.mark.lockstep  # a closed loop (tests/conftest.py)

ONCE_PER_CYCLE = (
    "bus read (drain + decode)",
    "bus write: SYNC",
    "bus write: valve commands",
    "estimator: cycle (update + predict)",
    "safety: update",
)
"""Stages the cycle calls exactly once, inside Controller.cycle."""


@pytest.fixture(scope="module")
def bench(config):
    return bench_cycle(config, 0.4, warm_up_s=0.3)


def test_every_stage_has_figures(bench):
    assert [f.stage for f in bench.stages] == [
        *ONCE_PER_CYCLE[:4],
        "estimator: update",
        "estimator: predict",
        "trajectory: step",
        "control law",
        "safety: update",
        "telemetry: state_payload",
        "flight recorder: record",
        "Controller.cycle (whole)",
        YARDSTICK,
        TIMER,
        NESTED,
    ]
    assert bench.cycles == 400
    for f in bench.stages:
        if f.stage in INSIDE and f.calls == 0:
            continue  # every cycle took the estimator's steady pass (no update, no predict)
        assert f.calls > 0, f.stage
        assert 0 < f.p50_us <= f.p99_us <= f.p999_us <= f.max_us < math.inf, f
    by_name = {f.stage: f for f in bench.stages}
    whole_cycle = (
        "Controller.cycle (whole)",
        "telemetry: state_payload",
        "flight recorder: record",
    )
    for name in (*ONCE_PER_CYCLE, *whole_cycle, YARDSTICK):
        assert by_name[name].calls == bench.cycles, name
    # armed and moving all through the timed cycles: one step and one law per cycle
    assert by_name["trajectory: step"].calls == by_name["control law"].calls == bench.cycles
    assert not bench.faults


def test_the_whole_cycle_is_timed_around_its_stages(bench):
    """Each once-per-cycle stage runs inside Controller.cycle, so each cycle's whole is
    longer than it, and so is every percentile of the whole."""
    by_name = {f.stage: f for f in bench.stages}
    whole = by_name["Controller.cycle (whole)"]
    for name in ONCE_PER_CYCLE:
        stage = by_name[name]
        assert stage.p50_us < whole.p50_us and stage.p99_us < whole.p99_us, name
    # the estimator's steady cycles call neither update nor predict (one pass in
    # Estimator.cycle): those rows time only the cycles that take the whole way


def test_the_timers_are_removed_after_the_run(bench):
    """The state sample's encoding (timed on rig.telemetry) is put back; a timer on an
    instance counts each call and goes, the class's method showing through, or the
    callable the instance held (the Controller's law_step) put back; a second is refused."""
    assert rig.telemetry.state_payload is STATE_PAYLOAD
    assert not hasattr(STATE_PAYLOAD, "bench_timer")

    class Thing:
        def __init__(self):
            self.held = lambda x: 3 * x

        def work(self, x):
            return 2 * x

    thing, samples = Thing(), []
    held = thing.held
    with _on_instance(thing, "work", samples), _on_instance(thing, "held", samples):
        assert thing.work(3) == 6 and thing.work(4) == 8 and thing.held(1) == 3
        assert thing.held is not held
        with pytest.raises(RuntimeError, match="already replaced"), _on_instance(thing, "work", []):
            pass
    assert len(samples) == 3 and all(ns >= 0 for ns in samples)
    assert "work" not in vars(thing) and thing.work.__func__ is Thing.work
    assert thing.held is held


def test_the_json_says_none_for_a_stage_never_called(bench):
    never = figures_of("never called", [])
    assert never.calls == 0 and math.isnan(never.p50_us)
    with_never = dataclasses.replace(bench, stages=(*bench.stages, never))
    data = json.loads(json.dumps(with_never.as_dict(), allow_nan=False))
    assert data["stages"][-1] == {
        "stage": "never called", "calls": 0,
        "p50_us": None, "p99_us": None, "p999_us": None, "max_us": None,
    }  # fmt: skip
    assert data["cycles"] == 400 and data["stages"][0]["p50_us"] > 0
