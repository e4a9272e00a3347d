"""The fast plant held to the reference: `plant_sim.simulator.Simulator`, on its record
path (`receive_raw` / `advance_raw`) and on its `can.Message` path (`receive` /
`advance_to`), against `plant_sim.simulator_reference.ReferenceSimulator` (the node
layer as it was first written), and `plant_sim.frames`' encoders against
`protocol.encode`.

Each run plays one seeded controller stand-in to all three each millisecond: SYNC and
both valve commands (ACTIVE, a slow sine each), with what a controller or another node
can put on the bus besides: a 30 ms gap in the commands (the valve nodes time out to
fail-safe), NULL commands after it (they re-arm), a repeated counter, a corrupted CRC,
a short command, an unknown id, an extended id, an error frame, a remote frame, a plant
frame from elsewhere. After every millisecond the three sent the same frames (id, data,
length, time stamp, compared exactly); at the end they hold the same state (the state
vector bit for bit, tick, what they received and rejected, every node's and stream's
state, the noise streams' states). Every shipped scenario runs (and no fault at all,
and free-running sampling), each with its events moved to start at 0.1 s (their times
apart kept: the same faults in a shorter run). A second stand-in walks the valve nodes
through every transition on the usual millisecond alone (the compiled path), with
advances of many milliseconds among them; the compiled status frame is held to the
encoder.
"""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Any

import can
import numpy as np
import pytest

from plant_sim.frames import ENCODERS, RECORDS
from plant_sim.scenario import NO_FAULTS, PlantMessage, Scenario, load_scenario
from plant_sim.simulator import Simulator
from plant_sim.simulator_reference import ReferenceSimulator
from rig import protocol
from rig.canframe import encode_record
from rig.config import RigConfig, SamplingMode
from rig.protocol import (
    RECORD,
    Axis,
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
from rig.protocol.raw import CRC_TABLE, CRC_XOR_OUT
from rig.shipped import SCENARIOS
from tests.test_lockstep_bus import frame_key

PERIOD_S = 1e-3
SHIFT_TO_S = 0.1
TAIL_S = 0.25


def _shifted(scenario: Scenario) -> tuple[Scenario, float]:
    """The scenario with its first event at SHIFT_TO_S, and how long a run covers it."""
    if not scenario.events:
        return scenario, 0.5
    shift = min(e.at_s for e in scenario.events) - SHIFT_TO_S
    events = tuple(dataclasses.replace(e, at_s=e.at_s - shift) for e in scenario.events)
    end = max(e.at_s + getattr(e, "duration_s", 0.0) + getattr(e, "ramp_s", 0.0) for e in events)
    return dataclasses.replace(scenario, events=events), max(0.5, end + TAIL_S)


def _frames(k: int, rng: random.Random) -> list[can.Message]:
    """The controller stand-in's frames of millisecond k."""
    t = k * PERIOD_S
    counter = k % 16
    sync = k % 256
    out = [protocol.encode(Sync(sync))]
    if 200 <= k < 230:
        return out  # no commands for 30 ms: the valve nodes time out
    mode = ValveMode.NULL if 230 <= k < 240 else ValveMode.ACTIVE
    spool = 0.2 * math.sin(2 * math.pi * 3.0 * t) + rng.uniform(-0.01, 0.01)
    commands = [
        protocol.encode(ValveCommand(1, mode, spool if mode is ValveMode.ACTIVE else 0.0, counter, sync)),
        protocol.encode(ValveCommand(2, mode, -spool if mode is ValveMode.ACTIVE else 0.0, counter, sync)),
    ]  # fmt: skip
    out += commands
    if k % 97 == 5:  # the same command again: a repeated counter
        out.append(commands[0])
    if k % 89 == 7:  # a corrupted CRC
        bad = protocol.encode(ValveCommand(2, mode, 0.0, (counter + 1) % 16, sync))
        bad.data[0] ^= 0x5A
        out.append(bad)
    if k % 83 == 11:  # a command cut short
        out.append(
            can.Message(arbitration_id=0x201, is_extended_id=False, data=commands[0].data[:5])
        )
    if k % 79 == 13:
        out.append(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)))
    if k % 73 == 17:  # a valve command's id, extended
        out.append(can.Message(arbitration_id=0x201, is_extended_id=True, data=bytes(8)))
    if k % 71 == 19:
        out.append(
            can.Message(
                is_error_frame=True, arbitration_id=0x008, is_extended_id=True, data=bytes(8)
            )
        )
    if k % 67 == 23:
        out.append(can.Message(arbitration_id=0x202, is_remote_frame=True, dlc=8))
    if k % 61 == 29:  # a plant frame, from another node on the bus
        sample = TransducerSample(Axis.ALPHA, 0.01, TransducerStatus.OK, 3, sync)
        out.append(protocol.encode(sample))
    return out


def _record_keys(records: bytes, stamps: list[float]) -> list[tuple[Any, ...]]:
    return [
        (can_id, False, False, False, length, data[:length], stamp)
        for (can_id, length, data), stamp in zip(RECORD.iter_unpack(records), stamps, strict=True)
    ]


def _noise_ahead(sim: Any, count: int) -> list[list[float]]:
    """The next `count` values of each noise stream (the fast simulator draws ahead in
    blocks: its streams' states are ahead, their sequences the same)."""
    if isinstance(sim, Simulator):
        return sim.noise_ahead(count)
    out = []
    sensors = [*sim.transducers.values(), *(v.pressures for v in sim.valves.values())]
    for sensor in sensors:
        copy = random.Random()
        copy.setstate(sensor.rng.getstate())
        std = getattr(sensor, "noise_std_rad", None) or sensor.noise_std_pa
        out.append([copy.gauss(0.0, std) for _ in range(count)])
    return out


def _node_state(sim: Any) -> dict[str, Any]:
    """Everything a simulator's nodes hold, in plain values."""
    return {
        "state": sim.state.tobytes(),
        "tick": sim.tick,
        "received": dict(sim.received),
        "sync": sim._sync_counter,
        "next_due": sim.next_frame_due_s(),
        # frames in flight, by time (the node kernel queues its frames two to an entry)
        "outbox": [
            e[0] for e in sorted(sim._outbox) for _ in range(len(e[3][1]) if e[2] is None else 1)
        ],
        "noise": _noise_ahead(sim, 300),
        "transducers": [
            (
                t.last_angle_rad,
                t.offset_rad,
                t.spikes_left,
                t.out_of_range_left,
                t.frozen.spans,
                t.error.spans,
            )
            for t in sim.transducers.values()
        ],
        "valves": [
            (
                v.state,
                v.spool_command,
                v.last_command_s,
                v.last_counter,
                v.last_mode,
                dict(v.rejected),
                v.silence.spans,
            )
            for v in sim.valves.values()
        ],
        "streams": [
            (
                s.message,
                s.frame_id,
                s.valve,
                s.counter,
                s.last_data,
                s.drop_left,
                s.bad_crc_left,
                s.stale_left,
                s.repeat_counter_left,
                s.wrong_length_left,
                s.restart_at_s,
            )
            for s in sim._streams.values()
        ],
    }


def _run_all_three(config: RigConfig, scenario: Scenario, seconds: float) -> int:
    """Runs the reference and the fast simulator on both paths in step; returns the
    number of frames the plant sent (asserting equality all along)."""
    rng = random.Random(16)
    steps = ((_frames(k, rng), (k + 1) * PERIOD_S) for k in range(round(seconds / PERIOD_S)))
    return _run_steps(config, scenario, steps)


def _run_steps(
    config: RigConfig,
    scenario: Scenario,
    steps: Any,
    check: Any = None,
) -> int:
    """`_run_all_three` over `steps`: (frames received, then the time advanced to) each;
    `check(reference, on_records)` called after each step."""
    reference = ReferenceSimulator(config, scenario)
    on_messages = Simulator(config, scenario)
    on_records = Simulator(config, scenario)
    sent = 0
    for frames, t in steps:
        for frame in frames:
            reference.receive(frame)
            on_messages.receive(frame)
        on_records.receive_raw(b"".join(encode_record(f) for f in frames))
        expected = [frame_key(f) for f in reference.advance_to(t)]
        assert [frame_key(f) for f in on_messages.advance_to(t)] == expected, f"at {t} s"
        assert _record_keys(*on_records.advance_raw(t)) == expected, f"at {t} s"
        sent += len(expected)
        if check is not None:
            check(reference, on_records)
    state = _node_state(reference)
    assert _node_state(on_messages) == state
    assert _node_state(on_records) == state
    return sent


_SHIPPED = sorted(SCENARIOS.glob("*.toml"))


@pytest.mark.parametrize("path", _SHIPPED, ids=[p.stem for p in _SHIPPED])
def test_the_fast_plant_sends_what_the_reference_sends_in_every_scenario(
    config: RigConfig, path: Any
) -> None:
    scenario, seconds = _shifted(load_scenario(path, config.plant.mismatch))
    sent = _run_all_three(config, scenario, seconds)
    assert sent > seconds / PERIOD_S  # (frames flowed: more than one a millisecond)


def test_the_fast_plant_sends_what_the_reference_sends_without_faults(config: RigConfig) -> None:
    _run_all_three(config, NO_FAULTS, 0.6)


def test_the_fast_plant_sends_what_the_reference_sends_free_running(config: RigConfig) -> None:
    tr = dataclasses.replace(config.transducers, sampling=SamplingMode.FREE_RUNNING)
    _run_all_three(dataclasses.replace(config, transducers=tr), NO_FAULTS, 0.3)


def _commands(k: int, mode: ValveMode, counter: int, spool: float) -> list[can.Message]:
    return [
        protocol.encode(ValveCommand(1, mode, spool, counter, k % 256)),
        protocol.encode(ValveCommand(2, mode, -spool, counter, k % 256)),
    ]


def _valve_node_steps() -> Any:
    """A controller that walks the valve nodes through every transition on the usual
    millisecond (a SYNC and valid commands only: what the node kernel takes): ACTIVE;
    silent past the timeout (to FAILSAFE); ACTIVE refused in FAILSAFE; NULL (READY),
    each again with its counter repeated (refused in READY and in FAILSAFE alike); ACTIVE
    again; NULL while ACTIVE; each valve commanded alone; and advances of 1 to 37 ms at a
    time (several status frames of one node, and a timeout, within one advance)."""
    k, t = 0, 0.0
    rng = random.Random(5)
    plan = (
        [(ValveMode.ACTIVE, 1)] * 120
        + [(None, 1)] * 30  # no commands: FAILSAFE after 20 ms
        + [(ValveMode.ACTIVE, 1)] * 15  # refused while FAILSAFE
        + [(ValveMode.NULL, 1)] * 10  # re-armed: READY
        + [(ValveMode.ACTIVE, 1)] * 40
        + [(ValveMode.NULL, 1)] * 5  # ACTIVE -> READY
        + [(ValveMode.ACTIVE, 1)] * 20
        + [(None, 37), (None, 1)]  # the timeout within one long advance
        + [(ValveMode.ACTIVE, 1)] * 5  # refused while FAILSAFE
        + [(ValveMode.NULL, 1)] * 3
        + [(ValveMode.ACTIVE, 1), (ValveMode.ACTIVE, 23), (ValveMode.ACTIVE, 12)] * 6
        + [(ValveMode.NULL, 1)] * 3  # (out of FAILSAFE, the 23 ms advance's)
        + [(ValveMode.ACTIVE, 1)] * 20
        + [("one", 1)] * 30  # valve 1 alone: valve 2 times out
        + [(ValveMode.NULL, 1)] * 5
        + [(ValveMode.ACTIVE, 1)] * 5
        + [("two", 1)] * 30  # valve 2 alone: valve 1 times out
        + [(ValveMode.NULL, 1)] * 5
    )
    for mode, ms in plan:
        counter = k % 16
        frames = [protocol.encode(Sync(k % 256))]
        spool = 0.2 * math.sin(2 * math.pi * 3.0 * t) + rng.uniform(-0.01, 0.01)
        if mode in ("one", "two"):
            frames += _commands(k, ValveMode.ACTIVE, counter, spool)[(mode == "two") :][:1]
        elif mode is not None:
            commands = _commands(k, mode, counter, spool if mode is ValveMode.ACTIVE else 0.0)
            frames += commands
            if k % 7 == 3:  # the same command again: its counter repeated
                frames.append(commands[k % 2])
        k += ms
        t = k * PERIOD_S
        yield frames, t


def test_the_fast_valve_nodes_take_every_transition_as_the_reference(
    config: RigConfig,
) -> None:
    """`_valve_node_steps` against the reference (the frames each step, the nodes' state
    after each, the whole state at the end), with the node kernel taking every step's
    frames and the status frames made compiled throughout; every transition seen."""
    seen: set[tuple[ValveState, ValveState]] = set()
    last = [ValveState.READY, ValveState.READY]

    def check(reference: Any, fast: Any) -> None:
        for i, (theirs, ours) in enumerate(
            zip(reference.valves.values(), fast.valves.values(), strict=True)
        ):
            assert (ours.state, ours.spool_command, ours.last_command_s, ours.last_counter, ours.last_mode, dict(ours.rejected)) == (
                theirs.state, theirs.spool_command, theirs.last_command_s, theirs.last_counter, theirs.last_mode, dict(theirs.rejected)
            )  # fmt: skip
            if ours.state is not last[i]:
                seen.add((last[i], ours.state))
                last[i] = ours.state
        assert fast._receive is not None and fast._status_entry is not None  # still compiled

    _run_steps(config, NO_FAULTS, _valve_node_steps(), check)
    assert seen >= {
        (ValveState.READY, ValveState.ACTIVE),
        (ValveState.ACTIVE, ValveState.FAILSAFE),
        (ValveState.FAILSAFE, ValveState.READY),
        (ValveState.ACTIVE, ValveState.READY),
    }, seen
    reference = ReferenceSimulator(config)
    for frames, t in _valve_node_steps():
        for frame in frames:
            reference.receive(frame)
        reference.advance_to(t)
    for node in reference.valves.values():  # (both refusals, on both nodes)
        assert node.rejected["active command while in failsafe"] > 0
        assert node.rejected["repeated counter"] > 0


def test_the_compiled_status_frame_is_the_encoder(config: RigConfig) -> None:
    """`node_kernel.status_record` against `plant_sim.frames`' record encoder (held to
    `protocol.encode` above) over random states and counters, values in range and
    beyond the field (a NaN, an infinity): the same record, or -1 exactly where the
    encoder leaves its fast path (the simulator then queues the frame in Python)."""
    from plant_sim.compiled import status_kernel
    from plant_sim.plant import P_A_1, P_A_2, P_B_1, P_B_2, SPOOL_1, SPOOL_2

    sim = Simulator(config)
    status = status_kernel()
    rng = random.Random(3)
    out = np.zeros(16, dtype=np.uint8)
    tank, oil = sim.params.actuator_1.tank_pressure_pa, config.hpu.oil_temperature_c
    messages = (PlantMessage.VALVE_STATUS_1, PlantMessage.VALVE_STATUS_2, PlantMessage.HPU_STATUS)
    places = ((SPOOL_1, P_A_1, P_B_1), (SPOOL_2, P_A_2, P_B_2))

    def value(typical: float) -> float:
        pick = rng.random()
        if pick < 0.03:
            return rng.choice([math.nan, math.inf, -math.inf])
        if pick < 0.15:
            return rng.uniform(-3.0, 3.0) * typical  # often beyond the field
        return rng.uniform(-1.0, 1.0) * typical

    made = refused = 0
    for _ in range(3000):
        stream, counter = rng.randrange(3), rng.randrange(16)
        state = sim.state.copy()
        if stream < 2:
            nibble = rng.choice(list(ValveState))
            spool, pa, pb = value(1.0), abs(value(6e8)), abs(value(6e8))
            state[list(places[stream])] = spool, pa, pb
            fields: tuple[Any, ...] = (stream + 1, nibble, spool, pa, pb)
            supply = 0.0
        else:
            nibble = HpuState.RUNNING
            supply = abs(value(6e8))
            fields = (nibble, supply, tank, oil)
        layout = protocol.LAYOUTS[messages[stream].value]
        names = ("spool_position", "pressure_a", "pressure_b") if stream < 2 else (
            "supply_pressure", "return_pressure", "oil_temperature")  # fmt: skip
        values = fields[2:] if stream < 2 else fields[1:]
        fits = True
        for name, v in zip(names, values, strict=True):
            signal = layout.signals[name]
            try:
                raw = round((v - signal.offset) / signal.scale)
            except (ValueError, OverflowError):
                fits = False
                continue
            fits = fits and signal.raw_min <= raw <= signal.raw_max
        got = status(state, sim._kernel_floats, sim._kernel_ints, sim._kernel_table, out,
                     stream, counter, nibble.value, supply)  # fmt: skip
        if not fits:
            assert got == -1
            refused += 1
            continue
        assert got == 0
        assert out.tobytes() == RECORDS[messages[stream]](counter, fields)
        made += 1
    assert made > 1000 and refused > 200, (made, refused)


def test_the_scenarios_cover_the_fault_kinds(config: RigConfig) -> None:
    """What the runs above exercise: the shipped scenarios between them inject nearly
    every kind (so a fast path that mishandled one would have been compared)."""
    kinds = {
        type(e).__name__ for p in _SHIPPED for e in load_scenario(p, config.plant.mismatch).events
    }
    assert len(kinds) >= 14, sorted(kinds)


# --- the encoders, against protocol.encode -----------------------------------------------


def _encoded(message: Any) -> bytes | str:
    try:
        return bytes(protocol.encode(message, check_range=False).data)
    except ValueError as exc:
        return f"ValueError: {exc}"


def _fast(stream: PlantMessage, counter: int, fields: tuple[Any, ...]) -> bytes | str:
    """The data encoder's answer, after checking the record encoder agrees with it."""
    try:
        data = ENCODERS[stream](counter, fields)
    except ValueError as exc:
        data = f"ValueError: {exc}"
    try:
        record = RECORDS[stream](counter, fields)
    except ValueError as exc:
        assert data == f"ValueError: {exc}"
    else:
        frame_id = protocol.LAYOUTS[stream.value].frame_id
        assert record == RECORD.pack(frame_id, len(data), data)
    return data


@pytest.mark.parametrize("seed", range(4))
def test_every_encoder_is_protocol_encode(seed: int) -> None:
    """Random values, in range and far out of it (a raw value the field cannot carry, a
    NaN, an infinity): the same bytes, or the same ValueError."""
    rng = random.Random(seed)

    def value(typical: float) -> float:
        pick = rng.random()
        if pick < 0.02:
            return rng.choice([math.nan, math.inf, -math.inf])
        if pick < 0.1:
            return rng.uniform(-3.0, 3.0) * typical * 100.0  # often beyond the field
        return rng.uniform(-1.2, 1.2) * typical

    for _ in range(400):
        counter, sync = rng.randrange(16), rng.randrange(256)
        status = rng.choice(list(TransducerStatus))
        axis = rng.choice(list(Axis))
        angle = value(math.pi)
        name = PlantMessage.TRANSDUCER_ALPHA if axis is Axis.ALPHA else PlantMessage.TRANSDUCER_BETA
        assert _fast(name, counter, (axis, angle, status, sync)) == _encoded(
            TransducerSample(axis, angle, status, counter, sync)
        )
        valve = rng.choice((1, 2))
        a, b = abs(value(3e7)), abs(value(3e7))
        name = PlantMessage.VALVE_PRESSURE_1 if valve == 1 else PlantMessage.VALVE_PRESSURE_2
        assert _fast(name, counter, (valve, status, a, b, sync)) == _encoded(
            ValvePressure(valve, status, a, b, counter, sync)
        )
        state = rng.choice(list(ValveState))
        spool = value(1.0)
        name = PlantMessage.VALVE_STATUS_1 if valve == 1 else PlantMessage.VALVE_STATUS_2
        assert _fast(name, counter, (valve, state, spool, a, b)) == _encoded(
            ValveStatus(valve, state, spool, a, b, counter)
        )
        hpu = rng.choice(list(HpuState))
        temperature = rng.uniform(-60.0, 250.0)
        assert _fast(PlantMessage.HPU_STATUS, counter, (hpu, a, b, temperature)) == _encoded(
            HpuStatus(hpu, a, b, temperature, counter)
        )


@pytest.mark.parametrize("seed", [0, 16, "7/valve 2"])
def test_the_compiled_noise_block_is_random_gauss(seed: Any) -> None:
    """`gauss_block` on a stream's uniforms is that stream's `gauss(0.0, std)`, value for
    value (the same Box-Muller, the same libm): 20000 values each."""
    from plant_sim.compiled import node_kernel

    _, gauss_block = node_kernel()
    for std in (1.5e-5, 2.0e4, 1.0):
        ours, theirs = random.Random(seed), random.Random(seed)
        uniforms = np.array([ours.random() for _ in range(20000)])
        out = np.empty(20000)
        gauss_block(uniforms, std, out)
        assert out.tolist() == [theirs.gauss(0.0, std) for _ in range(20000)]


def _command_record(rng: random.Random) -> bytes:
    """A valve command's record, valid or not in one of the ways the decoder checks: its
    CRC right (mostly) over random fields (a mode nibble that may be no mode, a spool
    raw value that may be out of range), or a length, id or CRC that is wrong."""
    valve = rng.choice((1, 2))
    frame_id = protocol.VALVE_CMD_IDS[valve]
    layout = protocol.LAYOUTS[f"VALVE_CMD_{valve}"]
    counter = rng.randrange(16)
    mode = rng.choice((0, 1, 0, 1, rng.randrange(16)))
    spool = rng.choice((rng.randrange(-32767, 32768), -32768, 32767, -32767, 0))
    body = bytes((counter | mode << 4,)) + spool.to_bytes(2, "little", signed=True)
    body += bytes((rng.randrange(256),)) + bytes(3)
    c = 0xFF  # (the CRC's initial value: were it not, no command would be taken below)
    for byte in body:
        c = CRC_TABLE[c ^ byte]
    crc = CRC_TABLE[c ^ layout.data_ids[counter]] ^ CRC_XOR_OUT
    data = bytes((crc,)) + body
    pick = rng.random()
    if pick < 0.05:
        data = bytes((crc ^ (1 << rng.randrange(8)),)) + body  # a corrupted CRC
    elif pick < 0.08:
        data = data[: rng.randrange(8)]  # cut short
    elif pick < 0.1:
        frame_id = rng.choice((0x123, frame_id | 0x80000000, protocol.SYNC_ID))
    return RECORD.pack(frame_id, len(data), data)


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_receive_decodes_what_the_decoder_decodes(
    config: RigConfig, seed: int
) -> None:
    """`node_kernel.receive_records` (the record path's SYNC and valve commands, compiled)
    against `rig.protocol.fast`'s decoders: a millisecond's records it takes are the ones
    the decoders take (a SYNC, valid commands), with the same fields; it refuses any
    other (the simulator then takes them in Python)."""
    from plant_sim import node_kernel as nk
    from plant_sim.compiled import receive_kernel
    from rig.protocol import decode_record_fields

    sim = Simulator(config)
    receive = receive_kernel()
    rng = random.Random(seed)
    taken = refused = commands = 0
    for _ in range(1500):
        records = [_command_record(rng) for _ in range(rng.choice((0, 1, 2, 2, 3, 5)))]
        syncs = rng.choice((0, 1, 1, 1, 2))
        for _ in range(syncs):
            sync_record = encode_record(protocol.encode(Sync(rng.randrange(256))))
            records.insert(rng.randrange(len(records) + 1), sync_record)
        expected: list[Any] = []
        sync = None
        plain = syncs <= 1 and len(records) - syncs <= nk.MAX_COMMANDS
        for can_id, length, data in RECORD.iter_unpack(b"".join(records)):
            fields = decode_record_fields(can_id, data[:length])
            if can_id == protocol.SYNC_ID and type(fields) is tuple:
                sync = fields[0]
            elif can_id in protocol.VALVE_CMD_IDS.values() and type(fields) is tuple:
                valve, mode, spool, counter, _ = fields
                expected.append((valve, mode.value, counter, spool))
            else:
                plain = False
        ints, floats = sim._kernel_ints.copy(), sim._kernel_floats.copy()
        before = ints.copy()
        code = receive(sim.state.copy(), sim._noise.copy(), floats, ints, sim._kernel_table,
                       sim._kernel_out.copy(), b"".join(records))  # fmt: skip
        if not plain:
            assert code == -1
            # nothing changed but the out slots
            assert ints[: nk.COMMAND].tolist() == before[: nk.COMMAND].tolist()
            refused += 1
            continue
        taken += 1
        count = code & nk.COUNT_MASK
        assert (code >> nk.SYNC_SHIFT) - 1 == (-1 if sync is None else sync)
        fields = ints[nk.COMMAND : nk.COMMAND + 4 * count].tolist()
        spool = protocol.LAYOUTS["VALVE_CMD_1"].signals["spool"]
        got = [
            (*fields[at : at + 3], fields[at + 3] * spool.scale + spool.offset)
            for at in range(0, 4 * count, 4)
        ]
        assert got == expected
        commands += count
    # both ways, many times (and valid commands among them: the CRC above is the DBC's)
    assert taken > 300 and refused > 300 and commands > 500, (taken, refused, commands)


@pytest.mark.parametrize("seed", [0, 16, "7/valve 2"])
def test_the_uniforms_drawn_at_once_are_random_random(seed: Any) -> None:
    """`uniforms_of` (the node kernel's uniforms, from getrandbits) is the stream's
    ``random()``, value for value, and leaves the stream where those calls leave it."""
    from plant_sim.simulator import uniforms_of

    ours, theirs = random.Random(seed), random.Random(seed)
    for count in (0, 1, 2, 255, 5000):
        assert uniforms_of(ours, count).tolist() == [theirs.random() for _ in range(count)]
        assert ours.getstate() == theirs.getstate()
    assert ours.gauss(0.0, 1.0) == theirs.gauss(0.0, 1.0)
