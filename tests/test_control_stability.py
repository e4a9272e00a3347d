"""The robust law over the plant envelope (lockstep, simulated time, seeded noise).

At standstill a critically lapped valve at null has no flow-pressure coefficient, so
the actuators' oil-spring mode (52 Hz on the model, 30-66 Hz over the envelope) is
damped by the seal friction alone; the law before the robust one (computed torque on
the nominal model) saw it through 60-90 deg of lag and, with little friction or after
a 1.5 mrad disturbance, grew it into a limit cycle until the estimator's gate rejected
the samples. The robust law damps it with pressure feedback and keeps its own feedback
below it (controller/control.py); these tests hold it to that over the envelope.

Every cycle is 1 ms: the controller's cycle, then the plant to the next SYNC; the
samples answer the previous cycle's SYNC (one period old; two in the 'late' cells).
Settled: the true alpha's peak-to-peak over the last 0.3 s below 0.25 mrad (the quiet
hold shows 0.04-0.1 mrad with sensor noise and 96 urad quantization).
"""

from __future__ import annotations

import math
import re

import pytest

from controller.safety import Mode
from controller.trajectory import Target
from plant_sim.scenario import load_scenario
from rig.cli.bench_robustness import (
    NOMINAL,
    SETTLED_PP_RAD,
    Plant,
    corners,
    demo_with_step,
    offset_steps,
    plant_config,
    previous_law,
)
from rig.cli.lockstep import Lockstep, run_lockstep
from rig.shipped import SCENARIOS

HOLD = Target(math.radians(3.0), math.radians(-2.0), 5.0)
DURATION_S = 1.5  # armed at ~0.1 s, at rest at the target by ~0.3 s, disturbed at 0.5 s
TAIL_S = 0.3
CORNERS = corners()


def with_friction(config, factor):
    return plant_config(config, Plant(friction_factor=factor))


def offset_step(config, offset_rad):
    """A sensor offset step on alpha at 0.5 s (none for 0)."""
    return offset_steps(config, [(0.5, offset_rad)] if offset_rad else [])


def hold_tail_pp(config, offset_rad):
    result = run_lockstep(config, [HOLD], DURATION_S, offset_step(config, offset_rad))
    n = round(TAIL_S * config.controller.rate_hz)
    alpha = [a for a, _ in result.truth[-n:]]
    return max(alpha) - min(alpha), result


@pytest.mark.parametrize(
    ("friction", "offset_rad"),
    [
        (1.0, 1.2e-3),  # the frozen-then-released transducer's step, nominal plant
        (1.0, 3.0e-3),
        (0.5, 1.2e-3),  # grew to ESTIMATE_INVALID under the previous law
        (0.5, 0.0),
        (0.01, 0.0),  # oscillated from noise alone under the previous law
    ],
)
@pytest.mark.lockstep
def test_hold_settles_after_a_disturbance(config, friction, offset_rad):
    cfg = with_friction(config, friction)
    pp, result = hold_tail_pp(cfg, offset_rad)
    assert not result.faults, result.faults
    assert pp < SETTLED_PP_RAD, f"true alpha {pp * 1e3:.3f} mrad peak-to-peak at the end"


@pytest.mark.lockstep
def test_the_demo_holds_a_sensor_step_in_its_final_hold(config):
    """The demo program (12 s), a 1.5 mrad offset step on alpha at 9 s in its final hold
    at (0, 0): it ended in ESTIMATE_INVALID at 9.44 s under the previous law."""
    pp, faults = demo_with_step(plant_config(config, NOMINAL))
    assert faults == ()
    assert pp < SETTLED_PP_RAD, f"true alpha {pp * 1e3:.3f} mrad peak-to-peak at the end"


@pytest.mark.lockstep
def test_a_forced_limit_cycle_ends_in_oscillation_with_a_stop(config):
    """The previous law (no pressure feedback, no low-pass) on a plant with 1 % of the
    seal friction limit-cycles at the hold from noise alone (~48 Hz): the safety layer
    names it and stops, jerk-limited, before the estimator's gate has rejected a
    sample; at rest the spools go to null."""
    cfg = with_friction(previous_law(config), 0.01)
    with Lockstep(cfg, None, autostart=[HOLD]) as lockstep:
        controller = lockstep.controller
        records = []
        while not controller.fault_history and len(records) < 1500:
            records.append(lockstep.step())
        rejected_at_trip = controller.estimator.rejected
        records += [lockstep.step() for _ in range(300)]
        faults = [str(f) for f in controller.fault_history]
        final_mode = controller.mode
    assert len(faults) == 1 and faults[0].startswith("OSCILLATION: "), faults
    assert re.search(r"(alpha|beta) \d+\.\d mrad at \d+ Hz", faults[0]), faults[0]
    assert rejected_at_trip == 0
    assert final_mode is Mode.FAULT
    after = [r for r in records if r.faults]
    # the stop ran with the law active, then the spools went to null at rest
    stop = [r for r in after if r.segment == "stop"]
    assert stop and after[1] is stop[0] and stop[0].spool != (0.0, 0.0)
    assert after[-1].spool == (0.0, 0.0) and after[-1].segment == ""


@pytest.mark.lockstep
def test_lost_chamber_pressures_end_in_a_stop_without_them(config):
    """config/scenarios/pressure_faults.toml: valve 1's pressures report ERROR from 2 s:
    after [safety] pressure_timeout_s PRESSURE_TIMEOUT stops the rig with the law running
    without pressure feedback, and nothing else faults."""
    scenario = load_scenario(SCENARIOS / "pressure_faults.toml", config.plant.mismatch)
    result = run_lockstep(config, [HOLD], 3.0, scenario)
    assert len(result.faults) == 1 and result.faults[0].startswith("PRESSURE_TIMEOUT: ")
    assert result.final_mode == "fault"
    t_fault = next(r.t_s for r in result.records if r.faults)
    timeout = config.safety.pressure_timeout_s
    assert 2.0 + timeout <= t_fault <= 2.0 + timeout + 2e-3


def test_the_robustness_table_counts_the_cells_that_hold():
    """`rigctl bench robustness`'s verdict per cell and its last line, on made-up cells:
    a fault, a cone RMS over 1 mrad or a hold not settled each make a cell fail."""
    import io

    from rig.cli.bench_robustness import CellResult, Robustness, print_robustness

    plants = CORNERS[:4]
    cells = (
        CellResult(plants[0], "robust", (), 0.2, 0.4, (0.05, 0.06, 0.05)),
        CellResult(plants[1], "robust", ("OSCILLATION: alpha 1.0 mrad at 48 Hz",), 0.2, 0.4, ()),
        CellResult(plants[2], "robust", (), 1.2, 2.0, (0.05, 0.06, 0.05)),
        CellResult(plants[3], "robust", (), 0.2, 0.4, (0.05, 0.31, 0.05)),
    )
    assert [c.holds for c in cells] == [True, False, False, False]
    out = io.StringIO()
    print_robustness(Robustness(plants, 64, 1, 3.0, cells, None, 1.0), out)
    lines = out.getvalue().splitlines()
    assert lines[-1] == "1 of 4 cells hold"
    assert sum("FAULT  OSCILLATION" in line for line in lines) == 1
