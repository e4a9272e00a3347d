"""Scenario files: every fault kind as a controller sees it on the bus (decode results,
FrameFault kinds, alive counters, missing frames, status values), starting at its at_s
and ending when it should; parsing errors that name key, value and what was expected;
and the [mismatch] table.

Each fault run is compared with a fault-free run of the same seed and commands, so that
"what changed" is exactly what the fault did.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import replace

import pytest

from plant_sim.compiled import compiled_plant_advance
from plant_sim.scenario import (
    NO_FAULTS,
    InjectionKind,
    Scenario,
    injection_kind,
    load_scenario,
    parse_scenario,
)
from plant_sim.simulator import Simulator
from rig import protocol
from rig.config import ConfigError, IssueKind, RigConfig
from rig.hydraulics import steady_velocity
from rig.kinematics import actuator_lengths
from rig.protocol import (
    Axis,
    CounterCheck,
    CounterMonitor,
    FrameFault,
    FrameFaultKind,
    HpuState,
    TransducerSample,
    TransducerStatus,
    ValvePressure,
    ValveState,
)
from tests.test_simulator import (
    ALPHA_ID,
    BETA_ID,
    CYCLE_S,
    LSB_RAD,
    PRESSURE_IDS,
    Bench,
    Received,
    counter_checks,
    pressure_sync_cycle,
    sample_tolerance_rad,
    sync_cycle,
)

AT_S = 0.05  # faults that act when a transducer samples (on SYNC) start here
# Faults that act on frames as they leave start at 50.1 ms, between the status frames of
# 50 ms and the sample of SYNC 50 (leaving at 50.2 ms): an event on the millisecond grid
# also hits the frames stamped just before it (see test_fault_on_the_cycle_grid_...).
OUT_AT_S = 0.0501
ID = {
    "TRANSDUCER_ALPHA": ALPHA_ID,
    "TRANSDUCER_BETA": BETA_ID,
    "VALVE_PRESSURE_1": PRESSURE_IDS[1],
    "VALVE_PRESSURE_2": PRESSURE_IDS[2],
    "VALVE_STATUS_1": protocol.VALVE_STATUS_IDS[1],
    "VALVE_STATUS_2": protocol.VALVE_STATUS_IDS[2],
    "HPU_STATUS": protocol.HPU_STATUS_ID,
}
AXIS_ID = {Axis.ALPHA: ALPHA_ID, Axis.BETA: BETA_ID}


@pytest.fixture(scope="module", autouse=True)
def compiled_plant() -> None:
    compiled_plant_advance()


def event(**fields: object) -> str:
    lines = ["[[event]]"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in fields.items()]
    return "\n".join(lines) + "\n"


def scenario(config: RigConfig, *events: str, head: str = 'name = "test"\n') -> Scenario:
    return parse_scenario(head + "".join(events), config.plant.mismatch)


def run(
    config: RigConfig, faults: Scenario, t_end_s: float = 0.12, **bench: object
) -> tuple[Bench, Bench]:
    """The same controller against the faulty plant and a fault-free one."""
    faulty = Bench(Simulator(config, faults), **bench).run_to(t_end_s)
    nominal = Bench(Simulator(config, NO_FAULTS), **bench).run_to(t_end_s)
    return faulty, nominal


def keys(received: list[Received]) -> set[tuple[float, int]]:
    return {(round(r.t, 7), r.frame.arbitration_id) for r in received}


def missing(faulty: Bench, nominal: Bench) -> set[tuple[float, int]]:
    assert keys(faulty.received) <= keys(nominal.received)
    return keys(nominal.received) - keys(faulty.received)


def on_time(received: list[Received], arbitration_id: int, at_s: float) -> list[Received]:
    """Frames of one id from at_s on."""
    return [r for r in received if r.frame.arbitration_id == arbitration_id and r.t >= at_s]


def window(t0: float, t1: float, received: list[Received]) -> list[Received]:
    return [r for r in received if t0 - 1e-9 <= r.t < t1 - 1e-9]


def errors(bench: Bench, config: RigConfig, axis: Axis, t0: float, t1: float) -> list[float]:
    return [
        r.message.angle_rad - bench.truth[sync_cycle(r, config)][axis.value]
        for r in window(t0, t1, bench.samples(axis))
    ]


def checks(received: list[Received], arbitration_id: int) -> list[tuple[float, CounterCheck]]:
    monitor = CounterMonitor()
    out = []
    for r in received:
        if r.frame.arbitration_id == arbitration_id and not isinstance(r.message, FrameFault):
            out.append((round(r.t, 7), monitor.check(arbitration_id, r.message.counter)[0]))
    return out


def assert_clean(received: list[Received], arbitration_id: int) -> None:
    counts = counter_checks(received).counts(arbitration_id)
    assert counts[CounterCheck.REPEATED] == counts[CounterCheck.SKIPPED] == 0


# --- frames lost or damaged on their way out ----------------------------------------------


def sample_stamp(config: RigConfig, k: int) -> float:
    """When the sample of SYNC k leaves (rounded as `keys` rounds)."""
    return round(k * CYCLE_S + config.transducers.latency_s, 7)


def test_drop_frames(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="drop_frames", at_s=OUT_AT_S, message="TRANSDUCER_ALPHA", count=5)
    )
    faulty, nominal = run(config, faults)
    lost = {(sample_stamp(config, k), ALPHA_ID) for k in range(50, 55)}
    assert missing(faulty, nominal) == lost  # the next 5 from at_s, nothing else
    answered = [r.message.sync_counter for r in faulty.samples(Axis.ALPHA)]
    assert answered == [*range(50), *range(55, 120)]
    assert len(faulty.samples(Axis.BETA)) == 120


def test_fault_on_the_cycle_grid_spares_frames_stamped_before_it(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="drop_frames", at_s=0.05, message="TRANSDUCER_ALPHA", count=5)
    )
    faulty, nominal = run(config, faults, 0.06)
    assert missing(faulty, nominal) == {(sample_stamp(config, k), ALPHA_ID) for k in range(50, 55)}


def test_burst_loss(config: RigConfig) -> None:
    end_s = OUT_AT_S + 0.01
    faults = scenario(config, event(fault="burst_loss", at_s=OUT_AT_S, duration_s=0.01))
    faulty, nominal = run(config, faults)
    lost = missing(faulty, nominal)
    assert lost == keys(window(OUT_AT_S, end_s, nominal.received))
    # every kind of frame is in the hole: transducers, both valves (pressures and
    # heartbeats), the HPU
    assert {i for _, i in lost} == set(ID.values())
    assert window(OUT_AT_S, end_s, faulty.received) == []
    # the status frames of 50 ms came before it, the sample of SYNC 60 comes after it
    assert {i for _, i in keys(window(0.05, OUT_AT_S, faulty.received))} == {
        ID["VALVE_STATUS_1"],
        ID["HPU_STATUS"],
    }
    assert [r.message.sync_counter for r in window(end_s, 0.061, faulty.samples(Axis.ALPHA))] == [
        60
    ]
    answered = [r.message.sync_counter for r in faulty.samples(Axis.BETA)]
    assert answered == [*range(50), *range(60, 120)]


def test_silent_bus(config: RigConfig) -> None:
    # a valve timeout well inside the 20 ms silence (the shipped one is 20 ms)
    config = replace(config, valve_nodes=replace(config.valve_nodes, command_timeout_s=5e-3))
    end_s = OUT_AT_S + 0.02
    faults = scenario(config, event(fault="silent_bus", at_s=OUT_AT_S, duration_s=0.02))
    faulty, nominal = run(config, faults, spool={1: 0.1, 2: 0.1})
    sim = faulty.sim
    # nothing reaches the plant: SYNC and both commands of cycles 51..70 ...
    assert sim.received["lost on a silent bus"] == 20 * 3
    assert sim.received["Sync"] == 120 - 20
    # ... and nothing comes from it (nor the answer to the SYNC of 70 ms, which was lost)
    assert missing(faulty, nominal) == keys(window(OUT_AT_S, end_s + 2e-4, nominal.received))
    answered = [r.message.sync_counter for r in faulty.samples(Axis.BETA)]
    assert answered == [*range(50), *range(71, 120)]
    # the last command arrived at 50 ms: both nodes fail safe 5 ms later
    timeout_ms = 50 + round(config.valve_nodes.command_timeout_s / CYCLE_S)
    assert faulty.valve_state_at[timeout_ms - 1] == (ValveState.ACTIVE,) * 2
    assert faulty.valve_state_at[timeout_ms + 1] == (ValveState.FAILSAFE,) * 2
    fail_safe = config.valve_nodes.fail_safe_spool
    assert faulty.spool_at[70] == pytest.approx((fail_safe, fail_safe), abs=2e-3)
    # back on the bus, both report FAILSAFE and refuse the ACTIVE commands (71..119 ms)
    for valve in (1, 2):
        status = [r.message.state for r in window(end_s, 0.12, faulty.valve_status(valve))]
        assert len(status) >= 4 and all(s is ValveState.FAILSAFE for s in status)
        assert sim.valves[valve].rejected["active command while in failsafe"] == 49
    assert nominal.valve_state_at[120] == (ValveState.ACTIVE,) * 2


@pytest.mark.parametrize(
    "fault",
    [
        {"fault": "drop_frames", "message": "TRANSDUCER_ALPHA", "count": 5},
        {"fault": "burst_loss", "duration_s": 0.005},
        # not silent_bus: with the bus down no SYNC reaches the transducers, so they
        # sample nothing and send nothing; their counters rightly show no gap
    ],
    ids=lambda f: f["fault"],
)
def test_lost_frames_leave_a_gap_in_the_alive_counter(config: RigConfig, fault: dict) -> None:
    faulty, _ = run(config, scenario(config, event(at_s=OUT_AT_S, **fault)), 0.08)
    monitor = counter_checks(faulty.received)
    assert monitor.counts(ALPHA_ID)[CounterCheck.SKIPPED] == 1
    assert monitor.skipped(ALPHA_ID) == 5


def test_repeated_counter(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="repeated_counter", at_s=OUT_AT_S, message="TRANSDUCER_BETA", count=3)
    )
    faulty, nominal = run(config, faults)
    assert missing(faulty, nominal) == set()
    outcome = checks(faulty.received, BETA_ID)
    repeated = [t for t, c in outcome if c is CounterCheck.REPEATED]
    assert repeated == [sample_stamp(config, k) for k in (50, 51, 52)]
    assert not [t for t, c in outcome if c is CounterCheck.SKIPPED]
    # the contents are fresh: each sample answers its SYNC and tracks the angle
    for r in window(OUT_AT_S, 0.06, faulty.samples(Axis.BETA)):
        assert r.message.sync_counter == sync_cycle(r, config)
    tolerance = sample_tolerance_rad(config)
    assert max(map(abs, errors(faulty, config, Axis.BETA, 0, 0.12))) <= tolerance
    assert_clean(faulty.received, ALPHA_ID)


def test_stale_frame(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="stale_frame", at_s=OUT_AT_S, message="TRANSDUCER_ALPHA", count=3)
    )
    faulty, nominal = run(config, faults, spool={1: 0.1, 2: 0.1})
    assert missing(faulty, nominal) == set()
    alpha = {sync_cycle(r, config): r for r in faulty.on(ALPHA_ID)}
    last_fresh = alpha[49]
    for k in (50, 51, 52):  # sent on time, but the bytes of the frame before
        assert bytes(alpha[k].frame.data) == bytes(last_fresh.frame.data)
        assert alpha[k].message.sync_counter == 49
    assert alpha[53].message.sync_counter == 53
    assert alpha[53].message.angle_rad != last_fresh.message.angle_rad  # it moves
    outcome = dict(checks(faulty.received, ALPHA_ID))
    assert [outcome[sample_stamp(config, k)] for k in range(49, 55)] == [
        CounterCheck.OK,
        CounterCheck.REPEATED,
        CounterCheck.REPEATED,
        CounterCheck.REPEATED,
        CounterCheck.OK,
        CounterCheck.OK,
    ]
    assert_clean(faulty.received, BETA_ID)


@pytest.mark.parametrize(("message", "count"), [("TRANSDUCER_ALPHA", 3), ("HPU_STATUS", 2)])
def test_bad_crc(config: RigConfig, message: str, count: int) -> None:
    faults = scenario(config, event(fault="bad_crc", at_s=OUT_AT_S, message=message, count=count))
    faulty, nominal = run(config, faults)
    assert missing(faulty, nominal) == set()
    frames = on_time(faulty.received, ID[message], OUT_AT_S)
    for r in frames[:count]:
        assert isinstance(r.message, FrameFault)
        assert r.message.kind is FrameFaultKind.BAD_CRC
        assert r.message.arbitration_id == ID[message]
    assert not any(isinstance(r.message, FrameFault) for r in frames[count:])
    assert [r for r in faulty.received if isinstance(r.message, FrameFault)] == frames[:count]
    # the rejected frames used up their counters: one gap of `count` among the good ones
    monitor = counter_checks(faulty.received)
    assert monitor.counts(ID[message])[CounterCheck.SKIPPED] == 1
    assert monitor.skipped(ID[message]) == count


@pytest.mark.parametrize(("message", "dlc"), [("TRANSDUCER_BETA", 6), ("VALVE_STATUS_1", 0)])
def test_wrong_length(config: RigConfig, message: str, dlc: int) -> None:
    faults = scenario(
        config, event(fault="wrong_length", at_s=OUT_AT_S, message=message, count=2, dlc=dlc)
    )
    faulty, nominal = run(config, faults)
    assert missing(faulty, nominal) == set()
    frames = on_time(faulty.received, ID[message], OUT_AT_S)
    for r in frames[:2]:
        assert isinstance(r.message, FrameFault)
        assert r.message.kind is FrameFaultKind.WRONG_LENGTH
        assert r.frame.dlc == len(r.frame.data) == dlc
    assert [r for r in faulty.received if isinstance(r.message, FrameFault)] == frames[:2]
    assert frames[2].frame.dlc == 8


def test_wrong_length_of_the_right_length_is_refused_or_injects(config: RigConfig) -> None:
    text = event(fault="wrong_length", at_s=OUT_AT_S, message="TRANSDUCER_ALPHA", count=2, dlc=8)
    try:
        faults = scenario(config, text)
    except ConfigError:
        return
    faulty, _ = run(config, faults, 0.06)
    frames = on_time(faulty.received, ALPHA_ID, OUT_AT_S)[:2]
    assert all(isinstance(r.message, FrameFault) for r in frames)


# --- the pressure stream takes every frame fault --------------------------------------------


def pressure_stamp(config: RigConfig, k: int) -> float:
    """When valve node's pressures of SYNC k leave (rounded as `keys` rounds)."""
    return round(k * CYCLE_S + config.valve_nodes.pressure_latency_s, 7)


@pytest.mark.parametrize("valve", [1, 2])
def test_drop_frames_of_a_pressure_stream(config: RigConfig, valve: int) -> None:
    message = f"VALVE_PRESSURE_{valve}"
    faults = scenario(config, event(fault="drop_frames", at_s=OUT_AT_S, message=message, count=4))
    faulty, nominal = run(config, faults, 0.08)
    lost = {(pressure_stamp(config, k), PRESSURE_IDS[valve]) for k in range(50, 54)}
    assert missing(faulty, nominal) == lost
    assert [r.message.sync_counter for r in faulty.pressures(valve)] == [*range(50), *range(54, 80)]
    monitor = counter_checks(faulty.received)
    assert monitor.skipped(PRESSURE_IDS[valve]) == 4  # the lost frames used their counters
    assert len(faulty.pressures(3 - valve)) == 80  # the other node's stream is untouched


def test_bad_crc_repeated_counter_and_stale_frames_of_the_pressure_stream(
    config: RigConfig,
) -> None:
    p1, p2 = PRESSURE_IDS[1], PRESSURE_IDS[2]
    faults = scenario(
        config,
        event(fault="bad_crc", at_s=OUT_AT_S, message="VALVE_PRESSURE_1", count=2),
        event(fault="repeated_counter", at_s=0.0601, message="VALVE_PRESSURE_1", count=1),
        event(fault="stale_frame", at_s=OUT_AT_S, message="VALVE_PRESSURE_2", count=3),
    )
    faulty, nominal = run(config, faults, 0.08, spool={1: 0.1, 2: 0.1})
    assert missing(faulty, nominal) == set()
    # valve 1: two frames fail their CRC, then one repeats its predecessor's counter
    frames = on_time(faulty.received, p1, OUT_AT_S)
    assert [r.message.kind for r in frames[:2]] == [FrameFaultKind.BAD_CRC] * 2
    assert all(isinstance(r.message, ValvePressure) for r in frames[2:])
    outcome = dict(checks(faulty.received, p1))
    assert outcome[pressure_stamp(config, 52)] is CounterCheck.SKIPPED
    assert outcome[pressure_stamp(config, 60)] is CounterCheck.REPEATED
    assert outcome[pressure_stamp(config, 61)] is CounterCheck.OK
    # valve 2: the bytes of the frame before, three times over
    by_cycle = {pressure_sync_cycle(r, config): r for r in faulty.on(p2)}
    for k in (50, 51, 52):
        assert bytes(by_cycle[k].frame.data) == bytes(by_cycle[49].frame.data)
        assert by_cycle[k].message.sync_counter == 49
    assert by_cycle[53].message.sync_counter == 53
    assert_clean(faulty.received, ALPHA_ID)


@pytest.mark.parametrize("dlc", [8, 3])
def test_wrong_length_of_a_pressure_frame(config: RigConfig, dlc: int) -> None:
    faults = scenario(
        config,
        event(fault="wrong_length", at_s=OUT_AT_S, message="VALVE_PRESSURE_2", count=2, dlc=dlc),
    )
    faulty, nominal = run(config, faults, 0.06)
    assert missing(faulty, nominal) == set()
    frames = on_time(faulty.received, PRESSURE_IDS[2], OUT_AT_S)
    for r in frames[:2]:
        assert r.message.kind is FrameFaultKind.WRONG_LENGTH
        assert r.frame.dlc == len(r.frame.data) == dlc
        assert r.message.detail.endswith("expected 7")
    assert frames[2].frame.dlc == 7 and isinstance(frames[2].message, ValvePressure)


def test_wrong_length_of_a_messages_own_length_is_refused(config: RigConfig) -> None:
    fields = {"fault": "wrong_length", "at_s": 0.0, "message": "VALVE_PRESSURE_1", "count": 1}
    issue = only_issue(parse_error(config, event(**fields, dlc=7)))
    assert (issue.key, issue.value) == ("event[0].dlc", 7)
    assert issue.expected == "a length other than VALVE_PRESSURE_1's own 7 (0..8)"
    issue = only_issue(parse_error(config, event(**{**fields, "message": "HPU_STATUS"}, dlc=8)))
    assert "HPU_STATUS's own 8" in issue.expected


def test_pressure_sensor_error(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="pressure_sensor_error", at_s=AT_S, valve=1, duration_s=0.02)
    )
    faulty, nominal = run(config, faults, spool={1: 0.1, 2: -0.1})
    assert missing(faulty, nominal) == set()  # still sent, with the ERROR status
    status = {pressure_sync_cycle(r, config): r.message.status for r in faulty.pressures(1)}
    assert len(status) == 120
    erroneous = {k for k, s in status.items() if s is TransducerStatus.ERROR}
    assert erroneous == set(range(50, 70))
    assert all(s is TransducerStatus.OK for k, s in status.items() if k not in erroneous)
    assert all(r.message.status is TransducerStatus.OK for r in faulty.pressures(2))
    assert_clean(faulty.received, PRESSURE_IDS[1])
    # the node's heartbeat and everything else is as without the fault
    for ident in (ID["VALVE_STATUS_1"], ALPHA_ID, PRESSURE_IDS[2]):
        assert [bytes(r.frame.data) for r in faulty.on(ident)] == [
            bytes(r.frame.data) for r in nominal.on(ident)
        ]


# --- transducer faults (they act when the transducer samples) ---------------------------------


def test_frozen_sensor(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="frozen_sensor", at_s=AT_S, axis="alpha", duration_s=0.05)
    )
    faulty, _ = run(config, faults, 0.15, spool={1: 0.1, 2: 0.1})
    alpha = faulty.samples(Axis.ALPHA)
    frozen = [r.message.angle_rad for r in window(AT_S, 0.1, alpha)]
    assert len(frozen) == 50
    # the value of the sample before, again and again ...
    assert set(frozen) == {window(0.049, AT_S, alpha)[0].message.angle_rad}
    # ... while the platform moves
    assert abs(faulty.truth[99][0] - faulty.truth[50][0]) > 20 * LSB_RAD
    # the alive counter moves on
    assert_clean(faulty.received, ALPHA_ID)
    tolerance = sample_tolerance_rad(config)
    assert max(map(abs, errors(faulty, config, Axis.ALPHA, 0.0, AT_S))) <= tolerance
    assert max(map(abs, errors(faulty, config, Axis.ALPHA, 0.1, 0.15))) <= tolerance
    assert max(map(abs, errors(faulty, config, Axis.BETA, 0.0, 0.15))) <= tolerance
    assert all(r.message.status is TransducerStatus.OK for r in alpha)


@pytest.mark.parametrize("angle", [2.0, -1.6])
def test_out_of_range_angle(config: RigConfig, angle: float) -> None:
    faults = scenario(
        config,
        event(fault="out_of_range_angle", at_s=AT_S, axis="alpha", count=2, angle_rad=angle),
    )
    faulty, nominal = run(config, faults)
    assert missing(faulty, nominal) == set()
    frames = on_time(faulty.received, ALPHA_ID, AT_S)
    for r in frames[:2]:
        assert isinstance(r.message, FrameFault)
        assert r.message.kind is FrameFaultKind.OUT_OF_RANGE
        assert "angle" in r.message.detail
    assert all(isinstance(r.message, TransducerSample) for r in frames[2:])
    assert len(faulty.samples(Axis.BETA)) == 120


def test_out_of_range_angle_beyond_the_field_is_refused_or_sent(config: RigConfig) -> None:
    text = event(fault="out_of_range_angle", at_s=AT_S, axis="alpha", count=1, angle_rad=4.0)
    try:
        faults = scenario(config, text)
    except ConfigError:
        return
    faulty, _ = run(config, faults, 0.06)
    assert isinstance(on_time(faulty.received, ALPHA_ID, AT_S)[0].message, FrameFault)


def test_sensor_offset_step(config: RigConfig) -> None:
    step = 0.01
    faults = scenario(
        config, event(fault="sensor_offset_step", at_s=AT_S, axis="beta", offset_rad=step)
    )
    faulty, _ = run(config, faults, 0.15, spool={1: 0.05, 2: -0.05})
    before = errors(faulty, config, Axis.BETA, 0.0, AT_S)
    after = errors(faulty, config, Axis.BETA, AT_S, 0.15)
    assert len(after) == 100
    assert abs(statistics.fmean(before)) < 2e-5
    assert statistics.fmean(after) == pytest.approx(step, abs=2e-5)
    # it stays: the last samples still carry it
    assert max(abs(e - step) for e in after) <= sample_tolerance_rad(config)
    assert max(map(abs, errors(faulty, config, Axis.ALPHA, 0, 0.15))) <= sample_tolerance_rad(
        config
    )


def test_noise_spike(config: RigConfig) -> None:
    spike = 0.05
    faults = scenario(
        config, event(fault="noise_spike", at_s=AT_S, axis="alpha", count=3, amplitude_rad=spike)
    )
    faulty, _ = run(config, faults)
    tolerance = sample_tolerance_rad(config)
    error = errors(faulty, config, Axis.ALPHA, 0.0, 0.12)
    assert len(error) == 120
    for k, e in enumerate(error):
        assert abs(e - (spike if k in (50, 51, 52) else 0.0)) <= tolerance, k
    assert_clean(faulty.received, ALPHA_ID)


def test_transducer_error(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="transducer_error", at_s=AT_S, axis="beta", duration_s=0.02)
    )
    faulty, _ = run(config, faults)
    status = {sync_cycle(r, config): r.message.status for r in faulty.samples(Axis.BETA)}
    assert len(status) == 120
    erroneous = {k for k, s in status.items() if s is TransducerStatus.ERROR}
    assert erroneous == set(range(50, 70))
    assert all(s is TransducerStatus.OK for k, s in status.items() if k not in erroneous)
    assert all(r.message.status is TransducerStatus.OK for r in faulty.samples(Axis.ALPHA))
    assert_clean(faulty.received, BETA_ID)


def test_fault_window_ends_on_time_whatever_the_rounding(config: RigConfig) -> None:
    faults = scenario(
        config, event(fault="transducer_error", at_s=0.005, axis="beta", duration_s=0.07)
    )
    faulty, _ = run(config, faults, 0.08)
    erroneous = {
        sync_cycle(r, config)
        for r in faulty.samples(Axis.BETA)
        if r.message.status is TransducerStatus.ERROR
    }
    assert erroneous == set(range(5, 75))


def test_overlapping_windows_of_one_kind_last_as_long_as_the_longer(config: RigConfig) -> None:
    faults = scenario(
        config,
        event(fault="transducer_error", at_s=0.01, axis="beta", duration_s=0.05),
        event(fault="transducer_error", at_s=0.02, axis="beta", duration_s=0.005),
    )
    faulty, _ = run(config, faults, 0.07)
    erroneous = {
        sync_cycle(r, config)
        for r in faulty.samples(Axis.BETA)
        if r.message.status is TransducerStatus.ERROR
    }
    assert erroneous == set(range(10, 60))


# --- valve and power unit faults ----------------------------------------------------------


def test_silent_valve_node(config: RigConfig) -> None:
    fail_safe = -0.05  # not null, so that it can be told apart
    cfg = replace(config, valve_nodes=replace(config.valve_nodes, fail_safe_spool=fail_safe))
    faults = scenario(cfg, event(fault="silent_valve_node", at_s=AT_S, valve=2, duration_s=0.03))
    bench = Bench(Simulator(cfg, faults), spool={1: 0.1, 2: 0.1}).run_to(0.08)
    # while off the bus: no status from node 2 (55, 65, 75 ms), node 1 as usual
    status_2 = [round(r.t, 7) for r in bench.on(ID["VALVE_STATUS_2"])]
    assert status_2 == [0.015, 0.025, 0.035, 0.045]
    assert len(bench.on(ID["VALVE_STATUS_1"])) == 8
    # nor its chamber pressures (those of SYNC 50..79); node 1's come on every SYNC
    answered = [r.message.sync_counter for r in bench.pressures(2)]
    assert answered == list(range(50))
    assert len(bench.pressures(1)) == 80
    # its spool goes to the fail-safe position, whatever is commanded
    assert bench.spool_at[79] == pytest.approx((0.1, fail_safe), abs=2e-3)
    # back, it is READY at null (it forgot its commands) ...
    bench.commanding[2] = False
    bench.run_to(0.1)
    after = [r.message for r in window(0.08, 0.1, bench.valve_status(2))]
    assert [s.state for s in after] == [ValveState.READY, ValveState.READY]
    assert after[-1].spool_position == pytest.approx(0.0, abs=2e-3)
    assert bench.valve_state_at[bench.k] == (ValveState.ACTIVE, ValveState.READY)
    # ... and takes ACTIVE commands again without a NULL first
    bench.commanding[2] = True
    bench.run_to(0.13)
    assert bench.valve_status(2)[-1].message.state is ValveState.ACTIVE
    assert bench.spool_at[bench.k][1] == pytest.approx(0.1, abs=2e-3)
    # its pressures are back from SYNC 80 on, the alive counter started afresh
    back = [r for r in bench.pressures(2) if r.message.sync_counter >= 80]
    assert [r.message.sync_counter for r in back] == list(range(80, 130))
    assert [r.message.counter for r in back[:3]] == [1, 2, 3]
    assert all(r.message.state is ValveState.ACTIVE for r in bench.valve_status(1))


def test_supply_loss(config: RigConfig) -> None:
    ramp = 0.04
    faults = scenario(config, event(fault="supply_loss", at_s=AT_S, ramp_s=ramp))
    faulty, _ = run(config, faults, 0.13, spool={1: 0.2, 2: -0.2})
    h = config.hydraulics
    hpu = [(round(r.t, 7), r.message) for r in faulty.hpu_status()]
    assert len(hpu) == 13
    for t, s in hpu:
        assert s.return_pressure_pa == h.tank_pressure_pa
        if t < AT_S - 1e-9:
            assert (s.state, s.supply_pressure_pa) == (HpuState.RUNNING, h.supply_pressure_pa)
            continue
        assert s.state is HpuState.FAULT
        fraction = min((t - AT_S) / ramp, 1.0)
        expected = h.supply_pressure_pa + fraction * (h.tank_pressure_pa - h.supply_pressure_pa)
        assert s.supply_pressure_pa == pytest.approx(expected, abs=1e4)  # one field step
    assert hpu[-1][1].supply_pressure_pa == h.tank_pressure_pa
    pressures = [s.supply_pressure_pa for _, s in hpu]
    assert pressures == sorted(pressures, reverse=True)
    # the actuators lose their power: chambers fall towards tank pressure
    last = faulty.valve_status(1)[-1].message
    assert max(last.pressure_a_pa, last.pressure_b_pa) < 0.2 * h.supply_pressure_pa


# --- every fault kind is covered --------------------------------------------------------

INJECTION_TESTS = {
    InjectionKind.DROP_FRAMES: test_drop_frames,
    InjectionKind.BURST_LOSS: test_burst_loss,
    InjectionKind.FROZEN_SENSOR: test_frozen_sensor,
    InjectionKind.REPEATED_COUNTER: test_repeated_counter,
    InjectionKind.STALE_FRAME: test_stale_frame,
    InjectionKind.BAD_CRC: test_bad_crc,
    InjectionKind.WRONG_LENGTH: test_wrong_length,
    InjectionKind.OUT_OF_RANGE_ANGLE: test_out_of_range_angle,
    InjectionKind.SENSOR_OFFSET_STEP: test_sensor_offset_step,
    InjectionKind.SILENT_VALVE_NODE: test_silent_valve_node,
    InjectionKind.SILENT_BUS: test_silent_bus,
    InjectionKind.SUPPLY_LOSS: test_supply_loss,
    InjectionKind.NOISE_SPIKE: test_noise_spike,
    InjectionKind.TRANSDUCER_ERROR: test_transducer_error,
    InjectionKind.PRESSURE_SENSOR_ERROR: test_pressure_sensor_error,
}


def test_every_fault_kind_has_a_bus_test() -> None:
    assert set(INJECTION_TESTS) == set(InjectionKind)


# --- parsing ------------------------------------------------------------------------------


def parse_error(config: RigConfig, text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, config.plant.mismatch, source="bad.toml")
    assert str(info.value).startswith("bad.toml:")
    return info.value


def only_issue(error: ConfigError):
    assert len(error.issues) == 1, error.issues
    return error.issues[0]


DROP = {"fault": "drop_frames", "at_s": 1.0, "message": "TRANSDUCER_ALPHA", "count": 3}


def test_valid_scenario_parses_every_kind_sorted_by_time(config: RigConfig) -> None:
    text = 'name = "all"\ndescription = "every kind"\n' + "".join(
        [
            event(fault="drop_frames", at_s=0.9, message="TRANSDUCER_ALPHA", count=3),
            event(fault="burst_loss", at_s=0.1, duration_s=0.01),
            event(fault="frozen_sensor", at_s=0.2, axis="beta", duration_s=0.1),
            event(fault="repeated_counter", at_s=0.3, message="HPU_STATUS", count=1),
            event(fault="stale_frame", at_s=0.3, message="VALVE_STATUS_1", count=2),
            event(fault="bad_crc", at_s=0.4, message="VALVE_STATUS_2", count=1),
            event(fault="wrong_length", at_s=0.5, message="TRANSDUCER_BETA", count=1, dlc=3),
            event(fault="out_of_range_angle", at_s=0.6, axis="alpha", count=1, angle_rad=2.0),
            event(fault="sensor_offset_step", at_s=0.7, axis="alpha", offset_rad=1e-3),
            event(fault="silent_valve_node", at_s=0.8, valve=1, duration_s=0.05),
            event(fault="silent_bus", at_s=0.0, duration_s=0.05),
            event(fault="supply_loss", at_s=1.0, ramp_s=0.5),
            event(fault="noise_spike", at_s=1.1, axis="beta", count=2, amplitude_rad=0.1),
            event(fault="transducer_error", at_s=1.2, axis="alpha", duration_s=0.1),
            event(fault="pressure_sensor_error", at_s=1.15, valve=2, duration_s=0.1),
        ]
    )
    parsed = parse_scenario(text, config.plant.mismatch)
    assert (parsed.name, parsed.description) == ("all", "every kind")
    assert {injection_kind(e) for e in parsed.events} == set(InjectionKind)
    times = [e.at_s for e in parsed.events]
    assert times == sorted(times) and times[0] == 0.0 and times[-1] == 1.2
    assert parsed.mismatch.factors is None  # no [mismatch]: the config's stays


def test_unknown_top_level_key(config: RigConfig) -> None:
    issue = only_issue(parse_error(config, 'name = "x"\nevents = []\n'))
    assert (issue.key, issue.value, issue.kind) == ("events", [], IssueKind.UNKNOWN)
    assert "name, description, mismatch, event" in issue.expected


def test_unknown_fault_kind(config: RigConfig) -> None:
    error = parse_error(config, event(**{**DROP, "fault": "drop_frame"}))
    issue = only_issue(error)
    assert (issue.key, issue.value, issue.kind) == (
        "event[0].fault",
        "drop_frame",
        IssueKind.INVALID,
    )
    assert "'drop_frames'" in issue.expected and "'transducer_error'" in issue.expected
    assert "event[0].fault = 'drop_frame'" in str(error)


def test_missing_fault(config: RigConfig) -> None:
    fields = {k: v for k, v in DROP.items() if k != "fault"}
    issue = only_issue(parse_error(config, event(**fields)))
    assert (issue.key, issue.kind) == ("event[0].fault", IssueKind.MISSING)


def test_missing_field(config: RigConfig) -> None:
    fields = {k: v for k, v in DROP.items() if k != "count"}
    error = parse_error(config, event(**fields))
    issue = only_issue(error)
    assert (issue.key, issue.value, issue.kind) == ("event[0].count", None, IssueKind.MISSING)
    assert "integer >= 1" in issue.expected
    assert "event[0].count: missing" in str(error)


def test_unknown_field_in_an_event_is_a_typo(config: RigConfig) -> None:
    fields = {**{k: v for k, v in DROP.items() if k != "count"}, "cuont": 3}
    error = parse_error(config, event(**DROP) + event(**fields))
    by_key = {i.key: i for i in error.issues}
    # the second event: the typo and the key it should have been
    assert set(by_key) == {"event[1].cuont", "event[1].count"}
    typo = by_key["event[1].cuont"]
    assert (typo.value, typo.kind) == (3, IssueKind.UNKNOWN)
    assert "did you mean 'count'?" in typo.expected
    assert by_key["event[1].count"].kind is IssueKind.MISSING


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("count", "3", "got a string"),
        ("count", 3.0, "got a number"),
        ("at_s", True, "got a boolean"),
        ("at_s", "1 s", "got a string"),
    ],
)
def test_wrong_type(config: RigConfig, field: str, value: object, expected: str) -> None:
    issue = only_issue(parse_error(config, event(**{**DROP, field: value})))
    assert (issue.key, issue.value, issue.kind) == (f"event[0].{field}", value, IssueKind.INVALID)
    assert expected in issue.expected


def test_bad_enum_value(config: RigConfig) -> None:
    error = parse_error(config, event(**{**DROP, "message": "TRANSDUCER_GAMMA"}))
    issue = only_issue(error)
    assert (issue.key, issue.value) == ("event[0].message", "TRANSDUCER_GAMMA")
    for name in ID:
        assert repr(name) in issue.expected
    frozen = {"fault": "frozen_sensor", "at_s": 0.0, "axis": "gamma", "duration_s": 1.0}
    issue = only_issue(parse_error(config, event(**frozen)))
    assert (issue.key, issue.value) == ("event[0].axis", "gamma")
    assert "'alpha'" in issue.expected and "'beta'" in issue.expected


@pytest.mark.parametrize(
    ("fields", "key", "value", "expected"),
    [
        ({**DROP, "count": 0}, "count", 0, "an integer >= 1"),
        ({**DROP, "at_s": -0.5}, "at_s", -0.5, "a time >= 0"),
        (
            {"fault": "silent_valve_node", "at_s": 0.0, "valve": 3, "duration_s": 1.0},
            "valve",
            3,
            "1 or 2",
        ),
        (
            {"fault": "silent_bus", "at_s": 0.0, "duration_s": 0.0},
            "duration_s",
            0.0,
            "a positive duration",
        ),
        (
            {**DROP, "fault": "wrong_length", "dlc": 9},
            "dlc",
            9,
            "an integer 0..8",
        ),
        (
            {"fault": "pressure_sensor_error", "at_s": 0.0, "valve": 0, "duration_s": 1.0},
            "valve",
            0,
            "1 or 2",
        ),
    ],
    ids=["count 0", "at_s < 0", "valve 3", "duration 0", "dlc 9", "pressure valve 0"],
)
def test_out_of_range_value(
    config: RigConfig, fields: dict, key: str, value: object, expected: str
) -> None:
    error = parse_error(config, event(**fields))
    issue = only_issue(error)
    assert (issue.key, issue.value, issue.kind) == (f"event[0].{key}", value, IssueKind.INVALID)
    assert expected in issue.expected
    assert f"event[0].{key} = {value}: expected {expected}" in str(error)


def test_every_problem_is_reported_at_once(config: RigConfig) -> None:
    text = 'colour = "red"\n' + event(**{**DROP, "count": 0}) + event(fault="nope", at_s=0)
    keys_reported = {i.key for i in parse_error(config, text).issues}
    assert keys_reported == {"colour", "event[0].count", "event[1].fault"}


def test_mismatch_with_an_unknown_key(config: RigConfig) -> None:
    error = parse_error(config, "[mismatch]\nload_mass_factr = 1.2\n")
    issue = only_issue(error)
    assert (issue.key, issue.value, issue.kind) == (
        "mismatch.load_mass_factr",
        1.2,
        IssueKind.UNKNOWN,
    )
    assert "did you mean 'load_mass_factor'?" in issue.expected


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("load_mass_factor = 0.0", "mismatch.load_mass_factor"),
        ('offset_alpha_rad = "1 mrad"', "mismatch.offset_alpha_rad"),
    ],
)
def test_mismatch_with_a_bad_value(config: RigConfig, line: str, key: str) -> None:
    issue = only_issue(parse_error(config, f"[mismatch]\n{line}\n"))
    assert issue.key == key


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_mismatch_offset_must_be_finite(config: RigConfig, value: str) -> None:
    issue = only_issue(parse_error(config, f"[mismatch]\noffset_beta_rad = {value}\n"))
    assert issue.key == "mismatch.offset_beta_rad"


def test_missing_file_is_a_config_error(config: RigConfig, tmp_path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "nope.toml", config.plant.mismatch)
    assert info.value.issues[0].key == "(file)"


def test_mismatch_changes_the_plant(config: RigConfig) -> None:
    text = "[mismatch]\nload_mass_factor = 1.5\noffset_alpha_rad = 0.002\n"
    parsed = parse_scenario(text, config.plant.mismatch)
    assert parsed.mismatch.factors is not None
    assert parsed.mismatch.factors.load_mass_factor == 1.5
    # the other factors come from the config's [plant.mismatch]
    assert parsed.mismatch.factors.inertia_factor == config.plant.mismatch.inertia_factor
    sim = Simulator(config, parsed)
    nominal = Simulator(config)
    assert sim.params.rig.load_mass_kg == pytest.approx(1.5 * config.load.mass_kg)
    assert nominal.params.rig.load_mass_kg == pytest.approx(config.load.mass_kg)
    assert sim.params.rig.mass_moment_kg_m > nominal.params.rig.mass_moment_kg_m
    # the heavier load moves otherwise under the same commands; the extra offset shows
    faulty = Bench(sim, spool={1: 0.05, 2: 0.05}).run_to(0.1)
    plain = Bench(nominal, spool={1: 0.05, 2: 0.05}).run_to(0.1)
    assert faulty.truth[99][0] != pytest.approx(plain.truth[99][0], abs=1e-6)
    assert statistics.fmean(errors(faulty, config, Axis.ALPHA, 0, 0.1)) == pytest.approx(
        0.002, abs=2e-5
    )


def test_mismatch_valve_null_bias_reaches_each_valve(config: RigConfig) -> None:
    """A scenario's null biases reach each valve of the plant, and only the plant: both
    spools commanded to null, each actuator drifts the way its own bias opens it (a
    positive opening is P -> A, extending), at about the no-load velocity the flow
    equation gives for an opening of the bias (the plant's own friction takes a few per
    cent off; tests/test_plant.py holds the exact figure), while a nominal plant holds."""
    parsed = parse_scenario("[mismatch]\nvalve_null_bias = [0.02, -0.01]\n", config.plant.mismatch)
    sim = Simulator(config, parsed)
    assert sim.params.actuator_1.valve_null_bias == 0.02
    assert sim.params.actuator_2.valve_null_bias == -0.01
    assert Simulator(config).params.actuator_1.valve_null_bias == 0.0
    biased = Bench(sim, spool={1: 0.0, 2: 0.0}).run_to(0.1)
    nominal = Bench(Simulator(config), spool={1: 0.0, 2: 0.0}).run_to(0.1)
    model = sim.params.rig
    # the first 50 ms let the chambers' pressures settle to the flow; then the rate
    early, late = (actuator_lengths(model, *biased.truth[k]) for k in (50, 99))
    rates = [(late[i] - early[i]) / (49 * CYCLE_S) for i in range(2)]
    for i, hp in enumerate((sim.params.actuator_1, sim.params.actuator_2)):
        predicted = steady_velocity(hp, 0.0, 0.0, hp.supply_pressure_pa)
        assert math.copysign(1.0, predicted) == math.copysign(1.0, hp.valve_null_bias)
        assert rates[i] == pytest.approx(predicted, rel=0.1), f"actuator {i + 1}"
    # the nominal valves at null leave no way for the oil: nothing moves
    start, end = (actuator_lengths(model, *nominal.truth[k]) for k in (0, 99))
    assert max(abs(end[i] - start[i]) for i in range(2)) < 1e-9
    assert abs(nominal.truth[99][0] - nominal.truth[0][0]) < 2 * LSB_RAD
    issue = only_issue(parse_error(config, "[mismatch]\nvalve_null_bias = [0.02, 1.0]\n"))
    assert issue.key == "mismatch.valve_null_bias"
