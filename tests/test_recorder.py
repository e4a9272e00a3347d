"""The flight recorder: ring order, the CSV and its sidecar, names, allocation, async dump."""

from __future__ import annotations

import csv
import json
import math
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from controller.recorder import (
    CSV_COLUMNS,
    DumpOutcome,
    FlightRecorder,
    read_flight_csv,
    sanitize_reason,
)
from controller.service import CycleRecord, Mode
from rig import telemetry
from rig.telemetry import FieldKind


def make_record(
    seq: int, *, mode: Mode = Mode.RUNNING, faults: tuple[str, ...] = ()
) -> CycleRecord:
    x = seq * 1e-3
    return CycleRecord(
        seq=seq,
        t_s=x,
        mode=mode,
        segment="1 cone_sweep" if seq % 2 else "hold",
        q_meas=(None if seq % 5 == 0 else 0.1 + x, None if seq % 7 == 0 else -0.2 - x),
        q_est=(0.1 + x, -0.2 - x),
        qd_est=(0.3, 0.4 + x),
        q_ref=(0.5 * x, 0.6),
        qd_ref=(0.7, -0.8 * x),
        force_n=(18.0 + x, -15.0),
        spool=(0.1, -0.1 * x),
        d_m=(0.248 + x / 1000, 0.25),
        faults=faults,
    )


@pytest.fixture
def recorder(tmp_path: Path):
    rec = FlightRecorder(100, directory=tmp_path, config_hash="abc123", version="9.9")
    yield rec
    rec.close(timeout=5.0)


def test_wrap_around_keeps_the_last_n_in_order(recorder: FlightRecorder) -> None:
    for seq in range(1, 251):
        recorder.record(make_record(seq), lateness_us=float(seq), compute_us=2.0 * seq)
    snap = recorder.snapshot()
    assert len(recorder) == 100
    assert snap["seq"].tolist() == list(range(151, 251))
    np.testing.assert_array_equal(snap["late_us"], np.arange(151, 251, dtype=float))
    np.testing.assert_array_equal(snap["t"], np.arange(151, 251) * 1e-3)
    assert set(snap) >= {"q_meas_alpha", "force_2", "d_1", "n_faults", "mode_code"}


def test_partial_buffer_and_missing_measurements(recorder: FlightRecorder) -> None:
    for seq in range(1, 11):
        recorder.record(make_record(seq))
    snap = recorder.snapshot()
    assert snap["seq"].tolist() == list(range(1, 11))
    assert math.isnan(snap["q_meas_alpha"][4])  # seq 5: no alpha sample
    assert math.isnan(snap["q_meas_beta"][6])  # seq 7: no beta sample
    assert snap["q_meas_alpha"][0] == 0.1 + 1e-3
    assert np.isnan(snap["compute_us"]).all()  # timing not given


def _expected(seq: int) -> dict[str, float]:
    """Every number the record gives, by the state sample's column names (from its
    definition, not a list of our own): missing samples as NaN."""
    r = make_record(seq)
    out = {}
    for spec in telemetry.STATE_FIELDS:
        if spec.attribute is None or spec.kind not in (FieldKind.NUMBER, FieldKind.PAIR):
            continue
        value = getattr(r, spec.attribute)
        values = value if spec.kind is FieldKind.PAIR else (value,)
        for column, x in zip(spec.columns, values, strict=True):
            out[column] = math.nan if x is None else x
    return out


def test_dump_writes_a_readable_csv_and_sidecar(recorder: FlightRecorder) -> None:
    for seq in range(1, 131):
        faults = ("valve node 1 reports FAILSAFE",) if seq >= 120 else ()
        mode = Mode.FAULT if seq >= 120 else Mode.RUNNING
        recorder.record(make_record(seq, mode=mode, faults=faults), 5.0, 80.0)
    path = recorder.dump("valve node 1 reports FAILSAFE!", t_s=0.130)

    assert path.exists() and path.parent == recorder.directory
    assert "-seq000130-" in path.name and path.name.endswith("valve_node_1_reports_failsafe.csv")
    assert not list(recorder.directory.glob("*.part"))

    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    assert len(rows) == 100
    assert [int(r["seq"]) for r in rows] == list(range(31, 131))
    assert rows[-1]["mode"] == "fault" and rows[0]["mode"] == "running"
    assert rows[-1]["n_faults"] == "1" and rows[0]["segment"] == "1 cone_sweep"

    data = read_flight_csv(path)
    assert len(data) == 100
    np.testing.assert_array_equal(data["seq"], np.arange(31, 131))
    np.testing.assert_array_equal(data["t"], np.arange(31, 131) * 1e-3)  # exact
    assert len(_expected(1)) == 17  # t and the 8 pairs' 16 elements
    for name in _expected(1):
        want = np.array([_expected(s)[name] for s in range(31, 131)])
        np.testing.assert_allclose(data[name], want, rtol=1e-11, atol=0, equal_nan=True)
    assert np.isnan(data["q_meas_alpha"][data["seq"] % 5 == 0]).all()
    np.testing.assert_array_equal(data["late_us"], 5.0)

    side = json.loads(path.with_suffix(".json").read_text())
    assert side["reason"] == "valve node 1 reports FAILSAFE!"
    assert side["csv"] == path.name and side["rows"] == 100 and side["last_seq"] == 130
    assert side["config_hash"] == "abc123" and side["software_version"] == "9.9"
    assert side["format_version"] == 2 and side["t"] == pytest.approx(0.130)
    assert side["faults"] == ["valve node 1 reports FAILSAFE"]
    names = side["mode_names"]
    assert names[str(int(data["mode_code"][-1]))] == "fault"
    assert set(names.values()) == {m.value for m in Mode} == set(telemetry.MODES)
    units = {c["name"]: c["unit"] for c in side["columns"]}
    assert units["q_meas_alpha"] == "rad" and units["force_1"] == "N"
    assert [c["name"] for c in side["columns"]] == list(CSV_COLUMNS)


def test_a_flight_record_row_is_the_telemetry_sample_by_name(recorder: FlightRecorder):
    """The CSV's names and values are the state sample's (`state_payload`, as Zenoh and
    MCAP carry it), pairs flattened; only the record's own columns are extra."""
    records = [make_record(seq, faults=("X: y",) * (seq % 3)) for seq in range(1, 36)]
    for r in records:
        recorder.record(r, r.seq * 0.5, 100.0 + r.seq)
    path = recorder.dump("compare", 0.035)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    flat = []
    for r in records:
        sample = json.loads(telemetry.state_payload(r, r.seq * 0.5, 100.0 + r.seq))
        row = {}
        for name, value in sample.items():
            if name in telemetry.PAIR_FIELDS:
                spec = next(f for f in telemetry.STATE_FIELDS if f.name == name)
                row.update(zip(spec.columns, value, strict=True))
            else:
                row[name] = value
        flat.append(row)
    own = {"mode_code", "n_faults"}
    assert set(CSV_COLUMNS) - own == set(flat[0]) - {"v", "faults"}
    for row, sample in zip(rows, flat, strict=True):
        assert row["mode"] == sample["mode"] and row["segment"] == sample["segment"]
        assert int(row["n_faults"]) == len(sample["faults"])
        for name in set(CSV_COLUMNS) - own - {"mode", "segment"}:
            want = sample[name]
            assert float(row[name]) == pytest.approx(
                math.nan if want is None else want, rel=1e-9, nan_ok=True
            ), name


def test_the_slow_path_packs_the_same_row(tmp_path: Path) -> None:
    """A record with an odd field takes `_record_slow`, which packs by the definition;
    for a record that is not odd at all it must give the fast path's row exactly."""
    fast = FlightRecorder(3, directory=tmp_path / "a")
    slow = FlightRecorder(3, directory=tmp_path / "b")
    try:
        record = make_record(5)  # q_meas alpha missing
        fast.record(record, 1.5, 2.5)
        fields = {f: getattr(record, f) for f in record.__dataclass_fields__}
        odd = CycleRecord(**{**fields, "seq": 5.0})  # a float seq: struct's 'q' refuses it
        slow.record(odd, 1.5, 2.5)
        a, b = fast.snapshot(), slow.snapshot()
        assert list(a) == list(b)
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    finally:
        fast.close(5.0)
        slow.close(5.0)


def test_dump_of_an_empty_buffer(recorder: FlightRecorder) -> None:
    path = recorder.dump("", t_s=0.0)
    assert path.name.endswith("-seq000000-fault.csv")
    assert path.read_text().splitlines() == [",".join(CSV_COLUMNS)]
    side = json.loads(path.with_suffix(".json").read_text())
    assert side["rows"] == 0 and side["faults"] == []


def test_names_are_sanitized_and_unique(recorder: FlightRecorder) -> None:
    assert (
        sanitize_reason("E-stop: pressed (operator) / ../../etc") == "e_stop_pressed_operator_etc"
    )
    assert sanitize_reason("///") == "fault"
    assert len(sanitize_reason("x" * 500)) <= 60
    recorder.record(make_record(1))
    a = recorder.dump("same", 0.0)
    b = recorder.dump("same", 0.0)
    assert a != b and a.exists() and b.exists()
    assert "/" not in recorder.dump("a/b\\c\0d", 0.0).name.replace(str(recorder.directory), "")


def test_record_allocates_nothing_per_call(recorder: FlightRecorder) -> None:
    records = [make_record(seq) for seq in range(1, 11)]
    for r in records * 20:  # warm: names tables filled, buffer wrapped
        recorder.record(r, 1.0, 2.0)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for _ in range(1000):
            for r in records:
                recorder.record(r, 1.0, 2.0)
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 1024  # 10k calls


def test_odd_records_do_not_raise(recorder: FlightRecorder) -> None:
    good = make_record(1)
    bad = CycleRecord(
        **{**{f: getattr(good, f) for f in good.__dataclass_fields__}, "q_est": (None, "x")}
    )
    recorder.record(bad)
    snap = recorder.snapshot()
    assert snap["seq"].tolist() == [1]
    assert np.isnan(snap["q_est_alpha"][0]) and snap["force_1"][0] == good.force_n[0]


def test_dump_async_returns_fast_and_the_file_is_complete_after_join(tmp_path: Path) -> None:
    recorder = FlightRecorder(5000, directory=tmp_path, chunk_rows=500, pause_s=0.0)
    try:
        for seq in range(1, 6001):
            recorder.record(make_record(seq))
        t0 = time.perf_counter()
        path = recorder.dump_async("following error", t_s=6.0)
        took = time.perf_counter() - t0
        for seq in range(6001, 6101):  # the loop goes on; the dump is of the moment
            recorder.record(make_record(seq))
        assert recorder.join(timeout=10.0)
        assert took < 0.05  # a generous bound: timing is benchmarked, not asserted
        data = read_flight_csv(path)
        assert len(data) == 5000
        np.testing.assert_array_equal(data["seq"], np.arange(1001, 6001))
        assert recorder.jobs[-1].done and recorder.jobs[-1].error is None
    finally:
        recorder.close(timeout=5.0)


def test_incremental_dump_in_steps(recorder: FlightRecorder) -> None:
    for seq in range(1, 81):
        recorder.record(make_record(seq))
    job = recorder.start_dump("stepwise", 0.08)
    steps = 1
    while not job.step(30):
        steps += 1
    assert steps == 3 and job.rows_written == 80
    assert len(read_flight_csv(job.path)) == 80


def test_a_failed_write_is_reported_not_raised(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    recorder = FlightRecorder(10, directory=blocker / "sub")
    try:
        recorder.record(make_record(1))
        recorder.dump_async("x", 0.0)
        assert recorder.join(timeout=5.0)
        job = recorder.jobs[-1]
        assert job.done and job.error is not None
        assert job.outcome is not None and not job.outcome.written
    finally:
        recorder.close(timeout=5.0)


# --- outcomes: what was written, what failed and why ----------------------------------


def _unwritable_directory(tmp_path: Path) -> Path:
    """A directory no file can be created in: one of mode 0o555, or, for root (whom
    modes do not stop), /sys/kernel (sysfs refuses new files to everyone)."""
    directory = tmp_path / "read-only"
    directory.mkdir()
    directory.chmod(0o555)
    try:
        (directory / "probe").touch()
    except OSError:
        return directory
    (directory / "probe").unlink()
    return Path("/sys/kernel")


def test_a_read_only_directory_makes_the_outcome_an_error_naming_it(tmp_path: Path) -> None:
    directory = _unwritable_directory(tmp_path)
    recorder = FlightRecorder(10, directory=directory, pause_s=0.0)
    try:
        recorder.record(make_record(1))
        path = recorder.dump_async("SENSOR_TIMEOUT", 0.001)  # returns, does not raise
        assert path.parent == directory
        assert recorder.join(timeout=10.0)
        taken = recorder.take_outcomes()
        assert len(taken) == 1
        outcome = taken[0]
        assert outcome.path == path and outcome.reason == "SENSOR_TIMEOUT"
        assert not outcome.written and outcome.error is not None
        assert outcome.error.startswith(f"{directory}: ") and path.name[:-4] in outcome.error
        assert recorder.take_outcomes() == []  # taken once
        assert not path.exists()
    finally:
        recorder.close(timeout=5.0)
    assert recorder.outcomes() == [outcome]


def test_outcomes_say_which_records_were_written(tmp_path: Path) -> None:
    """Two directories, one writable: the outcomes tell the records apart; a dump the
    loop steps itself (start_dump) ends in an outcome too."""
    good = FlightRecorder(50, directory=tmp_path / "good", pause_s=0.0)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    bad = FlightRecorder(50, directory=blocker / "flight", pause_s=0.0)
    try:
        for recorder in (good, bad):
            for seq in range(1, 31):
                recorder.record(make_record(seq))
        first = good.dump_async("ESTOP", 0.03)
        failed = bad.dump_async("ESTOP", 0.03)
        assert good.join(timeout=10.0) and bad.join(timeout=10.0)
        job = good.start_dump("DEADLINE_MISSES", 0.03)
        assert good.take_outcomes() == [DumpOutcome(first, "ESTOP", None)]
        while not job.step(7):
            pass
        [stepped] = good.take_outcomes()
        assert stepped.written and stepped.path == job.path and read_flight_csv(job.path).size
        [refused] = bad.take_outcomes()
        assert refused.path == failed and "Not a directory" in (refused.error or "")
        assert str(blocker) in (refused.error or "")
    finally:
        good.close(timeout=5.0)
        bad.close(timeout=5.0)
    assert [o.path for o in good.outcomes()] == [first, job.path]
    assert all(o.written for o in good.outcomes())
    assert read_flight_csv(first)["seq"].tolist() == list(range(1, 31))


def test_outcomes_taken_while_the_writer_works_are_each_taken_once(tmp_path: Path) -> None:
    """The loop takes outcomes while the writer thread adds them: none lost, none twice."""
    recorder = FlightRecorder(20, directory=tmp_path, chunk_rows=5, pause_s=0.0)
    try:
        recorder.record(make_record(1))
        paths = [recorder.dump_async(f"fault {i}", 0.0) for i in range(40)]
        taken = []
        deadline = time.monotonic() + 30.0
        while len(taken) < len(paths) and time.monotonic() < deadline:
            taken.extend(recorder.take_outcomes())
        assert sorted(o.path for o in taken) == sorted(paths)
        assert all(o.written for o in taken)
        assert recorder.take_outcomes() == []
    finally:
        recorder.close(timeout=5.0)
    assert recorder.outcomes() == taken


def test_mode_and_segment_codes_follow_every_change(recorder: FlightRecorder) -> None:
    """record() reuses the last cycle's mode and segment codes when the objects are the
    same: a change of either, an equal text that is another object, a non-text segment
    and a mode that is no Enum still come back as what was recorded."""
    import random

    rng = random.Random(3)
    segments = ["hold", "0 move", "".join(["0 ", "move"]), None, "stop"]
    modes: list[object] = [*Mode, "custom"]
    sent = []
    for seq in range(1, 100):
        mode, segment = rng.choice(modes), rng.choice(segments)
        if rng.random() < 0.5 and sent:  # runs of the same objects, as the loop sends
            mode, segment = sent[-1]
        sent.append((mode, segment))
        base = make_record(seq)
        recorder.record(_with(base, mode=mode, segment=segment))
    snap = recorder.snapshot()
    names, segs = recorder.mode_names, recorder.segment_names
    got = [
        (names[m], segs[s] if s >= 0 else None)
        for m, s in zip(snap["mode_code"], snap["segment_code"], strict=True)
    ]
    assert got == [(telemetry.mode_name(m), s) for m, s in sent]


def _with(record: CycleRecord, **changes) -> CycleRecord:
    import dataclasses

    return dataclasses.replace(record, **changes)
