"""A recording whose recorder was killed, made whole again (`rigctl record --recover`),
what the writer keeps for it (each chunk flushed when complete), and the exit statuses
of `rigctl record` that need no controller.

The kill is real: a subprocess writes a recording with rig.recording's writer as fast
as it can and says how many messages it has flushed; it is SIGKILLed mid-write, and
the file it leaves is recovered and read with mcap's own reader.
"""

from __future__ import annotations

import errno
import io
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from mcap.reader import NonSeekingReader, make_reader

from rig import recording, telemetry
from rig.cli import build_parser, main
from rig.cli import record as record_cli
from rig.recording import RecordingWriter, read_recording, recover_recording
from rig.zenoh_session import free_loopback_endpoint

ROOT = Path(__file__).resolve().parent.parent
RIGCTL = [sys.executable, "-m", "rig.cli"]
WAIT_S = 60.0


def _state(seq: int) -> bytes:
    record = SimpleNamespace(
        seq=seq, t_s=seq * 1e-3, mode="running", segment="0 move", q_meas=(0.01, None),
        q_est=(0.01, -0.02), qd_est=(0.1, 0.0), q_ref=(0.011, -0.02), qd_ref=(0.1, 0.0),
        force_n=(12.0, -3.0), spool=(0.05, -0.01), d_m=(0.25, 0.246), faults=(),
    )  # fmt: skip
    return telemetry.state_payload(record, 5.0, 300.0)


def _messages_up_to_the_cut(path: Path) -> list[tuple]:
    """The messages of a file as mcap's non-seeking reader gives them, up to where it
    cannot read on: (topic, schema name, log time, publish time, sequence, bytes)."""
    out = []
    with path.open("rb") as stream:
        try:
            reader = NonSeekingReader(stream)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                out.append(
                    (channel.topic, schema.name if schema else "", message.log_time,
                     message.publish_time, message.sequence, bytes(message.data))
                )  # fmt: skip
        except Exception:  # the cut
            pass
    return out


def _read_whole(path: Path) -> tuple[list[tuple], dict, dict]:
    """A complete file read with mcap's seeking reader (it needs the summary): the
    messages, the schemas {name: (encoding, data)}, the channels {topic: (encoding,
    schema name)}."""
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        messages = [
            (channel.topic, schema.name if schema else "", message.log_time,
             message.publish_time, message.sequence, bytes(message.data))
            for schema, channel, message in reader.iter_messages(log_time_order=False)
        ]  # fmt: skip
        schemas = {s.name: (s.encoding, bytes(s.data)) for s in summary.schemas.values()}
        channels = {
            c.topic: (c.message_encoding, summary.schemas[c.schema_id].name)
            for c in summary.channels.values()
        }
    return messages, schemas, channels


WRITER = """
import sys, time
from types import SimpleNamespace
from rig import telemetry
from rig.recording import RecordingWriter

def state(seq):
    return telemetry.state_payload(SimpleNamespace(
        seq=seq, t_s=seq * 1e-3, mode="running", segment="0 move", q_meas=(0.01, None),
        q_est=(0.01, -0.02), qd_est=(0.1, 0.0), q_ref=(0.011, -0.02), qd_ref=(0.1, 0.0),
        force_n=(12.0, -3.0), spool=(0.05, -0.01), d_m=(0.25, 0.246), faults=()))

writer = RecordingWriter.create(sys.argv[1], "tvc", metadata={"endpoint": "a killed writer"})
writer.write_alive(True, time.time_ns())
said = 0
seq = 0
while True:
    seq += 1
    writer.write("rig/tvc/state", state(seq), time.time_ns())
    if seq % 100 == 0:
        writer.write("rig/tvc/status", telemetry.status_payload("running"), time.time_ns())
    if writer.flushed != said:
        said = writer.flushed
        print(said, flush=True)
"""


def _flushed_count_reaching(proc: subprocess.Popen, wanted: int, timeout_s: float) -> int:
    """The last count the writer printed, read until it reaches `wanted`, EOF or
    timeout_s (select on its stdout: a writer that stops printing fails the test instead
    of hanging it)."""
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout_s
    text, said = "", 0
    while said < wanted:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([fd], [], [], remaining)[0]:
            break
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            break
        text += chunk.decode()
        *lines, text = text.split("\n")
        if lines:
            said = int(lines[-1])
    return said


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_recording_killed_mid_write_is_recovered_whole(tmp_path) -> None:
    broken = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(broken)], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, bufsize=0,
    )  # fmt: skip
    said = 0
    try:
        said = _flushed_count_reaching(proc, 3000, WAIT_S)
        os.kill(proc.pid, signal.SIGKILL)  # mid-write: it never stops writing
        proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode(errors="replace")
    assert said >= 3000, f"it said {said} messages flushed within {WAIT_S:g} s"
    with broken.open("rb") as stream, pytest.raises(Exception):  # noqa: B017
        list(make_reader(stream).iter_messages())  # mcap's reader refuses the broken file

    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run(
        [*RIGCTL, "record", "--recover", str(broken), "--out", str(fixed)],
        capture_output=True, text=True, timeout=WAIT_S, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    messages, schemas, channels = _read_whole(fixed)
    # everything flushed before the kill is there, and it is what the broken file holds
    assert len(messages) >= said
    assert messages == _messages_up_to_the_cut(broken)
    state = [json.loads(m[5])["seq"] for m in messages if m[0] == "rig/tvc/state"]
    assert state == list(range(1, len(state) + 1))
    assert f"recovered {len(messages)} messages of {broken} into {fixed}" in out.stdout
    assert f"seq 1 .. {len(state)}, none missing" in out.stdout
    assert channels == {
        "rig/tvc/alive": ("json", "rig.Alive"),
        "rig/tvc/state": ("json", "rig.State"),
        "rig/tvc/status": ("json", "rig.Status"),
    }
    assert json.loads(schemas["rig.State"][1]) == recording.state_schema()
    assert {name: encoding for name, (encoding, _) in schemas.items()} == dict.fromkeys(
        ("rig.Alive", "rig.State", "rig.Status"), "jsonschema"
    )
    rec = read_recording(fixed)
    assert not rec.truncated and rec.metadata["rig"]["endpoint"] == "a killed writer"
    assert rec.metadata["rig.recovery"]["recovered_from"] == str(broken)


def test_recovery_at_any_cut_keeps_the_whole_chunks_before_it(tmp_path) -> None:
    """Cut a complete file at many places: each recovery is a complete file holding a
    prefix of the messages, longer the later the cut, all of them when nothing is cut."""
    full = tmp_path / "full.mcap"
    writer = RecordingWriter(full.open("wb"), "tvc", chunk_size=4096, owns_stream=True)
    writer.write_alive(True, 1)
    for seq in range(1, 1201):
        writer.write("rig/tvc/state", _state(seq), 1000 + seq)
    writer.close()
    everything, _, _ = _read_whole(full)
    data = full.read_bytes()
    kept = []
    for i, cut in enumerate(range(len(data) // 40, len(data), len(data) // 40)):
        broken = tmp_path / f"cut{i}.mcap"
        broken.write_bytes(data[:cut])
        fixed = tmp_path / f"fixed{i}.mcap"
        recovery = recover_recording(broken, fixed)
        assert not recovery.complete and recovery.cut and recovery.kept_bytes <= cut
        messages, _, _ = _read_whole(fixed)
        assert messages == everything[: len(messages)]
        assert recovery.state_samples == sum(1 for m in messages if m[0] == "rig/tvc/state")
        kept.append(len(messages))
    # (a cut in the summary, past the data, keeps every message)
    assert kept == sorted(kept) and kept[0] < kept[-1] <= len(everything)
    copy = recover_recording(full, tmp_path / "copy.mcap")
    assert copy.complete and copy.cut is None
    assert _read_whole(tmp_path / "copy.mcap")[0] == everything


def test_each_chunk_is_in_the_file_when_complete_and_a_slow_one_ends_by_age(tmp_path) -> None:
    path = tmp_path / "open.mcap"
    writer = RecordingWriter.create(path, "tvc")
    seq = 0
    while writer.flushed == 0:  # the first chunk completes (64 KB)
        seq += 1
        writer.write("rig/tvc/state", _state(seq), seq * 1_000_000)
    # read while the writer is open, as after a kill: exactly the flushed messages
    assert len(read_recording(path).state) == writer.flushed == seq
    status = telemetry.status_payload("running")
    start = (seq + 1) * 1_000_000
    writer.write("rig/tvc/status", status, start)
    assert not writer.flush_if_due(start + 999_000_000)  # not yet 1 s old
    assert writer.flushed == seq
    assert writer.flush_if_due(start + 1_000_000_000)
    assert writer.flushed == seq + 1
    assert len(read_recording(path).status) == 1
    writer.close()
    assert read_recording(path).counts == {"rig/tvc/state": seq, "rig/tvc/status": 1}


# --- rigctl record's exit statuses, without a controller ---------------------------------


def test_recover_exit_statuses(tmp_path, capsys) -> None:
    full = tmp_path / "full.mcap"
    with RecordingWriter.create(full, "tvc") as writer:
        for seq in range(1, 2001):
            writer.write("rig/tvc/state", _state(seq), seq)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    fixed = tmp_path / "fixed.mcap"
    assert main(["record", "--recover", str(broken), "--out", str(fixed), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["complete"] is False and report["samples"] == len(read_recording(fixed).state)
    assert report["seq"]["first"] == 1 and report["seq"]["missing"] == 0

    # FILE exists (no --force), BROKEN not MCAP or missing, FILE is BROKEN, --duration
    assert main(["record", "--recover", str(broken), "--out", str(fixed)]) == 2
    assert "exists" in capsys.readouterr().err
    notes = tmp_path / "notes.txt"
    notes.write_text("not a recording")
    assert main(["record", "--recover", str(notes), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
    assert main(["record", "--recover", str(tmp_path / "no.mcap"), "--out", str(fixed),
                 "--force"]) == 2  # fmt: skip
    assert "no such file" in capsys.readouterr().err
    assert main(["record", "--recover", str(broken), "--out", str(broken), "--force"]) == 2
    assert "the file to recover itself" in capsys.readouterr().err
    assert broken.stat().st_size == full.stat().st_size // 2  # untouched
    argv = ["record", "--recover", str(broken), "--out", str(tmp_path / "y.mcap")]
    assert main([*argv, "--duration", "1"]) == 2
    assert "no --duration" in capsys.readouterr().err

    # cut inside the first chunk: a valid recording with no state sample
    header_only = tmp_path / "header.mcap"
    header_only.write_bytes(full.read_bytes()[:600])
    empty = tmp_path / "empty.mcap"
    assert main(["record", "--recover", str(header_only), "--out", str(empty)]) == 3
    assert "no state samples" in capsys.readouterr().err
    assert read_recording(empty).counts == {} and not read_recording(empty).truncated


class _Unwritable(io.StringIO):
    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_report_that_cannot_be_printed_is_exit_1(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    args = build_parser().parse_args(
        ["record", "--out", str(path), "--duration", "0.2", "--json",
         "--zenoh-connect", free_loopback_endpoint()]
    )  # fmt: skip
    err = io.StringIO()
    rc = record_cli.record(args, threading.Event(), out=_Unwritable(), err=err)
    assert rc == record_cli.EXIT_WRITE_FAILED == 1
    assert "the report could not be printed: No space left on device" in err.getvalue()
    assert not read_recording(path).truncated  # the recording itself is whole


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_file_that_cannot_be_written_at_all_is_exit_2(capsys) -> None:
    """/dev/full: the disk is full from the first byte; nothing recorded."""
    argv = ["record", "--out", "/dev/full", "--force", "--duration", "0.2",
            "--zenoh-connect", free_loopback_endpoint()]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "cannot write /dev/full: No space left on device" in err and "Traceback" not in err
