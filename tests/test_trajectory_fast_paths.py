"""The generator's per-cycle fast paths held to what they replace, bit for bit: the cone
sweep's target (`ConeTrack`) to `rig.kinematics.cone_motion`, the sweep's steps to
ruckig driven directly with `cone_motion` targets (one update per 1 ms cycle), and the
steps at rest (dwell, hold, stopped, idle: no ruckig update) to the same generator
asking ruckig every cycle."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
import ruckig

from controller.trajectory import (
    AxisLimits,
    ConeSweep,
    Segment,
    Target,
    TrajectoryGenerator,
)
from controller.trajectory.cone import ConeTrack
from rig.config import RigConfig
from rig.kinematics import cone_motion
from rig.model import RigModel

DT = 1e-3


def bits(values) -> bytes:
    """The floats' bytes: equal only when every bit is (0.0 and -0.0 differ)."""
    return struct.pack(f"{len(values)}d", *values)


@pytest.mark.parametrize("theta_deg", [0.5, 10.0, 15.0, 44.0, 80.0])
@pytest.mark.parametrize("rate", [2.0 * math.pi, -1.0, 0.3, -17.0])
@pytest.mark.parametrize("phi_start", [0.0, -0.0, math.pi / 2, -2.5, 7.0])
def test_cone_track_is_cone_motion_bit_for_bit(theta_deg: float, rate: float, phi_start: float):
    cone = ConeSweep(math.radians(theta_deg), rate, 3.0, phi_start_rad=phi_start)
    track = ConeTrack.of(cone)
    assert track.sweep_duration_s == cone.sweep_duration_s
    for k in range(0, 3001, 7):
        s = k * DT
        expected = cone_motion(cone.theta_rad, phi_start + rate * s, rate)
        assert bits(track.state_at(s)) == bits(expected), s


def test_sweep_steps_are_ruckig_on_cone_motion_targets_bit_for_bit(
    model: RigModel, config: RigConfig
) -> None:
    """From the first sweep cycle on, each 1 ms step() is one ruckig update towards the
    cone's state one period further on: the same floats as ruckig fed `cone_motion`."""
    cfg = config.controller
    cfg = dataclasses.replace(
        cfg, limits=dataclasses.replace(cfg.limits, velocity_rad_s=(3.0, 3.0))
    )
    cone = ConeSweep(math.radians(15.0), 2.0 * math.pi, 1.0, phi_start_rad=0.4)
    gen = TrajectoryGenerator(model, cfg, DT)
    assert gen.reset(0.0, 0.0) is None
    assert gen.run_program([cone]) is None
    while gen.step().segment is not Segment.CONE_SWEEP:
        pass
    snap = gen.snapshot()
    r = ruckig.Ruckig(2, DT)
    inp = AxisLimits.of(cfg.limits).new_input()
    out = ruckig.OutputParameter(2)
    inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, snap.current)
    s, prev, sweep_cycles = snap.sweep_time, snap.prev_acc, 0
    while True:
        s += DT
        if s >= cone.sweep_duration_s:
            break
        m = cone_motion(cone.theta_rad, cone.phi_start_rad + cone.phi_rate_rad_s * s, 2.0 * math.pi)
        inp.target_position = [m.alpha, m.beta]
        inp.target_velocity = [m.alpha_dot, m.beta_dot]
        inp.target_acceleration = [m.alpha_ddot, m.beta_ddot]
        assert r.update(inp, out) in (ruckig.Result.Working, ruckig.Result.Finished)
        out.pass_to_input(inp)
        a = out.new_acceleration
        jerk = ((a[0] - prev[0]) * (1.0 / DT), (a[1] - prev[1]) * (1.0 / DT))
        prev = a
        ref = gen.step()
        assert ref.segment is Segment.CONE_SWEEP
        assert bits((*ref.q_ref, *ref.qd_ref, *ref.qdd_ref, *ref.jerk_ref)) == bits(
            (*out.new_position, *out.new_velocity, *a, *jerk)
        )
        sweep_cycles += 1
    assert sweep_cycles > 900  # a whole turn at 1 Hz, less the approach's part cycle
    assert gen.step().segment is Segment.CONE_STOP


class _AlwaysRuckig(TrajectoryGenerator):
    """The generator as it was: ruckig's update every cycle, at rest too."""

    def _settle(self, at_target: bool) -> None:
        super()._settle(at_target)
        self._rest = None

    def reset(self, alpha: float, beta: float):
        refusal = super().reset(alpha, beta)
        self._rest = None
        return refusal


def test_steps_at_rest_are_ruckigs_samples_bit_for_bit(model: RigModel, config: RigConfig) -> None:
    """Idle, moves with dwells, a cone, the hold, a stop mid-move and stopped, 1 ms a
    step: every reference field equal, bit for bit, with and without the rest path."""
    program = [
        Target(math.radians(5.0), 0.0, 0.2),
        Target(0.0, math.radians(-4.0), 0.0),
        ConeSweep(math.radians(8.0), 2.0 * math.pi, 0.5),
        Target(math.radians(-3.0), math.radians(3.0), 0.1),
    ]
    fast = TrajectoryGenerator(model, config.controller, DT)
    plain = _AlwaysRuckig(model, config.controller, DT)
    rested = set()

    def both(steps: int) -> None:
        for _ in range(steps):
            at_rest = fast._rest is not None  # this step takes the rest path
            a, b = fast.step(), plain.step()
            fields = (a.t_s, *a.q_ref, *a.qd_ref, *a.qdd_ref, *a.jerk_ref)
            assert bits(fields) == bits((b.t_s, *b.q_ref, *b.qd_ref, *b.qdd_ref, *b.jerk_ref))
            assert (a.segment, a.program_index, a.done, a.fault) == (
                b.segment, b.program_index, b.done, b.fault,
            )  # fmt: skip
            if at_rest:
                rested.add(a.segment)

    for gen in (fast, plain):
        assert gen.reset(0.01, -0.02) is None
    both(20)
    for gen in (fast, plain):
        assert gen.run_program(program) is None
    both(4000)
    assert fast.segment is Segment.HOLD
    for gen in (fast, plain):
        assert gen.run_program(program[:1]) is None
    both(60)
    for gen in (fast, plain):
        gen.stop()
    both(400)
    assert fast.segment is Segment.STOPPED
    assert rested == {Segment.IDLE, Segment.DWELL, Segment.HOLD, Segment.STOPPED}
