"""`rigctl record` and the MCAP format of a recording (rig.recording).

A controller in lockstep publishes over a real Zenoh session on a free loopback port;
the recorder runs in a thread (record.record with a stop Event) and once through the
command line in a subprocess. Both wait until the recorder's subscriber is matched
before the first step, and until every sample is written before stopping, so every seq
must be in the file: nothing here depends on timing.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import pytest
import zenoh
from mcap.reader import make_reader

from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ZenohService
from rig import recording, telemetry
from rig.cli import build_parser
from rig.cli import record as record_cli
from rig.cli.lockstep import Lockstep
from rig.recording import RecordingWriter, count_seq, read_recording
from rig.zenoh_session import free_loopback_endpoint

zenoh.init_log_from_env_or("error")

ROOT = Path(__file__).resolve().parent.parent
WAIT_S = 30.0  # generous bounds on waits for events; nothing is asserted about time
STATE_FIELDS = (
    "v", "seq", "t", "mode", "segment", "q_meas", "q_est", "qd_est", "q_ref", "qd_ref",
    "force", "spool", "d", "faults", "late_us", "compute_us",
)  # fmt: skip


# --- seq gaps and restarts ----------------------------------------------------------


def test_count_seq_contiguous_gaps_and_duplicates():
    report = count_seq(range(5, 105))
    assert (report.samples, report.first, report.last) == (100, 5, 104)
    assert (report.missing, report.gaps, report.restarts, report.duplicates) == (0, 0, 0, 0)

    # 3 and 4 missing (one gap), 7 missing (another), a duplicate 8
    report = count_seq([1, 2, 5, 6, 8, 8, 9])
    assert (report.missing, report.gaps, report.duplicates) == (3, 2, 1)
    assert (report.first, report.last, report.samples) == (1, 9, 6)

    empty = count_seq([])
    assert (empty.samples, empty.first, empty.last, empty.missing, empty.restarts) == (
        0, None, None, 0, 0,
    )  # fmt: skip


def test_count_seq_restart_is_not_a_gap():
    # a restart back to 54 (the new run's first samples lost while Zenoh reconnected),
    # then one back to 1: two restarts; only the hole inside the second run is a gap
    seqs = [*range(100, 201), *range(54, 57), *range(60, 70), *range(1, 31)]
    report = count_seq(seqs)
    assert report.restarts == 2
    assert [(r.first, r.last, r.samples, r.missing, r.gaps) for r in report.runs] == [
        (100, 200, 101, 0, 0),
        (54, 69, 13, 3, 1),
        (1, 30, 30, 0, 0),
    ]
    assert (report.missing, report.gaps, report.first, report.last) == (3, 1, 100, 30)


def test_seq_counter_matches_count_seq_as_it_goes():
    counter = recording.SeqCounter()
    seqs = [1, 2, 4, 5, 1, 2, 3, 7]
    for seq in seqs:
        counter.add(seq)
    assert counter.report() == count_seq(seqs)
    assert (counter.missing, counter.gaps, counter.restarts) == (4, 2, 1)


# --- schemas ------------------------------------------------------------------------


_FOXGLOVE_TYPES = ("object", "array", "string", "number", "integer", "boolean")


def _check_schema(schema: dict, where: str = "schema") -> None:
    """What Foxglove's jsonschema reader (mcap-support parseJsonSchema) needs, as it
    reads a schema: an object's "properties", each of one type string it knows; an
    array's element type from "items". And what a reader needs: a description of every
    field, required fields that exist (in properties, or in patternProperties by their
    exact names: the fields that may be null, which Foxglove does not read)."""
    assert schema.get("type") in _FOXGLOVE_TYPES, f"{where}: one type string"
    if schema["type"] == "object":
        properties = schema.get("properties")
        assert isinstance(properties, dict), f"{where}: properties"
        nullable = {
            pattern.removeprefix("^").removesuffix("$"): sub
            for pattern, sub in schema.get("patternProperties", {}).items()
        }
        assert not set(nullable) & set(properties), f"{where}: a field in both"
        for name in schema.get("required", []):
            assert name in properties or name in nullable, f"{where}: required {name} not a field"
        for name, sub in properties.items():
            assert sub.get("description"), f"{where}.{name}: a description"
            _check_schema(sub, f"{where}.{name}")
        for name, sub in nullable.items():
            assert re.fullmatch(r"\w+", name), f"{where}: pattern of {name}: its exact name"
            assert sub.get("description") and "null" in sub["type"], f"{where}.{name}"
    elif schema["type"] == "array":
        _check_schema(schema["items"], f"{where}[]")


def _validate(value, schema: dict) -> None:
    """A message against its schema, by a JSON Schema validator (jsonschema)."""
    jsonschema.Draft202012Validator(schema).validate(value)


SCHEMAS = {
    "rig.State": recording.state_schema,
    "rig.Status": recording.status_schema,
    "rig.Alive": recording.alive_schema,
    "rig.Message": recording.other_schema,
}


@pytest.mark.parametrize("name", list(SCHEMAS))
def test_schemas_are_json_schema_documents(name):
    schema = SCHEMAS[name]()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["title"] == name and schema["type"] == "object"
    json.loads(json.dumps(schema))  # plain JSON
    _check_schema(schema, name)
    jsonschema.Draft202012Validator.check_schema(schema)


def test_state_schema_has_units_and_every_payload_field():
    """Every field of the payload is in the schema: those that are never null where
    Foxglove reads them (properties), the two timing scalars that may be null under
    patternProperties; the pairs' elements number or null."""
    schema = recording.state_schema()
    nullable = {p.strip("^$"): sub for p, sub in schema["patternProperties"].items()}
    fields = {**schema["properties"], **nullable}
    assert set(STATE_FIELDS) <= set(fields)
    assert set(nullable) == {"late_us", "compute_us"}
    assert {"t", "seq", "mode", *telemetry.PAIR_FIELDS} <= set(schema["properties"])
    units = {"t": ", s", "q_est": "rad", "qd_est": "rad/s", "force": "N", "d": ", m",
             "late_us": "us", "compute_us": "us", "spool": "[-1, 1]"}  # fmt: skip
    for name, unit in units.items():
        assert unit in fields[name]["description"], name
    for name in telemetry.PAIR_FIELDS:
        pair = schema["properties"][name]
        assert pair["prefixItems"] == [{"type": ["number", "null"]}] * 2, name
        assert pair["items"] == {"type": "number"} and pair["maxItems"] == 2, name
        assert "null" in pair["description"], name


def _record(seq: int, t: float, **kw) -> SimpleNamespace:
    fields = dict(
        seq=seq, t_s=t, mode="running", segment="0 move", q_meas=(0.01, None),
        q_est=(0.01, -0.02), qd_est=(0.1, 0.0), q_ref=(0.011, -0.02), qd_ref=(0.1, 0.0),
        force_n=(12.0, -3.0), spool=(0.05, -0.01), d_m=(0.25, 0.246), faults=(),
    )  # fmt: skip
    fields.update(kw)
    return SimpleNamespace(**fields)


def test_real_payloads_conform_to_their_schemas():
    """Every null a payload can hold (a missing sample, a number not finite, timing not
    measured) is valid; a null where none can be, or a pair of three, is not."""
    state = recording.state_schema()
    for payload in (
        telemetry.state_payload(_record(1, 0.001), 12.5, 410.0),
        telemetry.state_payload(_record(2, 0.002, q_est=(math.nan, 0.0), faults=("X: y",))),
        telemetry.state_payload(
            _record(3, 0.003, q_meas=(None, None), force_n=(math.inf, -math.inf),
                    spool=(math.nan, math.nan), d_m=(math.nan, 0.2)), math.nan, math.inf,
        ),
    ):  # fmt: skip
        body = json.loads(payload)
        _validate(body, state)
    assert body["q_meas"] == [None, None] and body["late_us"] is None
    for broken in ({**body, "seq": None}, {**body, "t": None}, {**body, "mode": None},
                   {**body, "q_est": [1.0, 2.0, 3.0]}, {**body, "late_us": "12"}):  # fmt: skip
        with pytest.raises(jsonschema.ValidationError):
            _validate(broken, state)
    status = telemetry.status_payload(
        "fault", ("SENSOR_TIMEOUT: beta",), {"cycles": 10, "lateness_p99_us": math.inf},
        rig_id="tvc", seq=10, t=0.01, stopping=False, faults_since_start=["a"],
        counters={"fused": 3}, flight_records=[],
    )  # fmt: skip
    _validate(json.loads(status), recording.status_schema())
    # the link up (no error), the CAN log's first error not there: null, valid
    status = telemetry.status_payload(
        "running", (), {"cycles": 0, "lateness_p50_us": math.nan}, t=0.0,
        bus={"link": "up", "link_error": None},
        evidence={"flight_records_failed": [],
                  "can_log": {"path": "x.blf", "frames": 0, "lost": 0, "errors": 0,
                              "first_error": None}},
    )  # fmt: skip
    _validate(json.loads(status), recording.status_schema())


# --- the file, without a network ----------------------------------------------------


def test_writer_file_reads_back_with_the_mcap_reader(tmp_path):
    path = tmp_path / "w.mcap"
    writer = RecordingWriter.create(path, "tvc", metadata={"endpoint": "test"})
    writer.write_alive(True, 1_000)
    for k, seq in enumerate([1, 2, 3, 5, 2**32 + 1]):
        payload = telemetry.state_payload(_record(seq, seq * 1e-3), 5.0, 300.0)
        assert writer.write("rig/tvc/state", payload, 2_000 + k, publish_ns=1_500 + k)
    assert writer.write("rig/tvc/status", telemetry.status_payload("running"), 3_000)
    assert writer.write("rig/tvc/extra/thing", b'{"a": [1, 2]}', 3_001)
    assert not writer.write("rig/tvc/extra/thing", b"\x00not json", 3_002)
    assert not writer.write("rig/tvc/state", b"[1, 2]", 3_003)
    writer.write_alive(False, 4_000)
    writer.close()
    assert writer.skipped == {"rig/tvc/extra/thing": 1, "rig/tvc/state": 1}

    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 9
        schemas = {s.name: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(channels) == {"rig/tvc/state", "rig/tvc/status", "rig/tvc/alive",
                             "rig/tvc/extra/thing"}  # fmt: skip
    assert {c.message_encoding for c in channels.values()} == {"json"}
    assert {s.encoding for s in schemas.values()} == {"jsonschema"}
    names = {topic: summary.schemas[c.schema_id].name for topic, c in channels.items()}
    assert names == {"rig/tvc/state": "rig.State", "rig/tvc/status": "rig.Status",
                     "rig/tvc/alive": "rig.Alive", "rig/tvc/extra/thing": "rig.Message"}  # fmt: skip
    for schema in schemas.values():
        _check_schema(json.loads(schema.data), schema.name)
    state = [(s, m) for s, c, m in messages if c.topic == "rig/tvc/state"]
    assert [m.sequence for _, m in state] == [1, 2, 3, 5, 1]  # seq mod 2^32
    # the state's publish times as given (the controller's Zenoh timestamps); the
    # others had none: their receive time
    assert [m.publish_time for _, m in state] == [1_500 + k for k in range(5)]
    assert all(m.log_time == m.publish_time for _, c, m in messages if c.topic != "rig/tvc/state")
    for schema, message in state:
        _validate(json.loads(message.data), json.loads(schema.data))
    alive = [json.loads(m.data) for _, c, m in messages if c.topic == "rig/tvc/alive"]
    assert alive == [{"alive": True}, {"alive": False}]
    assert metadata["rig"]["rig_id"] == "tvc" and metadata["rig"]["endpoint"] == "test"

    rec = read_recording(path)
    assert rec.state_topic == "rig/tvc/state" and rec.rig_id == "tvc"
    assert rec.state.seq.tolist() == [1, 2, 3, 5, 2**32 + 1]
    assert math.isnan(rec.state.q_meas[0, 1]) and rec.state.q_meas[0, 0] == 0.01
    assert rec.state.late_us.tolist() == [5.0] * 5
    assert rec.seq.gaps == 2 and rec.seq.missing == 1 + (2**32 - 5)  # 4, then 6 .. 2**32
    assert [a.alive for a in rec.alive] == [True, False]
    assert rec.status[0].body["mode"] == "running"
    assert rec.counts == {"rig/tvc/alive": 2, "rig/tvc/state": 5, "rig/tvc/status": 1,
                          "rig/tvc/extra/thing": 1}  # fmt: skip
    assert not rec.truncated


def test_a_cut_file_reads_up_to_the_cut(tmp_path):
    path = tmp_path / "full.mcap"
    writer = RecordingWriter(path.open("wb"), "tvc", chunk_size=4096, owns_stream=True)
    for seq in range(1, 2001):
        writer.write("rig/tvc/state", telemetry.state_payload(_record(seq, seq * 1e-3)), seq)
    writer.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # a recorder killed mid-way: no summary
    rec = read_recording(cut)
    assert rec.truncated and 100 < len(rec.state) < 2000
    assert rec.state.seq.tolist() == list(range(1, len(rec.state) + 1))


@pytest.mark.parametrize(
    ("content", "words"),
    [(None, "no such file"), (b"", "not an MCAP file"), (b"t,alpha\n0,1\n", "not an MCAP file")],
)
def test_read_recording_refuses_what_is_not_a_recording(tmp_path, content, words):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(recording.RecordingError, match=words) as err:
        read_recording(path)
    assert str(path) in str(err.value)


# --- recording a controller ----------------------------------------------------------


@pytest.fixture
def controller(config) -> Iterator[tuple[Lockstep, ZenohService, str]]:
    endpoint = free_loopback_endpoint()
    # The controller drops a sample when zenoh's transmit queue stays full for 100 us
    # (congestion control DROP, by design: the loop never waits); on a shared host that
    # happens now and then whoever subscribes. This one waits up to 1 s instead, so
    # that a sample missing from the file is the recorder's doing.
    zenoh_config = ServiceConfig.from_rig(
        config, listen=(endpoint,), command_callbacks=False, drop_wait_us=10**6
    )
    service = ZenohService(zenoh_config)
    service.open()
    ls = Lockstep(config, zenoh=service, autostart=[])
    try:
        yield ls, service, endpoint
    finally:
        ls.close()
        service.close()


def _wait(condition, what: str, timeout_s: float = WAIT_S, detail=lambda: "") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting for {what} {detail()}")
        time.sleep(0.01)


def _wait_matched(service: ZenohService) -> None:
    """Until this controller's session knows the recorder's subscriber on rig/tvc/state
    (a probe publisher's matching status): samples put after that reach it."""
    probe = service.session.declare_publisher(service.keys.state)
    try:
        _wait(lambda: probe.matching_status.matching, "the recorder's subscriber")
    finally:
        probe.undeclare()


def _step_paced(ls: Lockstep, cycles: int) -> None:
    # the recorder shares this process (and its GIL) in the thread test: a pause per
    # cycle lets its callback take each sample, as at the rig's 1 kHz
    for _ in range(cycles):
        ls.step()
        time.sleep(0.0005)


def _read_state(path: Path) -> tuple[list[int], list[dict], dict]:
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None  # closed cleanly: the summary is there
        seqs, bodies = [], []
        for _, _, message in reader.iter_messages(topics=["rig/tvc/state"]):
            body = json.loads(message.data)
            seqs.append(body["seq"])
            bodies.append(body)
            assert message.sequence == body["seq"]
            # published by the controller (its Zenoh timestamp), then received
            assert message.publish_time < message.log_time
        schemas = {summary.schemas[c.schema_id].name: json.loads(
            summary.schemas[c.schema_id].data) for c in summary.channels.values()}  # fmt: skip
    return seqs, bodies, schemas


@contextlib.contextmanager
def _recorder_thread(path: Path, endpoint: str) -> Iterator[SimpleNamespace]:
    """`rigctl record` (record.record) in a thread of this process, subscribed when
    this yields; stopped (its file closed) on the way out: then `.rc` is its exit
    status, `.out` / `.err` what it printed, `.live` its counts."""
    args = build_parser().parse_args(
        ["record", "--out", str(path), "--zenoh-connect", endpoint, "--timeout", "10"]
    )
    stop = threading.Event()
    run = SimpleNamespace(live=record_cli.Live(), out=io.StringIO(), err=io.StringIO(), rc=None)

    def target() -> None:
        run.rc = record_cli.record(args, stop, out=run.out, err=run.err, live=run.live)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    try:
        _wait(run.live.subscribed.is_set, "the recorder to subscribe")
        yield run
    finally:
        stop.set()
        thread.join(WAIT_S)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_record_in_a_thread_keeps_every_sample(controller, tmp_path):
    ls, service, endpoint = controller
    path = tmp_path / "run.mcap"
    cycles = 600
    with _recorder_thread(path, endpoint) as run:
        _wait_matched(service)
        _step_paced(ls, cycles)
        _wait(
            lambda: run.live.counts.get("rig/tvc/state", 0) >= cycles,
            "every sample written",
            detail=lambda: f"(written {run.live.counts}, published {service.put_stats})",
        )
    assert run.rc == 0, run.err.getvalue()
    seqs, bodies, schemas = _read_state(path)
    assert seqs == list(range(1, cycles + 1))
    for body in bodies:
        assert set(STATE_FIELDS) <= set(body)
        _validate(body, schemas["rig.State"])
    modes = {b["mode"] for b in bodies}
    assert "armed" in modes  # autostart arms and holds
    assert {"rig.State", "rig.Alive"} <= set(schemas)
    report = run.out.getvalue()
    assert f"{cycles} state samples" in report and "none missing" in report
    rec = read_recording(path)
    assert rec.alive and rec.alive[0].alive
    assert rec.seq.samples == cycles and rec.seq.missing == 0 and rec.seq.restarts == 0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_recorded_messages_are_valid_and_published_at_the_controllers_time(controller, tmp_path):
    """A controller recorded over Zenoh on loopback: every state and status message in
    the file is valid (jsonschema) against the schema stored with it, its nulls
    included (lockstep measures no lateness); each state message's publish_time is
    the controller's Zenoh timestamp: within the wall-clock bounds of the cycle that
    published it, and before its log_time, the recorder's receipt."""
    ls, service, endpoint = controller
    path = tmp_path / "stamped.mcap"
    cycles = 400
    bounds: dict[int, tuple[int, int]] = {}
    with _recorder_thread(path, endpoint) as run:
        _wait_matched(service)
        for _ in range(cycles):
            before = time.time_ns()
            record = ls.step()
            bounds[record.seq] = (before, time.time_ns())
            time.sleep(0.0005)
        _wait(lambda: run.live.counts.get("rig/tvc/state", 0) >= cycles, "every sample written")
    assert run.rc == 0, run.err.getvalue()
    validated: dict[str, int] = {}
    nulls = 0
    with path.open("rb") as stream:
        for schema, _, message in make_reader(stream).iter_messages():
            body = json.loads(message.data)
            _validate(body, json.loads(schema.data))
            validated[schema.name] = validated.get(schema.name, 0) + 1
            if schema.name != "rig.State":
                continue
            nulls += json.dumps(body).count("null")
            before, after = bounds[body["seq"]]
            assert before <= message.publish_time <= after, body["seq"]
            assert message.publish_time < message.log_time
    assert validated["rig.State"] == cycles and validated.get("rig.Status", 0) >= 1, validated
    assert nulls >= cycles  # late_us at least, in every one


def _start_record(path: Path, endpoint: str, timeout_s: str):
    """`rigctl record` in a subprocess; its stderr lines collected by a thread as they
    come: (process, lines, reader thread)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "record", "--out", str(path),
         "--zenoh-connect", endpoint, "--timeout", timeout_s],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")))
    reader.start()
    return proc, lines, reader


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_record_end_to_end_ctrl_c(controller, tmp_path):
    ls, service, endpoint = controller
    path = tmp_path / "cli.mcap"
    proc, lines, reader = _start_record(path, endpoint, "10")
    cycles = 500
    try:
        _wait(lambda: any("recording rig/tvc/**" in line for line in lines), "'recording'")
        _wait_matched(service)
        _step_paced(ls, cycles)
        # progress lines come every 3 s on a pipe: one that counts every sample
        _wait(lambda: any(f"record: {cycles} samples" in line for line in lines),
              f"a progress line with {cycles} samples",
              detail=lambda: f"(published {service.put_stats}; stderr: {lines})")  # fmt: skip
        proc.send_signal(signal.SIGINT)
        proc.wait(WAIT_S)
        stdout = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.join(WAIT_S)
    assert proc.returncode == 0, "".join(lines)
    assert re.search(rf"{cycles} state samples .* into {re.escape(str(path))}", stdout), stdout
    assert f"seq 1 .. {cycles}, none missing" in stdout
    assert "Traceback" not in "".join(lines)
    seqs, _, schemas = _read_state(path)
    assert seqs == list(range(1, cycles + 1))
    assert {"rig.State", "rig.Alive"} <= set(schemas)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_record_with_no_controller_waits_and_exits_3(tmp_path):
    path = tmp_path / "none.mcap"
    endpoint = free_loopback_endpoint()  # nobody listens there
    proc, lines, reader = _start_record(path, endpoint, "0.2")
    try:
        _wait(lambda: any("waiting for rig/tvc/alive" in line for line in lines), "waiting")
        proc.send_signal(signal.SIGTERM)
        proc.wait(WAIT_S)
        stdout = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.join(WAIT_S)
    stderr = "".join(lines)
    assert proc.returncode == 3, stderr
    assert "no samples received" in stdout and "no samples received" in stderr
    assert "Traceback" not in stderr
    rec = read_recording(path)  # still a valid, closed recording
    assert not rec.truncated and len(rec.state) == 0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_record_refuses_paths_before_subscribing(tmp_path, capsys):
    from rig.cli import main

    missing = tmp_path / "no" / "such" / "dir" / "run.mcap"
    assert main(["record", "--out", str(missing), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "does not exist" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err

    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"keep me")
    assert main(["record", "--out", str(existing), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "--force" in err and str(existing) in err
    assert existing.read_bytes() == b"keep me"

    endpoint = free_loopback_endpoint()  # nobody there: overwritten, then exit 3
    argv = ["record", "--out", str(existing), "--force", "--duration", "0.3"]
    assert main([*argv, "--zenoh-connect", endpoint, "--json"]) == 3
    report = json.loads(capsys.readouterr().out)
    assert report["samples"] == 0 and report["file"] == str(existing)
    assert read_recording(existing).counts == {}

    assert main(["record", "--out", str(tmp_path), "--duration", "0.1"]) == 2
    assert "is a folder" in capsys.readouterr().err


class _DiskFillsUp:
    """A binary file that takes `room` bytes, then fails every write as a full disk
    does (nothing of a refused write arrives)."""

    def __init__(self, real, room: int) -> None:
        self.real = real
        self.room = room

    def write(self, data) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.real.write(data)

    def __getattr__(self, name):
        return getattr(self.real, name)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_write_that_fails_mid_recording_is_exit_1_and_the_file_recoverable(
    controller, tmp_path, monkeypatch
):
    """The disk fills up after ~2 chunks: the recording stops at once, says so, exits 1;
    the file holds every message flushed before, and --recover makes it whole."""
    ls, service, endpoint = controller
    path = tmp_path / "full.mcap"

    def create(cls, path, rig_id, *, overwrite=False, metadata=None):
        stream = _DiskFillsUp(open(path, "wb" if overwrite else "xb"), 40_000)  # noqa: SIM115
        return cls(stream, rig_id, metadata=metadata, owns_stream=True)

    monkeypatch.setattr(RecordingWriter, "create", classmethod(create))
    args = build_parser().parse_args(
        ["record", "--out", str(path), "--zenoh-connect", endpoint, "--timeout", "10"]
    )
    stop = threading.Event()
    live = record_cli.Live()
    out, err = io.StringIO(), io.StringIO()
    box: dict = {}
    thread = threading.Thread(
        target=lambda: box.setdefault("rc", record_cli.record(args, stop, out=out, err=err,
                                                              live=live)),
        daemon=True,
    )  # fmt: skip
    thread.start()
    try:
        _wait(live.subscribed.is_set, "the recorder to subscribe")
        _wait_matched(service)
        _step_paced(ls, 1500)  # ~500 KB of state: far more than the 40 kB of room
        _wait(stop.is_set, "the recording to stop on the write error")
    finally:
        stop.set()
        thread.join(WAIT_S)
    assert box.get("rc") == record_cli.EXIT_WRITE_FAILED == 1, err.getvalue()
    stderr = err.getvalue()
    assert f"writing {path} failed: No space left on device" in stderr
    assert f"rigctl record --recover {path}" in stderr and "Traceback" not in stderr
    assert "writing failed: No space left on device" in out.getvalue()
    fixed = tmp_path / "fixed.mcap"
    recovery = recording.recover_recording(path, fixed)
    in_file = int(re.search(r"it holds the (\d+) messages", stderr).group(1))
    assert 0 < in_file == sum(recovery.messages.values())
    rec = read_recording(fixed)
    assert not rec.truncated and rec.state.seq.tolist() == list(range(1, len(rec.state) + 1))
