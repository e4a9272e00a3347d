"""The cone sweep's per-cycle fast path held to what it replaces: `ConeTrack` to
`rig.kinematics.cone_motion` bit for bit, and the generator's sweep steps to ruckig
driven directly with `cone_motion` targets (one update per 1 ms cycle), bit for bit."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
import ruckig

from controller.trajectory import AxisLimits, ConeSweep, Segment, TrajectoryGenerator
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
