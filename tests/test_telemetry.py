"""rig.telemetry: keys, state/status payloads, command payload validation (no network)."""

from __future__ import annotations

import json
import math
import time

import pytest

import controller.trajectory
from controller.service import CycleRecord, Mode
from rig import telemetry
from rig.program import ConeSweep, Target
from rig.telemetry import CommandError


def _record(**changes) -> CycleRecord:
    fields = dict(
        seq=42, t_s=0.042, mode=Mode.RUNNING, segment="0 move",
        q_meas=(0.1, -0.05), q_est=(0.1000001, -0.0500002), qd_est=(0.5, -0.25),
        q_ref=(0.1, -0.05), qd_ref=(0.49, -0.26), force_n=(18.25, -15.5),
        spool=(0.125, -0.0625), d_m=(0.2481, 0.2479), faults=(),
    )  # fmt: skip
    fields.update(changes)
    return CycleRecord(**fields)


def test_keys_default_and_custom() -> None:
    k = telemetry.keys("tvc")
    assert (k.state, k.status, k.alive) == ("rig/tvc/state", "rig/tvc/status", "rig/tvc/alive")
    assert k.cmd_prefix == "rig/tvc/cmd"
    assert k.commands == {c: f"rig/tvc/cmd/{c}" for c in telemetry.COMMANDS}
    assert telemetry.keys("bench2").target == "rig/bench2/cmd/target"
    for bad in ("", "a/b", "*", "x$y", "q?"):
        with pytest.raises(ValueError, match="rig id"):
            telemetry.keys(bad)


def test_state_payload_fields_and_units() -> None:
    msg = json.loads(telemetry.state_payload(_record()))
    assert msg["v"] == telemetry.SCHEMA_VERSION
    assert msg["seq"] == 42 and msg["t"] == 0.042
    assert msg["mode"] == "running" and msg["segment"] == "0 move"
    assert msg["q_meas"] == [0.1, -0.05]
    assert msg["q_est"] == pytest.approx([0.1000001, -0.0500002], abs=1e-12)
    assert msg["qd_est"] == [0.5, -0.25] and msg["qd_ref"] == [0.49, -0.26]
    assert msg["force"] == [18.25, -15.5] and msg["spool"] == [0.125, -0.0625]
    assert msg["d"] == [0.2481, 0.2479] and msg["faults"] == []
    assert msg["late_us"] is None and msg["compute_us"] is None  # not measured
    required = {"seq", "t", "mode", "q_meas", "q_est", "qd_est", "q_ref", "qd_ref"}
    timing = {"late_us", "compute_us"}
    assert required | {"force", "spool", "d", "faults", "v", "segment"} | timing == set(msg)


def test_the_state_definition_is_what_the_payload_writes() -> None:
    """STATE_FIELDS (the schema and the flight record derive from it) names the
    payload's fields in its order, each read from the CycleRecord attribute it says,
    pairs with their two element names; MODES are the controller's modes."""
    record = _record(q_meas=(None, -0.05))
    msg = json.loads(telemetry.state_payload(record, 1.5, 2.5))
    assert list(msg) == [f.name for f in telemetry.STATE_FIELDS]
    for spec in telemetry.STATE_FIELDS:
        if spec.attribute is None:
            continue
        value = getattr(record, spec.attribute)
        if spec.kind is telemetry.FieldKind.PAIR:
            assert len(spec.elements) == 2, spec.name
            want = [None if x is None else pytest.approx(x, rel=1e-9) for x in value]
        elif spec.kind is telemetry.FieldKind.STRINGS:
            want = list(value)
        elif spec.kind is telemetry.FieldKind.STRING:
            want = telemetry.mode_name(value)
        else:
            want = pytest.approx(value, rel=1e-12)
        assert msg[spec.name] == want, spec.name
    assert telemetry.PAIR_FIELDS == ("q_meas", "q_est", "qd_est", "q_ref", "qd_ref", "force",
                                     "spool", "d")  # fmt: skip
    columns = [c for f in telemetry.STATE_FIELDS for c in f.columns]
    assert columns[5:9] == ["q_meas_alpha", "q_meas_beta", "q_est_alpha", "q_est_beta"]
    assert "force_1" in columns and "d_2" in columns and len(set(columns)) == len(columns)
    assert tuple(m.value for m in Mode) == telemetry.MODES
    assert (msg["late_us"], msg["compute_us"]) == (1.5, 2.5)


def test_state_payload_carries_the_cycle_timing() -> None:
    msg = json.loads(telemetry.state_payload(_record(), late_us=12.5, compute_us=410.25))
    assert (msg["late_us"], msg["compute_us"]) == (12.5, 410.25)
    raw = telemetry.state_payload(_record(force_n=(float("nan"), 1.0)), 3.0, float("inf"))
    msg = json.loads(raw)
    assert msg["force"] == [None, 1.0] and (msg["late_us"], msg["compute_us"]) == (3.0, None)


def test_state_payload_precision() -> None:
    # every number as its shortest repr: read back, the very float sent
    msg = json.loads(
        telemetry.state_payload(_record(t_s=12345.678901, q_est=(0.123456789123, 1e-7)))
    )
    assert msg["t"] == 12345.678901
    assert msg["q_est"] == [0.123456789123, 1e-7]


def test_state_payload_missing_and_non_finite_become_null() -> None:
    rec = _record(
        q_meas=(None, float("nan")),
        q_est=(float("nan"), 0.1),
        force_n=(float("inf"), -1.0),
        faults=('estimate invalid: "alpha" dropout',),
        mode=Mode.FAULT,
    )
    raw = telemetry.state_payload(rec)
    msg = json.loads(raw)  # strict JSON: Python accepts NaN, so check the text too
    assert b"NaN" not in raw and b"nan" not in raw and b"inf" not in raw.lower()
    assert msg["q_meas"] == [None, None]
    assert msg["q_est"] == [None, 0.1]
    assert msg["force"] == [None, -1.0]
    assert msg["faults"] == ['estimate invalid: "alpha" dropout']
    assert msg["mode"] == "fault"


def test_state_payload_accepts_numpy_floats_and_string_mode() -> None:
    np = pytest.importorskip("numpy")
    rec = _record(d_m=(np.float64(0.25), np.float64(0.2475)))
    msg = json.loads(telemetry.state_payload(rec))
    assert msg["d"] == [0.25, 0.2475]

    class Plain:
        pass

    plain = Plain()
    for name in CycleRecord.__slots__:
        setattr(plain, name, getattr(rec, name))
    plain.mode = "idle"
    assert json.loads(telemetry.state_payload(plain))["mode"] == "idle"


def test_state_payload_cost_printed() -> None:
    """Figures only (shared machine): state_payload against json.dumps of a dict."""
    from rig.cli.bench_telemetry import bench_telemetry

    results = bench_telemetry(number=3000)
    for name, (mean, p50, p99) in results.items():
        print(f"{name:34s} mean {mean:7.2f} p50 {p50:7.2f} p99 {p99:7.2f} us")
    assert set(results) >= {"state_payload (orjson)", "baseline: json.dumps of a dict"}


def test_status_payload() -> None:
    raw = telemetry.status_payload(
        Mode.IDLE, ("valve node 1 reports FAILSAFE",), {"missed": 3, "p99_us": float("nan")},
        rig_id="tvc", armed=False,
    )  # fmt: skip
    msg = json.loads(raw)
    assert msg == {
        "v": 1, "mode": "idle", "faults": ["valve node 1 reports FAILSAFE"],
        "timing": {"missed": 3, "p99_us": None}, "rig_id": "tvc", "armed": False,
    }  # fmt: skip
    with pytest.raises(ValueError, match="reserved"):
        telemetry.status_payload("idle", v=2)


def test_parse_target_valid() -> None:
    """A target command parses to the program's own Target (the one the generator
    runs: controller.trajectory's is the same class), with no dwell."""
    got = telemetry.parse_target(b'{"alpha": 0.1, "beta": -0.2}')
    assert got == Target(0.1, -0.2, 0.0) and type(got) is controller.trajectory.Target
    assert telemetry.parse_target(b'{"v": 1, "alpha": 0, "beta": 1}') == Target(0.0, 1.0)


@pytest.mark.parametrize(
    ("payload", "field", "words"),
    [
        (b'{"alpha": 0.1, "beta": 0.2, "gamma": 0}', "gamma", ["unknown field 'gamma'"]),
        (b'{"alpha": "0.1", "beta": 0.2}', "alpha", ['alpha = "0.1"', "expected a number"]),
        (b'{"alpha": true, "beta": 0.2}', "alpha", ["alpha = true", "expected a number"]),
        (b'{"alpha": NaN, "beta": 0.2}', "alpha", ["alpha = NaN", "not a finite number"]),
        (b'{"alpha": 0.1, "beta": -Infinity}', "beta", ["beta = -Infinity", "not a finite"]),
        (b'{"alpha": 1e999, "beta": 0.2}', "alpha", ["alpha = Infinity", "not a finite"]),
        (b'{"alpha": 0.1}', "beta", ["missing field 'beta'"]),
        (b'{"alpha": 2.0, "beta": 0.0}', "alpha", ["alpha = 2.0 rad", "outside"]),
        (b'{"alpha": 0.1, "alpha": 0.2, "beta": 0}', "alpha", ["duplicate field 'alpha'"]),
        (b'{"alpha": 0.1, "beta": 0.2, "v": 2}', "v", ["v = 2", "schema version 1"]),
        (b"[0.1, 0.2]", None, ["expected a JSON object", "[0.1, 0.2]"]),
        (b"alpha=0.1", None, ["not JSON"]),
        (b"", None, ["expected a JSON object", "null"]),
        (b"\xff\xfe", None, ["not UTF-8"]),
    ],
)
def test_parse_target_errors(payload: bytes, field: str | None, words: list[str]) -> None:
    err = telemetry.parse_target(payload)
    assert isinstance(err, CommandError), err
    assert err.field == field
    for w in words:
        assert w in err.reason, err.reason
    body = json.loads(err.payload())
    assert body["ok"] is False and body["v"] == 1 and body["error"] == err.reason


def test_parse_target_huge_int_and_deep_nesting() -> None:
    err = telemetry.parse_target(b'{"alpha": 1' + b"0" * 400 + b', "beta": 0}')
    assert isinstance(err, CommandError) and err.field == "alpha" and "not a finite" in err.reason
    err = telemetry.parse_target(b"[" * 100000 + b"]" * 100000)
    assert isinstance(err, CommandError) and err.reason == "payload is not JSON: nested too deeply"
    err = telemetry.parse_program(b"[" * 100000 + b"]" * 100000)
    assert isinstance(err, CommandError) and err.reason == "payload is not JSON: nested too deeply"
    err = telemetry.parse_target(b"[" * 100000 + b"]" * 100000, max_bytes=1000)
    assert isinstance(err, CommandError)
    assert err.reason == "payload of 200000 bytes, more than max_payload_bytes = 1000"


def test_parse_empty() -> None:
    for ok in (b"", b"  ", b"{}", b'{"v": 1}', None):
        assert telemetry.parse_empty(ok) is None
    for bad, words in (
        (b'{"force": true}', "unknown field 'force'"),
        (b"[]", "expected a JSON object"),
        (b"1", "expected a JSON object"),
        (b"arm", "not JSON"),
        (b'{"v": "1"}', "schema version"),
    ):
        err = telemetry.parse_empty(bad)
        assert isinstance(err, CommandError) and words in err.reason, (bad, err)


PROGRAM = b"""[
  {"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 2.0},
  {"target": {"alpha": 0.0, "beta": -0.1}},
  {"cone": {"theta": 0.1745, "phi_rate": 1.0, "turns": 2}},
  {"cone": {"theta": 0.2, "phi_rate": -6.28, "turns": 0.5, "phi_start": 1.5}}
]"""


def test_parse_program_valid() -> None:
    items = telemetry.parse_program(PROGRAM)
    assert items == [
        Target(0.1, 0.0, 2.0),
        Target(0.0, -0.1, 0.0),
        ConeSweep(0.1745, 1.0, 2.0, 0.0),
        ConeSweep(0.2, -6.28, 0.5, 1.5),
    ]
    assert type(items[3]) is controller.trajectory.ConeSweep
    wrapped = b'{"v": 1, "items": ' + PROGRAM + b"}"
    assert telemetry.parse_program(wrapped) == items


@pytest.mark.parametrize(
    ("payload", "field", "words"),
    [
        (b"[]", None, ["no items"]),
        (b'{"alpha": 0.1}', "alpha", ["unknown field 'alpha'"]),
        (b'{"items": 3}', "items", ["expected a JSON list"]),
        (
            b'[{"target": {"alpha": 0.1, "beta": 0}}, 5]',
            "program[1]",
            ["program[1]", "expected an object"],
        ),
        (
            b'[{"targte": {}}]',
            "program[0]",
            [
                "program[0]",
                "expected one of 'target', 'cone', 'sine', 'stepped_sine', 'swept_sine', 'triangle', 'hold'",
            ],
        ),
        (
            b'[{"target": {"alpha": 0.1, "beta": 0}, "dwell": 1}]',
            "program[0].dwell",
            ["unknown field 'dwell'"],
        ),
        (
            b'[{"target": {"alpha": 0.1, "beta": 0}, "dwell_s": -1}]',
            "program[0].dwell_s",
            ["dwell_s = -1.0 s", "outside"],
        ),
        (
            b'[{"target": {"alpha": 0.1}}]',
            "program[0].target.beta",
            ["program[0].target", "missing field 'beta'"],
        ),
        (
            b'[{"target": {"alpha": 0.1, "beta": "x"}}]',
            "program[0].target.beta",
            ['program[0].target.beta = "x"'],
        ),
        (
            b'[{"target": {"alpha": 0, "beta": 0}}, {"cone": {"theta": 0.1, "phi_rate": 1, "turns": -1}}]',
            "program[1].cone.turns",
            ["program[1].cone.turns = -1.0", "outside"],
        ),
        (
            b'[{"cone": {"theta": 0, "phi_rate": 1, "turns": 1}}]',
            "program[0].cone.theta",
            ["theta = 0.0 rad", "outside (0,"],
        ),
        (
            b'[{"cone": {"theta": 0.1, "phi_rate": 0, "turns": 1}}]',
            "program[0].cone.phi_rate",
            ["must not be 0"],
        ),
        (
            b'[{"cone": {"theta": 0.1, "phi_rate": NaN, "turns": 1}}]',
            "program[0].cone.phi_rate",
            ["phi_rate = NaN", "not a finite"],
        ),
        (
            b'[{"cone": {"theta": 0.1, "phi_rate": 1}}]',
            "program[0].cone.turns",
            ["missing field 'turns'"],
        ),
        (
            b'[{"cone": {"theta": 0.1, "phi_rate": 1, "turns": 1, "speed": 2}}]',
            "program[0].cone.speed",
            ["unknown field 'speed'"],
        ),
        (
            b'[{"cone": {"theta": 0.1, "phi_rate": 1, "turns": 1}, "dwell_s": 1}]',
            "program[0].dwell_s",
            ["unknown field 'dwell_s'"],
        ),
        (b'{"target": {"alpha": 0, "beta": 0}}', "target", ["unknown field 'target'"]),
        (b"not json", None, ["not JSON"]),
    ],
)
def test_parse_program_errors(payload: bytes, field: str | None, words: list[str]) -> None:
    err = telemetry.parse_program(payload)
    assert isinstance(err, CommandError), err
    assert err.field == field, err
    for w in words:
        assert w in err.reason, err.reason


def test_parse_program_size_limits() -> None:
    item = b'{"target": {"alpha": 0, "beta": 0}}'
    many = b"[" + b",".join([item] * (telemetry.MAX_PROGRAM_ITEMS + 1)) + b"]"
    err = telemetry.parse_program(many)
    assert isinstance(err, CommandError)
    assert err.reason == "program: more than max_program_items = 10000 items"
    assert telemetry.parse_program(many, max_items=20000)[0].alpha_rad == 0.0


def test_parse_cost_printed() -> None:
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        telemetry.parse_target(b'{"alpha": 0.1, "beta": -0.2}')
    t1 = time.perf_counter()
    for _ in range(n // 10):
        telemetry.parse_program(PROGRAM)
    t2 = time.perf_counter()
    print(
        f"parse_target {(t1 - t0) / n * 1e6:.1f} us,"
        f" parse_program (4 items) {(t2 - t1) / (n // 10) * 1e6:.1f} us"
    )
    assert math.isfinite(t2 - t0)


def test_program_items_round_trip_through_parse_program() -> None:
    """The replay journal writes programs with program_items; parse_program must give
    back exactly the same items (float repr round-trips)."""
    items = [
        Target(0.1 / 3.0, -0.07, 1.25),
        ConeSweep(math.radians(10.0), -1.0 / 7.0, 2.5, math.pi / 3.0),
        Target(0.0, 0.0),
    ]
    again = telemetry.parse_program(json.dumps(telemetry.program_items(items)).encode())
    assert again == items


def test_a_program_is_decoded_in_short_pieces_and_refused_past_its_item_limit(monkeypatch):
    """No piece of a program payload goes to json's C decoder longer than an item (512
    characters): an item whole when short, else scalar by scalar; the list stops being
    decoded at its (limit + 1)-th item. Trailing commas are not JSON here either."""
    import rig.telemetry.commands as commands

    pieces: list[int] = []
    for name in ("_DECODER", "_WHOLE_ITEM"):
        decoder = getattr(commands, name)

        class Spy:
            def __init__(self, inner):
                self.inner = inner

            def raw_decode(self, text, start=0):
                pieces.append(len(text) - start if len(text) <= 512 else 0)
                value, end = self.inner.raw_decode(text, start)
                pieces[-1] = end - start
                return value, end

        monkeypatch.setattr(commands, name, Spy(decoder))
    item = {"target": {"alpha": 0.01, "beta": 0.0}, "dwell_s": 0.0}
    many = json.dumps([item] * 500).encode()
    refusal = telemetry.parse_program(many, max_items=100)
    assert str(refusal) == "program: more than max_program_items = 100 items"
    assert len(pieces) == 100  # one whole item each, and not one past the limit
    pieces.clear()
    nested = b"[[" + b",".join([b"0"] * 5000) + b"]]"
    assert "program[0]: expected an object" in str(telemetry.parse_program(nested))
    assert pieces and max(pieces) <= 512
    for trailing in (b'{"items": [{"target": {"alpha": 0, "beta": 0}}],}', b"[1,]", b'[{"a": 1,}]'):
        assert "not JSON" in str(telemetry.parse_program(trailing)), trailing
