"""`rigctl bench plant` and `rigctl bench lockstep` measure every row they print (the
figures themselves are printed, never asserted: they are the host's)."""

from __future__ import annotations

import math

import pytest

from rig.cli.bench_control import LOCKSTEP_SPEED_STAGES, lockstep_breakdown
from rig.cli.bench_plant import bench_plant, print_plant_bench

pytestmark = pytest.mark.lockstep  # both run the plant behind a LockstepPlant


def test_every_plant_row_is_measured_and_printed(config, capsys) -> None:
    b = bench_plant(config, 0.02, rounds=1)
    walls = (
        b.plant_wall_s,
        b.physics_wall_s,
        b.message_wall_s,
        b.reference_wall_s,
        b.lockstep_bus_wall_s,
        b.lockstep_wall_s,
    )
    assert all(0.0 < w < math.inf for w in walls)
    assert b.frames >= 4 * 20  # two angles and two pressures per SYNC, and the statuses
    assert 0.0 < b.step_p50_us <= b.step_p99_us
    print_plant_bench(b)
    out = capsys.readouterr().out
    assert out.count("x real time") == len(walls)
    assert "rig_lockstep" in out and "virtual bus" in out and "ReferenceSimulator" in out


def test_every_lockstep_stage_is_timed(config) -> None:
    """Each row's timer sits where the code calls it (a method bound before the timers
    went on would show 0 calls); the nested rows take no more than the row around them."""
    rows = {r.row: r for r in lockstep_breakdown(config, 0.05)}
    assert list(rows) == [row for row, _, _ in LOCKSTEP_SPEED_STAGES]
    assert all(r.calls > 0 for r in rows.values()), {r.row: r.calls for r in rows.values()}
    whole = rows["lockstep: one step (whole)"]
    assert whole.calls == 50
    parts = ("controller: ControllerNode.step", "plant: LockstepPlant.step_to")
    assert sum(rows[p].us_per_ms for p in parts) <= whole.us_per_ms
    assert (
        rows["plant: the physics (compiled)"].us_per_ms
        <= rows["plant: advance (physics, nodes, encoding)"].us_per_ms
    )
