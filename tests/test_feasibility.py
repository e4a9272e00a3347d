"""Force feasibility and the stop's braking path in lockstep (issue 12, points 4 and 5).

The real Controller (with its program checker process) against the plant simulator on
simulated time, seeded noise. Force feasibility: `[controller] max_force_share` (0.8) of
what an actuator makes at the measured supply, A (p_s - p_t) less its Coulomb friction
(70 bar: 0.8 x 571.8 N = 457.4 N). The shipped limits (40 rad/s^2, 2000 rad/s^3) ask
~100 N of a move, so the tests that need force take the limits 3 to 5 times faster
(acceleration x s, jerk x s^2): the plant stays nominal, only the demand grows.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

import controller.trajectory as trajectory
from controller.safety import FaultKind, Mode, Reaction, SafetyConfig
from controller.trajectory import Segment, Target
from plant_sim.scenario import parse_scenario
from rig.cli.lockstep import Lockstep
from rig.config import ControlLaw, RigConfig
from rig.kinematics import actuator_lengths
from rig.model import RigModel

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)

ARM_AT_S = 0.1  # arm_healthy_cycles = 100 cycles after start


def faster(config: RigConfig, s: float) -> RigConfig:
    """The rig with acceleration limits x s and jerk limits x s^2 (the same paths, s times
    faster at their ends: s^2 the inertial force)."""
    lim = config.controller.limits
    limits = dataclasses.replace(
        lim,
        acceleration_rad_s2=tuple(s * a for a in lim.acceleration_rad_s2),
        jerk_rad_s3=tuple(s * s * j for j in lim.jerk_rad_s3),
    )
    return dataclasses.replace(
        config, controller=dataclasses.replace(config.controller, limits=limits)
    )


def arm(ls: Lockstep) -> None:
    ls.run_for(ARM_AT_S)
    assert ls.controller.arm() is None


def test_a_program_beyond_the_force_share_is_refused(config: RigConfig) -> None:
    """Limits 5x faster: the diagonal move to (0.3, 0.3) rad needs ~500 N of an actuator,
    more than 457 N at the measured 70 bar. Refused by the loop's own check and by the
    checker process the node hands the simulation's program to (the operator's path),
    naming the item, the time and place along its path, the actuator and both forces;
    the rig stays ARMED where it was, never moved."""
    fast = faster(config, 5.0)
    program = [Target(0.05, 0.0, 0.1), Target(0.3, 0.3, 0.2)]
    with Lockstep(fast, autostart=program) as ls:
        ls.run_for(0.4)
        (line,) = [x for x in ls.log_lines if "refused" in x]
        print(line)
        assert line.startswith("simulation autostart: ")
        assert "was refused: program item 1 (target): actuator " in line
        assert " N at t = " in line and "in the move" in line
        assert "more than 0.8 x 571.8 N = 457.4 N at the measured supply 70.0 bar" in line
        controller = ls.controller
        assert controller.mode is Mode.ARMED and controller.fault_history == []
        refusal = controller.run_program(program)
        assert refusal is not None and refusal.split(": actuator")[0] == "program item 1 (target)"
        assert refusal[refusal.index("more than") :] == line[line.index("more than") :]
        truth = ls.simulator.true_angles()
        assert max(abs(x) for x in truth) < 1e-3  # never moved
        assert controller.trajectory.segment is Segment.IDLE


def test_a_supply_drop_during_a_program_stops_it(config: RigConfig) -> None:
    """Limits 2x faster: moves between (0.3, 0.3) and (-0.3, -0.3) rad need ~34 bar, the
    program is accepted at 70. From 0.3 s the supply sags, 17 bar/s down to 25 bar, the
    HPU still RUNNING (a worn pump; the simulator's own supply_loss fault reports the HPU
    in FAULT at once, SUPPLY_LOST: the plant's supply is replaced here, for the plant and
    the HPU's frames alike). In the cycle that reads the first HPU frame below what the
    rest of the program needs, the trajectory faults FORCE_INFEASIBLE: a TRAJECTORY_FAULT
    with a jerk-limited stop (HOLD_STOP) that brings the rig to rest; the cause names the
    item, the point, the actuator and both forces. SUPPLY_LOST's threshold is 20 bar here
    (40 shipped): nothing else faults."""
    fast = faster(config, 2.0)
    program = [Target(0.3, 0.3, 0.1), Target(-0.3, -0.3, 0.1)] * 6 + [Target(0.0, 0.0)]
    rated = fast.hydraulics.supply_pressure_pa
    safety = SafetyConfig.from_rig(fast, min_supply_pressure_pa=2.0e6)
    with Lockstep(fast, safety=safety) as ls:
        simulator = ls.simulator

        def sagging(t_s: float | None = None) -> float:
            t = simulator.t_s if t_s is None else t_s
            return max(rated - 17.0e5 * max(t - 0.3, 0.0), 25.0e5)

        simulator.supply_pressure_pa = sagging
        arm(ls)
        controller = ls.controller
        assert controller.run_program(program) is None
        need = max(n.supply_pa for n in controller.trajectory.needs)
        assert 25.0e5 < need < rated
        supplies = []
        for _ in range(4000):
            record = ls.step()
            hpu = controller.io.inbox.hpu
            supplies.append((record.t_s, None if hpu is None else hpu.supply_pressure_pa))
            if controller.fault_history:
                break
        after = ls.run_for(0.5)
    (fault,) = controller.fault_history
    print(fault)
    assert fault.kind is FaultKind.TRAJECTORY_FAULT and fault.reaction is Reaction.HOLD_STOP
    assert fault.cause.startswith("trajectory: force_infeasible (program item ")
    assert "the supply fell below what the rest of the program needs: actuator" in fault.cause
    below = next(t for t, p in supplies if p is not None and p < need)
    assert fault.t_s == pytest.approx(below, abs=1e-9)
    assert 0.3 < below < 3.0 and controller.trajectory.needs == ()
    stop = [r for r in after if r.segment in ("stop", "stopped")]
    assert stop and max(abs(v) for v in stop[-1].qd_ref) < 0.05  # the stop ran to rest
    assert after[-1].q_est == pytest.approx(stop[-1].q_ref, abs=2e-3)  # and stays there
    assert controller.mode is Mode.FAULT


def _stop_run(config: RigConfig, shaped: bool, monkeypatch) -> tuple[list, list, object]:
    """The issue's case: a plant 10x heavier than modelled (load mass and inertias),
    the law before the robust one (computed_torque, nominal model), a 20 deg step on
    alpha; (records, true strokes, controller)."""
    if not shaped:
        monkeypatch.setattr(trajectory.stopping, "STOP_SCALES", (1.0,))
    rig = dataclasses.replace(
        config, controller=dataclasses.replace(config.controller, law=ControlLaw.COMPUTED_TORQUE)
    )
    scenario = parse_scenario(
        "[mismatch]\nload_mass_factor = 10.0\ninertia_factor = 10.0\n", rig.plant.mismatch
    )
    model = RigModel.from_config(rig)
    records, strokes, scales = [], [], []
    with Lockstep(rig, scenario) as ls:
        arm(ls)
        assert ls.controller.run_program([Target(math.radians(20.0), 0.0, 0.3)]) is None
        for _ in range(300):
            strokes.append(actuator_lengths(model, *ls.simulator.true_angles()))
            records.append(ls.step())
            scales.append(ls.controller.trajectory.limits_scale)
    return records, strokes, (ls.controller, scales, model)


def _stop_reference_depth_mm(records: list, model: RigModel, margin_m: float) -> float:
    """How far (mm) the stop's reference went beyond the strokes less the margin."""
    depth = 0.0
    for r in records:
        if r.segment == "stop":
            for d in actuator_lengths(model, *r.q_ref):
                low, high = model.stroke_min_m + margin_m, model.stroke_max_m - margin_m
                depth = max(depth, low - d, d - high)
    return depth * 1e3


def test_the_heavy_load_stop_is_shaped_toward_the_inside(config: RigConfig, monkeypatch) -> None:
    """The issue's case. FOLLOWING_ERROR latches with HOLD_STOP while the heavy platform
    overruns the target near the stroke minimum of actuator 2 (at ~202 mm, 2 mm beyond
    the 5 mm margin, at ~2 rad/s outward). The configured stop from that state would
    brake on for ~3 mm of stroke beyond the margin; shaped, it brakes 4x harder (the
    hardest of STOP_SCALES, within the force share at 70 bar on the model) and its
    reference stays the shallowest it can. The platform, ten times heavier than the
    law believes, does not follow it (the robust law keeps it inside: below)."""
    plain, _, (_, plain_scales, model) = _stop_run(config, False, monkeypatch)
    monkeypatch.undo()
    shaped, _, (controller, scales, _) = _stop_run(config, True, monkeypatch)
    margin = config.controller.workspace_margin_m
    assert controller.fault_history[0].kind is FaultKind.FOLLOWING_ERROR
    assert controller.fault_history[0].reaction is Reaction.HOLD_STOP
    in_stop = [s for r, s in zip(shaped, scales, strict=True) if r.segment == "stop"]
    assert in_stop and set(in_stop) == {trajectory.STOP_SCALES[-1]}
    assert set(plain_scales) == {1.0}
    plain_depth = _stop_reference_depth_mm(plain, model, margin)
    shaped_depth = _stop_reference_depth_mm(shaped, model, margin)
    print(
        f"stop reference beyond the margin: {plain_depth:.2f} mm plain, {shaped_depth:.2f} shaped"
    )
    assert plain_depth > 2.5 and shaped_depth < plain_depth - 0.25


def test_the_heavy_load_step_stays_inside_the_stroke_under_the_robust_law(
    config: RigConfig,
) -> None:
    """The issue's case under the shipped law: the same 10x heavier plant and 20 deg
    step. The robust law saturates its spool and faults (SATURATION, a stop; then
    FOLLOWING_ERROR during it, null), and the platform stays 5 mm inside the stroke
    minimum (203.4 mm against 198). Under the previous law the platform does not follow
    the shaped stop and runs ~0.2 mm past (above): no stop from that state can help."""
    scenario = parse_scenario(
        "[mismatch]\nload_mass_factor = 10.0\ninertia_factor = 10.0\n", config.plant.mismatch
    )
    model = RigModel.from_config(config)
    strokes = []
    with Lockstep(config, scenario) as ls:
        arm(ls)
        assert ls.controller.run_program([Target(math.radians(20.0), 0.0, 0.3)]) is None
        for _ in range(600):
            strokes.append(actuator_lengths(model, *ls.simulator.true_angles()))
            ls.step()
        kinds = [f.kind for f in ls.controller.fault_history]
    assert kinds and kinds[0] is FaultKind.SATURATION
    assert FaultKind.STROKE_LIMIT not in kinds
    lowest = min(min(d) for d in strokes)
    assert lowest > config.actuators.stroke_min_m + config.safety.stroke_margin_m
