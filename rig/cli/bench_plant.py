"""`rigctl bench plant`: the plant's real-time factor in lockstep, open loop.

Each simulated millisecond the bench plays a minimal controller (a SYNC and two valve
commands, encoded once beforehand so that their cost is not counted) and advances
the simulator, which integrates mechanics and both actuators, samples the sensors and
encodes its frames. Figures printed, never asserted:

- the whole plant per simulated second, and its real-time factor;
- the physics alone over the same command history (the compiled integrator, no
  nodes, no frames), measured in the same run, as the baseline the rest adds to;
- the same plant behind a python-can virtual bus (LockstepPlant), to show what the
  lockstep transport costs on top.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass

import can

from rig import protocol
from rig.config import RigConfig
from rig.protocol import Sync, ValveCommand, ValveMode

PERIOD_S = 1e-3


@dataclass(frozen=True)
class PlantBench:
    simulated_s: float
    plant_wall_s: float
    physics_wall_s: float
    lockstep_wall_s: float
    step_p50_us: float
    step_p99_us: float
    frames: int

    @property
    def plant_rtf(self) -> float:
        return self.simulated_s / self.plant_wall_s

    @property
    def physics_rtf(self) -> float:
        return self.simulated_s / self.physics_wall_s

    @property
    def lockstep_rtf(self) -> float:
        return self.simulated_s / self.lockstep_wall_s


def _command(k: int) -> float:
    """An open-loop command: two slow sines, a different one per valve."""
    t = k * PERIOD_S
    return 0.05 * math.sin(2 * math.pi * 0.5 * t)


def _controller_frames(cycles: int) -> list[list[can.Message]]:
    frames = []
    for k in range(cycles):
        spool = _command(k)
        frames.append(
            [
                protocol.encode(Sync(k % 256)),
                protocol.encode(ValveCommand(1, ValveMode.ACTIVE, spool, k % 16, k % 256)),
                protocol.encode(ValveCommand(2, ValveMode.ACTIVE, -spool, k % 16, k % 256)),
            ]
        )
    return frames


def bench_plant(config: RigConfig, seconds: float = 5.0) -> PlantBench:
    from plant_sim.endpoints import LockstepPlant  # the roof's rule: floors below, in functions
    from plant_sim.simulator import Simulator

    cycles = round(seconds / PERIOD_S)
    inputs = _controller_frames(cycles)
    warm = Simulator(config)  # compiles the physics outside the timed runs
    warm.advance_to(0.01)

    sim = Simulator(config)
    durations = []
    frames = 0
    start = time.perf_counter()
    for k in range(cycles):
        begin = time.perf_counter_ns()
        for frame in inputs[k]:
            sim.receive(frame)
        frames += len(sim.advance_to((k + 1) * PERIOD_S))
        durations.append(time.perf_counter_ns() - begin)
    plant_wall = time.perf_counter() - start

    physics = Simulator(config)
    plant, state = physics.plant, physics.state
    steps = round(PERIOD_S / physics.step_s)
    supply = physics.params.actuator_1.supply_pressure_pa
    start = time.perf_counter()
    for k in range(cycles):
        spool = _command(k)
        plant.advance(state, spool, -spool, supply, physics.step_s, steps)
    physics_wall = time.perf_counter() - start

    channel = f"bench-{uuid.uuid4().hex}"
    with (
        LockstepPlant(Simulator(config), channel) as plant,
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as controller,
    ):
        start = time.perf_counter()
        for k in range(cycles):
            for frame in inputs[k]:
                controller.send(frame)
            plant.step_to((k + 1) * PERIOD_S)
            while controller.recv(timeout=0.0) is not None:
                pass
        lockstep_wall = time.perf_counter() - start

    durations.sort()
    return PlantBench(
        simulated_s=cycles * PERIOD_S,
        plant_wall_s=plant_wall,
        physics_wall_s=physics_wall,
        lockstep_wall_s=lockstep_wall,
        step_p50_us=durations[len(durations) // 2] / 1e3,
        step_p99_us=durations[min(len(durations) - 1, int(0.99 * len(durations)))] / 1e3,
        frames=frames,
    )
