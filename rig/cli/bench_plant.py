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

import gc
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeAlias

import can

from rig import protocol
from rig.config import RigConfig
from rig.protocol import Sync, ValveCommand, ValveMode

PERIOD_S = 1e-3
Row: TypeAlias = Callable[[], tuple[float, float]]
"""A row of the bench: one timed run, (wall, CPU) seconds."""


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
    cpu_s: dict[str, float] = field(default_factory=dict)
    """Each row's CPU time in its fastest round (keys: plant, physics, messages,
    reference, lockstep_bus, virtual)."""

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


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since `start` (`_now`): the CPU time is this process's, what
    the run cost whatever else the host ran meanwhile."""
    return time.perf_counter() - start[0], time.process_time() - start[1]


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

    def whole_plant_records() -> tuple[float, float]:
        nonlocal frames, durations
        sim = Simulator(config)
        steps: list[int] = []
        sent = 0
        clock = time.perf_counter_ns
        start = _now()
        for k in range(cycles):
            begin = clock()
            sim.receive_raw(records[k])
            sent += len(sim.advance_raw((k + 1) * PERIOD_S)[1])
            steps.append(clock() - begin)
        wall = _since(start)
        if not durations or wall[0] < best["plant"][0]:
            durations, frames = steps, sent
        return wall

    def whole_plant_messages(simulator: Callable[[RigConfig], object]) -> Row:
        def run() -> tuple[float, float]:
            sim = simulator(config)
            start = _now()
            for k in range(cycles):
                for frame in inputs[k]:
                    sim.receive(frame)  # type: ignore[attr-defined]
                sim.advance_to((k + 1) * PERIOD_S)  # type: ignore[attr-defined]
            return _since(start)

        return run

    def physics() -> tuple[float, float]:
        sim = Simulator(config)
        plant, state = sim.plant, sim.state
        steps = round(PERIOD_S / sim.step_s)
        supply = sim.params.actuator_1.supply_pressure_pa
        start = _now()
        for k in range(cycles):
            spool = _command(k)
            plant.advance(state, spool, -spool, supply, sim.step_s, steps)
        return _since(start)

    def behind(interface: str) -> Row:
        def run() -> tuple[float, float]:
            channel = f"bench-{uuid.uuid4().hex}"
            with (
                LockstepPlant(Simulator(config), channel, interface) as plant,
                can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as bus,
            ):
                send_raw = getattr(bus, "send_raw", None)
                drain_raw = getattr(bus, "drain_raw", None)
                start = _now()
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
                return _since(start)

        return run

    rows: dict[str, Row] = {
        "plant": whole_plant_records,
        "physics": physics,
        "messages": whole_plant_messages(Simulator),
        "reference": whole_plant_messages(ReferenceSimulator),
        "lockstep_bus": behind(INTERFACE),
        "virtual": behind("virtual"),
    }
    best = {name: (math.inf, math.inf) for name in rows}
    names = list(rows)
    for r in range(max(1, rounds)):
        for name in names[r % len(names) :] + names[: r % len(names)]:  # a turn each first
            gc.collect()  # (a heap left by what ran before must not be collected in a row)
            best[name] = min(best[name], rows[name]())  # the fastest round by wall time

    durations.sort()
    return PlantBench(
        simulated_s=cycles * PERIOD_S,
        plant_wall_s=best["plant"][0],
        physics_wall_s=best["physics"][0],
        lockstep_wall_s=best["virtual"][0],
        step_p50_us=durations[len(durations) // 2] / 1e3,
        step_p99_us=durations[min(len(durations) - 1, int(0.99 * len(durations)))] / 1e3,
        frames=frames,
        message_wall_s=best["messages"][0],
        reference_wall_s=best["reference"][0],
        lockstep_bus_wall_s=best["lockstep_bus"][0],
        rounds=max(1, rounds),
        cpu_s={name: cpu for name, (_, cpu) in best.items()},
    )


def print_plant_bench(b: PlantBench) -> None:
    """`rigctl bench plant`'s table: per row the wall time and the real-time factor, the
    CPU time this process spent (on a shared host, what the row costs whatever else
    ran) and what the row costs beyond the physics alone, per simulated millisecond."""
    print(
        f"plant in lockstep, open loop, {b.simulated_s:g} s simulated"
        f" ({b.frames} frames sent, 1 kHz SYNC and commands); the fastest of"
        f" {b.rounds} rounds, the rows in turn:"
    )
    rows = (
        ("whole plant, records (physics, nodes, CAN codec)", "plant", b.plant_wall_s),
        ("whole plant, can.Message in and out", "messages", b.message_wall_s),
        ("node layer as it was (ReferenceSimulator)", "reference", b.reference_wall_s),
        ("baseline, physics alone (same commands)", "physics", b.physics_wall_s),
        ("plant behind the rig_lockstep bus (records)", "lockstep_bus", b.lockstep_bus_wall_s),
        ("plant behind a python-can virtual bus", "virtual", b.lockstep_wall_s),
    )
    ms = b.simulated_s / PERIOD_S
    for name, key, wall in rows:
        cpu = b.cpu_s.get(key, math.nan)
        note = " (target >= 50x)" if key == "plant" else ""
        beyond = (
            ""
            if key == "physics"
            else f"; beyond the physics {b.nodes_us_per_ms(wall):5.1f} us per ms"
            f" ({(cpu - b.cpu_s.get('physics', math.nan)) / ms * 1e6:.1f} CPU)"
        )
        print(
            f"  {name:<50}{wall * 1e3:8.1f} ms wall (CPU {cpu * 1e3:6.1f})"
            f"  -> {b.simulated_s / wall:6.1f}x real time"
            f" ({b.simulated_s / cpu:.1f}x on its CPU time){note}{beyond}"
        )
    print(
        f"  whole plant (records) per 1 ms step: p50 {b.step_p50_us:.1f} us,"
        f" p99 {b.step_p99_us:.1f} us"
    )
