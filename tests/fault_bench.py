"""The lockstep bench of the fault tests (tests/test_faults_*.py, issue 5's "Must show";
tests/test_bus_faults.py reuses it): a `Bench` and what it saw each cycle, the helpers
that read the cycles, and the runs that tests of several files look at (pytest
fixtures: tests/conftest.py loads this module as a plugin).

The real Controller (estimator, trajectory, control law, safety supervisor) runs against
the plant simulator on simulated time at 1 kHz, seeded noise, so every run is the same:
the tests assert exact fault kinds, modes, reactions and the cycle a fault latches in.
tests/test_safety_*.py unit-test the supervisor alone; these are the end-to-end cases.

Timing in a lockstep cycle k (t = k ms): the controller reads what the plant sent up to
t, sends SYNC k and the valve commands; the plant then handles them and runs to t + 1
ms, sampling the transducers on SYNC k (their frames leave 0.2 ms later), so cycle k + 1
fuses the samples of SYNC k. Valve node 1 sends its status at 10, 20, ... ms, node 2 at
15, 25, ... ms (half a period later), the HPU at 10, 20, ... ms. A watchdog of T faults
when a stream's last valid frame is older than T, i.e. in the first cycle T + 1 ms after
the cycle that read it.

Speed: compiling the plant (numba) takes several seconds once per process; then a
lockstep second costs ~0.6 s of wall time here (more on a loaded machine). The shipped
scenarios (config/scenarios/*.toml, faults at t = 2 s) run as shipped, each once; every
other case is a scenario written in the test (`event`, `scenario`) with its fault at
0.3 s: armed at 0.1 s (after the 100 healthy cycles arming needs), the rig holds a
target or sweeps a cone by then. Runs that several tests look at are fixtures, which
also note what the operator commands answered along the way: module-scoped in the
file of their tests, session-scoped here when tests of several files look at them
(so that each still runs once).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import can
import pytest

from controller.safety import FaultKind, Mode, SafetyConfig
from controller.service import CycleRecord
from controller.trajectory import ConeSweep, Target
from plant_sim.scenario import Scenario, load_scenario, parse_scenario
from rig import protocol
from rig.cli.lockstep import Lockstep
from rig.config import RigConfig
from rig.kinematics import actuator_lengths
from rig.model import RigModel
from rig.protocol import HpuStatus, ValveCommand, ValveMode
from rig.shipped import SCENARIOS

PERIOD_S = 1e-3
ARM_AT_S = 0.1  # arm_healthy_cycles = 100 cycles after start
FAULT_AT_S = 0.3  # the faults written here: the target is held, the cone swept by then
NULL = (0.0, 0.0)
_CMD_IDS = frozenset(protocol.VALVE_CMD_IDS.values())
_ALPHA_ID = protocol.TRANSDUCER_IDS[protocol.Axis.ALPHA]


def hold_program() -> list:
    """3 deg alpha, -2 deg beta (reached by ~0.2 s), then hold it."""
    return [Target(math.radians(3.0), math.radians(-2.0), 5.0)]


def cone_program() -> list:
    """A 10 deg cone at 1 Hz (beta up to ~1.1 rad/s): on the cone from ~0.2 s to ~3.2 s."""
    return [ConeSweep(math.radians(10.0), 2.0 * math.pi, 3.0)]


# --- the bench ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Cycle:
    """One lockstep period as the test bench saw it."""

    rec: CycleRecord
    truth: tuple[float, float]
    """The plant's true (alpha, beta) at the cycle's time t, rad (as `run_lockstep`)."""
    commands: tuple[ValveCommand, ...]
    """The VALVE_CMD frames the controller put on the bus in this cycle."""
    hpu: HpuStatus | None
    """The HPU_STATUS frame the controller read in this cycle."""
    fused: int
    """The estimator's count of fused samples after the cycle."""
    e2e: int
    """The bus reader's count of E2E errors after the cycle."""

    @property
    def t(self) -> float:
        return self.rec.t_s


class Bench:
    """A `Lockstep` run plus a second handle on its bus (the `sniffer`), which
    sees every frame controller and plant exchange and can put frames of its own on it.

    `tap(bench, plant_frames)`, when set, is called after each period with the frames the
    plant sent in it (a fault injector).
    """

    def __init__(
        self,
        config: RigConfig,
        scenario: Scenario | None = None,
        safety: SafetyConfig | None = None,
    ) -> None:
        self.lockstep = Lockstep(config, scenario, safety=safety)
        self.controller = self.lockstep.controller
        self.simulator = self.lockstep.simulator
        self.sniffer = can.Bus(
            interface=self.lockstep.interface,
            channel=self.lockstep.channel,
            preserve_timestamps=True,
        )
        self.cycles: list[Cycle] = []
        self.tap: Callable[[Bench, list[can.Message]], None] | None = None
        self.model = RigModel.from_config(config)

    def close(self) -> None:
        self.sniffer.shutdown()
        self.lockstep.close()

    @property
    def t(self) -> float:
        """The time of the next cycle, s."""
        return self.lockstep.t_s

    def drain(self) -> tuple[list[ValveCommand], list[can.Message]]:
        """The controller's valve commands and the plant's frames since the last drain."""
        commands, plant = [], []
        while (frame := self.sniffer.recv(timeout=0.0)) is not None:
            if frame.arbitration_id in _CMD_IDS:
                decoded = protocol.decode(frame)
                assert isinstance(decoded, ValveCommand), decoded
                commands.append(decoded)
            elif frame.arbitration_id != protocol.SYNC_ID:
                plant.append(frame)
        return commands, plant

    def step(self) -> Cycle:
        truth = self.simulator.true_angles()
        rec = self.lockstep.step()
        commands, plant = self.drain()
        c = self.controller
        cycle = Cycle(
            rec,
            truth,
            tuple(commands),
            c.io.inbox.hpu,
            c.estimator.fused,
            c.io.e2e_errors,
        )
        self.cycles.append(cycle)
        if self.tap is not None:
            self.tap(self, plant)
        return cycle

    def run_to(self, t_s: float, until: Callable[[Cycle], bool] | None = None) -> list[Cycle]:
        """Steps until the next cycle is at t_s (or `until` holds for a cycle)."""
        out = []
        while self.t < t_s - 1e-9:
            cycle = self.step()
            out.append(cycle)
            if until is not None and until(cycle):
                break
        return out

    def start(self, program: list, arm_at_s: float = ARM_AT_S) -> None:
        """Run to `arm_at_s`, arm, start `program`."""
        self.run_to(arm_at_s)
        assert self.controller.arm() is None
        assert self.controller.run_program(program) is None
        assert self.controller.mode is Mode.RUNNING

    def at(self, t_s: float) -> Cycle:
        """The cycle of time t_s (exact: a cycle per period, none skipped)."""
        cycle = self.cycles[round(t_s / PERIOD_S)]
        assert abs(cycle.t - t_s) < 1e-9
        return cycle

    def strokes(self, q: tuple[float, float]) -> tuple[float, float]:
        return actuator_lengths(self.model, q[0], q[1])


def first(cycles: list[Cycle], predicate: Callable[[Cycle], bool]) -> Cycle:
    return next(c for c in cycles if predicate(c))


def latched(cycles: list[Cycle]) -> Cycle:
    """The cycle the first fault latched in."""
    return first(cycles, lambda c: c.rec.faults != ())


def since(cycles: list[Cycle], t_s: float) -> list[Cycle]:
    return [c for c in cycles if c.t >= t_s - 1e-9]


def all_null(cycles: list[Cycle]) -> bool:
    """Every record a null spool and every command sent a NULL command at spool 0."""
    return all(
        c.rec.spool == NULL
        and len(c.commands) == 2
        and all(m.mode is ValveMode.NULL and m.spool == 0.0 for m in c.commands)
        for c in cycles
    )


def all_active(cycles: list[Cycle]) -> bool:
    return all(
        len(c.commands) == 2 and all(m.mode is ValveMode.ACTIVE for m in c.commands) for c in cycles
    )


def tracking_error(cycle: Cycle) -> float:
    """|true angles - reference| (rad) at the cycle's time: what `run_lockstep` reports."""
    r = cycle.rec.q_ref
    return math.hypot(cycle.truth[0] - r[0], cycle.truth[1] - r[1])


def moved(cycles: list[Cycle], reference: tuple[float, float]) -> float:
    """The largest true displacement from `reference` over `cycles`, rad."""
    return max(math.hypot(c.truth[0] - reference[0], c.truth[1] - reference[1]) for c in cycles)


def scenario(config: RigConfig, text: str) -> Scenario:
    return parse_scenario(text, config.plant.mismatch)


def event(config: RigConfig, fault: str, at_s: float = FAULT_AT_S, **keys: object) -> Scenario:
    """A scenario of one event, written as its TOML (the form the docs show)."""
    lines = [f"at_s = {at_s!r}", f'fault = "{fault}"']
    for key, value in keys.items():
        lines.append(f'{key} = "{value}"' if isinstance(value, str) else f"{key} = {value!r}")
    return scenario(config, "[[event]]\n" + "\n".join(lines) + "\n")


def shipped(config: RigConfig, name: str) -> tuple[Scenario, float]:
    """config/scenarios/<name>.toml as shipped, and the time of its (first) event."""
    loaded = load_scenario(SCENARIOS / f"{name}.toml", config.plant.mismatch)
    return loaded, loaded.events[0].at_s


def kinds(bench: Bench) -> list[FaultKind]:
    return [f.kind for f in bench.controller.fault_history]


def assert_stop_within_limits(config: RigConfig, cycles: list[Cycle]) -> None:
    """The stop reference over `cycles` respects the trajectory's acceleration and jerk
    limits: finite differences of qd_ref (the mean acceleration over a period) within
    the acceleration limit, their differences (a mean jerk) within the jerk limit."""
    limits = config.controller.limits
    qd = [c.rec.qd_ref for c in cycles]
    acc = [tuple((b[i] - a[i]) / PERIOD_S for i in (0, 1)) for a, b in itertools.pairwise(qd)]
    jerk = [tuple((b[i] - a[i]) / PERIOD_S for i in (0, 1)) for a, b in itertools.pairwise(acc)]
    for i in (0, 1):
        assert max(abs(a[i]) for a in acc) <= limits.acceleration_rad_s2[i] * (1 + 1e-6)
        assert max(abs(j[i]) for j in jerk) <= limits.jerk_rad_s3[i] * (1 + 1e-6)


@pytest.fixture
def bench_factory(config):
    benches: list[Bench] = []

    def make(
        scenario: Scenario | None = None,
        safety: SafetyConfig | None = None,
        rig_config: RigConfig | None = None,
    ) -> Bench:
        bench = Bench(rig_config if rig_config is not None else config, scenario, safety)
        benches.append(bench)
        return bench

    yield make
    for bench in benches:
        bench.close()


# --- runs that tests of several files look at ---------------------------------------


@pytest.fixture(scope="session")
def long_dropout(config):
    """sensor_dropout_long.toml (200 TRANSDUCER_BETA frames from t = 2 s: the samples of
    SYNCs t to t + 199 ms) while holding a target; reset tried during the dropout, in
    its last cycle and after it."""
    scenario_, at = shipped(config, "sensor_dropout_long")
    bench = Bench(config, scenario_)
    c = bench.controller
    notes: dict[str, object] = {"at": at}
    bench.start(hold_program())
    bench.run_to(at + 0.1)
    notes["set_target in FAULT"] = c.set_target(0.0, 0.0)
    notes["arm in FAULT"] = c.arm()
    notes["reset during"] = c.reset()
    bench.run_to(at + 0.201)  # the last cycle without a beta sample: t + 200 ms
    notes["reset in the last cycle"] = c.reset()
    notes["mode in the last cycle"] = c.mode
    bench.step()  # t + 201 ms fuses the sample of SYNC t + 200 ms
    notes["reset after"] = c.reset()
    notes["mode after reset"] = c.mode
    notes["arm after reset"] = c.arm()
    notes["mode after arm"] = c.mode
    bench.run_to(at + 0.3)
    yield bench, notes
    bench.close()


def corrupt_copies(bench: Bench, plant_frames: list[can.Message]) -> None:
    """Fault injector: one corrupted copy of each TRANSDUCER_ALPHA frame (CRC byte
    inverted), sent after the genuine frame, until a fault latches. No stream starves:
    every genuine frame still arrives."""
    if bench.controller.fault_history:
        bench.tap = None
        return
    for frame in plant_frames:
        if frame.arbitration_id == _ALPHA_ID:
            data = bytearray(frame.data)
            data[0] ^= 0xFF
            bench.sniffer.send(
                can.Message(arbitration_id=_ALPHA_ID, is_extended_id=False, data=data)
            )


@pytest.fixture(scope="session")
def e2e_stop(config):
    """A cone sweep; from cycle 0.300 s each cycle reads one corrupted copy of its alpha
    frame besides the genuine one."""
    bench = Bench(config)
    c = bench.controller
    notes: dict[str, object] = {}
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S - PERIOD_S)
    bench.tap = corrupt_copies  # the copies of cycle 0.299's frames are read at 0.300
    bench.run_to(0.5, until=lambda cycle: cycle.rec.faults != ())
    notes["stopping after latch"] = c.safety.stopping
    notes["set_target during stop"] = c.set_target(0.0, 0.0)
    notes["run_program during stop"] = c.run_program(cone_program())
    notes["arm during stop"] = c.arm()
    notes["reset during stop"] = c.reset()
    bench.run_to(0.5, until=lambda cycle: not c.safety.stopping)
    notes["stop ended"] = bench.cycles[-1].t
    bench.run_to(0.4)
    notes["reset at 0.399"] = c.reset()  # the oldest of the 21 errors is 99 ms old
    bench.step()
    notes["reset at 0.400"] = c.reset()
    notes["mode after reset"] = c.mode
    notes["arm after reset"] = c.arm()
    bench.run_to(0.45)
    yield bench, notes
    bench.close()
