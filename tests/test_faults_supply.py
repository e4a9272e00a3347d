"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the power unit:
the supply pressure lost while holding a target.

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import pytest

from controller.safety import FaultKind, Mode, Reaction
from rig.protocol import HpuState
from tests.fault_bench import (
    ARM_AT_S,
    Bench,
    all_active,
    all_null,
    first,
    hold_program,
    latched,
    moved,
    shipped,
    since,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- the power unit ------------------------------------------------------------------


@pytest.fixture(scope="module")
def supply_loss(config):
    """supply_loss.toml (from t = 2 s the supply falls to tank pressure over 0.2 s)
    while holding a target."""
    scenario_, at = shipped(config, "supply_loss")
    bench = Bench(config, scenario_)
    notes: dict[str, object] = {"at": at}
    bench.start(hold_program())
    bench.run_to(at + 0.01)
    notes["reset early"] = bench.controller.reset()
    notes["arm early"] = bench.controller.arm()
    bench.run_to(at + 0.25)  # the ramp is over: tank pressure
    notes["reset late"] = bench.controller.reset()
    yield bench, notes
    bench.close()


def test_supply_loss_nulls_the_spools_in_the_same_cycle(supply_loss):
    """SUPPLY_LOST latches with NULL_SPOOLS in the very cycle that reads the first HPU
    frame reporting it (cycle t: the HPU reports FAULT as the pressure starts to fall),
    and that cycle's commands are already NULL; no other fault (the HPU heartbeat goes
    on), and the platform stays put (0.5 mrad) as the pressure falls."""
    bench, notes = supply_loss
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.SUPPLY_LOST]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause.startswith("HPU reports FAULT")
    told = first(
        bench.cycles,
        lambda c: (
            c.hpu is not None
            and (c.hpu.state is not HpuState.RUNNING or c.hpu.supply_pressure_pa < 4.0e6)
        ),
    )
    assert told.t == pytest.approx(notes["at"], abs=1e-9)
    assert latched(bench.cycles) is told and faults[0].t_s == told.t
    assert told.rec.mode is Mode.FAULT and all_null(since(bench.cycles, told.t))
    assert all_active([c for c in bench.cycles if ARM_AT_S <= c.t < told.t])
    assert moved(since(bench.cycles, told.t), told.truth) < 0.5e-3


def test_reset_is_refused_while_the_supply_is_lost(supply_loss):
    """The supply never comes back in supply_loss.toml: reset() names SUPPLY_LOST right
    after the fault and still after the ramp (2 bar, tank pressure); arm() is refused
    while the fault is latched."""
    _, notes = supply_loss
    for key in ("reset early", "reset late"):
        refusal = notes[key]
        assert isinstance(refusal, str)
        assert refusal.startswith("cause persists: SUPPLY_LOST: HPU reports FAULT")
    assert "(supply 2.0 bar)" in notes["reset late"]
    arm = notes["arm early"]
    assert isinstance(arm, str) and arm.startswith("FAULT: latched SUPPLY_LOST")
    assert arm.endswith("reset first")
