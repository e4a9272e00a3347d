"""Fault reactions of the closed loop in lockstep (issue 5's "Must show").

The real Controller (estimator, trajectory, control law, safety supervisor) runs against
the plant simulator on simulated time at 1 kHz, seeded noise, so every run is the same:
the tests assert exact fault kinds, modes, reactions and the cycle a fault latches in.
tests/test_safety.py unit-tests the supervisor alone; these are the end-to-end cases.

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
target or sweeps a cone by then. Runs that several tests look at are module-scoped
fixtures, which also note what the operator commands answered along the way.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import can
import pytest

from controller.safety import (
    REACTION,
    FaultKind,
    Mode,
    Reaction,
    SafetyConfig,
    following_error_limit,
)
from controller.service import CycleRecord
from controller.trajectory import ConeSweep, Target
from plant_sim.scenario import Scenario, load_scenario, parse_scenario
from rig import protocol
from rig.cli.bench_robustness import previous_law
from rig.cli.run import Lockstep
from rig.config import RigConfig
from rig.kinematics import actuator_lengths
from rig.model import RigModel
from rig.protocol import HpuState, HpuStatus, ValveCommand, ValveMode, ValveState
from rig.shipped import SCENARIOS

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)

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
    """A `Lockstep` run plus a second handle on its virtual bus (the `sniffer`), which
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
            interface="virtual", channel=self.lockstep.bus.channel_id, preserve_timestamps=True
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


# --- sensor dropouts -----------------------------------------------------------------


def test_short_sensor_dropout_is_ridden_through(config, bench_factory):
    """sensor_dropout_short.toml (3 TRANSDUCER_ALPHA frames lost at t = 2 s), during a
    cone sweep.

    The samples of SYNCs t to t + 2 ms are lost, so the cycles t + 1 to t + 3 ms fuse
    beta alone and the estimator predicts alpha through them; 3 ms is far inside the
    15 ms watchdog and the estimator's 20 ms: no fault, the sweep goes on, and the
    tracking error against the true angles stays below 0.5 mrad (0.13 mrad nominal).
    """
    scenario_, at = shipped(config, "sensor_dropout_short")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.1)
    window = since(bench.cycles, at)
    assert kinds(bench) == []
    assert all(c.rec.mode is Mode.RUNNING and c.rec.segment == "0 cone_sweep" for c in window)
    missing = [round(c.t - at, 3) for c in window if c.rec.q_meas[0] is None]
    assert missing == [0.001, 0.002, 0.003]
    assert all(c.rec.q_meas[1] is not None for c in window)
    io = bench.controller.io
    assert io.lost_frames == {"ALPHA": 3} and io.e2e_errors == 0
    # beta alone is fused in those three cycles, both axes otherwise
    steps = [b.fused - a.fused for a, b in itertools.pairwise(window)]
    assert steps.count(1) == 3 and steps.count(2) == len(steps) - 3
    assert all_active(window)
    assert max(tracking_error(c) for c in window) < 0.5e-3


@pytest.fixture(scope="module")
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


def test_long_sensor_dropout_faults_and_nulls_the_spools(long_dropout):
    """SENSOR_TIMEOUT on TRANSDUCER_BETA, NULL_SPOOLS, in cycle t + 16 ms (t = 2 s, the
    dropout's start): the last beta sample (of SYNC t - 1 ms) is read in cycle t, and
    the 15 ms watchdog is exceeded (strictly) 16 ms later. From that cycle on every
    record has null spools and every command on the bus is a NULL command; the platform
    holds within hydraulic compliance while the sensor is away (0.21 mrad; bound 0.5)."""
    bench, notes = long_dropout
    at = notes["at"]
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.SENSOR_TIMEOUT]
    fault = faults[0]
    assert fault.reaction is Reaction.NULL_SPOOLS
    assert fault.cause == "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9) == fault.t_s
    before = [c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t]
    assert all(c.rec.mode is Mode.RUNNING for c in before) and all_active(before)
    during = [c for c in bench.cycles if first_fault.t <= c.t <= at + 0.2]
    assert all(c.rec.mode is Mode.FAULT for c in during)
    assert all_null(during)
    assert moved(during, bench.at(at).truth) < 0.5e-3
    assert any(
        line.startswith(f"FAULT at t = {at + 0.016:.3f} s: SENSOR_TIMEOUT: TRANSDUCER_BETA")
        and line.endswith("-> null_spools (mode fault)")
        for line in bench.lockstep.log_lines
    )


def test_reset_is_refused_while_the_sensor_is_away_and_works_once_it_is_back(long_dropout):
    """reset() names SENSOR_TIMEOUT while TRANSDUCER_BETA is silent, up to and including
    its last cycle without a sample (t + 200 ms); after cycle t + 201 ms, which fuses the
    sample of SYNC t + 200 ms, it succeeds (mode IDLE, the estimate valid again), arm()
    works, and the rig holds its pose: no new fault, within 0.3 mrad (0.12 here)."""
    bench, notes = long_dropout
    for key in ("reset during", "reset in the last cycle"):
        refusal = notes[key]
        assert isinstance(refusal, str) and refusal.startswith("cause persists: SENSOR_TIMEOUT:")
        assert "TRANSDUCER_BETA: no valid frame for" in refusal
    assert notes["mode in the last cycle"] is Mode.FAULT
    assert notes["reset after"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm after reset"] is None and notes["mode after arm"] is Mode.ARMED
    held = since(bench.cycles, notes["at"] + 0.202)
    assert all(c.rec.mode is Mode.ARMED and c.rec.faults == () for c in held)
    assert all_active(held)
    assert len(bench.controller.fault_history) == 1
    assert moved(held, held[0].truth) < 0.3e-3


# --- end-to-end protection -------------------------------------------------------------


def test_bad_crc_frames_are_ignored_and_counted(config, bench_factory):
    """bad_crc.toml (10 TRANSDUCER_ALPHA frames with a corrupted CRC from t = 2 s), during
    a cone sweep.

    The 10 frames are counted as E2E errors (bad CRC) and not fused: cycles t + 1 to
    t + 10 ms fuse beta alone; the next good frame's counter shows the gap (10 lost). No
    fault: 10 consecutive bad frames are a 10 ms gap, under the 15 ms watchdog, and 10
    errors are under the E2E limit of 20 in 0.1 s. Tracking stays below 0.5 mrad.
    """
    scenario_, at = shipped(config, "bad_crc")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.1)
    window = since(bench.cycles, at)
    io = bench.controller.io
    assert kinds(bench) == []
    assert all(c.rec.mode is Mode.RUNNING for c in window) and all_active(window)
    assert io.e2e_errors == 10 and io.frame_faults == {"bad CRC": 10}
    assert io.lost_frames == {"ALPHA": 10}
    missing = [round(c.t - at, 3) for c in window if c.rec.q_meas[0] is None]
    assert missing == [round((i + 1) * PERIOD_S, 3) for i in range(10)]
    steps = [b.fused - a.fused for a, b in itertools.pairwise(window)]
    assert steps.count(1) == 10 and steps.count(2) == len(steps) - 10
    assert max(tracking_error(c) for c in window) < 0.5e-3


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


@pytest.fixture(scope="module")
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


def test_too_many_e2e_errors_fault_with_a_jerk_limited_stop(config, e2e_stop):
    """E2E_ERRORS latches with HOLD_STOP in cycle 0.320 s: the 21st error within 0.1 s
    (one per cycle from 0.300 s), 20 cycles after the first. Both sensors stay fresh, so
    the stop runs: from the measured state (the first stop sample is one period of the
    estimate's motion away from the latch cycle's estimate), the reference decelerating
    within the acceleration (40 rad/s^2) and jerk (2000 rad/s^3) limits, the control law
    active (ACTIVE commands) until rest, then spools null (NULL commands) from the
    cycle rest is reached, within hold_stop_timeout (0.5 s): no escalation."""
    bench, notes = e2e_stop
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.E2E_ERRORS]
    fault = faults[0]
    assert fault.reaction is Reaction.HOLD_STOP
    assert fault.cause.startswith("21 E2E errors")
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(FAULT_AT_S + 0.020, abs=1e-9) == fault.t_s
    assert first_fault.e2e == 21 and bench.controller.io.frame_faults == {"bad CRC": 21}
    assert bench.at(FAULT_AT_S - PERIOD_S).e2e == 0
    # no stream starved: both transducers were read in every cycle
    window = [c for c in bench.cycles if FAULT_AT_S <= c.t <= first_fault.t]
    assert all(None not in c.rec.q_meas for c in window) and all_active(window)
    assert notes["stopping after latch"] is True
    end = notes["stop ended"]
    # the stop samples: from the cycle after the latch to the cycle rest is found
    stop = [c for c in bench.cycles if first_fault.t < c.t <= end]
    assert stop and all(c.rec.mode is Mode.FAULT and c.rec.segment == "stop" for c in stop)
    assert all_active([first_fault, *stop[:-1]])
    est, qd = first_fault.rec.q_est, first_fault.rec.qd_est
    for i in (0, 1):
        assert abs(stop[0].rec.q_ref[i] - est[i]) <= abs(qd[i]) * PERIOD_S + 1e-4
    assert_stop_within_limits(config, stop)
    rest_v = config.safety.rest_velocity_rad_s
    assert math.hypot(*stop[0].rec.qd_ref) > 0.9  # braking from ~1.1 rad/s
    assert all(abs(v) <= rest_v / 10 for v in stop[-1].rec.qd_ref)
    assert all(abs(v) <= rest_v for v in stop[-1].rec.qd_est)
    assert end - first_fault.t < config.safety.hold_stop_timeout_s
    rest = [c for c in bench.cycles if end <= c.t < 0.4]
    assert all(c.rec.mode is Mode.FAULT for c in rest) and all_null(rest)


def test_reset_after_e2e_errors_waits_for_the_window(e2e_stop):
    """After the stop, reset() is refused naming E2E_ERRORS while the 21 errors lie within
    e2e_window_s (the oldest at 0.300 s: refused after cycle 0.399 s) and accepted after
    cycle 0.400 s; then arm() works and the rig holds without a new fault."""
    bench, notes = e2e_stop
    refusal = notes["reset at 0.399"]
    assert isinstance(refusal, str) and refusal.startswith(
        "cause persists: E2E_ERRORS: 21 E2E errors"
    )
    assert "within 99.0 ms" in refusal
    assert notes["reset at 0.400"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm after reset"] is None
    held = since(bench.cycles, 0.401)
    assert all(c.rec.mode is Mode.ARMED for c in held) and all_active(held)
    assert len(bench.controller.fault_history) == 1


# --- valve nodes, bus, power unit ----------------------------------------------------


def test_silent_valve_node_nulls_the_spools(config, bench_factory):
    """silent_valve_node.toml (valve node 2 off the bus for 1 s from t = 2 s) while
    holding a target.

    The node's chamber pressures are the first of its streams to be missed: its last
    VALVE_PRESSURE_2 (of SYNC t - 1 ms) was read in cycle t, and PRESSURE_TIMEOUT
    latches with HOLD_STOP 16 cycles later (15 ms watchdog + 1 cycle), 30 ms before its
    heartbeat's 50 ms watchdog would. At the hold the stop is at rest at once: the
    spools are null within 5 ms. The silent node's own spool went to its fail-safe
    centre at once; node 1 gets NULL commands from then on; reset() is refused while the
    node stays silent.
    """
    scenario_, at = shipped(config, "silent_valve_node")
    bench = bench_factory(scenario_)
    bench.start(hold_program())
    bench.run_to(at + 0.07)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.PRESSURE_TIMEOUT]
    assert faults[0].reaction is Reaction.HOLD_STOP
    assert faults[0].cause == "VALVE_PRESSURE_2: no valid frame for 16.0 ms (timeout 15.0 ms)"
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9) == faults[0].t_s
    assert all_active([c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t])
    nulled = first(since(bench.cycles, first_fault.t), lambda c: c.rec.spool == NULL)
    assert nulled.t - first_fault.t <= 0.005
    assert all_null(since(bench.cycles, nulled.t))
    assert all(c.rec.mode is Mode.FAULT for c in since(bench.cycles, first_fault.t))
    node_1, node_2 = bench.simulator.valves[1], bench.simulator.valves[2]
    assert node_1.state is ValveState.READY and node_1.spool_command == 0.0
    assert node_2.silent(bench.simulator.t_s)
    assert moved(since(bench.cycles, at), bench.at(at).truth) < 0.5e-3
    refusal = bench.controller.reset()
    assert refusal is not None and refusal.startswith("cause persists: PRESSURE_TIMEOUT:")
    assert "VALVE_PRESSURE_2: no valid frame for" in refusal


def test_silent_bus_nulls_the_spools(config, bench_factory):
    """silent_bus.toml (nothing crosses the bus for 0.5 s from t = 2 s) during a cone
    sweep.

    The last samples (of SYNC t - 1 ms) are read in cycle t; SENSOR_TIMEOUT on both
    transducers latches with NULL_SPOOLS 16 cycles later (the 15 ms watchdog + 1 cycle),
    before the 50 ms heartbeat watchdogs. The NULL commands from then on are lost on the
    silent bus too: the valve nodes, without a command since t - 1 ms, go to their
    fail-safe spool (centre) 20 ms later (valve_nodes.command_timeout_s). The chamber
    pressures time out in the same cycle (PRESSURE_TIMEOUT, named second)."""
    scenario_, at = shipped(config, "silent_bus")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.04)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.SENSOR_TIMEOUT, FaultKind.PRESSURE_TIMEOUT]
    assert faults[1].t_s == faults[0].t_s
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause == (
        "TRANSDUCER_ALPHA: no valid frame for 16.0 ms (timeout 15.0 ms);"
        " TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    )
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9)
    assert all(c.rec.q_meas == (None, None) for c in since(bench.cycles, at + 0.001))
    assert all_null(since(bench.cycles, first_fault.t))
    for node in bench.simulator.valves.values():
        assert node.state is ValveState.FAILSAFE and node.spool_command == 0.0
        assert node.last_command_s == pytest.approx(at - PERIOD_S, abs=1e-9)
    assert bench.simulator.received["lost on a silent bus"] > 0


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


# --- operator commands ---------------------------------------------------------------


@pytest.fixture(scope="module")
def estop(config):
    """estop() between cycles 0.299 and 0.300 s of a cone sweep; reset 0.3 s later."""
    bench = Bench(config)
    notes: dict[str, object] = {}
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S)
    bench.drain()
    bench.controller.estop()
    notes["frames of estop()"] = bench.drain()[0]
    notes["mode"] = bench.controller.mode
    notes["set_target right after estop()"] = bench.controller.set_target(0.0, 0.0)
    notes["faults right after estop()"] = bench.controller.faults
    bench.step()
    notes["faults in ESTOP"] = bench.controller.faults
    notes["set_target in ESTOP"] = bench.controller.set_target(0.0, 0.0)
    bench.run_to(0.6)
    notes["reset"] = bench.controller.reset()
    notes["mode after reset"] = bench.controller.mode
    notes["arm"] = bench.controller.arm()
    bench.run_to(0.65)
    yield bench, notes
    bench.close()


def test_estop_nulls_the_spools_at_once(estop):
    """estop() itself puts NULL commands (spool 0) for both valves on the bus, before the
    next cycle; mode ESTOP (a latched ESTOP fault, NULL_SPOOLS), and every later cycle
    writes NULL. The platform, moving at ~1.1 rad/s, stops within the valves' closing
    time and the oil's compliance: at most 8 mrad from where it was (5.6 here), and the
    compliance oscillation dies out (the last 50 ms within 1 mrad)."""
    bench, notes = estop
    frames = notes["frames of estop()"]
    assert sorted(m.valve for m in frames) == [1, 2]
    assert all(m.mode is ValveMode.NULL and m.spool == 0.0 for m in frames)
    assert notes["mode"] is Mode.ESTOP
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ESTOP]
    assert faults[0].reaction is Reaction.NULL_SPOOLS and faults[0].cause == "e-stop commanded"
    after = [c for c in bench.cycles if FAULT_AT_S <= c.t < 0.6]
    assert all(c.rec.mode is Mode.ESTOP for c in after) and all_null(after)
    assert notes["faults in ESTOP"] == ("ESTOP: e-stop commanded",)
    assert "FAULT at t = 0.300 s: ESTOP: e-stop commanded -> null_spools (mode estop)" in (
        bench.lockstep.log_lines
    )
    where = bench.at(FAULT_AT_S).truth
    assert moved(after, where) < 8e-3
    last = [c for c in after if c.t >= 0.55]
    for i in (0, 1):
        assert max(c.truth[i] for c in last) - min(c.truth[i] for c in last) < 1e-3


def test_reset_after_estop_and_arm_again(estop):
    """Nothing of an e-stop persists: reset() succeeds (IDLE), arm() holds the pose, and
    the platform does not move (0.1 mrad over 50 ms)."""
    bench, notes = estop
    assert notes["reset"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm"] is None
    held = since(bench.cycles, 0.6)
    assert all(c.rec.mode is Mode.ARMED for c in held) and all_active(held)
    assert moved(held, held[0].truth) < 0.1e-3
    assert len(bench.controller.fault_history) == 1


@pytest.fixture(scope="module")
def disarm_moving(config):
    """disarm() between cycles 0.299 and 0.300 s of a cone sweep."""
    bench = Bench(config)
    c = bench.controller
    notes: dict[str, object] = {}
    notes["set_target in INIT"] = c.set_target(0.0, 0.0)
    bench.run_to(0.05)
    notes["set_target in IDLE"] = c.set_target(0.0, 0.0)
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S)
    notes["disarm"] = c.disarm()
    notes["mode after disarm"] = c.mode
    notes["stopping"] = c.safety.stopping
    notes["set_target during stop"] = c.set_target(0.0, 0.0)
    notes["arm during stop"] = c.arm()
    bench.run_to(0.45, until=lambda cycle: cycle.rec.mode is Mode.IDLE)
    notes["idle at"] = bench.cycles[-1].t
    bench.run_to(0.45)
    notes["set_target after"] = c.set_target(0.0, 0.0)
    yield bench, notes
    bench.close()


def test_disarm_while_moving_stops_then_idles_with_null_spools(config, disarm_moving):
    """disarm() while sweeping at ~1.1 rad/s: still ARMED while a jerk-limited stop runs
    (ACTIVE commands, reference within the acceleration and jerk limits), then IDLE in
    the cycle rest is reached (43 ms here, within hold_stop_timeout), with NULL commands
    from that cycle on. No fault."""
    bench, notes = disarm_moving
    assert notes["disarm"] is None
    assert notes["mode after disarm"] is Mode.ARMED and notes["stopping"] is True
    idle = notes["idle at"]
    stop = [c for c in bench.cycles if FAULT_AT_S < c.t <= idle]
    assert all(c.rec.segment == "stop" for c in stop)
    assert all(c.rec.mode is Mode.ARMED for c in stop[:-1]) and all_active(stop[:-1])
    assert_stop_within_limits(config, stop)
    assert math.hypot(*stop[0].rec.qd_ref) > 0.9
    assert all(abs(v) <= config.safety.rest_velocity_rad_s / 10 for v in stop[-1].rec.qd_ref)
    assert idle - FAULT_AT_S < config.safety.hold_stop_timeout_s
    after = since(bench.cycles, idle)
    assert all(c.rec.mode is Mode.IDLE for c in after) and all_null(after)
    assert kinds(bench) == []


def test_motion_commands_are_refused_unless_armed(disarm_moving, long_dropout, e2e_stop, estop):
    """set_target / run_program are refused, naming why, in INIT and IDLE (not armed),
    in FAULT and ESTOP (reset and arm first) and while a stop runs (a disarm's or a
    HOLD_STOP); arm() is refused during either stop and in FAULT."""
    _, d = disarm_moving
    assert d["set_target in INIT"] == "not armed (mode INIT); arm first"
    assert d["set_target in IDLE"] == "not armed (mode IDLE); arm first"
    assert d["set_target after"] == "not armed (mode IDLE); arm first"
    assert d["set_target during stop"] == "a stop is running; wait until the rig is at rest"
    assert d["arm during stop"] == "a stop is still running (disarm in progress)"
    _, f = long_dropout
    refusal = f["set_target in FAULT"]
    assert refusal.startswith("FAULT: latched SENSOR_TIMEOUT: TRANSDUCER_BETA")
    assert refusal.endswith("reset and arm first")
    assert f["arm in FAULT"].startswith("FAULT: latched SENSOR_TIMEOUT")
    _, e = e2e_stop
    assert e["set_target during stop"] == "a stop is running; wait until the rig is at rest"
    assert e["run_program during stop"] == "a stop is running; wait until the rig is at rest"
    assert e["arm during stop"].startswith("FAULT: latched E2E_ERRORS")
    assert e["reset during stop"] == "a HOLD_STOP is still running; reset once the rig is at rest"
    _, s = estop
    assert s["set_target in ESTOP"] == (
        "ESTOP: latched ESTOP: e-stop commanded; reset and arm first"
    )


def test_estop_is_named_at_once(estop):
    """Between estop() and the next cycle, Controller.faults and a refused set_target
    already name the ESTOP (the status published right after the command shows it)."""
    _, notes = estop
    assert notes["faults right after estop()"] == ("ESTOP: e-stop commanded",)
    assert notes["set_target right after estop()"] == (
        "ESTOP: latched ESTOP: e-stop commanded; reset and arm first"
    )


# --- following error, limits, timing --------------------------------------------------


def following_violation(config: RigConfig, cycle: Cycle, factor: float = 1.0) -> bool:
    """Whether the cycle's record breaks the (velocity-scaled) following error limit."""
    s = config.safety
    vmax = config.controller.limits.velocity_rad_s
    r = cycle.rec
    return any(
        abs(r.q_ref[i] - r.q_est[i])
        > factor
        * following_error_limit(
            s.min_following_error_rad, s.max_following_error_rad, r.qd_ref[i], vmax[i]
        )
        for i in (0, 1)
    )


def test_following_error_holds_a_stop(config, bench_factory):
    """weak_valves.toml (the valves pass 60 % of the modelled flow), a 20 deg step on
    alpha: the platform falls behind until FOLLOWING_ERROR latches with HOLD_STOP in the
    very first cycle whose record breaks the velocity-scaled limit (0.284 s). The stop
    starts from the measured state, decelerates within the limits and reaches rest
    (45 ms here) without escalating; then the spools are null. Under the law before the
    robust one: the robust law learns the weak valves' gain and follows (no fault)."""
    config = previous_law(config)
    bench = bench_factory(
        load_scenario(SCENARIOS / "weak_valves.toml", config.plant.mismatch), rig_config=config
    )
    bench.start([Target(math.radians(20.0), 0.0, 0.3)])
    bench.run_to(0.4)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR]
    assert faults[0].reaction is Reaction.HOLD_STOP
    assert faults[0].cause.startswith("alpha following error")
    first_fault = latched(bench.cycles)
    running = [c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t]
    assert not any(following_violation(config, c) for c in running)
    assert following_violation(config, first_fault)
    assert first_fault.t == pytest.approx(0.284, abs=1e-9)
    stop = [c for c in bench.cycles if c.t > first_fault.t and c.rec.segment in ("stop", "stopped")]
    est, qd = first_fault.rec.q_est, first_fault.rec.qd_est
    assert abs(stop[0].rec.q_ref[0] - est[0]) <= abs(qd[0]) * PERIOD_S + 1e-4
    assert_stop_within_limits(config, stop)
    end = first(stop, lambda c: c.rec.spool == NULL)
    assert end.t - first_fault.t < config.safety.hold_stop_timeout_s
    assert all_active([c for c in stop if c.t < end.t])
    assert all_null(since(bench.cycles, end.t))
    assert all(c.rec.mode is Mode.FAULT for c in since(bench.cycles, first_fault.t))


def test_a_following_error_that_grows_during_its_stop_escalates(config, bench_factory):
    """Oil 20 times softer than modelled (bulk_modulus_factor 0.05), a 15 deg cone: the
    actuators lag, FOLLOWING_ERROR latches with HOLD_STOP, and the error keeps growing
    during the stop: STOP_FAILED latches with NULL_SPOOLS in the first stop cycle whose
    error exceeds following_error_escalation_factor (2) times the limit; the spools are
    null from that cycle. Under the law before the robust one (whose slower feedback on
    this plant, 8x softer than its envelope, loses the estimate first)."""
    config = previous_law(config)
    bench = bench_factory(
        scenario(config, "[mismatch]\nbulk_modulus_factor = 0.05\n"), rig_config=config
    )
    bench.start([ConeSweep(math.radians(15.0), 2.0 * math.pi, 2.0)])
    bench.run_to(0.3)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR, FaultKind.STOP_FAILED]
    assert [f.reaction for f in faults] == [Reaction.HOLD_STOP, Reaction.NULL_SPOOLS]
    assert faults[1].cause.startswith("during the HOLD_STOP, beta following error")
    fe_at, failed_at = faults[0].t_s, faults[1].t_s
    stop = [c for c in bench.cycles if fe_at < c.t < failed_at]
    assert stop and all(c.rec.segment == "stop" for c in stop) and all_active(stop)
    assert not any(following_violation(config, c, factor=2.0) for c in stop)
    escalated = first(bench.cycles, lambda c: c.t == failed_at)
    assert following_violation(config, escalated, factor=2.0)
    assert all_null(since(bench.cycles, failed_at))


def test_stroke_limit_nulls_the_spools(config, bench_factory):
    """No fault kind of the simulator pushes the platform past the strokes while the
    trajectory keeps 5 mm inside them (`workspace_margin_m`; a plant far heavier than
    modelled does, below). Here the safety layer's margin is 8 mm instead of 2, so a
    target the trajectory accepts (alpha 0.34 rad: actuator 2 at
    204.4 mm, 6.4 mm inside) lies beyond it. STROKE_LIMIT latches with NULL_SPOOLS in the
    first cycle whose estimated stroke is below 198 + 8 mm; the platform stops within the
    oil's compliance, far from the true end stop. reset() is refused while it still
    moves; at rest it is accepted, and arming there is a recovery: the limit follows the
    platform back in, and a target inside takes it there."""
    safety = SafetyConfig.from_rig(config, stroke_margin_m=8e-3)
    bench = bench_factory(safety=safety)
    bench.start([Target(0.34, 0.0, 1.0)])
    bench.run_to(0.35)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.STROKE_LIMIT]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause.startswith("actuator 2 length 205.")
    low = config.actuators.stroke_min_m + 8e-3
    first_fault = latched(bench.cycles)
    assert first_fault is first(bench.cycles, lambda c: c.rec.d_m[1] < low)
    assert all_null(since(bench.cycles, first_fault.t))
    assert min(bench.strokes(c.truth)[1] for c in bench.cycles) > low - 1e-3
    refusal = bench.controller.reset()
    assert refusal is not None and refusal.startswith("cause persists: STROKE_LIMIT: still moving")
    bench.run_to(0.9)  # at rest where the null spools locked it, beyond the 8 mm margin
    assert bench.cycles[-1].rec.d_m[1] < low
    assert bench.controller.reset() is None
    assert bench.controller.arm() is None and bench.controller.safety.recovering
    assert bench.controller.set_target(0.0, 0.0) is None
    bench.run_to(1.6)
    assert bench.controller.mode is Mode.ARMED and bench.controller.faults == ()
    assert not bench.controller.safety.recovering
    assert max(abs(x) for x in bench.cycles[-1].truth) < 0.5e-3


def test_angle_limit_nulls_the_spools(config, bench_factory):
    """As for the strokes: max_angle_rad is set to 0.1 rad (the workspace ends near 0.48)
    and the target is 0.12 rad. ANGLE_LIMIT latches with NULL_SPOOLS in the first cycle
    whose estimated |alpha| exceeds 0.1 rad; moving at ~1.2 rad/s, the platform stops
    within 10 mrad of it (6.4 here)."""
    bench = bench_factory(safety=SafetyConfig.from_rig(config, max_angle_rad=(0.1, 0.1)))
    bench.start([Target(0.12, 0.0, 1.0)])
    bench.run_to(0.25)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ANGLE_LIMIT]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert re.match(r"alpha 5\.7[4-9] deg beyond the limit ±5\.73 deg", faults[0].cause)
    first_fault = latched(bench.cycles)
    assert first_fault is first(bench.cycles, lambda c: abs(c.rec.q_est[0]) > 0.1)
    assert all_null(since(bench.cycles, first_fault.t))
    assert max(c.truth[0] for c in bench.cycles) < 0.1 + 10e-3


def test_a_heavy_load_stopped_by_the_stroke_limit(config):
    """A plant 10 times heavier than modelled (load mass and inertias), a 20 deg step on
    alpha, under the law before the robust one (which faults SATURATION first on this
    plant, far outside its envelope): FOLLOWING_ERROR latches with HOLD_STOP while the
    platform runs ahead at ~2 rad/s; no stop from that state stays inside (the shaped
    stop brakes harder and still ends past it: tests/test_feasibility.py), so
    STROKE_LIMIT latches during the stop, escalating to NULL_SPOOLS in that cycle."""
    cfg = previous_law(config)
    bench = Bench(
        cfg, scenario(cfg, "[mismatch]\nload_mass_factor = 10.0\ninertia_factor = 10.0\n")
    )
    bench.start([Target(math.radians(20.0), 0.0, 0.3)])
    bench.run_to(0.3)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.FOLLOWING_ERROR, FaultKind.STROKE_LIMIT]
    assert [f.reaction for f in faults] == [Reaction.HOLD_STOP, Reaction.NULL_SPOOLS]
    low = config.actuators.stroke_min_m + config.safety.stroke_margin_m
    escalated = first(bench.cycles, lambda c: c.t == faults[1].t_s)
    assert escalated is first(bench.cycles, lambda c: c.rec.d_m[1] < low)
    assert all(c.rec.segment == "stop" for c in bench.cycles if faults[0].t_s < c.t < faults[1].t_s)
    assert all_null(since(bench.cycles, faults[1].t_s))
    bench.close()


def test_a_stalled_loop_faults_on_missed_deadlines(config, bench_factory):
    """The loop stalls for 25 periods while holding (the plant runs on with the last
    commands; the late cycle is at 0.325 s, 25 deadlines after 0.299 s). In that cycle
    DEADLINE_MISSES (25 >= 20 in a row) latches, and so does VALVE_FAILSAFE: the valve
    nodes, without a command for 20 ms, went to fail-safe and their heartbeats, read in
    the same cycle, say so; and ESTIMATE_INVALID: the estimate, carried over the 25
    skipped periods, has gone 25 ms without a sample (limit 20). NULL_SPOOLS in that
    cycle."""
    bench = bench_factory()
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S)
    stalled_to = FAULT_AT_S + 0.025
    bench.lockstep.plant.step_to(stalled_to)
    bench.lockstep.k = round(stalled_to / PERIOD_S)
    late = bench.step()
    bench.run_to(stalled_to + 0.02)
    assert late.t == pytest.approx(stalled_to, abs=1e-9)
    faults = bench.controller.fault_history
    assert {f.kind for f in faults} == {
        FaultKind.DEADLINE_MISSES,
        FaultKind.VALVE_FAILSAFE,
        FaultKind.ESTIMATE_INVALID,
    }
    assert all(f.t_s == late.t and f.reaction is Reaction.NULL_SPOOLS for f in faults)
    by_kind = {f.kind: f.cause for f in faults}
    assert by_kind[FaultKind.DEADLINE_MISSES] == "25 consecutive missed deadlines (limit 20)"
    assert "FAILSAFE" in by_kind[FaultKind.VALVE_FAILSAFE]
    assert late.rec.mode is Mode.FAULT and all_null([c for c in bench.cycles if c.t >= late.t])


# --- arming interlocks -----------------------------------------------------------------


def _bad_frame() -> can.Message:
    frame = protocol.encode(
        protocol.TransducerSample(protocol.Axis.ALPHA, 0.0, protocol.TransducerStatus.OK, 0, 0)
    )
    frame.data[0] ^= 0xFF
    return frame


@pytest.fixture(scope="module")
def interlocks(config):
    """Never moving: arm() tried before and after each interlock's cause, then disarmed.

    0.030-0.033 s: the loop stalls (4 missed deadlines, late cycle 0.034 s);
    cycle 0.150 s: 21 bad frames at once (E2E errors);
    0.270-0.370 s: valve node 1 silent; 0.400-0.430 s: TRANSDUCER_BETA reports ERROR;
    0.500 s: supply loss (ramp 50 ms).
    """
    bench = Bench(
        config,
        scenario(
            config,
            """
            [[event]]
            at_s = 0.27
            fault = "silent_valve_node"
            valve = 1
            duration_s = 0.1
            [[event]]
            at_s = 0.4
            fault = "transducer_error"
            axis = "beta"
            duration_s = 0.03
            [[event]]
            at_s = 0.5
            fault = "supply_loss"
            ramp_s = 0.05
            """,
        ),
    )
    c = bench.controller
    arm: dict[str, object] = {}
    mode: dict[str, Mode] = {}

    def attempt(name: str, disarm: bool = True) -> None:
        mode[name] = c.mode
        arm[name] = c.arm()
        if arm[name] is None and disarm:
            assert c.disarm() is None and c.mode is Mode.IDLE

    attempt("before any cycle")
    bench.step()
    attempt("after cycle 0")
    bench.run_to(0.02)
    attempt("after cycle 0.019")
    bench.run_to(0.03)
    bench.lockstep.plant.step_to(0.034)  # the stall: deadlines 0.030-0.033 s missed
    bench.lockstep.k = 34
    bench.step()
    attempt("after the late cycle 0.034")
    bench.run_to(0.134)
    attempt("after cycle 0.133")
    bench.step()
    attempt("after cycle 0.134", disarm=False)
    mode["armed"] = c.mode
    assert c.disarm() is None
    mode["disarmed"] = c.mode
    bench.step()
    mode["cycle after disarm"] = bench.cycles[-1].rec.mode
    arm["commands after disarm"] = bench.cycles[-1].commands
    bench.run_to(0.15)
    for _ in range(21):
        bench.sniffer.send(_bad_frame())
    bench.step()
    attempt("after the bad frames")
    bench.run_to(0.26)
    attempt("0.1 s after the bad frames")
    bench.run_to(0.34)
    attempt("valve node 1 silent")
    bench.run_to(0.39)
    attempt("valve node 1 back")
    bench.run_to(0.42)
    attempt("beta reports ERROR")
    bench.run_to(0.45)
    attempt("beta back")
    bench.run_to(0.501)
    attempt("supply lost")
    bench.run_to(0.56)
    attempt("supply at tank pressure")
    arm["faults"] = tuple(bench.controller.fault_history)
    yield arm, mode
    bench.close()


def test_arm_is_refused_until_the_sensors_and_nodes_are_heard(interlocks):
    """Before any cycle there is nothing to judge; after cycle 0 (INIT: no sample yet)
    every missing stream is named, and the timing count (1 of 100 cycles); once all are
    heard (IDLE by 0.019 s) only the timing is left."""
    arm, mode = interlocks
    assert arm["before any cycle"] == "no cycle has run yet"
    assert mode["after cycle 0"] is Mode.INIT
    refusal = arm["after cycle 0"]
    for name in (
        "TRANSDUCER_ALPHA: never received",
        "TRANSDUCER_BETA: never received",
        "estimate invalid: alpha: no measurement yet",
        "VALVE_STATUS_1: never received",
        "VALVE_STATUS_2: never received",
        "HPU_STATUS: never received",
        "timing: 1 cycles since the last missed deadline or start (needs 100)",
    ):
        assert name in refusal
    assert mode["after cycle 0.019"] is Mode.IDLE
    assert arm["after cycle 0.019"] == (
        "timing: 20 cycles since the last missed deadline or start (needs 100)"
    )


def test_arm_needs_100_healthy_cycles(interlocks):
    """A stall (4 missed deadlines before cycle 0.034 s) restarts the count: refused at
    0 cycles after the late cycle and at 99 (after cycle 0.133 s), accepted at exactly
    100 (after cycle 0.134 s). disarm() at rest: IDLE at once, NULL from the next cycle."""
    arm, mode = interlocks
    assert arm["after the late cycle 0.034"] == (
        "timing: 0 cycles since the last missed deadline or start (needs 100)"
    )
    assert arm["after cycle 0.133"] == (
        "timing: 99 cycles since the last missed deadline or start (needs 100)"
    )
    assert arm["after cycle 0.134"] is None and mode["armed"] is Mode.ARMED
    assert mode["disarmed"] is Mode.IDLE and mode["cycle after disarm"] is Mode.IDLE
    commands = arm["commands after disarm"]
    assert len(commands) == 2 and all(m.mode is ValveMode.NULL for m in commands)
    # missed deadlines while not armed are no fault: nothing is commanded
    assert arm["faults"] == ()


def test_arm_is_refused_with_too_many_e2e_errors(interlocks):
    """21 bad frames in one cycle: refused naming the E2E errors; accepted once they are
    older than e2e_window_s (0.1 s)."""
    arm, _ = interlocks
    refusal = arm["after the bad frames"]
    assert isinstance(refusal, str) and refusal.startswith("21 E2E errors")
    assert arm["0.1 s after the bad frames"] is None


def test_arm_is_refused_with_a_silent_valve_node(interlocks):
    """Valve node 1 silent since 0.270 s: refused after cycle 0.339 s naming its stale
    heartbeat; accepted again once it is back (READY) by 0.389 s."""
    arm, mode = interlocks
    refusal = arm["valve node 1 silent"]
    assert isinstance(refusal, str) and refusal.startswith("VALVE_STATUS_1: no valid frame for")
    assert "(timeout 50.0 ms)" in refusal and "VALVE_STATUS_2" not in refusal
    assert mode["valve node 1 silent"] is Mode.IDLE
    assert arm["valve node 1 back"] is None


def test_arm_is_refused_with_a_sensor_timed_out(interlocks):
    """TRANSDUCER_BETA reporting ERROR since 0.400 s (its frames are refused): after
    cycle 0.419 s the rig is back in INIT and arm() names the transducer; accepted again
    once it is back."""
    arm, mode = interlocks
    assert mode["beta reports ERROR"] is Mode.INIT
    assert (
        arm["beta reports ERROR"] == "TRANSDUCER_BETA: no valid frame for 19.0 ms (timeout 15.0 ms)"
    )
    assert mode["beta back"] is Mode.IDLE and arm["beta back"] is None


def test_arm_is_refused_with_the_supply_lost(interlocks):
    """The HPU reports FAULT from 0.500 s: refused naming it, with the pressure, in the
    same cycle, and still once the supply is down to tank pressure."""
    arm, _ = interlocks
    assert arm["supply lost"] == "HPU reports FAULT (supply 70.0 bar)"
    assert arm["supply at tank pressure"] == "HPU reports FAULT (supply 2.0 bar)"


# --- the other fault kinds of the simulator's scenarios --------------------------------

RIDDEN_THROUGH = [
    # (fault, its keys, what the bus reader / estimator counted)
    (
        "burst_loss",
        {"duration_s": 0.01},
        {
            "lost": {
                "ALPHA": 10,
                "BETA": 10,
                "VALVE_PRESSURE_1": 10,
                "VALVE_PRESSURE_2": 10,
                "VALVE_STATUS_1": 1,
                "VALVE_STATUS_2": 1,
                "HPU_STATUS": 1,
            }
        },
    ),
    (
        "repeated_counter",
        {"message": "TRANSDUCER_BETA", "count": 2},
        {"rejected": {"BETA: repeated counter": 2}, "e2e": 2},
    ),
    (
        "stale_frame",
        {"message": "TRANSDUCER_ALPHA", "count": 2},
        {"rejected": {"ALPHA: repeated counter": 2}, "e2e": 2},
    ),
    (
        "wrong_length",
        {"message": "TRANSDUCER_BETA", "count": 1, "dlc": 5},
        {"frame_faults": {"wrong length": 1}, "lost": {"BETA": 1}, "e2e": 1},
    ),
    (
        "out_of_range_angle",
        {"axis": "beta", "count": 1, "angle_rad": 2.0},
        {"frame_faults": {"out of range": 1}, "lost": {"BETA": 1}, "e2e": 1},
    ),
    ("noise_spike", {"axis": "alpha", "count": 2, "amplitude_rad": 0.05}, {"outliers": 2}),
    (
        "transducer_error",
        {"axis": "beta", "duration_s": 0.01},
        {"rejected": {"BETA: status ERROR": 10}},
    ),
]


@pytest.mark.parametrize(
    ("fault", "keys", "counted"), RIDDEN_THROUGH, ids=[case[0] for case in RIDDEN_THROUGH]
)
def test_brief_faults_are_ridden_through(config, bench_factory, fault, keys, counted):
    """One short fault at 0.300 s during the cone sweep: the bad, lost or refused frames
    are counted (and E2E errors, where the frame failed a check), none is fused, no
    stream is silent for more than 10 ms (under the 15 ms watchdog), so no fault: the
    sweep goes on with the tracking error against the truth under 0.5 mrad (0.13 mrad
    nominal) over the next 50 ms."""
    bench = bench_factory(event(config, fault, **keys))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.05)
    io, estimator = bench.controller.io, bench.controller.estimator
    assert kinds(bench) == []
    window = since(bench.cycles, FAULT_AT_S)
    assert all(c.rec.mode is Mode.RUNNING for c in window) and all_active(window)
    assert dict(io.lost_frames) == counted.get("lost", {})
    assert dict(io.rejected) == counted.get("rejected", {})
    assert dict(io.frame_faults) == counted.get("frame_faults", {})
    assert io.e2e_errors == counted.get("e2e", 0)
    assert estimator.rejected == counted.get("outliers", 0)
    assert max(tracking_error(c) for c in window) < 0.5e-3


def test_frozen_sensor_at_rest_is_harmless(config, bench_factory):
    """A transducer frozen for 50 ms while the platform holds still repeats what it would
    have measured: nothing to detect, no fault, the platform within 0.3 mrad of the same
    hold undisturbed (0.19 here: the hold still settles by ~0.09 mrad after 0.3 s, and
    for 50 ms the loop holds a value that no longer follows it)."""
    bench = bench_factory(event(config, "frozen_sensor", axis="alpha", duration_s=0.05))
    undisturbed = bench_factory()
    for b in (bench, undisturbed):
        b.start(hold_program())
        b.run_to(FAULT_AT_S + 0.1)
    assert kinds(bench) == []
    window = since(bench.cycles, FAULT_AT_S)
    assert all_active(window)
    calm = since(undisturbed.cycles, FAULT_AT_S)
    apart = max(abs(a.truth[0] - b.truth[0]) for a, b in zip(window, calm, strict=True))
    assert apart < 0.3e-3


def test_frozen_sensor_in_motion_is_caught(config, bench_factory):
    """alpha frozen for 50 ms during the sweep (alpha moving at ~0.5 rad/s): the frozen
    samples part from the estimate; a fault latches within 25 cycles and ends in null
    spools. Which fault depends on the estimator's gate (reworked as this is written):
    today FOLLOWING_ERROR (HOLD_STOP) at 0.324 s; rejecting every frozen sample instead
    gives ESTIMATE_INVALID (NULL_SPOOLS) after max_prediction_s, at 0.320 s."""
    bench = bench_factory(event(config, "frozen_sensor", axis="alpha", duration_s=0.05))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.15)
    faults = bench.controller.fault_history
    assert faults and faults[0].kind in (FaultKind.FOLLOWING_ERROR, FaultKind.ESTIMATE_INVALID)
    assert faults[0].reaction is REACTION[faults[0].kind]
    assert faults[0].t_s <= FAULT_AT_S + 0.025
    assert bench.controller.mode is Mode.FAULT and all_null(bench.cycles[-10:])


def test_small_sensor_offset_step_moves_the_platform_by_it(config, bench_factory):
    """A 0.3 mrad step in alpha's mounting offset (within the gate): no fault; the loop
    holds the measured angle, so the platform moves by -0.3 mrad against the same hold
    undisturbed (which still settles by ~0.09 mrad after 0.3 s under the robust law)."""
    offset = 3e-4
    bench = bench_factory(event(config, "sensor_offset_step", axis="alpha", offset_rad=offset))
    undisturbed = bench_factory()
    for b in (bench, undisturbed):
        b.start(hold_program())
        b.run_to(FAULT_AT_S + 0.15)
    assert kinds(bench) == []
    assert bench.controller.estimator.rejected == 0
    moved_by = bench.cycles[-1].truth[0] - undisturbed.cycles[-1].truth[0]
    assert moved_by == pytest.approx(-offset, abs=0.05e-3)


def test_large_sensor_offset_step_invalidates_the_estimate(config, bench_factory):
    """A 20 mrad step in alpha's offset, beyond anything the estimator believes (gate,
    and the re-acquisition's 10 mrad): every sample is refused from cycle 0.301 s; the
    last fused one (of SYNC 0.299 s, fused in cycle 0.300) is more than max_prediction_s
    (20 ms) old in cycle 0.320 s, where ESTIMATE_INVALID latches with NULL_SPOOLS."""
    bench = bench_factory(event(config, "sensor_offset_step", axis="alpha", offset_rad=0.02))
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S + 0.05)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ESTIMATE_INVALID]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause.startswith("estimate invalid: alpha: no fused measurement")
    assert faults[0].t_s == pytest.approx(FAULT_AT_S + 0.020, abs=1e-9)
    assert all_null(since(bench.cycles, faults[0].t_s))


@pytest.mark.parametrize(
    ("fault", "keys", "cause"),
    [
        (
            "burst_loss",
            {"duration_s": 0.02},
            "TRANSDUCER_ALPHA: no valid frame for 16.0 ms (timeout 15.0 ms);"
            " TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)",
        ),
        (
            "transducer_error",
            {"axis": "beta", "duration_s": 0.05},
            "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)",
        ),
    ],
    ids=["burst_loss", "transducer_error"],
)
def test_longer_sensor_faults_time_out(config, bench_factory, fault, keys, cause):
    """20 ms of lost frames, or 50 ms of a transducer reporting ERROR, from 0.300 s
    during the sweep: SENSOR_TIMEOUT latches with NULL_SPOOLS in cycle 0.316 s (the last
    good samples were read in cycle 0.300 s; 15 ms watchdog + 1 cycle). A burst loses
    the chamber pressures as well: PRESSURE_TIMEOUT latches in the same cycle."""
    bench = bench_factory(event(config, fault, **keys))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.03)
    faults = bench.controller.fault_history
    expected = [FaultKind.SENSOR_TIMEOUT]
    if fault == "burst_loss":
        expected.append(FaultKind.PRESSURE_TIMEOUT)
        assert faults[1].t_s == faults[0].t_s
    assert [f.kind for f in faults] == expected
    assert faults[0].cause == cause and faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].t_s == pytest.approx(FAULT_AT_S + 0.016, abs=1e-9)
    assert all_null(since(bench.cycles, faults[0].t_s))
    assert all_active([c for c in bench.cycles if FAULT_AT_S <= c.t < faults[0].t_s])


def test_sensor_faults_scenario(config, bench_factory):
    """sensor_faults.toml as shipped (one of each transducer fault), holding a target.

    The noise spike (1.0 s, 2 samples) is gated out, the out-of-range frame (1.5 s)
    counted as an E2E error, the frozen sensor (2.0-2.1 s, at rest) ridden through: its
    release is a 1.2 mrad step (the platform drifted meanwhile), which the estimator
    re-acquires (before that rework it oscillated into ESTIMATE_INVALID at 2.353 s). The
    first fault is the transducer error (2.5 s, 50 ms of ERROR status): SENSOR_TIMEOUT on
    TRANSDUCER_BETA in cycle 2.516 s (15 ms watchdog + 1 cycle). The later events find
    the rig in FAULT; each kind has its own test above."""
    bench = bench_factory(load_scenario(SCENARIOS / "sensor_faults.toml", config.plant.mismatch))
    bench.start(hold_program())
    bench.run_to(2.52)
    faults = bench.controller.fault_history
    assert [(f.kind, f.t_s) for f in faults] == [(FaultKind.SENSOR_TIMEOUT, pytest.approx(2.516))]
    assert faults[0].cause == "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    assert bench.controller.io.frame_faults == {"out of range": 1}
    assert bench.controller.estimator.rejected >= 2
