"""The state sample's fast encoder (`rig.telemetry.state_payload`, one orjson call) held
to its reference, json.dumps of `rig.telemetry.state_body` (the sample as plain JSON
values, built from STATE_FIELDS), over many seeded samples and the edge cases.

Parsed-equal, not byte for byte: orjson spells some floats otherwise than Python's
repr (1e-05 as 0.00001, 1e+16 as 1e16) and writes text as UTF-8 where json.dumps
writes \\u escapes; a JSON reader makes the same values of both. What is compared is
the repr of each parsed payload: the same keys in the same order (the recording's
writer finds seq near the start), the same floats to the last bit (-0.0 apart from
0.0), null exactly where the reference has it. No clock, no network."""

from __future__ import annotations

import json
import math
import random
from types import SimpleNamespace

import numpy as np
import pytest

from controller.service import CycleRecord
from rig import telemetry
from rig.modes import Mode
from rig.recording.writer import _state_seq

_SPECIAL = (
    math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 18.0, 1e-5, 1e-7, 1e16, 1e22,
    5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3, 123456789.0,
    0.30000000000000004,
)  # fmt: skip
_SEGMENTS = (
    "idle", "hold", "stop", "0 move", "4 cone_sweep", "12 target dwell", "", 'a "quoted" one',
    "back\\slash", "tab\there", "new\nline", "é ü ß", "θ = 10°", "\u2028\u2029", "😀", "\x00\x1f",
)  # fmt: skip
_FAULTS = (
    (),
    ("SENSOR_TIMEOUT: alpha transducer silent for 0.011 s",),
    ('ESTIMATE_INVALID: "alpha" dropout', "VALVE_FAILSAFE: VALVE_STATUS_1 reports FAILSAFE"),
    ("é: ünïcödé \\ and \"quotes\"", "ctrl \x01\x7f", "😀 emoji", "\u2028line sep"),
)  # fmt: skip


def _float(rng: random.Random) -> float:
    pick = rng.random()
    if pick < 0.15:
        return rng.choice(_SPECIAL)
    if pick < 0.3:  # any double at all, from its bits (finite ones: others are special)
        while True:
            x = float(np.frombuffer(rng.randbytes(8), dtype="<f8")[0])
            if math.isfinite(x):
                return x
    return rng.uniform(-1, 1) * 10.0 ** rng.randint(-12, 6)


def _sample(rng: random.Random) -> tuple[CycleRecord, float, float]:
    def pair() -> tuple[float, float]:
        return (_float(rng), _float(rng))

    def measured() -> float | None:
        return None if rng.random() < 0.2 else _float(rng)

    record = CycleRecord(
        seq=rng.randint(1, 2**40), t_s=_float(rng) if rng.random() < 0.3 else rng.uniform(0, 1e5),
        mode=rng.choice(list(Mode)), segment=rng.choice(_SEGMENTS),
        q_meas=(measured(), measured()), q_est=pair(), qd_est=pair(), q_ref=pair(),
        qd_ref=pair(), force_n=pair(), spool=pair(), d_m=pair(), faults=rng.choice(_FAULTS),
    )  # fmt: skip
    late = math.nan if rng.random() < 0.3 else _float(rng)
    compute = math.nan if rng.random() < 0.3 else rng.uniform(0, 2000)
    return record, late, compute


def _reference(record, late_us: float, compute_us: float) -> bytes:
    body = telemetry.state_body(record, late_us, compute_us)
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


def _same(fast: bytes, record, late_us: float, compute_us: float) -> None:
    reference = _reference(record, late_us, compute_us)
    assert repr(json.loads(fast)) == repr(json.loads(reference)), (fast, reference)


def test_the_encoder_writes_what_json_dumps_writes_of_the_reference_over_many_samples():
    rng = random.Random(15)
    for _ in range(20000):
        record, late, compute = _sample(rng)
        raw = telemetry.state_payload(record, late, compute)
        _same(raw, record, late, compute)
        # strict JSON, UTF-8 (Python's json reads NaN and Infinity: look at the text)
        assert b"NaN" not in raw and b"Infinity" not in raw
        raw.decode("utf-8")
        assert _state_seq(raw) == record.seq


def test_every_mode_and_a_null_at_each_place_the_schema_allows_one():
    base = dict(
        seq=7, t_s=0.007, segment="0 move", q_meas=(0.1, -0.05), q_est=(0.1, -0.05),
        qd_est=(0.5, -0.25), q_ref=(0.1, -0.05), qd_ref=(0.49, -0.26),
        force_n=(18.25, -15.5), spool=(0.125, -0.0625), d_m=(0.2481, 0.2479), faults=(),
    )  # fmt: skip
    for mode in Mode:
        record = CycleRecord(mode=mode, **base)
        assert json.loads(telemetry.state_payload(record))["mode"] == mode.value
    pairs = ("q_meas", "q_est", "qd_est", "q_ref", "qd_ref", "force_n", "spool", "d_m")
    for name in pairs:
        for bad in (math.nan, math.inf, -math.inf) + ((None,) if name == "q_meas" else ()):
            record = CycleRecord(mode=Mode.RUNNING, **{**base, name: (bad, 1.0)})
            raw = telemetry.state_payload(record, math.inf, math.nan)
            _same(raw, record, math.inf, math.nan)
            body = json.loads(raw)
            wire = {"force_n": "force", "d_m": "d"}.get(name, name)
            assert body[wire] == [None, 1.0] and body["late_us"] is None


def test_odd_values_take_the_references_way():
    """What the loop never sends, as the reference converts it: numpy floats and
    arrays, a string mode, a segment that is not text, faults that are not strings,
    a seq past 64 bits."""

    class Kind:
        def __str__(self) -> str:
            return "KIND: as text"

    record = SimpleNamespace(
        seq=2**70, t_s=np.float64(1.5), mode="idle", segment=None,
        q_meas=(np.float64(np.nan), None), q_est=np.array([0.1, -0.2]),
        qd_est=(np.float64(0.5), np.float64(-np.inf)), q_ref=[0.1, 0.2], qd_ref=(0.0, -0.0),
        force_n=(1.0, 2.0), spool=(0.5, -0.5), d_m=(0.25, 0.2475), faults=(Kind(),),
    )  # fmt: skip
    for change in ({}, {"seq": 3}, {"segment": "0 move"}, {"faults": ()}, {"mode": Mode.IDLE}):
        rec = SimpleNamespace(**{**vars(record), **change})
        _same(telemetry.state_payload(rec, np.float64(2.5), 3.0), rec, np.float64(2.5), 3.0)
    assert json.loads(telemetry.state_payload(record))["segment"] == "None"


def test_the_reference_follows_the_definition():
    body = telemetry.state_body(_sample(random.Random(1))[0])
    assert list(body) == [f.name for f in telemetry.STATE_FIELDS]


@pytest.mark.parametrize("late, compute", [(12.5, 410.25), (math.nan, math.nan)])
def test_a_finite_sample_comes_back_as_the_very_floats_sent(late: float, compute: float):
    record = CycleRecord(
        seq=1, t_s=12345.678901234567, mode=Mode.RUNNING, segment="0 move",
        q_meas=(0.123456789123456, 1e-7), q_est=(1 / 3, -2 / 3), qd_est=(0.1, 0.2),
        q_ref=(0.3, 0.30000000000000004), qd_ref=(1e-300, -1e300), force_n=(18.0, -15.5),
        spool=(0.125, -0.0625), d_m=(0.2481234567891, 0.2479), faults=(),
    )  # fmt: skip
    body = json.loads(telemetry.state_payload(record, late, compute))
    assert body["t"] == record.t_s and body["q_meas"] == list(record.q_meas)
    assert body["q_est"] == list(record.q_est) and body["qd_ref"] == list(record.qd_ref)
    assert body["d"] == list(record.d_m)
    assert body["late_us"] == (None if math.isnan(late) else late)
