"""The plant's node layer as it was written first: the reference the fast one
(plant_sim/simulator.py's `Simulator`) is held to.

`ReferenceSimulator` is the `Simulator` of d8e5b68 unchanged but for its name: each
frame a frozen dataclass, a closure in a heap outbox, `protocol.encode` and a
`can.Message`, `protocol.decode` per received frame. It is slow (~70-85 us of Python
per simulated millisecond) and plain, which is what a reference is for: the fast
simulator must send exactly the frames it sends (ids, bytes, time stamps) and end in
its state, over seeded runs of every shipped scenario (tests/test_simulator_fast.py).
Nothing else uses it; change it only with the behaviour both are to have.

What follows is the original module's description of the block, which both share.

The plant as the bus sees it: mechanics and hydraulics, the two angle transducers,
the two valve nodes and the power unit's node, with fault injection.

`Simulator` is a block with one input, the CAN frames the controller sends
(`receive`), one output, the frames the plant's nodes send (`advance_to` returns
them, time-stamped in simulated time), and its state. It knows nothing of how frames
travel: the endpoints (plant_sim/endpoints.py) put it on a python-can virtual bus in
lockstep, or behind a socketcand server in real time.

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

import heapq
import itertools
import math
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import can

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
    SensorOffsetStep,
    SilentBus,
    SilentValveNode,
    StaleFrame,
    SupplyLoss,
    TransducerError,
    WrongLength,
)

# what is data, not node behaviour, is the fast simulator's own: the message and
# state-index maps, the pressure field's range, the time tolerance, the fault windows
# and the node event (the behaviour below is what tests/test_simulator_fast.py holds
# the fast layer to)
from plant_sim.simulator import (
    _AXIS,
    _EPS_S,
    _PRESSURE_RANGE_PA,
    _TRANSDUCER_MESSAGE,
    _VALVE_PRESSURE_MESSAGE,
    _VALVE_PRESSURES,
    _VALVE_STATUS_MESSAGE,
    _SilenceEnds,
    _Windows,
)
from rig import protocol
from rig.config import RigConfig, SamplingMode
from rig.protocol import (
    Axis,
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


def _wrap_angle(angle_rad: float) -> float:
    """Into [-pi, pi): a rotary sensor reports the angle within one turn."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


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

    def sample(self, t_s: float, true_angle_rad: float) -> tuple[float, TransducerStatus]:
        if self.last_angle_rad is not None and self.frozen.active(t_s):
            angle = self.last_angle_rad
        else:
            measured = true_angle_rad + self.offset_rad + self.rng.gauss(0.0, self.noise_std_rad)
            angle = _wrap_angle(round(measured / self.lsb_rad) * self.lsb_rad)
            self.last_angle_rad = angle
        if self.spikes_left:
            self.spikes_left -= 1
            angle = _wrap_angle(angle + self.spike_rad)
        if self.out_of_range_left:
            self.out_of_range_left -= 1
            angle = self.out_of_range_rad
        status = TransducerStatus.ERROR if self.error.active(t_s) else TransducerStatus.OK
        return angle, status


@dataclass
class _PressureSensors:
    """A valve node's two chamber-pressure transducers."""

    noise_std_pa: float
    rng: random.Random
    error: _Windows = field(default_factory=_Windows)

    def sample(
        self, t_s: float, p_a_pa: float, p_b_pa: float
    ) -> tuple[float, float, TransducerStatus]:
        lo, hi = _PRESSURE_RANGE_PA
        gauss, std = self.rng.gauss, self.noise_std_pa
        a = min(max(p_a_pa + gauss(0.0, std), lo), hi)
        b = min(max(p_b_pa + gauss(0.0, std), lo), hi)
        status = TransducerStatus.ERROR if self.error.active(t_s) else TransducerStatus.OK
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

    def on_command(self, t_s: float, command: ValveCommand) -> None:
        if self.silent(t_s):
            return
        check, _ = protocol.check_counter(self.last_counter, command.counter)
        if check is protocol.CounterCheck.REPEATED:
            self.rejected["repeated counter"] += 1
            return
        self.last_counter = command.counter
        if self.state is ValveState.FAILSAFE and command.mode is not ValveMode.NULL:
            self.rejected["active command while in failsafe"] += 1
            return
        self.last_command_s = t_s
        self.last_mode = command.mode
        if command.mode is ValveMode.NULL:
            self.state, self.spool_command = ValveState.READY, 0.0
        else:
            self.state, self.spool_command = ValveState.ACTIVE, command.spool

    def timeout_due_s(self) -> float:
        return self.last_command_s + self.timeout_s if self.state is ValveState.ACTIVE else math.inf

    def check_timeout(self, t_s: float) -> None:
        if self.state is ValveState.ACTIVE and t_s >= self.timeout_due_s() - _EPS_S:
            self.state, self.spool_command = ValveState.FAILSAFE, self.fail_safe_spool

    def drive(self, t_s: float) -> float:
        """The spool command the node applies now."""
        return self.fail_safe_spool if self.silent(t_s) else self.spool_command


@dataclass(slots=True)
class _Stream:
    """One message the plant sends: its alive counter, last frame and pending faults."""

    message: PlantMessage
    frame_id: int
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


class ReferenceSimulator:
    """The simulated rig behind its CAN nodes (see the module docstring): the reference."""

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
            m: _Stream(m, protocol.LAYOUTS[m.value].frame_id, valve_of.get(m, 0))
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
        # (time, order, stream, content without its counter: counter -> message)
        self._outbox: list[tuple[float, int, _Stream, Callable[[int], protocol.Decoded]]] = []
        self._sequence = itertools.count()
        self._sync_counter = 0
        # periodic nodes: the second valve node is offset by half a period, as two
        # free-running nodes never transmit in step
        self._next_status_tick = {
            PlantMessage.VALVE_STATUS_1: self._ticks(vn.status_period_s),
            PlantMessage.VALVE_STATUS_2: self._ticks(1.5 * vn.status_period_s),
            PlantMessage.HPU_STATUS: self._ticks(config.hpu.status_period_s),
        }
        self._status_period_ticks = {
            PlantMessage.VALVE_STATUS_1: self._ticks(vn.status_period_s),
            PlantMessage.VALVE_STATUS_2: self._ticks(vn.status_period_s),
            PlantMessage.HPU_STATUS: self._ticks(config.hpu.status_period_s),
        }
        self._free_running = tr.sampling is SamplingMode.FREE_RUNNING
        self._sample_period_ticks = self._ticks(1.0 / tr.free_running_rate_hz)
        self._next_sample_tick = self._sample_period_ticks if self._free_running else None
        self.received: Counter = Counter()  # frames from the controller, by outcome
        self._start_due(self._node_events, 0.0)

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
        t = self.t_s
        if self._silent_bus.active(t):
            self.received["lost on a silent bus"] += 1
            return
        decoded = protocol.decode(frame)
        if isinstance(decoded, FrameFault):
            self.received[f"rejected: {decoded.kind.value}"] += 1
            for valve, frame_id in protocol.VALVE_CMD_IDS.items():
                if decoded.arbitration_id == frame_id:
                    self.valves[valve].rejected[decoded.kind.value] += 1
            return
        self.received[type(decoded).__name__] += 1
        if isinstance(decoded, Sync):
            self._sync_counter = decoded.counter
            if not self._free_running:
                self._sample_sensors(t)
        elif isinstance(decoded, ValveCommand):
            self.valves[decoded.valve].on_command(t, decoded)

    # --- output ---------------------------------------------------------------

    def advance_to(self, t_s: float) -> list[can.Message]:
        """Integrate to t_s (rounded to the step grid); return the frames sent meanwhile."""
        end_tick = round(t_s / self.step_s)
        while self.tick < end_tick:
            target = min(end_tick, self._next_boundary_tick())
            t = self.t_s
            self.plant.advance(
                self.state,
                self.valves[1].drive(t),
                self.valves[2].drive(t),
                self.supply_pressure_pa(t),
                self.step_s,
                target - self.tick,
            )
            self.tick = target
            self._on_boundary()
        return self._emit_until(self.t_s)

    def _next_boundary_tick(self) -> int:
        candidates = list(self._next_status_tick.values())
        if self._next_sample_tick is not None:
            candidates.append(self._next_sample_tick)
        for valve in self.valves.values():
            due = valve.timeout_due_s()
            if due < math.inf:
                candidates.append(math.ceil(due / self.step_s - 1e-9))
        if self._node_events:
            candidates.append(math.ceil(self._node_events[0].at_s / self.step_s - 1e-6))
        loss = self._supply_loss
        if loss is not None:
            if self.t_s < loss.at_s - _EPS_S:
                candidates.append(math.ceil(loss.at_s / self.step_s - 1e-6))
            elif self.t_s < loss.at_s + loss.ramp_s:
                candidates.append(self.tick + self._ticks(1e-3))  # the ramp, piecewise constant
        return max(self.tick + 1, min(candidates))

    def _on_boundary(self) -> None:
        t = self.t_s
        self._start_due(self._node_events, t)
        for valve in self.valves.values():
            valve.check_timeout(t)
        if self._next_sample_tick is not None and self.tick >= self._next_sample_tick:
            self._next_sample_tick += self._sample_period_ticks
            self._sync_counter = (self._sync_counter + 1) % protocol.SYNC_COUNTER_MODULUS
            self._sample_sensors(t)
        for message, due in self._next_status_tick.items():
            if self.tick >= due:
                self._next_status_tick[message] = due + self._status_period_ticks[message]
                self._queue(t, message, self._status(message, t))

    def _status(self, message: PlantMessage, t_s: float) -> Callable[[int], protocol.Decoded]:
        s = self.state
        if message is PlantMessage.HPU_STATUS:
            running = self._supply_loss is None or t_s < self._supply_loss.at_s - _EPS_S
            state = HpuState.RUNNING if running else HpuState.FAULT
            supply = self.supply_pressure_pa(t_s)
            tank = self.params.actuator_1.tank_pressure_pa
            temperature = self.config.hpu.oil_temperature_c
            return lambda counter: HpuStatus(state, supply, tank, temperature, counter)
        valve = 1 if message is PlantMessage.VALVE_STATUS_1 else 2
        spool, pa, pb = (SPOOL_1, P_A_1, P_B_1) if valve == 1 else (SPOOL_2, P_A_2, P_B_2)
        values = (self.valves[valve].state, float(s[spool]), float(s[pa]), float(s[pb]))
        return lambda counter: ValveStatus(valve, *values, counter)

    def _sample_sensors(self, t_s: float) -> None:
        """The angle transducers and both valve nodes' pressure transducers sample now."""
        self._start_due(self._sample_events, t_s)
        latency = self.config.transducers.latency_s
        sync = self._sync_counter
        for axis, transducer in self.transducers.items():
            angle, status = transducer.sample(t_s, float(self.state[axis.value]))
            self._queue(
                t_s + latency,
                _TRANSDUCER_MESSAGE[axis],
                lambda counter, a=axis, x=angle, st=status: TransducerSample(
                    a, x, st, counter, sync
                ),
            )
        # (a silent node samples too, and its frame is dropped as it leaves (`_encode`):
        # the noise streams do not depend on when a node was off)
        pressure_latency = self.config.valve_nodes.pressure_latency_s
        for valve, node in self.valves.items():
            ia, ib = _VALVE_PRESSURES[valve]
            pa, pb, status = node.pressures.sample(
                t_s, float(self.state[ia]), float(self.state[ib])
            )
            self._queue(
                t_s + pressure_latency,
                _VALVE_PRESSURE_MESSAGE[valve],
                lambda counter, v=valve, a=pa, b=pb, st=status: ValvePressure(
                    v, st, a, b, counter, sync
                ),
            )

    def _queue(
        self, t_s: float, message: PlantMessage, content: Callable[[int], protocol.Decoded]
    ) -> None:
        heapq.heappush(self._outbox, (t_s, next(self._sequence), self._streams[message], content))

    def _emit_until(self, t_s: float) -> list[can.Message]:
        frames = []
        while self._outbox and self._outbox[0][0] <= t_s + 1e-12:
            when, _, stream, content = heapq.heappop(self._outbox)
            frame = self._encode(when, stream, content)
            if frame is not None:
                frame.timestamp = when
                frames.append(frame)
        return frames

    def _encode(
        self, t_s: float, stream: _Stream, content: Callable[[int], protocol.Decoded]
    ) -> can.Message | None:
        """The frame as it leaves the node, with the output faults applied."""
        self._start_due(self._frame_events, t_s)
        if t_s >= stream.restart_at_s - _EPS_S:
            stream.counter, stream.restart_at_s = 0, math.inf
        if stream.valve and self.valves[stream.valve].silent(t_s):
            return None  # the node is off: it sends nothing, its counter does not move
        if stream.stale_left and stream.last_data is not None:
            stream.stale_left -= 1
            return can.Message(
                arbitration_id=stream.frame_id, is_extended_id=False, data=stream.last_data
            )
        if stream.repeat_counter_left:
            stream.repeat_counter_left -= 1  # the previous frame's counter, again
        else:
            stream.counter = protocol.next_counter(stream.counter)
        # a frame lost on the bus was still sent: it has used up its counter
        if self._silent_bus.active(t_s) or self._burst.active(t_s):
            return None
        if stream.drop_left:
            stream.drop_left -= 1
            return None
        frame = protocol.encode(content(stream.counter), check_range=False)
        stream.last_data = bytes(frame.data)
        if stream.bad_crc_left:
            stream.bad_crc_left -= 1
            frame.data[0] ^= 0xFF
        if stream.wrong_length_left:
            stream.wrong_length_left -= 1
            dlc = stream.wrong_length_dlc
            frame.data = bytearray((bytes(frame.data) + bytes(8))[:dlc])
            frame.dlc = dlc
        return frame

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
        stream = self._streams.get(getattr(event, "message", None))
        match event:
            case DropFrames():
                stream.drop_left += event.count
            case RepeatedCounter():
                stream.repeat_counter_left += event.count
            case StaleFrame():
                stream.stale_left += event.count
            case BadCrc():
                stream.bad_crc_left += event.count
            case WrongLength():
                stream.wrong_length_left += event.count
                stream.wrong_length_dlc = event.dlc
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
