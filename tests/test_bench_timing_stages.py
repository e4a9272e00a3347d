"""`rigctl bench timing --stages`: the full real-time loop (the simulator process over
canframe, Zenoh's state sample every cycle, the flight recorder) with a timer on every
stage of the live node, for 2 s of wall clock at the configured 1 kHz (1 ms cycles,
after a 2 s empty loop and the simulator's start). Every stage gets figures, the
timers leave nothing behind, the JSON carries the stages. The figures themselves are
never asserted (they are the host's); the host-tolerant configuration keeps this
shared machine's stalls from faulting the run."""

from __future__ import annotations

import json
import math

import pytest

import rig.cli.run
import rig.telemetry
from rig.cli.bench_control import bench_timing, timing_json
from rig.cli.bench_cycle import INSIDE, NESTED, REALTIME_STAGES, TIMER, YARDSTICK, _resolve
from rig.config import load_config
from tests.host_tolerant import tolerant_config

pytestmark = pytest.mark.realtime  # a process, sockets, Zenoh, the wall clock

SECONDS = 2.0
STATE_PAYLOAD = rig.telemetry.state_payload


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The bench's figures and the node it timed (caught on its way through the hook)."""
    config = load_config(tolerant_config(tmp_path_factory.mktemp("stages")))
    nodes = []
    original = rig.cli.run.run_realtime

    def catching(*args, on_node=None, **kwargs):
        def both(node):
            nodes.append(node)
            on_node(node)

        return original(*args, on_node=both if on_node is not None else None, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(rig.cli.run, "run_realtime", catching)
        figures = bench_timing(config, SECONDS, stages=True)
    assert len(nodes) == 1
    return figures, nodes[0]


def test_every_stage_has_figures(run):
    figures, _ = run
    stages = figures["stages"]
    assert [f.stage for f in stages] == [
        *(s.row for s in REALTIME_STAGES),
        YARDSTICK,
        TIMER,
        NESTED,
    ]
    cycles = figures["full"].cycles
    assert cycles > 0.5 * SECONDS * 1000  # most deadlines ran (a loaded host skips some)
    for f in stages:
        if f.stage in INSIDE and f.calls == 0:
            continue  # every cycle took the estimator's steady pass (no update, no predict)
        assert f.calls > 0, f.stage
        assert 0 < f.p50_us <= f.p99_us <= f.p999_us <= f.max_us < math.inf, f
    by_name = {f.stage: f for f in stages}
    once_per_cycle = (
        "ControllerNode.step (whole)",
        "Controller.cycle (whole)",
        "bus read (drain + decode)",
        "bus write: SYNC",
        "estimator: cycle (update + predict)",
        "safety: update",
        "Zenoh: publish_state",
        "telemetry: state_payload",  # inside publish_state: the payload of every cycle
        "Zenoh: take_commands",
        "flight recorder: record",
    )
    for name in once_per_cycle:
        assert by_name[name].calls == cycles, name
    # one a cycle, and the nulls the run sends at its end (after the loop: timers still on)
    assert cycles <= by_name["bus write: valve commands"].calls <= cycles + 5
    # armed within the first ~0.1 s (the tolerant configuration's 10 healthy cycles);
    # some cycles step the trajectory without the law (the controller's own choice)
    for name in ("trajectory: step", "control law"):
        assert 0.5 * cycles < by_name[name].calls <= cycles, name
    assert not figures["faults"]


def test_the_timers_are_removed_after_the_run(run):
    """Nothing is left on the instances (the classes' methods show through again, the
    Controller's own law_step is put back) nor on the modules (their functions put back)."""
    _, node = run
    roots = {
        "node": node,
        "controller": node.controller,
        "zenoh": node.zenoh,
        "recorder": node.recorder,
    }
    for stage in REALTIME_STAGES:
        obj, is_module = _resolve(stage.path, roots)
        current = getattr(obj, stage.method)
        assert not hasattr(current, "bench_timer"), stage
        if not is_module and stage.method not in vars(obj):  # (law_step is the instance's)
            assert current.__func__ is getattr(type(obj), stage.method), stage
    assert rig.telemetry.state_payload is STATE_PAYLOAD


def test_the_json_carries_the_stages(run):
    figures, _ = run
    data = json.loads(json.dumps(timing_json(figures), allow_nan=False))
    assert [s["stage"] for s in data["stages"]] == [f.stage for f in figures["stages"]]
    step = next(s for s in data["stages"] if s["stage"] == "ControllerNode.step (whole)")
    assert step["calls"] == data["full"]["cycles"] and step["p50_us"] > 0
    assert data["full"]["compute"]["p50_us"] > 0 and data["faults"] == []
