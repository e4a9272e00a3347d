"""The plant as the bus sees it: mechanics and hydraulics, the two angle transducers,
the two valve nodes and the power unit's node, with fault injection.

`Simulator` is a block with one input, the CAN frames the controller sends, one
output, the frames the plant's nodes send (time-stamped in simulated time), and its
state. It knows nothing of how frames travel: the endpoints (plant_sim/endpoints.py)
put it on an in-process bus in lockstep, or behind its servers in real time. Frames
come and go in either of two forms, the same frames:

- as raw Linux `struct can_frame` records (`rig.protocol.raw.RECORD`, 16 bytes each,
  what `rig.canframe` and `rig.lockstep_bus` carry): `receive_raw(records)` and
  `advance_raw(t) -> (records, time stamps)`; no `can.Message`, no message object per
  frame (the lockstep plant's path);
- as python-can's `can.Message`: `receive(frame)` and `advance_to(t) -> frames`, built
  on the same code (socketcand, the real-time servers and the tests use them).

Speed (the plant is what every test and campaign runs on): the nodes keep the fields of
what they will send in a heap outbox as plain tuples, encoded as the frame leaves
(`plant_sim.frames`: straight into data bytes with the CRC's word tables, held to
`protocol.encode`); received frames are decoded by `rig.protocol.fast`'s decoders
(held to `protocol.decode`) into tuples; the compiled physics is called with its
parameters bound once. With nothing scheduled on a sensor or a frame, the node kernel
(plant_sim/node_kernel.py) samples and encodes each SYNC's four frames in one compiled
call, and on the record path the same call decodes the SYNC and the valid valve
commands that came with it (anything else, the records go through Python as before),
whose fields the valve nodes take inline; with no node event, supply loss or timer
sampling either, an advance is the physics in one call to the next status frame or
the end (`_advance`'s shortcut: the loop's boundaries where nothing else happens
skipped), and each status frame is made by one compiled call too (`status_record`).
The node layer as it was first written, with a dataclass, a closure, `protocol.encode`
and a `can.Message` per frame, is kept as the reference (plant_sim/simulator_reference.py):
tests/test_simulator_fast.py holds this one to it, frame for frame (ids, bytes, time
stamps) and state for state, over seeded runs of every shipped scenario.

One module at this size: the one block, with the node models only it drives (the
transducers, pressure sensors and valve nodes are its private parts, not blocks of
their own); the physics is plant_sim/plant.py's, what a scenario injects scenario.py's.

Time is an integer count of physics steps (`step_s`), so that long runs neither drift
nor depend on float rounding; node events happen on that grid (50 us by default).

Node behaviour (what a controller can rely on):
- Transducers sample on each SYNC frame (default) or free-running at a fixed rate;
  the frame leaves `latency_s` after the sample. The reported angle is the true
  angle plus the mounting offset plus Gaussian noise, quantized to the resolution,
  with an alive counter and the SYNC counter it answers.
- Each valve node samples its two chamber pressures whenever the transducers sample
  (same trigger, same SYNC counter) and sends them `pressure_latency_s` later
  (VALVE_PRESSURE_1/2): the true pressure plus Gaussian noise (`pressure_noise_std_pa`,
  one seeded stream per node), within the field's [0, 500 bar], 0.01 bar steps.
- A valve node applies each valid command (CRC right, counter not repeated); mode
  NULL holds the spool at null. If no valid command arrives for `command_timeout_s`
  while ACTIVE, it drives the spool to the fail-safe position and reports FAILSAFE;
  it re-arms only after a NULL command (as a drive's enable sequence would). It sends
  its status (state, measured spool, chamber pressures) every `status_period_s`.
- The power unit reports supply and return pressure every `status_period_s`.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import itertools
import math
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import can
import numpy as np

from plant_sim import node_kernel as nk
from plant_sim.frames import (
    ENCODERS,
    HPU_STATUS_SIGNALS,
    RECORDS,
    VALVE_STATUS_SIGNALS,
    FieldsEncoder,
)
from plant_sim.plant import (
    ALPHA,
    BETA,
    P_A_1,
    P_A_2,
    P_B_1,
    P_B_2,
    SPOOL_1,
    SPOOL_2,
    PlantParams,
    initial_state,
    plant_params,
)
from plant_sim.scenario import (
    NO_FAULTS,
    BadCrc,
    BurstLoss,
    DropFrames,
    FrozenSensor,
    Injection,
    NoiseSpike,
    OutOfRangeAngle,
    PlantMessage,
    PressureSensorError,
    RepeatedCounter,
    Scenario,
    SensorAxis,
    SensorOffsetStep,
    SilentBus,
    SilentValveNode,
    StaleFrame,
    SupplyLoss,
    TransducerError,
    WrongLength,
)
from rig import protocol
from rig.config import RigConfig, SamplingMode
from rig.protocol import (
    FIELD_DECODERS,
    MESSAGE_TYPES,
    RECORD,
    Axis,
    FrameFault,
    FrameFaultKind,
    HpuState,
    TransducerStatus,
    ValveMode,
    ValveState,
    decode_fields,
    decode_record_fields,
)
from rig.protocol.fast import CAN_EFF_FLAG, CAN_ERR_FLAG
from rig.protocol.raw import CRC_TABLE, CRC_XOR_OUT, PRESSURE_READ

_AXIS = {SensorAxis.ALPHA: Axis.ALPHA, SensorAxis.BETA: Axis.BETA}
_TRANSDUCER_MESSAGE = {
    Axis.ALPHA: PlantMessage.TRANSDUCER_ALPHA,
    Axis.BETA: PlantMessage.TRANSDUCER_BETA,
}
_VALVE_STATUS_MESSAGE = {1: PlantMessage.VALVE_STATUS_1, 2: PlantMessage.VALVE_STATUS_2}
_VALVE_PRESSURE_MESSAGE = {1: PlantMessage.VALVE_PRESSURE_1, 2: PlantMessage.VALVE_PRESSURE_2}
_VALVE_PRESSURES = {1: (P_A_1, P_B_1), 2: (P_A_2, P_B_2)}  # state indices per valve
_PRESSURE_RANGE_PA = (0.0, 5.0e7)  # the DBC's [min|max]: the transducers saturate there

# what a received frame is to the plant, by id (bound once: no lookup by name per frame)
_SYNC_ID = protocol.SYNC_ID
_COMMAND_IDS = frozenset(protocol.VALVE_CMD_IDS.values())
_VALVE_OF_COMMAND_ID = {frame_id: valve for valve, frame_id in protocol.VALVE_CMD_IDS.items()}
_TYPE_NAME = {frame_id: message.__name__ for frame_id, message in MESSAGE_TYPES.items()}
_TYPE_ID = {message: frame_id for frame_id, message in MESSAGE_TYPES.items()}
_REJECTED = {kind: f"rejected: {kind.value}" for kind in FrameFaultKind}
_ID_FLAGS = CAN_EFF_FLAG | CAN_ERR_FLAG
_EFF_MASK, _SFF_MASK = 0x1FFFFFFF, 0x7FF
_PACK_RECORD, _ITER_RECORDS = RECORD.pack, RECORD.iter_unpack
_ACTIVE, _READY, _FAILSAFE = ValveState.ACTIVE, ValveState.READY, ValveState.FAILSAFE
_NULL = ValveMode.NULL
_OK, _ERROR = TransducerStatus.OK, TransducerStatus.ERROR
_COUNTER_MODULUS = protocol.COUNTER_MODULUS
_MODE_OF_RAW = {mode.value: mode for mode in ValveMode}
_NULL_RAW = ValveMode.NULL.value
_HPU_RUNNING = HpuState.RUNNING.value
_COMMAND_DECODERS = {frame_id: FIELD_DECODERS[frame_id] for frame_id in _COMMAND_IDS}
# the four frames the node kernel samples and encodes, in its order
_SAMPLE_MESSAGES = (
    PlantMessage.TRANSDUCER_ALPHA,
    PlantMessage.TRANSDUCER_BETA,
    PlantMessage.VALVE_PRESSURE_1,
    PlantMessage.VALVE_PRESSURE_2,
)
_NOISE_BLOCK = 256  # noise values drawn ahead per stream (whole pairs)
# the kernel writes records in the DBC's little-endian order: RECORD's native one here
_LITTLE_ENDIAN = RECORD.pack(1, 0, b"")[:4] == b"\x01\x00\x00\x00"


def uniforms_of(rng: random.Random, count: int) -> np.ndarray:
    """`count` values of ``rng.random()``, in order, with `rng` moved on past them as
    those calls move it, drawn at once. CPython's random() is two 32-bit outputs of the
    Mersenne Twister, ``(a >> 5) * 67108864.0 + (b >> 6)`` times 2**-53 (exact in
    float64), and ``getrandbits(64 * count)`` is the next 2 * count outputs, the first
    the least significant word on a little-endian host (the node kernel runs on one
    only); tests/test_simulator_fast.py holds the two equal."""
    if count <= 0:
        return np.empty(0)
    bits = rng.getrandbits(64 * count).to_bytes(8 * count, "little")
    words = np.frombuffer(bits, dtype="<u4")
    high = (words[0::2] >> 5).astype(np.float64)
    low = (words[1::2] >> 6).astype(np.float64)
    return (high * 67108864.0 + low) * (1.0 / 9007199254740992.0)


def _command_fields(can_id: int, data: bytes) -> Any:
    """`decode_record_fields` of a valve command's id with no flag: its decoder's
    answer, called straight (the same function, one call fewer)."""
    try:
        return _COMMAND_DECODERS[can_id](data, len(data))
    except Exception:  # (none is known to raise: as decode_record_fields, to be sure)
        return decode_record_fields(can_id, data)


# Event times are compared with this tolerance: times on the step grid are products of
# floats (k * step_s), and a window [2.0, 2.07) must not gain or lose a sample by rounding.
_EPS_S = 1e-9


@dataclass
class _Windows:
    """Time windows [start, end) during which a fault is active; overlaps simply add."""

    spans: list[tuple[float, float]] = field(default_factory=list)

    def add(self, start_s: float, end_s: float) -> None:
        self.spans.append((start_s - _EPS_S, end_s - _EPS_S))

    def active(self, t_s: float) -> bool:
        if not self.spans:  # the usual case, and this runs for every frame
            return False
        return any(start <= t_s < end for start, end in self.spans)


_PI, _TWO_PI = math.pi, 2.0 * math.pi


def _wrap_angle(angle_rad: float) -> float:
    """Into [-pi, pi): a rotary sensor reports the angle within one turn."""
    return (angle_rad + _PI) % _TWO_PI - _PI


@dataclass
class _Transducer:
    axis: Axis
    lsb_rad: float
    noise_std_rad: float
    offset_rad: float
    rng: random.Random
    last_angle_rad: float | None = None
    frozen: _Windows = field(default_factory=_Windows)
    error: _Windows = field(default_factory=_Windows)
    spikes_left: int = 0
    spike_rad: float = 0.0
    out_of_range_left: int = 0
    out_of_range_rad: float = 0.0
    draw: Callable[[], float] | None = None  # the noise drawn ahead (node kernel), or None

    def sample(self, t_s: float, true_angle_rad: float) -> tuple[float, TransducerStatus]:
        if self.last_angle_rad is not None and self.frozen.spans and self.frozen.active(t_s):
            angle = self.last_angle_rad
        else:
            noise = self.rng.gauss(0.0, self.noise_std_rad) if self.draw is None else self.draw()
            measured = true_angle_rad + self.offset_rad + noise
            lsb = self.lsb_rad
            # _wrap_angle(round(measured / lsb) * lsb), its arithmetic inline
            angle = (round(measured / lsb) * lsb + _PI) % _TWO_PI - _PI
            self.last_angle_rad = angle
        if self.spikes_left:
            self.spikes_left -= 1
            angle = _wrap_angle(angle + self.spike_rad)
        if self.out_of_range_left:
            self.out_of_range_left -= 1
            angle = self.out_of_range_rad
        if self.error.spans and self.error.active(t_s):
            return angle, _ERROR
        return angle, _OK


@dataclass
class _PressureSensors:
    """A valve node's two chamber-pressure transducers."""

    noise_std_pa: float
    rng: random.Random
    error: _Windows = field(default_factory=_Windows)
    draw: Callable[[], float] | None = None  # the noise drawn ahead (node kernel), or None

    def sample(
        self, t_s: float, p_a_pa: float, p_b_pa: float
    ) -> tuple[float, float, TransducerStatus]:
        lo, hi = _PRESSURE_RANGE_PA
        if self.draw is None:
            gauss, std = self.rng.gauss, self.noise_std_pa
            a = min(max(p_a_pa + gauss(0.0, std), lo), hi)
            b = min(max(p_b_pa + gauss(0.0, std), lo), hi)
        else:
            a = min(max(p_a_pa + self.draw(), lo), hi)
            b = min(max(p_b_pa + self.draw(), lo), hi)
        status = _ERROR if self.error.spans and self.error.active(t_s) else _OK
        return a, b, status


@dataclass
class _ValveNode:
    valve: int
    timeout_s: float
    fail_safe_spool: float
    pressures: _PressureSensors
    state: ValveState = ValveState.READY
    spool_command: float = 0.0
    last_command_s: float = -math.inf
    last_counter: int | None = None
    last_mode: ValveMode | None = None  # of the last command taken (shown at shutdown)
    silence: _Windows = field(default_factory=_Windows)
    rejected: Counter = field(default_factory=Counter)

    def silent(self, t_s: float) -> bool:
        return self.silence.active(t_s)

    def on_command(self, t_s: float, mode: ValveMode, spool: float, counter: int) -> None:
        """A valid VALVE_CMD (its fields; CRC and ranges checked by the decoder)."""
        if self.silence.spans and self.silence.active(t_s):
            return
        previous = self.last_counter  # protocol.check_counter's REPEATED, inline
        if previous is not None and (counter - previous) % _COUNTER_MODULUS == 0:
            self.rejected["repeated counter"] += 1
            return
        self.last_counter = counter
        if self.state is _FAILSAFE and mode is not _NULL:
            self.rejected["active command while in failsafe"] += 1
            return
        self.last_command_s = t_s
        self.last_mode = mode
        if mode is _NULL:
            self.state, self.spool_command = _READY, 0.0
        else:
            self.state, self.spool_command = _ACTIVE, spool

    def timeout_due_s(self) -> float:
        return self.last_command_s + self.timeout_s if self.state is _ACTIVE else math.inf

    def check_timeout(self, t_s: float) -> None:
        if self.state is _ACTIVE and t_s >= self.timeout_due_s() - _EPS_S:
            self.state, self.spool_command = _FAILSAFE, self.fail_safe_spool

    def drive(self, t_s: float) -> float:
        """The spool command the node applies now."""
        if self.silence.spans and self.silence.active(t_s):
            return self.fail_safe_spool
        return self.spool_command


@dataclass(slots=True)
class _Stream:
    """One message the plant sends: its alive counter, last frame and pending faults."""

    message: PlantMessage
    frame_id: int
    encode: FieldsEncoder  # (counter, fields) -> the data
    record: FieldsEncoder  # (counter, fields) -> the whole RECORD, when no fault touches it
    valve: int = 0  # the valve node sending it, 0 for the others
    counter: int = 0
    last_data: bytes | None = None  # what the last frame carried, for stale replays
    drop_left: int = 0
    bad_crc_left: int = 0
    stale_left: int = 0
    repeat_counter_left: int = 0
    wrong_length_left: int = 0
    wrong_length_dlc: int = 8
    # its node powered off then: the first frame stamped at or after it (whenever it is
    # emitted: frames stamped before the event may still be in the outbox) starts the
    # alive counter afresh
    restart_at_s: float = math.inf


class Simulator:
    """The simulated rig behind its CAN nodes (see the module docstring)."""

    def __init__(
        self,
        config: RigConfig,
        scenario: Scenario = NO_FAULTS,
        *,
        compiled: bool = True,
        seed: int | None = None,
        initial_alpha_rad: float = 0.0,
        initial_beta_rad: float = 0.0,
    ) -> None:
        mismatch = scenario.mismatch
        if mismatch.factors is not None:
            config = replace(config, plant=replace(config.plant, mismatch=mismatch.factors))
        self.config = config
        self.scenario = scenario
        self.params: PlantParams = plant_params(config)
        self.state = initial_state(self.params, initial_alpha_rad, initial_beta_rad)
        self.step_s = config.plant.step_s
        self.tick = 0
        from plant_sim.compiled import CompiledPlant, ReferencePlant

        self.plant = CompiledPlant(self.params) if compiled else ReferencePlant(self.params)
        # the physics' call with what never changes bound once (the compiled entry and
        # its flat parameters: one Python call fewer per advance)
        self._physics = self.plant.bound_advance()
        # the same, without numba's type dispatch per call, for `_physics_state` only
        # (set after the first advance, when it is compiled: `_advance`)
        self._physics_entry: Callable[..., None] | None = None
        self._physics_state: np.ndarray | None = None
        seed = config.plant.seed if seed is None else seed
        tr = config.transducers
        lsb = 2.0 * math.pi / 2**tr.resolution_bits
        offsets = {
            Axis.ALPHA: tr.offset_alpha_rad + mismatch.offset_alpha_rad,
            Axis.BETA: tr.offset_beta_rad + mismatch.offset_beta_rad,
        }
        self.transducers = {
            axis: _Transducer(
                axis, lsb, tr.noise_std_rad, offsets[axis], random.Random(seed * 2 + axis.value)
            )
            for axis in Axis
        }
        vn = config.valve_nodes
        self.valves = {
            i: _ValveNode(
                i,
                vn.command_timeout_s,
                vn.fail_safe_spool,
                # a stream of its own per node, apart from the transducers' (seed*2 + axis)
                _PressureSensors(vn.pressure_noise_std_pa, random.Random(f"{seed}/valve {i}")),
            )
            for i in (1, 2)
        }
        valve_of = {m: v for v, m in _VALVE_STATUS_MESSAGE.items()}
        valve_of |= {m: v for v, m in _VALVE_PRESSURE_MESSAGE.items()}
        self._streams = {
            m: _Stream(
                m, protocol.LAYOUTS[m.value].frame_id, ENCODERS[m], RECORDS[m], valve_of.get(m, 0)
            )
            for m in PlantMessage
        }
        self._burst = _Windows()
        self._silent_bus = _Windows()
        self._supply_loss: SupplyLoss | None = None
        # Faults act when what they act on happens: windows are checked against the
        # time of each sample, frame or command; count faults start with the first
        # frame (or sample) at or after their time; node events split the physics.
        self._node_events: list[Injection] = []
        self._frame_events: list[Injection] = []
        self._sample_events: list[Injection] = []
        for event in scenario.events:
            self._register(event)
        # no fault of the frames as they leave (none of a count, no window of the bus or
        # a node's): each leaves as `_encode` would send it then, its counter moved on,
        # in one pack (`_emit_until`'s first loop); else every frame goes through `_encode`
        self._direct = not (
            self._frame_events
            or self._burst.spans
            or self._silent_bus.spans
            or any(v.silence.spans for v in self.valves.values())
        )
        # (time, order, stream, the frame's fields without its counter): encoded as it
        # leaves, with the counter the stream has then
        self._outbox: list[tuple[float, int, _Stream, tuple[Any, ...]]] = []
        self._sequence = itertools.count()
        self._sync_counter = 0
        # what a sample reads and queues, bound once: (axis, state index, transducer,
        # stream) per axis and (valve, node, state indices, stream) per valve node, in order
        self._sampled = tuple(
            (axis, axis.value, t, self._streams[_TRANSDUCER_MESSAGE[axis]])
            for axis, t in self.transducers.items()
        )
        self._pressured = tuple(
            (v, node, *_VALVE_PRESSURES[v], self._streams[_VALVE_PRESSURE_MESSAGE[v]])
            for v, node in self.valves.items()
        )
        self._valve_list = tuple(self.valves.values())
        self._latency_s = tr.latency_s
        self._pressure_latency_s = vn.pressure_latency_s
        # periodic nodes: the second valve node is offset by half a period, as two
        # free-running nodes never transmit in step; in this order (the reference's)
        self._status_messages = (
            PlantMessage.VALVE_STATUS_1,
            PlantMessage.VALVE_STATUS_2,
            PlantMessage.HPU_STATUS,
        )
        self._status_streams = tuple(self._streams[m] for m in self._status_messages)
        self._status_due = [
            self._ticks(vn.status_period_s),
            self._ticks(1.5 * vn.status_period_s),
            self._ticks(config.hpu.status_period_s),
        ]
        self._status_next = min(self._status_due)  # (kept as they move)
        self._status_period = (
            self._ticks(vn.status_period_s),
            self._ticks(vn.status_period_s),
            self._ticks(config.hpu.status_period_s),
        )
        self._free_running = tr.sampling is SamplingMode.FREE_RUNNING
        self._sample_period_ticks = self._ticks(1.0 / tr.free_running_rate_hz)
        self._next_sample_tick = self._sample_period_ticks if self._free_running else None
        self.received: Counter = Counter()  # frames from the controller, by outcome
        self._kernel: Callable[..., int] | None = None
        # the status frames' records made in one compiled call each (in `_advance`'s
        # shortcut), with the kernel: or None
        self._status_entry: Callable[..., int] | None = None
        # the SYNC and valid valve commands of a millisecond decoded, and the sample
        # taken, in one compiled call (`receive_raw`), with the kernel: or None
        self._receive: Callable[..., int] | None = None
        plain_sensors = not (
            self._sample_events
            or any(t.frozen.spans or t.error.spans for t in self.transducers.values())
            or any(v.pressures.error.spans for v in self.valves.values())
        )
        if compiled and self._direct and plain_sensors and _LITTLE_ENDIAN:
            self._start_kernel()
        # `_advance`'s shortcut may apply: nothing on a timer but the status frames and
        # SYNC's samples, the supply steady, no node's window (what may still happen: the
        # status frames, a command's timeout, checked on each advance)
        self._plain = (
            compiled
            and not self._free_running
            and self._supply_loss is None
            and not any(v.silence.spans for v in self.valves.values())
        )
        self._supply_pa = float(self.params.actuator_1.supply_pressure_pa)
        self._start_due(self._node_events, 0.0)

    # --- the sensors' plain sample, compiled (plant_sim/node_kernel.py) -------

    def _start_kernel(self) -> None:
        """With nothing scheduled on a sensor or a frame, each SYNC's four samples are
        taken and encoded in one compiled call, their noise drawn ahead in blocks from
        the same seeded streams (the same values in the same order)."""
        from plant_sim.compiled import node_kernel

        self._kernel, self._gauss_block = node_kernel()
        tr, lay = self.config.transducers, protocol.LAYOUTS
        names = [m.value for m in _SAMPLE_MESSAGES]
        angle, pressure = lay[names[0]].signals["angle"], lay[names[2]].signals["pressure_a"]
        floats = np.zeros(nk.FLOATS)
        floats[nk.OFFSET] = self.transducers[Axis.ALPHA].offset_rad
        floats[nk.OFFSET + 1] = self.transducers[Axis.BETA].offset_rad
        floats[nk.LSB] = self.transducers[Axis.ALPHA].lsb_rad
        floats[nk.ANGLE_SCALE], floats[nk.ANGLE_OFFSET] = angle.scale, angle.offset
        floats[nk.PRESSURE_SCALE], floats[nk.PRESSURE_OFFSET] = pressure.scale, pressure.offset
        floats[nk.PRESSURE_LO], floats[nk.PRESSURE_HI] = _PRESSURE_RANGE_PA
        command = lay["VALVE_CMD_1"]
        spool = command.signals["spool"]
        # a command's spool from its raw value, as its decoder has it (`raw * scale + offset`)
        self._spool_scale, self._spool_offset = spool.scale, spool.offset
        ints = np.zeros(nk.INTS, dtype=np.int64)
        ints[nk.FRAME_ID : nk.FRAME_ID + 4] = [lay[n].frame_id for n in names]
        ints[nk.STATUS_OK] = TransducerStatus.OK.value
        ints[nk.ANGLE_RAW : nk.ANGLE_RAW + 2] = angle.raw_min, angle.raw_max
        ints[nk.PRESSURE_RAW : nk.PRESSURE_RAW + 2] = pressure.raw_min, pressure.raw_max
        ints[nk.CRC_INIT], ints[nk.CRC_XOR] = PRESSURE_READ.crc_start, CRC_XOR_OUT
        ints[nk.SYNC_ID] = _SYNC_ID
        ints[nk.COMMAND_ID : nk.COMMAND_ID + 2] = [protocol.VALVE_CMD_IDS[v] for v in (1, 2)]
        ints[nk.SPOOL_RAW : nk.SPOOL_RAW + 2] = spool.allowed_min, spool.allowed_max
        table = np.zeros(nk.TABLE, dtype=np.uint8)
        table[: nk.DATA_IDS] = CRC_TABLE
        for i, name in enumerate(names):
            table[nk.DATA_IDS + 16 * i : nk.DATA_IDS + 16 * (i + 1)] = lay[name].data_ids
        commands = [lay[f"VALVE_CMD_{v}"] for v in (1, 2)]
        for i, layout in enumerate(commands):
            at = nk.COMMAND_DATA_IDS + 16 * i
            table[at : at + 16] = layout.data_ids
        for mode in ValveMode:
            table[nk.MODE_VALID + mode.value] = 1
        mode_signal = command.signals["mode"]
        if (
            commands[1].signals != command.signals
            or commands[1].length != 8
            or command.length != 8
            or command.struct.format != "<BBhBxxx"
            or (mode_signal.slot, mode_signal.shift, mode_signal.mask) != (1, 4, 0x0F)
            or (command.signals["counter"].slot, command.signals["counter"].mask) != (1, 0x0F)
        ):
            raise ValueError("node kernel: the valve commands' layout is not the one it reads")
        scaled = [
            (s.scale, s.offset, s.raw_min, s.raw_max)
            for n in names[2:]
            for s in (lay[n].signals["pressure_a"], lay[n].signals["pressure_b"])
        ]
        if lay[names[1]].signals["angle"] != angle or set(scaled) != {
            (pressure.scale, pressure.offset, pressure.raw_min, pressure.raw_max)
        }:
            raise ValueError("node kernel: the sampled streams' layouts differ")
        # the four noise rows (alpha, beta, valve 1, valve 2), each a stream of its own
        self._noise_rows = (
            (self.transducers[Axis.ALPHA].rng, tr.noise_std_rad, 1),
            (self.transducers[Axis.BETA].rng, tr.noise_std_rad, 1),
            (self.valves[1].pressures.rng, self.valves[1].pressures.noise_std_pa, 2),
            (self.valves[2].pressures.rng, self.valves[2].pressures.noise_std_pa, 2),
        )
        for rng, _, _ in self._noise_rows:
            if rng.gauss_next is not None:  # (fresh streams: never, but the pairs must hold)
                raise ValueError("node kernel: a noise stream is half way through a pair")
        # the status frames (`status_record`), in `_status_messages`' order
        status_signals = (VALVE_STATUS_SIGNALS, VALVE_STATUS_SIGNALS, HPU_STATUS_SIGNALS)
        for i, (message, signals) in enumerate(
            zip(self._status_messages, status_signals, strict=True)
        ):
            layout = lay[message.value]
            ints[nk.STATUS_ID + i] = layout.frame_id
            table[nk.STATUS_DATA_IDS + 16 * i : nk.STATUS_DATA_IDS + 16 * (i + 1)] = layout.data_ids
            state_signal, counter_signal = layout.signals["state"], layout.signals["counter"]
            if (
                layout.length != 8
                or layout.struct.format != ("<BBhHH" if i < 2 else "<BBHHBx")
                or (state_signal.slot, state_signal.shift, state_signal.mask) != (1, 4, 0x0F)
                or (counter_signal.slot, counter_signal.mask) != (1, 0x0F)
                or [layout.signals[n].slot for n in signals] != [2, 3, 4]
            ):
                raise ValueError(f"node kernel: {layout.name}'s layout is not the one it writes")
            for v, name in enumerate(signals):
                signal = layout.signals[name]
                at = nk.STATUS_SCALED + 12 * i + 4 * v
                floats[at : at + 4] = signal.scale, signal.offset, signal.raw_min, signal.raw_max
        floats[nk.TANK] = self.params.actuator_1.tank_pressure_pa
        floats[nk.OIL] = self.config.hpu.oil_temperature_c
        if nk._STATE != (ALPHA, BETA, P_A_1, P_B_1, P_A_2, P_B_2) or nk._STATUS_STATE != (
            SPOOL_1,
            P_A_1,
            P_B_1,
            SPOOL_2,
            P_A_2,
            P_B_2,
        ):
            raise ValueError("node kernel: the plant's state vector is not laid out as it reads")
        self._noise = np.zeros((4, _NOISE_BLOCK))
        self._noise_end = [0, 0, 0, 0]
        self._kernel_floats, self._kernel_ints, self._kernel_table = floats, ints, table
        self._kernel_out = np.zeros(64, dtype=np.uint8)
        # what is read back after each call, as views made once
        self._counters_out = ints[nk.COUNTER : nk.COUNTER + 4]
        self._angles_out = floats[nk.ANGLE : nk.ANGLE + 2]
        self._commands_out = ints[nk.COMMAND : nk.COMMAND + 4 * nk.MAX_COMMANDS]
        # compiled (or loaded from the disk cache) now, on copies, not at the first SYNC
        # (a real-time simulator must not stall there)
        self._kernel(self.state.copy(), self._noise.copy(), floats.copy(), ints.copy(),
                     table, self._kernel_out.copy())  # fmt: skip
        self._gauss_block(np.zeros(2), 1.0, np.zeros(2))
        from plant_sim.compiled import entry_point, status_kernel

        status = status_kernel()
        self._status_out = np.zeros(16, dtype=np.uint8)
        status(self.state.copy(), floats.copy(), ints.copy(), table, self._status_out.copy(),
               0, 0, 0, 0.0)  # fmt: skip
        # called with these arrays only (`_advance` checks the state is still this one),
        # three ints and a float
        self._status_entry = entry_point(
            status, self.state, floats, ints, table, self._status_out, 0, 0, 0, 0.0
        )
        if not self._free_running:  # (free running, a SYNC samples nothing)
            from plant_sim.compiled import receive_kernel

            receive = receive_kernel()
            receive(self.state.copy(), self._noise.copy(), floats.copy(), ints.copy(), table,
                    self._kernel_out.copy(), b"")  # fmt: skip
            # called with these arrays only, and bytes (`receive_raw` checks the state is
            # still this one): its entry without numba's type dispatch per call
            self._receive = entry_point(
                receive, self.state, self._noise, floats, ints, table, self._kernel_out, b""
            )
            self._kernel_state = self.state
        self._samples_left = 0  # samples the blocks hold for every row (0: top them up)
        self._sample_streams = tuple(self._streams[m] for m in _SAMPLE_MESSAGES)
        self._alpha, self._beta = self.transducers[Axis.ALPHA], self.transducers[Axis.BETA]
        # the Python sample (a value the kernel refused) takes the same noise
        for row, sensor in enumerate(
            (*(self.transducers[a] for a in Axis), *(v.pressures for v in self.valves.values()))
        ):
            sensor.draw = functools.partial(self._next_noise, row)

    def _top_up_noise(self) -> None:
        """Every row's block topped up with whole pairs drawn from its stream."""
        ints = self._kernel_ints
        left = []
        for row, (rng, std, need) in enumerate(self._noise_rows):
            pos, end = int(ints[nk.POS + row]), self._noise_end[row]
            rest = self._noise[row, pos:end].copy()
            pairs = (_NOISE_BLOCK - len(rest)) // 2
            uniforms = uniforms_of(rng, 2 * pairs)
            fresh = np.empty(2 * pairs)
            self._gauss_block(uniforms, std, fresh)
            self._noise[row, : len(rest)] = rest
            self._noise[row, len(rest) : len(rest) + 2 * pairs] = fresh
            ints[nk.POS + row] = 0
            self._noise_end[row] = len(rest) + 2 * pairs
            left.append(self._noise_end[row] // need)
        self._samples_left = min(left)

    def _next_noise(self, row: int) -> float:
        """The row's next noise value (the Python sample's draw)."""
        ints = self._kernel_ints
        if int(ints[nk.POS + row]) >= self._noise_end[row]:
            self._top_up_noise()
        value = float(self._noise[row, ints[nk.POS + row]])
        ints[nk.POS + row] += 1
        return value

    def noise_ahead(self, count: int) -> list[list[float]]:
        """The next `count` noise values of each sensor stream (alpha, beta, valve 1,
        valve 2), drawn from copies: nothing here moves. Whether or not the kernel draws
        ahead, the sequence is the stream's `gauss(0.0, std)`."""
        rows = [
            (self.transducers[Axis.ALPHA].rng, self.transducers[Axis.ALPHA].noise_std_rad),
            (self.transducers[Axis.BETA].rng, self.transducers[Axis.BETA].noise_std_rad),
            (self.valves[1].pressures.rng, self.valves[1].pressures.noise_std_pa),
            (self.valves[2].pressures.rng, self.valves[2].pressures.noise_std_pa),
        ]
        out = []
        for row, (rng, std) in enumerate(rows):
            values: list[float] = []
            if self._kernel is not None or hasattr(self, "_noise"):
                pos, end = int(self._kernel_ints[nk.POS + row]), self._noise_end[row]
                values = [float(v) for v in self._noise[row, pos:end]]
            copy = random.Random()
            copy.setstate(rng.getstate())
            values += [copy.gauss(0.0, std) for _ in range(count)]
            out.append(values[:count])
        return out

    # --- time -----------------------------------------------------------------

    def _ticks(self, seconds: float) -> int:
        return max(1, round(seconds / self.step_s))

    @property
    def t_s(self) -> float:
        return self.tick * self.step_s

    # --- what the test bench can see, the controller cannot -------------------

    def true_angles(self) -> tuple[float, float]:
        return float(self.state[ALPHA]), float(self.state[BETA])

    def supply_pressure_pa(self, t_s: float | None = None) -> float:
        t = self.t_s if t_s is None else t_s
        hp = self.params.actuator_1
        loss = self._supply_loss
        if loss is None or t < loss.at_s - _EPS_S:
            return hp.supply_pressure_pa
        fraction = min(max(t - loss.at_s, 0.0) / loss.ramp_s, 1.0)
        return hp.supply_pressure_pa + fraction * (hp.tank_pressure_pa - hp.supply_pressure_pa)

    def next_frame_due_s(self) -> float:
        """When the next frame already decided on (a sample in flight) leaves, or inf."""
        return self._outbox[0][0] if self._outbox else math.inf

    # --- input ----------------------------------------------------------------

    def receive(self, frame: can.Message) -> None:
        """A frame from the bus, handled at the current simulated time."""
        t = self.tick * self.step_s
        if self._silent_bus.spans and self._silent_bus.active(t):
            self.received["lost on a silent bus"] += 1
            return
        frame_id = getattr(frame, "arbitration_id", None)
        if type(frame_id) is int:
            self._take(t, decode_fields(frame), frame_id)
            return
        # not python-can's (an id that is no int): what decode makes of it, as it is
        decoded = protocol.decode(frame)
        if isinstance(decoded, FrameFault):
            self._take(t, decoded.kind, decoded.arbitration_id)
        else:
            fields = tuple(getattr(decoded, f.name) for f in dataclasses.fields(decoded))
            self._take(t, fields, _TYPE_ID[type(decoded)])

    def receive_raw(self, records: bytes | bytearray | memoryview) -> None:
        """Frames from the bus as `struct can_frame` records (`RECORD`, 16 bytes each,
        whole ones), oldest first, each handled as `receive` handles the `can.Message`
        `rig.canframe.decode_record` makes of it, at the current simulated time. A
        record whose ``len`` is over 8 is no classic frame: an error frame (as
        rig.canframe hands it on)."""
        if not records:
            return
        t = self.tick * self.step_s
        receive = self._receive
        if receive is not None and type(records) is bytes and self.state is self._kernel_state:
            # the usual millisecond (a SYNC, valid commands), compiled: as the loop
            # below takes it (the sample and the commands at one time do not touch
            # each other's state: their order within the frames does not matter)
            if self._samples_left <= 0:
                self._top_up_noise()
            code = receive(self.state, self._noise, self._kernel_floats, self._kernel_ints,
                           self._kernel_table, self._kernel_out, records)  # fmt: skip
            if code >= 0:
                received = self.received
                if code >= nk.SAMPLED:
                    received["Sync"] += 1
                    self._sync_counter = (code >> nk.SYNC_SHIFT) - 1
                    self._samples_left -= 1
                    self._queue_kernel_sample(t, self._counters_out.tolist())
                count = code & nk.COUNT_MASK
                if count:
                    received["ValveCommand"] += count
                    valves, scale, offset = self.valves, self._spool_scale, self._spool_offset
                    # (only the slots read: a numpy int to a Python one costs)
                    out = self._commands_out.tolist()
                    for at in range(0, 4 * count, 4):
                        valve, mode, counter, raw = out[at : at + 4]
                        # `on_command`, inline, less its window (the kernel runs with no
                        # node's window: `_direct`)
                        node = valves[valve]
                        previous = node.last_counter
                        if previous is not None and (counter - previous) % _COUNTER_MODULUS == 0:
                            node.rejected["repeated counter"] += 1
                            continue
                        node.last_counter = counter
                        if mode == _NULL_RAW:
                            node.state, node.spool_command = _READY, 0.0
                            node.last_mode = _NULL
                        elif node.state is _FAILSAFE:
                            node.rejected["active command while in failsafe"] += 1
                            continue
                        else:
                            node.state, node.spool_command = _ACTIVE, raw * scale + offset
                            node.last_mode = _MODE_OF_RAW[mode]
                        node.last_command_s = t
                return
        silent = bool(self._silent_bus.spans) and self._silent_bus.active(t)
        take, received = self._take, self.received
        for can_id, length, data in _ITER_RECORDS(records):
            if silent:
                received["lost on a silent bus"] += 1
                continue
            if can_id == _SYNC_ID and length == 1:  # the usual SYNC: its decoder's answer
                received["Sync"] += 1
                self._sync_counter = data[0]
                if not self._free_running:
                    self._sample_sensors(t)
            elif can_id in _COMMAND_IDS and length <= 8:
                fields = _command_fields(can_id, data if length == 8 else data[:length])
                if type(fields) is tuple:  # `_take`'s valid command, inline
                    received["ValveCommand"] += 1
                    self.valves[fields[0]].on_command(t, fields[1], fields[2], fields[3])
                else:
                    take(t, fields, can_id)
            elif not can_id & _ID_FLAGS:
                if length > 8:
                    take(t, FrameFaultKind.ERROR_FRAME, can_id & _SFF_MASK)
                else:  # (an RTR flag alone: the decoder says REMOTE_FRAME)
                    take(t, decode_record_fields(can_id, data[:length]), can_id & _SFF_MASK)
            else:
                kind = (
                    FrameFaultKind.ERROR_FRAME
                    if length > 8
                    else decode_record_fields(can_id, data[:length])
                )
                take(t, kind, can_id & _EFF_MASK)

    def _take(self, t: float, fields: Any, frame_id: int) -> None:
        """One frame decoded: its fields (`decode_fields`' tuple; `frame_id` the id it
        decoded from) or the kind of its fault (`frame_id` the id as received)."""
        if type(fields) is not tuple:
            self.received[_REJECTED[fields]] += 1
            valve = _VALVE_OF_COMMAND_ID.get(frame_id)
            if valve is not None:
                self.valves[valve].rejected[fields.value] += 1
            return
        self.received[_TYPE_NAME[frame_id]] += 1
        if frame_id == _SYNC_ID:
            self._sync_counter = fields[0]
            if not self._free_running:
                self._sample_sensors(t)
        elif frame_id in _COMMAND_IDS:
            valve, mode, spool, counter, _ = fields
            self.valves[valve].on_command(t, mode, spool, counter)

    # --- output ---------------------------------------------------------------

    def advance_raw(self, t_s: float) -> tuple[bytes, list[float]]:
        """Integrate to t_s (rounded to the step grid); the frames sent meanwhile, as
        `struct can_frame` records (one bytes object, 16 bytes each) and, in the same
        order, their time stamps (simulated time, s)."""
        self._advance(t_s)
        records: list[bytes] = []
        stamps: list[float] = []
        if self._outbox:
            self._emit_until(self.tick * self.step_s, records, stamps)
        return b"".join(records), stamps

    def advance_to(self, t_s: float) -> list[can.Message]:
        """Integrate to t_s (rounded to the step grid); return the frames sent meanwhile."""
        blob, stamps = self.advance_raw(t_s)
        return [
            can.Message(
                timestamp=when,
                arbitration_id=can_id,
                is_extended_id=False,
                dlc=length,
                data=bytearray(data[:length]),
            )
            for (can_id, length, data), when in zip(_ITER_RECORDS(blob), stamps, strict=True)
        ]

    def _advance(self, t_s: float) -> None:
        step = self.step_s
        end_tick = round(t_s / step)
        valve_1, valve_2 = self._valve_list
        state = self.state
        horizon = (end_tick + 1) * step
        tick = self.tick
        if (
            self._plain
            and state is self._physics_state
            and tick < end_tick
            and tick < self._status_next
            and (valve_1.state is not _ACTIVE
                 or valve_1.last_command_s + valve_1.timeout_s > horizon)
            and (valve_2.state is not _ACTIVE
                 or valve_2.last_command_s + valve_2.timeout_s > horizon)
            and not self._node_events
            and "supply_pressure_pa" not in self.__dict__
        ):  # fmt: skip
            # the loop below when nothing but status frames happens before end_tick
            # (`_plain`: no sampling on a timer, no supply loss, no node's window; no
            # node event left; no timeout due within a step of end_tick, and none can
            # come due meanwhile: the commands come in `receive`, between advances):
            # its boundaries are the status frames' and end_tick, where nothing else
            # happens; the same advances, the same frames queued in the same order
            entry = self._physics_entry
            spool_1, spool_2 = valve_1.spool_command, valve_2.spool_command
            supply = self._supply_pa
            due = self._status_due
            if self._status_next <= end_tick:
                self._ahead = [0, 0, 0]
            while self._status_next <= end_tick:
                target = self._status_next
                entry(state, spool_1, spool_2, supply, step, target - tick)  # type: ignore[misc]
                self.tick = tick = target
                self._queue_status(tick * step, state)
                self._status_next = min(due)
            if tick < end_tick:
                entry(state, spool_1, spool_2, supply, step, end_tick - tick)  # type: ignore[misc]
                self.tick = end_tick
            return
        physics = self._physics_entry if state is self._physics_state else self._physics
        while self.tick < end_tick:
            target = self._next_boundary_tick(end_tick)
            t = self.tick * step
            # (drive, its usual case inline: nothing scheduled; supply_pressure_pa called,
            # as the reference calls it, so that a bench may stand in its own supply)
            physics(
                state,
                valve_1.drive(t) if valve_1.silence.spans else valve_1.spool_command,
                valve_2.drive(t) if valve_2.silence.spans else valve_2.spool_command,
                self.supply_pressure_pa(t),
                step,
                target - self.tick,
            )
            self.tick = target
            self._on_boundary()
        if state is not self._physics_state and self.tick > 0:
            bound_entry = getattr(self.plant, "bound_entry", None)  # (CompiledPlant's)
            entry = None if bound_entry is None else bound_entry(state, step)
            # (none: the dispatching call, for this state too; asked once per state)
            self._physics_entry, self._physics_state = entry or self._physics, state

    def _queue_status(self, t_s: float, state: np.ndarray) -> None:
        """`_on_boundary`'s status frames, in `_advance`'s shortcut (the supply steady,
        the power unit RUNNING): each made by the compiled `status_record` with the
        alive counter it will leave with, and queued as the node kernel's records are
        (a value it refuses: queued as `_on_boundary` queues it, encoded as it leaves).
        Every status frame queued before has left by now (`advance_raw` sends all up
        to its time, and status frames leave when they are made) but those queued in
        this advance, counted in `_ahead`."""
        due, status, ahead = self._status_due, self._status_entry, self._ahead
        tick = self.tick
        for i, message in enumerate(self._status_messages):
            if tick >= due[i]:
                due[i] += self._status_period[i]
                stream = self._status_streams[i]
                if status is not None:
                    counter = (stream.counter + 1 + ahead[i]) % _COUNTER_MODULUS
                    nibble = self._valve_list[i].state._value_ if i < 2 else _HPU_RUNNING
                    out = self._status_out
                    if status(state, self._kernel_floats, self._kernel_ints, self._kernel_table,
                              out, i, counter, nibble, self._supply_pa) == 0:  # fmt: skip
                        blob = out.tobytes()
                        entry = (blob, (stream,), (counter,), (blob[8:16],))
                        heapq.heappush(self._outbox, (t_s, next(self._sequence), None, entry))
                        ahead[i] += 1
                        continue
                self._queue(t_s, stream, self._status(message, t_s))
                ahead[i] += 1  # (its counter, as it leaves, is the one after those ahead)

    def _next_boundary_tick(self, end_tick: int) -> int:
        """The next tick something happens at, or `end_tick` if sooner (> self.tick):
        the reference's candidates, its min."""
        tick = self.tick
        nxt = self._status_next
        if end_tick < nxt:
            nxt = end_tick
        if self._next_sample_tick is not None and self._next_sample_tick < nxt:
            nxt = self._next_sample_tick
        step = self.step_s
        # (a timeout past this is a tick after nxt, whatever the rounding: not the min)
        horizon = (nxt + 1) * step
        for valve in self._valve_list:
            if valve.state is _ACTIVE:
                due_s = valve.last_command_s + valve.timeout_s
                if due_s <= horizon:
                    due = math.ceil(due_s / step - 1e-9)
                    if due < nxt:
                        nxt = due
        if self._node_events:
            nxt = min(nxt, math.ceil(self._node_events[0].at_s / step - 1e-6))
        loss = self._supply_loss
        if loss is not None:
            t = tick * step
            if t < loss.at_s - _EPS_S:
                nxt = min(nxt, math.ceil(loss.at_s / step - 1e-6))
            elif t < loss.at_s + loss.ramp_s:
                nxt = min(nxt, tick + self._ticks(1e-3))  # the ramp, piecewise constant
        return max(tick + 1, nxt)

    def _on_boundary(self) -> None:
        t = self.tick * self.step_s
        if self._node_events:
            self._start_due(self._node_events, t)
        for valve in self._valve_list:  # (check_timeout, inline: its test first)
            if valve.state is _ACTIVE and t >= valve.last_command_s + valve.timeout_s - _EPS_S:
                valve.state, valve.spool_command = _FAILSAFE, valve.fail_safe_spool
        if self._next_sample_tick is not None and self.tick >= self._next_sample_tick:
            self._next_sample_tick += self._sample_period_ticks
            self._sync_counter = (self._sync_counter + 1) % protocol.SYNC_COUNTER_MODULUS
            self._sample_sensors(t)
        due = self._status_due
        if self.tick >= self._status_next:
            for i, message in enumerate(self._status_messages):
                if self.tick >= due[i]:
                    due[i] += self._status_period[i]
                    self._queue(t, self._streams[message], self._status(message, t))
            self._status_next = min(due)

    def _status(self, message: PlantMessage, t_s: float) -> tuple[Any, ...]:
        s = self.state
        if message is PlantMessage.HPU_STATUS:
            running = self._supply_loss is None or t_s < self._supply_loss.at_s - _EPS_S
            state = HpuState.RUNNING if running else HpuState.FAULT
            supply = self.supply_pressure_pa(t_s)
            tank = self.params.actuator_1.tank_pressure_pa
            return (state, supply, tank, self.config.hpu.oil_temperature_c)
        valve = 1 if message is PlantMessage.VALVE_STATUS_1 else 2
        spool, pa, pb = (SPOOL_1, P_A_1, P_B_1) if valve == 1 else (SPOOL_2, P_A_2, P_B_2)
        return (valve, self.valves[valve].state, float(s[spool]), float(s[pa]), float(s[pb]))

    def _sample_sensors(self, t_s: float) -> None:
        """The angle transducers and both valve nodes' pressure transducers sample now."""
        if self._sample_events:
            self._start_due(self._sample_events, t_s)
        sync = self._sync_counter
        state = self.state
        outbox, sequence, push = self._outbox, self._sequence, heapq.heappush
        kernel = self._kernel
        if kernel is not None:
            if self._samples_left <= 0:
                self._top_up_noise()
            ints, out = self._kernel_ints, self._kernel_out
            ints[nk.SYNC] = sync
            if kernel(state, self._noise, self._kernel_floats, ints, self._kernel_table, out) == 0:
                self._samples_left -= 1
                self._queue_kernel_sample(t_s, self._counters_out.tolist())
                return
            # a value the kernel refused: the Python sample (same noise) from now on,
            # which raises what the reference raises or sends what it sends
            self._samples_left -= 1
            self._kernel = self._receive = None
        when = t_s + self._latency_s
        for axis, index, transducer, stream in self._sampled:
            angle, status = transducer.sample(t_s, float(state[index]))
            push(outbox, (when, next(sequence), stream, (axis, angle, status, sync)))
        # (a silent node samples too, and its frame is dropped as it leaves (`_encode`):
        # the noise streams do not depend on when a node was off)
        when = t_s + self._pressure_latency_s
        for valve, node, ia, ib, stream in self._pressured:
            pa, pb, status = node.pressures.sample(t_s, float(state[ia]), float(state[ib]))
            push(outbox, (when, next(sequence), stream, (valve, status, pa, pb, sync)))

    def _queue_kernel_sample(self, t_s: float, counters: list[int]) -> None:
        """The four records the node kernel has just made (in its `out`) into the outbox,
        with their streams' alive counters (`ints[COUNTER ...]`)."""
        outbox, sequence, push = self._outbox, self._sequence, heapq.heappush
        blob = self._kernel_out.tobytes()
        # with what their streams hold once they have left (set as they leave);
        # both angles, then both pressures (consecutive in the order, at one time
        # each: they leave together, as four entries would)
        datas = (blob[8:16], blob[24:32], blob[40:47], blob[56:63])
        streams = self._sample_streams
        if self._latency_s == self._pressure_latency_s:
            push(outbox, (t_s + self._latency_s, next(sequence), None,
                          (blob, streams, counters, datas)))  # fmt: skip
        else:
            push(outbox, (t_s + self._latency_s, next(sequence), None,
                          (blob[:32], streams[:2], counters[:2], datas[:2])))  # fmt: skip
            push(outbox, (t_s + self._pressure_latency_s, next(sequence), None,
                          (blob[32:], streams[2:], counters[2:], datas[2:])))  # fmt: skip
        # (the transducers' last reading is theirs at once, as in `sample`)
        self._alpha.last_angle_rad, self._beta.last_angle_rad = self._angles_out.tolist()

    def _queue(self, t_s: float, stream: _Stream, fields: tuple[Any, ...]) -> None:
        heapq.heappush(self._outbox, (t_s, next(self._sequence), stream, fields))

    def _emit_until(self, t_s: float, records: list[bytes], stamps: list[float]) -> None:
        outbox, pop, encode = self._outbox, heapq.heappop, self._encode
        limit = t_s + 1e-12
        if self._direct:
            # `_encode` with nothing scheduled to touch a frame: the counter moves on,
            # the frame is its fields' record (the data kept for `last_data`, as there)
            while outbox and outbox[0][0] <= limit:
                when, _, stream, fields = pop(outbox)
                if stream is None:  # records the node kernel made, and their streams' state
                    blob, streams, counters, datas = fields
                    if len(streams) == 4:
                        s0, s1, s2, s3 = streams
                        s0.counter, s1.counter, s2.counter, s3.counter = counters
                        s0.last_data, s1.last_data, s2.last_data, s3.last_data = datas
                        stamps += (when, when, when, when)
                    elif len(streams) == 1:  # a status frame (`_queue_status`)
                        s0 = streams[0]
                        s0.counter, s0.last_data = counters[0], datas[0]
                        stamps.append(when)
                    else:
                        for s, c, d in zip(streams, counters, datas, strict=True):
                            s.counter, s.last_data = c, d
                        stamps += [when] * len(streams)
                    records.append(blob)
                    continue
                stream.counter = counter = (stream.counter + 1) % _COUNTER_MODULUS
                record = stream.record(counter, fields)
                stream.last_data = record[8 : 8 + record[4]]
                records.append(record)
                stamps.append(when)
            return
        while outbox and outbox[0][0] <= limit:
            when, _, stream, fields = pop(outbox)
            data = encode(when, stream, fields)
            if data is not None:
                records.append(_PACK_RECORD(stream.frame_id, len(data), data))
                stamps.append(when)

    def _encode(self, t_s: float, stream: _Stream, fields: tuple[Any, ...]) -> bytes | None:
        """The frame's data as it leaves the node, with the output faults applied."""
        if self._frame_events:
            self._start_due(self._frame_events, t_s)
        if t_s >= stream.restart_at_s - _EPS_S:
            stream.counter, stream.restart_at_s = 0, math.inf
        if stream.valve:
            silence = self.valves[stream.valve].silence
            if silence.spans and silence.active(t_s):
                return None  # the node is off: it sends nothing, its counter does not move
        if stream.stale_left and stream.last_data is not None:
            stream.stale_left -= 1
            return stream.last_data
        if stream.repeat_counter_left:
            stream.repeat_counter_left -= 1  # the previous frame's counter, again
        else:
            stream.counter = (stream.counter + 1) % _COUNTER_MODULUS
        # a frame lost on the bus was still sent: it has used up its counter
        if (self._silent_bus.spans and self._silent_bus.active(t_s)) or (
            self._burst.spans and self._burst.active(t_s)
        ):
            return None
        if stream.drop_left:
            stream.drop_left -= 1
            return None
        data = stream.encode(stream.counter, fields)
        stream.last_data = data
        if stream.bad_crc_left:
            stream.bad_crc_left -= 1
            data = bytes((data[0] ^ 0xFF,)) + data[1:]
        if stream.wrong_length_left:
            stream.wrong_length_left -= 1
            data = (data + bytes(8))[: stream.wrong_length_dlc]
        return data

    # --- fault events ---------------------------------------------------------

    def _register(self, event: Injection) -> None:
        end = event.at_s + getattr(event, "duration_s", 0.0)
        match event:
            case FrozenSensor():
                self.transducers[_AXIS[event.axis]].frozen.add(event.at_s, end)
            case TransducerError():
                self.transducers[_AXIS[event.axis]].error.add(event.at_s, end)
            case PressureSensorError():
                self.valves[event.valve].pressures.error.add(event.at_s, end)
            case BurstLoss():
                self._burst.add(event.at_s, end)
            case SilentBus():
                self._silent_bus.add(event.at_s, end)
            case SupplyLoss():
                self._supply_loss = event
            case SilentValveNode():
                self.valves[event.valve].silence.add(event.at_s, end)
                self._node_events.append(event)  # it also forgets its state when it goes
                self._node_events.append(_SilenceEnds(end, event.valve))
            case DropFrames() | RepeatedCounter() | StaleFrame() | BadCrc() | WrongLength():
                self._frame_events.append(event)
            case OutOfRangeAngle() | NoiseSpike() | SensorOffsetStep():
                self._sample_events.append(event)
        for events in (self._node_events, self._frame_events, self._sample_events):
            events.sort(key=lambda e: e.at_s)

    def _start_due(self, events: list[Injection], t_s: float) -> None:
        while events and events[0].at_s <= t_s + _EPS_S:
            self._start(events.pop(0))

    def _start(self, event: Injection | _SilenceEnds) -> None:
        stream = self._streams.get(getattr(event, "message", None))  # type: ignore[arg-type]
        match event:
            case DropFrames():
                stream.drop_left += event.count  # type: ignore[union-attr]
            case RepeatedCounter():
                stream.repeat_counter_left += event.count  # type: ignore[union-attr]
            case StaleFrame():
                stream.stale_left += event.count  # type: ignore[union-attr]
            case BadCrc():
                stream.bad_crc_left += event.count  # type: ignore[union-attr]
            case WrongLength():
                stream.wrong_length_left += event.count  # type: ignore[union-attr]
                stream.wrong_length_dlc = event.dlc  # type: ignore[union-attr]
            case OutOfRangeAngle():
                transducer = self.transducers[_AXIS[event.axis]]
                transducer.out_of_range_left += event.count
                transducer.out_of_range_rad = event.angle_rad
            case SensorOffsetStep():
                self.transducers[_AXIS[event.axis]].offset_rad += event.offset_rad
            case NoiseSpike():
                transducer = self.transducers[_AXIS[event.axis]]
                transducer.spikes_left += event.count
                transducer.spike_rad = event.amplitude_rad
            case SilentValveNode():
                # powered off: it forgets its commands and will come back READY, at null,
                # with its alive counter started afresh
                node = self.valves[event.valve]
                node.state, node.spool_command, node.last_counter = ValveState.READY, 0.0, None
                for message in (_VALVE_STATUS_MESSAGE, _VALVE_PRESSURE_MESSAGE):
                    self._streams[message[event.valve]].restart_at_s = event.at_s
            case _SilenceEnds():
                pass  # only a boundary: the node drives its (null) command again


@dataclass(frozen=True, slots=True)
class _SilenceEnds:
    """Internal node event: a silent valve node powers up again."""

    at_s: float
    valve: int
