"""`rigctl bench plant`: the plant's real-time factor in lockstep, open loop.

Each simulated millisecond the bench plays a minimal controller (a SYNC and two valve
commands, encoded once beforehand so that their cost is not counted) and advances
the simulator, which integrates mechanics and both actuators, samples the sensors and
encodes its frames. Figures printed, never asserted; each row is run `rounds` times,
the rows in turn (so that a drift of the host's load falls on all of them alike), and
the fastest round is shown:

- the whole plant per simulated second, and its real-time factor: on its record path
  (`Simulator.receive_raw` / `advance_raw`: `struct can_frame` records in and out, no
  `can.Message`), and on its `can.Message` path (`receive` / `advance_to`);
- the physics alone over the same command history (the compiled integrator, no
  nodes, no frames), measured in the same run, as the baseline the rest adds to;
- the node layer as it was (plant_sim/simulator_reference.py, a dataclass, a closure,
  `protocol.encode` and a `can.Message` per frame), the before of the fast one;
- the plant behind each lockstep transport (`LockstepPlant`, the controller's side
  draining and sending as the controller's bus I/O does): the in-process
  ``rig_lockstep`` bus (records both ways) and python-can's ``virtual`` bus (a
  deep-copied `can.Message` per frame), to show what the transport costs on top.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable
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
    """The whole plant on its record path (the fast one)."""
    physics_wall_s: float
    lockstep_wall_s: float
    """The plant behind python-can's virtual bus."""
    step_p50_us: float
    step_p99_us: float
    frames: int
    message_wall_s: float = math.nan
    """The whole plant on its `can.Message` path."""
    reference_wall_s: float = math.nan
    """The node layer as it was (`ReferenceSimulator`), on `can.Message`s."""
    lockstep_bus_wall_s: float = math.nan
    """The plant behind the in-process `rig_lockstep` bus."""
    rounds: int = 1

    @property
    def plant_rtf(self) -> float:
        return self.simulated_s / self.plant_wall_s

    @property
    def physics_rtf(self) -> float:
        return self.simulated_s / self.physics_wall_s

    @property
    def lockstep_rtf(self) -> float:
        return self.simulated_s / self.lockstep_wall_s

    @property
    def message_rtf(self) -> float:
        return self.simulated_s / self.message_wall_s

    @property
    def reference_rtf(self) -> float:
        return self.simulated_s / self.reference_wall_s

    @property
    def lockstep_bus_rtf(self) -> float:
        return self.simulated_s / self.lockstep_bus_wall_s

    def nodes_us_per_ms(self, wall_s: float) -> float:
        """What a row costs beyond the physics alone, per simulated millisecond (us)."""
        return (wall_s - self.physics_wall_s) / (self.simulated_s / PERIOD_S) * 1e6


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


def bench_plant(config: RigConfig, seconds: float = 5.0, rounds: int = 3) -> PlantBench:
    from plant_sim.endpoints import LockstepPlant  # the roof's rule: floors below, in functions
    from plant_sim.simulator import Simulator
    from plant_sim.simulator_reference import ReferenceSimulator
    from rig.canframe import encode_record
    from rig.lockstep_bus import INTERFACE

    cycles = round(seconds / PERIOD_S)
    inputs = _controller_frames(cycles)
    records = [b"".join(encode_record(frame) for frame in frames) for frames in inputs]
    warm = Simulator(config)  # compiles the physics outside the timed runs
    warm.advance_to(0.01)
    durations: list[int] = []
    frames = 0

    def whole_plant_records() -> float:
        nonlocal frames, durations
        sim = Simulator(config)
        steps: list[int] = []
        sent = 0
        clock = time.perf_counter_ns
        start = time.perf_counter()
        for k in range(cycles):
            begin = clock()
            sim.receive_raw(records[k])
            sent += len(sim.advance_raw((k + 1) * PERIOD_S)[1])
            steps.append(clock() - begin)
        wall = time.perf_counter() - start
        if not durations or wall < best["plant"]:
            durations, frames = steps, sent
        return wall

    def whole_plant_messages(simulator: Callable[[RigConfig], object]) -> Callable[[], float]:
        def run() -> float:
            sim = simulator(config)
            start = time.perf_counter()
            for k in range(cycles):
                for frame in inputs[k]:
                    sim.receive(frame)  # type: ignore[attr-defined]
                sim.advance_to((k + 1) * PERIOD_S)  # type: ignore[attr-defined]
            return time.perf_counter() - start

        return run

    def physics() -> float:
        sim = Simulator(config)
        plant, state = sim.plant, sim.state
        steps = round(PERIOD_S / sim.step_s)
        supply = sim.params.actuator_1.supply_pressure_pa
        start = time.perf_counter()
        for k in range(cycles):
            spool = _command(k)
            plant.advance(state, spool, -spool, supply, sim.step_s, steps)
        return time.perf_counter() - start

    def behind(interface: str) -> Callable[[], float]:
        def run() -> float:
            channel = f"bench-{uuid.uuid4().hex}"
            with (
                LockstepPlant(Simulator(config), channel, interface) as plant,
                can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as bus,
            ):
                send_raw = getattr(bus, "send_raw", None)
                drain_raw = getattr(bus, "drain_raw", None)
                start = time.perf_counter()
                if send_raw is not None and drain_raw is not None:
                    # as the controller's bus I/O uses a bus of records
                    for k in range(cycles):
                        send_raw(records[k])
                        plant.step_to((k + 1) * PERIOD_S)
                        drain_raw()
                else:
                    for k in range(cycles):
                        for frame in inputs[k]:
                            bus.send(frame)
                        plant.step_to((k + 1) * PERIOD_S)
                        while bus.recv(timeout=0.0) is not None:
                            pass
                return time.perf_counter() - start

        return run

    rows: dict[str, Callable[[], float]] = {
        "plant": whole_plant_records,
        "physics": physics,
        "messages": whole_plant_messages(Simulator),
        "reference": whole_plant_messages(ReferenceSimulator),
        "lockstep_bus": behind(INTERFACE),
        "virtual": behind("virtual"),
    }
    best = {name: math.inf for name in rows}
    names = list(rows)
    for r in range(max(1, rounds)):
        for name in names[r % len(names) :] + names[: r % len(names)]:  # a turn each first
            best[name] = min(best[name], rows[name]())

    durations.sort()
    return PlantBench(
        simulated_s=cycles * PERIOD_S,
        plant_wall_s=best["plant"],
        physics_wall_s=best["physics"],
        lockstep_wall_s=best["virtual"],
        step_p50_us=durations[len(durations) // 2] / 1e3,
        step_p99_us=durations[min(len(durations) - 1, int(0.99 * len(durations)))] / 1e3,
        frames=frames,
        message_wall_s=best["messages"],
        reference_wall_s=best["reference"],
        lockstep_bus_wall_s=best["lockstep_bus"],
        rounds=max(1, rounds),
    )


def print_plant_bench(b: PlantBench) -> None:
    """`rigctl bench plant`'s table."""
    print(
        f"plant in lockstep, open loop, {b.simulated_s:g} s simulated"
        f" ({b.frames} frames sent, 1 kHz SYNC and commands); the fastest of"
        f" {b.rounds} rounds, the rows in turn:"
    )
    rows = (
        ("whole plant, records (physics, nodes, CAN codec)", b.plant_wall_s, " (target >= 50x)"),
        ("whole plant, can.Message in and out", b.message_wall_s, ""),
        ("node layer as it was (ReferenceSimulator)", b.reference_wall_s, ""),
        ("baseline, physics alone (same commands)", b.physics_wall_s, ""),
        ("plant behind the rig_lockstep bus (records)", b.lockstep_bus_wall_s, ""),
        ("plant behind a python-can virtual bus", b.lockstep_wall_s, ""),
    )
    for name, wall, note in rows:
        extra = (
            ""
            if wall is b.physics_wall_s
            else f"; beyond the physics {b.nodes_us_per_ms(wall):5.1f} us per ms"
        )
        print(
            f"  {name:<50}{wall * 1e3:8.1f} ms wall  -> {b.simulated_s / wall:6.1f}x"
            f" real time{note}{extra}"
        )
    print(
        f"  whole plant (records) per 1 ms step: p50 {b.step_p50_us:.1f} us,"
        f" p99 {b.step_p99_us:.1f} us"
    )
