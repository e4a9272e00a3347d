"""The sensor nodes' plain sample, compiled: both angle transducers and both valve
nodes' chamber pressures sampled and encoded into their four `struct can_frame`
records in one call, and the seeded noise they add drawn ahead in blocks; and
`receive_records`, a millisecond's usual frames from the controller (its SYNC and
valid valve commands) decoded, and the sample the SYNC asks for taken, in one call;
and `status_record`, a valve node's or the power unit's status frame made from the
state (or the supply) as its record.

What `Simulator` runs when nothing is scheduled to touch a sample or a frame (no
sensor fault, no frame fault, no window of the bus or a node): the same arithmetic as
its Python sample and `plant_sim.frames`' encoders, operation for operation, so the
same bits:

- the noise: `gauss_block` is CPython's `random.gauss(0.0, std)` (Box-Muller, as
  Lib/random.py writes it: ``x2pi = random() * TWOPI``, ``g2rad = sqrt(-2.0 * log(1.0 -
  random()))``, then ``0.0 + cos(x2pi) * g2rad * std`` and the pair's ``sin`` next) on
  uniforms drawn from the stream's own `random.Random` (the same libm functions:
  numba calls the C library's cos, sin, log and sqrt, as CPython's math does);
- an angle: ``(round(measured / lsb) * lsb + pi) % (2 pi) - pi`` with Python's
  round (half to even: `rint`) and float ``%`` (`_py_mod`: fmod, then the divisor's
  sign), then ``round((angle - offset) / scale)``;
- a pressure: ``min(max(p + noise, lo), hi)`` (with Python's min and max on a NaN),
  then ``round((p - offset) / scale)``;
- a status value: ``round((value - offset) / scale)`` (the spool signed, the rest
  unsigned, in the DBC's slots);
- the record: DBC slots little-endian, CRC-8 byte by byte over the data after the CRC
  and the data id (the table the protocol's is).

A raw value outside its field, or a NaN, makes the call return -1 having changed
nothing: the simulator then samples (or encodes the status) in Python (which raises
what the reference raises). tests/test_simulator_fast.py holds the simulator with this kernel to the
reference over seeded runs, and `gauss_block` to `random.gauss` over many values.

These functions are pure and plain Python (numba-compilable); `Simulator` calls them
compiled (plant_sim/compiled.py's `node_kernel`).
"""

from __future__ import annotations

import math

import numpy as np

# the layout of the kernel's integer array (`ints`)
POS = 0  # 0..3: each noise row's next value (alpha, beta, valve 1, valve 2)
COUNTER = 4  # 4..7: the four streams' alive counters (as the last frame left)
SYNC = 8  # the SYNC counter the samples answer
FRAME_ID = 9  # 9..12: the four frame ids
STATUS_OK = 13  # the status field's raw value for OK
ANGLE_RAW = 14  # 14, 15: the angle's raw range (the field's, not the DBC's)
PRESSURE_RAW = 16  # 16, 17: the pressure's raw range
CRC_INIT = 18
CRC_XOR = 19
SYNC_ID = 20  # the SYNC's frame id
COMMAND_ID = 21  # 21, 22: the valve commands' frame ids (VALVE_CMD_1, _2)
SPOOL_RAW = 23  # 23, 24: the spool's allowed raw range
COMMAND = 25  # out: 25..: (valve, mode raw, counter, spool raw) of each command
# `receive_records` decoded, in the order received (at most MAX_COMMANDS)
MAX_COMMANDS = 4
STATUS_ID = COMMAND + 4 * MAX_COMMANDS  # 41..43: the status frames' ids (`status_record`)
INTS = STATUS_ID + 3

# `receive_records`' answer: (sync counter + 1) << SYNC_SHIFT (0 without a SYNC) | the
# number of commands; -1 for none
SYNC_SHIFT = 3
COUNT_MASK = (1 << SYNC_SHIFT) - 1
SAMPLED = 1 << SYNC_SHIFT  # an answer at or over this: a SYNC came, and was sampled

# the layout of the kernel's float array (`floats`)
OFFSET = 0  # 0, 1: each transducer's mounting offset (rad)
LSB = 2  # the transducers' resolution (rad)
ANGLE_SCALE, ANGLE_OFFSET = 3, 4
PRESSURE_SCALE, PRESSURE_OFFSET = 5, 6
PRESSURE_LO, PRESSURE_HI = 7, 8  # the transducers saturate there (Pa)
ANGLE = 9  # 9, 10: the angles sampled (out: each transducer's last reading)
# `status_record`'s: per status stream (VALVE_STATUS_1, _2, HPU_STATUS) and value (its
# three scaled signals, in their slots' order) the signal's scale, offset, raw min, max
STATUS_SCALED = 11
TANK, OIL = STATUS_SCALED + 36, STATUS_SCALED + 37  # the power unit's return pressure, oil
FLOATS = STATUS_SCALED + 38

# the layout of the kernel's byte table (`table`): the CRC's 256 steps, then each
# stream's 16 data ids (by alive counter), then both valve commands' 16 data ids, then
# 16 flags: a command's mode raw value that is a `ValveMode` (1) or none (0)
DATA_IDS = 256
COMMAND_DATA_IDS = DATA_IDS + 4 * 16
MODE_VALID = COMMAND_DATA_IDS + 2 * 16
STATUS_DATA_IDS = MODE_VALID + 16  # then the three status streams' 16 data ids each
TABLE = STATUS_DATA_IDS + 3 * 16

# where each of the four state values sampled sits in the plant's state vector
_STATE = (0, 1, 6, 7, 10, 11)  # alpha, beta, p_a_1, p_b_1, p_a_2, p_b_2
# what each valve node's status reports, where it sits: spool, p_a, p_b (valve 1, 2)
_STATUS_STATE = (4, 6, 7, 8, 10, 11)


def gauss_block(uniforms: np.ndarray, std: float, out: np.ndarray) -> None:
    """``out[k] = random.gauss(0.0, std)``, the k-th value a fresh (no `gauss_next`)
    stream gives, from the uniforms ``random()`` gives it in order (two per pair)."""
    twopi = 2.0 * math.pi
    for k in range(len(uniforms) // 2):
        x2pi = uniforms[2 * k] * twopi
        g2rad = math.sqrt(-2.0 * math.log(1.0 - uniforms[2 * k + 1]))
        out[2 * k] = 0.0 + math.cos(x2pi) * g2rad * std
        out[2 * k + 1] = 0.0 + math.sin(x2pi) * g2rad * std


def _py_mod(x: float, w: float) -> float:
    """Python's float ``x % w`` (CPython's float_rem)."""
    m = np.fmod(x, w)  # (exact in IEEE arithmetic, as C fmod is)
    if m != 0.0:
        if (w < 0.0) != (m < 0.0):
            m += w
    else:
        m = math.copysign(0.0, w)
    return m


def _in(raw: float, lo: float, hi: float) -> bool:
    return raw >= lo and raw <= hi  # (False for a NaN)


def _put_crc(out: np.ndarray, at: int, length: int, table: np.ndarray, ids: int, counter: int,
             init: int, xor: int) -> None:  # fmt: skip
    c = init
    for i in range(at + 9, at + 8 + length):
        c = table[c ^ out[i]]
    out[at + 8] = table[c ^ table[ids + counter]] ^ xor


def _put_head(out: np.ndarray, at: int, frame_id: int, length: int) -> None:
    for i in range(16):
        out[at + i] = 0
    out[at] = frame_id & 0xFF
    out[at + 1] = (frame_id >> 8) & 0xFF
    out[at + 2] = (frame_id >> 16) & 0xFF
    out[at + 3] = (frame_id >> 24) & 0xFF
    out[at + 4] = length


def sample_records(
    state: np.ndarray,
    noise: np.ndarray,
    floats: np.ndarray,
    ints: np.ndarray,
    table: np.ndarray,
    out: np.ndarray,
) -> int:
    """Both angles and both valve nodes' pressures sampled from `state` with the next
    noise of each row of `noise` (one value per angle, two per node: a, then b), as
    the four records TRANSDUCER_ALPHA, TRANSDUCER_BETA, VALVE_PRESSURE_1, _2 (16 bytes
    each, in `out`), each with its stream's next alive counter. 0, with the noise
    positions and counters moved on; or -1 with nothing changed (a raw value outside
    its field, a NaN: the caller samples in Python)."""
    pi = math.pi
    twopi = 2.0 * math.pi
    lsb = floats[LSB]
    raws = np.empty(6, dtype=np.float64)
    angles = np.empty(2, dtype=np.float64)
    for axis in range(2):
        measured = state[_STATE[axis]] + floats[OFFSET + axis] + noise[axis, ints[POS + axis]]
        quantized = np.rint(measured / lsb) * lsb
        angle = _py_mod(quantized + pi, twopi) - pi
        raw = np.rint((angle - floats[ANGLE_OFFSET]) / floats[ANGLE_SCALE])
        if not _in(raw, ints[ANGLE_RAW], ints[ANGLE_RAW + 1]):
            return -1
        raws[axis] = raw
        angles[axis] = angle
    lo, hi = floats[PRESSURE_LO], floats[PRESSURE_HI]
    for node in range(2):
        row = 2 + node
        for side in range(2):
            value = state[_STATE[2 + 2 * node + side]] + noise[row, ints[POS + row] + side]
            if lo > value:  # max(value, lo)
                value = lo
            if hi < value:  # min(value, hi)
                value = hi
            raw = np.rint((value - floats[PRESSURE_OFFSET]) / floats[PRESSURE_SCALE])
            if not _in(raw, ints[PRESSURE_RAW], ints[PRESSURE_RAW + 1]):
                return -1
            raws[2 + 2 * node + side] = raw
    sync = ints[SYNC]
    status = ints[STATUS_OK]
    init, xor = ints[CRC_INIT], ints[CRC_XOR]
    for stream in range(4):
        counter = (ints[COUNTER + stream] + 1) % 16
        ints[COUNTER + stream] = counter
        at = 16 * stream
        byte1 = counter | status << 4
        if stream < 2:
            _put_head(out, at, ints[FRAME_ID + stream], 8)
            raw = np.int64(raws[stream])
            out[at + 9] = byte1
            for b in range(4):
                out[at + 10 + b] = (raw >> (8 * b)) & 0xFF
            out[at + 14] = sync
            _put_crc(out, at, 8, table, DATA_IDS + 16 * stream, counter, init, xor)
        else:
            _put_head(out, at, ints[FRAME_ID + stream], 7)
            a = np.int64(raws[2 * stream - 2])
            b = np.int64(raws[2 * stream - 1])
            out[at + 9] = byte1
            out[at + 10] = a & 0xFF
            out[at + 11] = (a >> 8) & 0xFF
            out[at + 12] = b & 0xFF
            out[at + 13] = (b >> 8) & 0xFF
            out[at + 14] = sync
            _put_crc(out, at, 7, table, DATA_IDS + 16 * stream, counter, init, xor)
    floats[ANGLE] = angles[0]
    floats[ANGLE + 1] = angles[1]
    ints[POS] += 1
    ints[POS + 1] += 1
    ints[POS + 2] += 2
    ints[POS + 3] += 2
    return 0


def receive_records(
    state: np.ndarray,
    noise: np.ndarray,
    floats: np.ndarray,
    ints: np.ndarray,
    table: np.ndarray,
    out: np.ndarray,
    records: bytes,
) -> int:
    """The usual frames of a millisecond from the controller, as `struct can_frame`
    records (16 bytes each, little-endian: this host's): at most one SYNC (length 1)
    and valid valve commands (length 8, CRC right, mode a `ValveMode`, spool in its
    range: what `rig.protocol.fast`'s decoder takes, its checks in its order), at most
    MAX_COMMANDS of them. The SYNC's counter goes to ints[SYNC] and the sensors sample
    on it (`sample_records`); each command's fields go to ints[COMMAND ...], its spool
    as the raw value (the caller scales it, as the decoder does). Returns ``(sync counter + 1)
    << SYNC_SHIFT | commands`` (0 for no SYNC); or -1 having changed nothing but those
    out slots (any other frame, a command the decoder would reject, a second SYNC, a
    sample `sample_records` refuses: the caller takes the frames in Python)."""
    count = len(records) // 16
    if count * 16 != len(records):
        return -1
    commands = 0
    sync = -1
    for k in range(count):
        at = 16 * k
        can_id = (
            np.int64(records[at])
            | np.int64(records[at + 1]) << 8
            | np.int64(records[at + 2]) << 16
            | np.int64(records[at + 3]) << 24
        )
        length = records[at + 4]
        d = at + 8
        if can_id == ints[SYNC_ID] and length == 1:
            if sync >= 0:
                return -1
            sync = records[d]
            continue
        if length != 8 or commands >= MAX_COMMANDS:
            return -1
        if can_id == ints[COMMAND_ID]:
            valve = 1
        elif can_id == ints[COMMAND_ID + 1]:
            valve = 2
        else:
            return -1
        c = ints[CRC_INIT]
        for i in range(d + 1, d + 8):
            c = table[c ^ records[i]]
        byte1 = records[d + 1]
        counter = byte1 & 0x0F
        ids = COMMAND_DATA_IDS + 16 * (valve - 1)
        if table[c ^ table[ids + counter]] ^ ints[CRC_XOR] != records[d]:
            return -1
        mode = (byte1 >> 4) & 0x0F
        if table[MODE_VALID + mode] == 0:
            return -1
        raw = np.int64(records[d + 2]) | np.int64(records[d + 3]) << 8
        if raw >= 32768:
            raw -= 65536
        if raw < ints[SPOOL_RAW] or raw > ints[SPOOL_RAW + 1]:
            return -1
        ints[COMMAND + 4 * commands] = valve
        ints[COMMAND + 4 * commands + 1] = mode
        ints[COMMAND + 4 * commands + 2] = counter
        ints[COMMAND + 4 * commands + 3] = raw
        commands += 1
    if sync >= 0:
        previous = ints[SYNC]
        ints[SYNC] = sync
        if sample_records(state, noise, floats, ints, table, out) != 0:
            ints[SYNC] = previous
            return -1
    return (sync + 1) << SYNC_SHIFT | commands


def status_record(
    state: np.ndarray,
    floats: np.ndarray,
    ints: np.ndarray,
    table: np.ndarray,
    out: np.ndarray,
    stream: int,
    counter: int,
    state_raw: int,
    supply_pa: float,
) -> int:
    """A status frame's record in ``out[:16]``: `stream` 0 and 1 the valve nodes'
    (VALVE_STATUS_1, _2: their spool and chamber pressures read from `state` now), 2
    the power unit's (HPU_STATUS: `supply_pa`, the return pressure and the oil
    temperature), with the alive `counter` and the state nibble `state_raw`, as
    `plant_sim.frames`' encoder makes it: ``round((value - offset) / scale)`` each,
    the struct's slots little-endian (a signed spool, unsigned pressures, a byte of
    oil temperature and a pad byte), the CRC byte by byte. 0; or -1 with nothing
    written (a raw value outside its field, a NaN: the caller encodes in Python)."""
    values = np.empty(3, dtype=np.float64)
    if stream < 2:
        for v in range(3):
            values[v] = state[_STATUS_STATE[3 * stream + v]]
    else:
        values[0] = supply_pa
        values[1] = floats[TANK]
        values[2] = floats[OIL]
    raws = np.empty(3, dtype=np.int64)
    for v in range(3):
        at = STATUS_SCALED + 12 * stream + 4 * v
        raw = np.rint((values[v] - floats[at + 1]) / floats[at])
        if not _in(raw, floats[at + 2], floats[at + 3]):
            return -1
        raws[v] = np.int64(raw)
    _put_head(out, 0, ints[STATUS_ID + stream], 8)
    out[9] = counter | state_raw << 4
    for v in range(2):
        out[10 + 2 * v] = raws[v] & 0xFF  # (two's complement: a negative spool too)
        out[11 + 2 * v] = (raws[v] >> 8) & 0xFF
    if stream < 2:
        out[14] = raws[2] & 0xFF
        out[15] = (raws[2] >> 8) & 0xFF
    else:
        out[14] = raws[2] & 0xFF  # (then the pad byte: 0)
    _put_crc(out, 0, 8, table, STATUS_DATA_IDS + 16 * stream, counter, ints[CRC_INIT],
             ints[CRC_XOR])  # fmt: skip
    return 0
