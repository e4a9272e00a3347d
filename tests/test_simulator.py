"""The plant simulator as a controller sees it over CAN: transducer samples and the valve
nodes' chamber pressures on SYNC (or free-running), valve and HPU status heartbeats, valve
node command supervision (timeout, CRC, alive counter), determinism, and the lockstep
virtual-bus endpoint.

Simulated time only: a small `Bench` plays the controller, one cycle per millisecond.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import can
import pytest

from plant_sim.compiled import compiled_plant_advance
from plant_sim.endpoints import LockstepPlant
from plant_sim.plant import P_A_1, P_A_2, P_B_1, P_B_2, SPOOL_1, SPOOL_2
from plant_sim.scenario import NO_FAULTS, Scenario
from plant_sim.simulator import Simulator
from rig import protocol
from rig.config import RigConfig, SamplingMode
from rig.protocol import (
    Axis,
    CounterCheck,
    CounterMonitor,
    FrameFault,
    HpuState,
    HpuStatus,
    Sync,
    TransducerSample,
    TransducerStatus,
    ValveCommand,
    ValveMode,
    ValvePressure,
    ValveState,
    ValveStatus,
)

CYCLE_S = 1e-3
LSB_RAD = 2.0 * math.pi / 2**16
SPOOL_INDEX = {1: SPOOL_1, 2: SPOOL_2}
ALPHA_ID = protocol.TRANSDUCER_IDS[Axis.ALPHA]
BETA_ID = protocol.TRANSDUCER_IDS[Axis.BETA]
PRESSURE_IDS = protocol.VALVE_PRESSURE_IDS
PRESSURE_STEP_PA = 1e3  # VALVE_PRESSURE's 0.01 bar


@pytest.fixture(scope="module", autouse=True)
def compiled_plant() -> None:
    """Compile the plant once, before the first test (a few seconds per process)."""
    compiled_plant_advance()


# --- a controller on simulated time ---------------------------------------------------


@dataclass
class Received:
    t: float
    message: protocol.Decoded | FrameFault
    frame: can.Message


@dataclass
class Bench:
    """Plays the controller: at cycle k (t = k ms) it sends SYNC (k % 256) and both
    valve commands, then advances the plant to (k + 1) ms and decodes what came back.

    Per-valve `spool`, `mode` and `commanding` may be changed between runs; `extra`
    is called after the normal frames of each cycle to send more (faulty) frames.
    """

    sim: Simulator
    spool: dict[int, float] = field(default_factory=lambda: {1: 0.0, 2: 0.0})
    mode: dict[int, ValveMode] = field(
        default_factory=lambda: {1: ValveMode.ACTIVE, 2: ValveMode.ACTIVE}
    )
    commanding: dict[int, bool] = field(default_factory=lambda: {1: True, 2: True})
    syncing: bool = True
    extra: Callable[[Bench, int], None] | None = None
    k: int = 0
    cmd_counter: dict[int, int] = field(default_factory=lambda: {1: 0, 2: 0})
    received: list[Received] = field(default_factory=list)
    truth: dict[int, tuple[float, float]] = field(default_factory=dict)  # at each SYNC
    # (p_A, p_B) of valve 1 and of valve 2 at each SYNC
    pressure_truth: dict[int, dict[int, tuple[float, float]]] = field(default_factory=dict)
    spool_at: dict[int, tuple[float, float]] = field(default_factory=dict)  # after cycle
    valve_state_at: dict[int, tuple[ValveState, ValveState]] = field(default_factory=dict)

    def command(self, valve: int, mode: ValveMode, spool: float, counter: int) -> None:
        self.sim.receive(protocol.encode(ValveCommand(valve, mode, spool, counter, self.k % 256)))

    def cycle(self) -> None:
        k, sim = self.k, self.sim
        assert sim.t_s == pytest.approx(k * CYCLE_S, abs=1e-9)
        self.truth[k] = sim.true_angles()
        st = sim.state
        self.pressure_truth[k] = {
            1: (float(st[P_A_1]), float(st[P_B_1])),
            2: (float(st[P_A_2]), float(st[P_B_2])),
        }
        if self.syncing:
            sim.receive(protocol.encode(Sync(k % 256)))
        for valve in (1, 2):
            if self.commanding[valve]:
                self.cmd_counter[valve] = protocol.next_counter(self.cmd_counter[valve])
                self.command(valve, self.mode[valve], self.spool[valve], self.cmd_counter[valve])
        if self.extra is not None:
            self.extra(self, k)
        self.k += 1
        for frame in sim.advance_to(self.k * CYCLE_S):
            self.received.append(Received(frame.timestamp, protocol.decode(frame), frame))
        self.spool_at[self.k] = (float(sim.state[SPOOL_1]), float(sim.state[SPOOL_2]))
        self.valve_state_at[self.k] = (sim.valves[1].state, sim.valves[2].state)

    def run_to(self, t_s: float) -> Bench:
        while self.k < round(t_s / CYCLE_S):
            self.cycle()
        return self

    # what came back, by arbitration id
    def on(self, arbitration_id: int) -> list[Received]:
        return [r for r in self.received if (r.frame.arbitration_id == arbitration_id)]

    def samples(self, axis: Axis) -> list[Received]:
        return [
            r
            for r in self.on(protocol.TRANSDUCER_IDS[axis])
            if isinstance(r.message, TransducerSample)
        ]

    def pressures(self, valve: int) -> list[Received]:
        return [r for r in self.on(PRESSURE_IDS[valve]) if isinstance(r.message, ValvePressure)]

    def valve_status(self, valve: int) -> list[Received]:
        return [
            r
            for r in self.on(protocol.VALVE_STATUS_IDS[valve])
            if isinstance(r.message, ValveStatus)
        ]

    def hpu_status(self) -> list[Received]:
        return [r for r in self.on(protocol.HPU_STATUS_ID) if isinstance(r.message, HpuStatus)]


def counter_checks(received: list[Received]) -> CounterMonitor:
    """The alive counters of the decodable frames, as a controller would supervise them."""
    monitor = CounterMonitor()
    for r in received:
        if not isinstance(r.message, FrameFault | Sync):
            monitor.check(r.frame.arbitration_id, r.message.counter)
    return monitor


def assert_counters_clean(received: list[Received], arbitration_id: int) -> None:
    counts = counter_checks(received).counts(arbitration_id)
    assert counts[CounterCheck.FIRST] == 1
    assert counts[CounterCheck.REPEATED] == 0
    assert counts[CounterCheck.SKIPPED] == 0
    assert (
        counts[CounterCheck.OK]
        == len([r for r in received if r.frame.arbitration_id == arbitration_id]) - 1
    )


def sync_cycle(r: Received, config: RigConfig) -> int:
    """The cycle whose SYNC a transducer frame answers, from its time stamp."""
    return round((r.t - config.transducers.latency_s) / CYCLE_S)


def pressure_sync_cycle(r: Received, config: RigConfig) -> int:
    """The cycle whose SYNC a VALVE_PRESSURE frame answers, from its time stamp."""
    return round((r.t - config.valve_nodes.pressure_latency_s) / CYCLE_S)


def sample_tolerance_rad(config: RigConfig, offset_rad: float = 0.0) -> float:
    return abs(offset_rad) + 5 * config.transducers.noise_std_rad + LSB_RAD


def pressure_tolerance_pa(config: RigConfig) -> float:
    return 5 * config.valve_nodes.pressure_noise_std_pa + PRESSURE_STEP_PA / 2


def new_sim(config: RigConfig, scenario: Scenario = NO_FAULTS, **kwargs) -> Simulator:
    return Simulator(config, scenario, **kwargs)


def with_valve_nodes(config: RigConfig, **changes) -> RigConfig:
    return replace(config, valve_nodes=replace(config.valve_nodes, **changes))


def with_transducers(config: RigConfig, **changes) -> RigConfig:
    return replace(config, transducers=replace(config.transducers, **changes))


# --- transducers ------------------------------------------------------------------------


def test_each_sync_gives_one_sample_per_axis_after_the_latency(config: RigConfig) -> None:
    bench = Bench(new_sim(config), spool={1: 0.02, 2: -0.02}).run_to(0.2)
    latency = config.transducers.latency_s
    cycles = range(bench.k)
    for axis in Axis:
        samples = bench.samples(axis)
        # nothing undecodable on the transducer ids, one sample per SYNC, in order
        assert len(bench.on(protocol.TRANSDUCER_IDS[axis])) == len(samples) == len(cycles)
        for k, r in zip(cycles, samples, strict=True):
            assert r.message.axis is axis
            assert r.message.sync_counter == k % 256
            assert r.message.status is TransducerStatus.OK
            assert r.t == pytest.approx(k * CYCLE_S + latency, abs=1e-9)
        assert_counters_clean(bench.received, protocol.TRANSDUCER_IDS[axis])
        assert [r.message.counter for r in samples[:18]] == [i % 16 for i in range(1, 19)]


def test_sync_counter_wraps_at_256(config: RigConfig) -> None:
    bench = Bench(new_sim(config)).run_to(0.26)
    sync_counters = [r.message.sync_counter for r in bench.samples(Axis.ALPHA)]
    assert sync_counters[254:258] == [254, 255, 0, 1]


def test_samples_are_the_true_angle_plus_noise_quantized(config: RigConfig) -> None:
    # the platform moves: a constant error would not track the truth
    bench = Bench(new_sim(config), spool={1: 0.05, 2: 0.05}).run_to(0.3)
    tolerance = sample_tolerance_rad(config)
    sigma = config.transducers.noise_std_rad
    moved = abs(bench.truth[bench.k - 1][0] - bench.truth[0][0])
    assert moved > 100 * LSB_RAD
    for axis in Axis:
        errors = []
        for r in bench.samples(axis):
            sample = r.message
            true = bench.truth[sync_cycle(r, config)][axis.value]
            errors.append(sample.angle_rad - true)
            steps = sample.angle_rad / LSB_RAD
            assert steps == pytest.approx(round(steps), abs=1e-6), "not a multiple of the LSB"
        assert max(abs(e) for e in errors) <= tolerance
        # noise is there (about sigma, plus the quantization's LSB/sqrt(12)), unbiased
        assert 0.5 * sigma < statistics.pstdev(errors) < 2.0 * sigma
        assert abs(statistics.fmean(errors)) < 0.3 * sigma


def test_mounting_offset_is_added_to_the_reading(config: RigConfig) -> None:
    offset = 0.01
    bench = Bench(new_sim(with_transducers(config, offset_beta_rad=offset))).run_to(0.1)
    beta = [
        r.message.angle_rad - bench.truth[r.message.sync_counter][1]
        for r in bench.samples(Axis.BETA)
    ]
    alpha = [
        r.message.angle_rad - bench.truth[r.message.sync_counter][0]
        for r in bench.samples(Axis.ALPHA)
    ]
    assert statistics.fmean(beta) == pytest.approx(offset, abs=2e-5)
    assert abs(statistics.fmean(alpha)) < 2e-5
    assert max(abs(e - offset) for e in beta) <= sample_tolerance_rad(config)


def test_free_running_sampling_needs_no_sync(config: RigConfig) -> None:
    free = with_transducers(config, sampling=SamplingMode.FREE_RUNNING, free_running_rate_hz=500.0)
    bench = Bench(new_sim(free), syncing=False).run_to(0.1)
    assert bench.sim.received["Sync"] == 0
    latency = config.transducers.latency_s
    for axis in Axis:
        samples = bench.samples(axis)
        # samples at 2, 4, ... ms; the one taken at 100 ms leaves at 100.2 ms
        assert len(samples) == 49
        for n, r in enumerate(samples, start=1):
            assert r.t == pytest.approx(n * 2e-3 + latency, abs=1e-9)
            assert r.message.status is TransducerStatus.OK
        assert_counters_clean(bench.received, protocol.TRANSDUCER_IDS[axis])
        sync_counters = [r.message.sync_counter for r in samples]
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(sync_counters)), sync_counters
    # the valve nodes' pressures are sampled with them, answering the same counters
    pressure_latency = config.valve_nodes.pressure_latency_s
    for valve in (1, 2):
        pressures = bench.pressures(valve)
        assert len(bench.on(PRESSURE_IDS[valve])) == len(pressures) == 49
        for n, r in enumerate(pressures, start=1):
            assert r.t == pytest.approx(n * 2e-3 + pressure_latency, abs=1e-9)
        assert [r.message.sync_counter for r in pressures] == [
            r.message.sync_counter for r in bench.samples(Axis.ALPHA)
        ]
        assert_counters_clean(bench.received, PRESSURE_IDS[valve])


# --- chamber pressures ------------------------------------------------------------------


def test_each_sync_gives_both_valve_pressures_after_their_latency(config: RigConfig) -> None:
    bench = Bench(new_sim(config), spool={1: 0.1, 2: -0.15}).run_to(0.2)
    latency = config.valve_nodes.pressure_latency_s
    for valve in (1, 2):
        pressures = bench.pressures(valve)
        assert len(bench.on(PRESSURE_IDS[valve])) == len(pressures) == bench.k
        for k, r in enumerate(pressures):
            assert r.frame.dlc == 7
            assert r.message.valve == valve
            assert r.message.sync_counter == k % 256
            assert r.message.status is TransducerStatus.OK
            assert r.t == pytest.approx(k * CYCLE_S + latency, abs=1e-9)
        assert_counters_clean(bench.received, PRESSURE_IDS[valve])


def test_pressures_are_the_true_chamber_pressures_plus_noise(config: RigConfig) -> None:
    # the valves open and close: the pressures swing, so a constant would not track them
    sigma = config.valve_nodes.pressure_noise_std_pa
    assert sigma >= 5 * PRESSURE_STEP_PA  # the noise, not the 0.01 bar step, dominates
    bench = Bench(new_sim(config), spool={1: 0.2, 2: -0.2}).run_to(0.05)
    bench.spool = {1: -0.1, 2: 0.3}
    bench.run_to(0.3)
    tolerance = pressure_tolerance_pa(config)
    for valve in (1, 2):
        errors = []
        seen_a = []
        for r in bench.pressures(valve):
            true_a, true_b = bench.pressure_truth[pressure_sync_cycle(r, config)][valve]
            errors += [r.message.pressure_a_pa - true_a, r.message.pressure_b_pa - true_b]
            seen_a.append(true_a)
            for value in (r.message.pressure_a_pa, r.message.pressure_b_pa):
                assert value / PRESSURE_STEP_PA == round(value / PRESSURE_STEP_PA)
        assert max(seen_a) - min(seen_a) > 100 * sigma  # the chamber really moved
        assert max(map(abs, errors)) <= tolerance
        assert 0.8 * sigma < statistics.pstdev(errors) < 1.2 * sigma
        assert abs(statistics.fmean(errors)) < 0.1 * sigma


def test_without_noise_the_pressures_are_the_truth_to_the_step(config: RigConfig) -> None:
    quiet = with_valve_nodes(config, pressure_noise_std_pa=0.0, pressure_latency_s=5e-4)
    bench = Bench(new_sim(quiet), spool={1: 0.1, 2: 0.05}).run_to(0.05)
    for valve in (1, 2):
        pressures = bench.pressures(valve)
        assert len(pressures) == 50
        for r in pressures:
            k = round((r.t - 5e-4) / CYCLE_S)  # the latency is the configured one
            assert r.t == pytest.approx(k * CYCLE_S + 5e-4, abs=1e-9)
            true_a, true_b = bench.pressure_truth[k][valve]
            assert r.message.pressure_a_pa == pytest.approx(true_a, abs=PRESSURE_STEP_PA / 2)
            assert r.message.pressure_b_pa == pytest.approx(true_b, abs=PRESSURE_STEP_PA / 2)


def test_pressure_noise_streams_are_per_valve_and_apart_from_the_angles(config: RigConfig) -> None:
    """Each node's noise is its own seeded stream: quieting one node's pressures leaves the
    other node's frames and the transducers' frames bit for bit the same."""

    def frames(cfg: RigConfig, ids: set[int]) -> list[bytes]:
        bench = Bench(new_sim(cfg), spool={1: 0.03, 2: -0.01}).run_to(0.05)
        return [bytes(r.frame.data) for r in bench.received if r.frame.arbitration_id in ids]

    quiet = with_valve_nodes(config, pressure_noise_std_pa=0.0)
    angles = {ALPHA_ID, BETA_ID}
    assert frames(config, angles) == frames(quiet, angles)
    assert frames(config, set(PRESSURE_IDS.values())) != frames(quiet, set(PRESSURE_IDS.values()))
    one, two = (frames(config, {PRESSURE_IDS[v]}) for v in (1, 2))
    # the two nodes' pressures are alike (both at null), their noise is not
    assert one != two


# --- status heartbeats ------------------------------------------------------------------


def test_status_frames_every_period_with_plausible_contents(config: RigConfig) -> None:
    period = config.valve_nodes.status_period_s
    assert period == config.hpu.status_period_s == pytest.approx(0.01)
    bench = Bench(new_sim(config), mode={1: ValveMode.NULL, 2: ValveMode.NULL}).run_to(0.03)
    bench.mode = {1: ValveMode.ACTIVE, 2: ValveMode.ACTIVE}
    bench.spool = {1: 0.1, 2: -0.2}
    bench.run_to(0.2)
    h = config.hydraulics

    hpu = bench.hpu_status()
    assert len(bench.on(protocol.HPU_STATUS_ID)) == len(hpu) == 20
    for n, r in enumerate(hpu, start=1):
        assert r.t == pytest.approx(n * period, abs=1e-9)
        assert r.message.state is HpuState.RUNNING
        assert r.message.supply_pressure_pa == h.supply_pressure_pa
        assert r.message.return_pressure_pa == h.tank_pressure_pa
        assert r.message.oil_temperature_c == config.hpu.oil_temperature_c
    assert_counters_clean(bench.received, protocol.HPU_STATUS_ID)

    for valve, first_s in ((1, period), (2, 1.5 * period)):
        status = bench.valve_status(valve)
        assert len(bench.on(protocol.VALVE_STATUS_IDS[valve])) == len(status)
        assert [r.t for r in status] == pytest.approx(
            [first_s + n * period for n in range(len(status))], abs=1e-9
        )
        assert len(status) == (20 if valve == 1 else 19)
        assert_counters_clean(bench.received, protocol.VALVE_STATUS_IDS[valve])
        for r in status:
            s = r.message
            assert s.valve == valve
            assert h.cavitation_pressure_pa - 1e4 <= s.pressure_a_pa <= h.relief_pressure_pa + 1e4
            assert h.cavitation_pressure_pa - 1e4 <= s.pressure_b_pa <= h.relief_pressure_pa + 1e4
            if r.t < 0.03 + 1e-9:  # NULL commands (the status at 30 ms leaves first)
                assert s.state is ValveState.READY
                assert s.spool_position == pytest.approx(0.0, abs=1e-4)
            else:
                assert s.state is ValveState.ACTIVE
                if r.t > 0.06:  # the spool has settled (120 Hz, damping 0.7)
                    assert s.spool_position == pytest.approx(bench.spool[valve], abs=2e-3)


# --- valve node supervision -------------------------------------------------------------


def test_valve_node_times_out_to_fail_safe_and_rearms_only_after_null(config: RigConfig) -> None:
    fail_safe = -0.05  # not null, so that it can be told apart
    # a 5 ms timeout keeps the windows below short (the shipped one is 20 ms)
    cfg = with_valve_nodes(config, fail_safe_spool=fail_safe, command_timeout_s=5e-3)
    timeout = cfg.valve_nodes.command_timeout_s
    bench = Bench(new_sim(cfg), spool={1: 0.1, 2: 0.1}).run_to(0.03)
    assert bench.spool_at[bench.k][0] == pytest.approx(0.1, abs=2e-3)
    # valve 1's commands stop: the last one was handled at 29 ms
    bench.commanding[1] = False
    bench.run_to(0.06)
    timeout_ms = 29 + round(timeout / CYCLE_S)
    assert bench.valve_state_at[timeout_ms - 1][0] is ValveState.ACTIVE
    assert bench.valve_state_at[timeout_ms + 1][0] is ValveState.FAILSAFE
    assert bench.valve_state_at[bench.k][1] is ValveState.ACTIVE  # the other carries on
    assert bench.spool_at[bench.k][0] == pytest.approx(fail_safe, abs=2e-3)
    assert bench.spool_at[bench.k][1] == pytest.approx(0.1, abs=2e-3)
    states = [(r.t, r.message.state) for r in bench.valve_status(1)]
    assert (0.03, ValveState.ACTIVE) in [(round(t, 6), s) for t, s in states]
    assert all(s is ValveState.FAILSAFE for t, s in states if t > 0.035)

    # ACTIVE commands are refused while in fail-safe
    bench.commanding[1] = True
    bench.run_to(0.08)
    assert bench.sim.valves[1].rejected["active command while in failsafe"] == 20
    assert bench.valve_state_at[bench.k][0] is ValveState.FAILSAFE
    assert bench.spool_at[bench.k][0] == pytest.approx(fail_safe, abs=2e-3)
    assert bench.valve_status(1)[-1].message.state is ValveState.FAILSAFE

    # one NULL command re-arms it: READY, at null ...
    bench.mode[1] = ValveMode.NULL
    bench.run_to(0.11)
    assert bench.valve_state_at[bench.k][0] is ValveState.READY
    assert bench.spool_at[bench.k][0] == pytest.approx(0.0, abs=2e-3)
    assert bench.valve_status(1)[-1].message.state is ValveState.READY
    # ... and ACTIVE commands drive it again
    bench.mode[1] = ValveMode.ACTIVE
    bench.run_to(0.14)
    assert bench.valve_state_at[bench.k][0] is ValveState.ACTIVE
    assert bench.spool_at[bench.k][0] == pytest.approx(0.1, abs=2e-3)
    assert bench.valve_status(1)[-1].message.state is ValveState.ACTIVE
    assert bench.valve_status(1)[-1].message.spool_position == pytest.approx(0.1, abs=2e-3)


def test_timeout_is_exactly_command_timeout_after_the_last_command(config: RigConfig) -> None:
    timeout_ms = round(config.valve_nodes.command_timeout_s / CYCLE_S)
    late = []
    for last_ms in (9, 10, 18, 22, 26, 29):
        bench = Bench(new_sim(config), spool={1: 0.1, 2: 0.1}).run_to((last_ms + 1) * CYCLE_S)
        bench.commanding[1] = False
        bench.run_to((last_ms + timeout_ms) * CYCLE_S)
        # a command now, exactly command_timeout_s after the last, always comes too late
        if bench.valve_state_at[bench.k][0] is not ValveState.FAILSAFE:
            late.append(last_ms)
    assert late == []


def test_null_mode_does_not_time_out(config: RigConfig) -> None:
    bench = Bench(new_sim(config), mode={1: ValveMode.NULL, 2: ValveMode.ACTIVE}).run_to(0.01)
    bench.commanding = {1: False, 2: False}
    bench.run_to(0.04)
    assert bench.valve_state_at[bench.k] == (ValveState.READY, ValveState.FAILSAFE)


def test_bad_crc_and_repeated_counter_commands_are_rejected(config: RigConfig) -> None:
    def corrupt(bench: Bench, k: int) -> None:
        if k < 30:
            return
        # a wild command with a broken CRC ...
        frame = protocol.encode(ValveCommand(1, ValveMode.ACTIVE, -0.5, (k + 7) % 16, k % 256))
        frame.data[0] ^= 0x5A
        bench.sim.receive(frame)
        # ... and one with a good CRC that repeats the last valid counter
        bench.command(2, ValveMode.ACTIVE, -0.5, bench.cmd_counter[2])

    bench = Bench(new_sim(config), spool={1: 0.1, 2: 0.1}, extra=corrupt).run_to(0.08)
    assert bench.sim.valves[1].rejected["bad CRC"] == 50
    assert bench.sim.valves[2].rejected["repeated counter"] == 50
    assert bench.sim.received["rejected: bad CRC"] == 50
    assert bench.sim.valves[1].rejected["repeated counter"] == 0
    assert bench.sim.valves[2].rejected["bad CRC"] == 0
    for valve in (1, 2):
        spools = [bench.spool_at[k][valve - 1] for k in range(31, bench.k + 1)]
        assert max(spools) - min(spools) < 2e-3
        assert spools[-1] == pytest.approx(0.1, abs=2e-3)
        assert bench.valve_status(valve)[-1].message.spool_position == pytest.approx(0.1, abs=2e-3)
        assert bench.valve_state_at[bench.k][valve - 1] is ValveState.ACTIVE


def test_wrong_length_command_is_rejected(config: RigConfig) -> None:
    def short(bench: Bench, k: int) -> None:
        frame = protocol.encode(ValveCommand(1, ValveMode.ACTIVE, -0.5, (k + 3) % 16, k % 256))
        frame.data, frame.dlc = frame.data[:6], 6
        bench.sim.receive(frame)

    bench = Bench(new_sim(config), spool={1: 0.1, 2: 0.1}, extra=short).run_to(0.03)
    assert bench.sim.valves[1].rejected["wrong length"] == 30
    assert bench.spool_at[bench.k][0] == pytest.approx(0.1, abs=2e-3)


# --- determinism ------------------------------------------------------------------------


def frame_stream(config: RigConfig, seed: int | None) -> list[tuple[float, int, bytes]]:
    bench = Bench(new_sim(config, seed=seed), spool={1: 0.03, 2: -0.01}).run_to(0.2)
    return [(r.t, r.frame.arbitration_id, bytes(r.frame.data)) for r in bench.received]


def test_same_seed_same_frames_other_seed_other_noise(config: RigConfig) -> None:
    first = frame_stream(config, None)
    again = frame_stream(config, config.plant.seed)
    other = frame_stream(config, config.plant.seed + 1)
    assert first == again
    assert len(first) == len(other)
    assert [f[:2] for f in first] == [f[:2] for f in other]
    sensors = {ALPHA_ID, BETA_ID, *PRESSURE_IDS.values()}
    for ids in ({ALPHA_ID, BETA_ID}, set(PRESSURE_IDS.values())):
        differ = [a != b for a, b in zip(first, other, strict=True) if a[1] in ids]
        assert sum(differ) > len(differ) / 4
    # the noise is in the sensors only: status frames (physics) are the same
    assert [f for f in first if f[1] not in sensors] == [f for f in other if f[1] not in sensors]


# --- lockstep on an in-process bus: rig_lockstep (records), python-can's virtual (Messages)


@pytest.mark.lockstep
@pytest.mark.parametrize("interface", ["rig_lockstep", "virtual"])
def test_lockstep_plant_on_an_in_process_bus(config: RigConfig, interface: str) -> None:
    channel = f"test_simulator-lockstep-{interface}"
    sim = new_sim(config)
    received: list[can.Message] = []
    sent_by_plant = 0
    with (
        can.Bus(interface=interface, channel=channel, preserve_timestamps=True) as bus,
        LockstepPlant(sim, channel, interface) as plant,
    ):
        for k in range(50):
            bus.send(protocol.encode(Sync(k % 256)))
            for valve in (1, 2):
                bus.send(
                    protocol.encode(
                        ValveCommand(valve, ValveMode.ACTIVE, 0.1, (k + 1) % 16, k % 256)
                    )
                )
            sent_by_plant += plant.step_to((k + 1) * CYCLE_S)
            while (frame := bus.recv(timeout=0.0)) is not None:
                received.append(frame)
    # per SYNC 2 angles and 2 pressure samples; the status frames every 10 ms
    assert sent_by_plant == len(received) == 4 * 50 + 5 + 4 + 5
    assert sim.received["Sync"] == 50
    assert sim.received["ValveCommand"] == 100
    assert sim.valves[1].state is sim.valves[2].state is ValveState.ACTIVE
    alpha = [f for f in received if f.arbitration_id == ALPHA_ID]
    for k, frame in enumerate(alpha):
        sample = protocol.decode(frame)
        assert isinstance(sample, TransducerSample)
        assert sample.sync_counter == k
        # simulated time, not the wall clock
        assert frame.timestamp == pytest.approx(
            k * CYCLE_S + config.transducers.latency_s, abs=1e-9
        )
    status = [
        protocol.decode(f) for f in received if f.arbitration_id == protocol.VALVE_STATUS_IDS[1]
    ]
    assert status[-1].state is ValveState.ACTIVE
    assert status[-1].spool_position == pytest.approx(0.1, abs=2e-3)
    assert sorted(f.timestamp for f in received) == [f.timestamp for f in received]
