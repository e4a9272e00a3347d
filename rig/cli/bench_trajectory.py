"""What the trajectory's step(), stop() and acceptance checks cost per call:
`rigctl bench trajectory` prints it; never asserted (shared, noisy machines)."""

from __future__ import annotations

import math

import ruckig

from controller.trajectory.generator import TrajectoryGenerator
from controller.trajectory.reference import Segment
from rig.kinematics import cone_motion
from rig.model import RigModel
from rig.program import ConeSweep


def bench_trajectory(cycles: int = 20000) -> dict[str, tuple[float, float, float]]:
    """Cost of step() and of accepting commands, us: (timeit mean, p50, p99 per call).

    Plain target (while moving, and holding), cone sweeps, and ruckig's bare update
    + pass_to_input on the same inputs as a baseline measured in the same run.
    """
    import dataclasses
    import time
    import timeit

    from rig.config import load_config

    config = load_config()
    model = RigModel.from_config(config)
    fast = dataclasses.replace(
        config.controller,
        limits=dataclasses.replace(config.controller.limits, velocity_rad_s=(3.0, 3.0)),
    )
    results: dict[str, tuple[float, float, float]] = {}

    def measure(call, number: int, setup=None, repeat: int = 1) -> tuple[float, float, float]:
        samples: list[int] = []
        total = 0.0
        for _ in range(repeat):
            if setup:
                setup()
            total += timeit.timeit(call, number=number)
            if setup:
                setup()
            clock = time.perf_counter_ns
            for _ in range(number):
                t0 = clock()
                call()
                samples.append(clock() - t0)
        samples.sort()
        mean = total / (number * repeat) * 1e6
        return mean, samples[len(samples) // 2] / 1e3, samples[len(samples) * 99 // 100] / 1e3

    gen = TrajectoryGenerator(model, config.controller, 1e-3)

    def to_target() -> None:
        gen.reset(0.0, 0.0)
        gen.set_target(0.3, -0.2)  # 295 cycles of motion

    results["step: plain target, moving"] = measure(gen.step, 290, to_target, repeat=40)
    results["step: plain target, holding"] = measure(gen.step, cycles)
    results["set_target acceptance (0.3 s move)"] = measure(
        lambda: gen.set_target(0.3, -0.2), 100, lambda: gen.reset(0.0, 0.0)
    )
    for rate in (1.0, 2.0 * math.pi):
        gen = TrajectoryGenerator(model, fast, 1e-3)
        cone = ConeSweep(math.radians(15.0), rate, 1000.0)
        gen.run_program([cone])
        while gen.segment is not Segment.CONE_SWEEP:
            gen.step()
        results[f"step: cone 15 deg at {rate:.3g} rad/s"] = measure(gen.step, cycles)
        results[f"run_program(cone) acceptance, {rate:.3g} rad/s"] = measure(
            lambda g=gen, c=cone: g.run_program([c]), 20
        )

    # baselines: ruckig alone on the same inputs
    r = ruckig.Ruckig(2, 1e-3)
    inp = ruckig.InputParameter(2)
    out = ruckig.OutputParameter(2)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [3.0] * 2, [20.0] * 2, [1e3] * 2
    state = [0.0]

    def bare_cone() -> None:
        state[0] += 1e-3
        m = cone_motion(0.2618, 2.0 * math.pi * state[0], 2.0 * math.pi)
        inp.target_position = [m.alpha, m.beta]
        inp.target_velocity = [m.alpha_dot, m.beta_dot]
        inp.target_acceleration = [m.alpha_ddot, m.beta_ddot]
        r.update(inp, out)
        out.pass_to_input(inp)
        _ = out.new_position, out.new_velocity, out.new_acceleration

    def bare_hold() -> None:
        r.update(inp, out)
        out.pass_to_input(inp)
        _ = out.new_position, out.new_velocity, out.new_acceleration

    results["baseline: ruckig update, cone target"] = measure(bare_cone, cycles)
    inp.target_velocity = inp.target_acceleration = [0.0, 0.0]
    results["baseline: ruckig update, holding"] = measure(bare_hold, cycles)
    results["baseline: cone_motion alone"] = measure(lambda: cone_motion(0.26, 1.0, 6.28), cycles)
    return results
