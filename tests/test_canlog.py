"""CAN bus logs (`rigctl run --can-log`) and their replay (`rigctl replay`).

A run in lockstep (simulated time, seeded noise) with an injected fault is logged in
each of python-can's formats, replayed through a fresh controller, and must repeat
itself exactly: the same fault after the same cycle, every valve command bit for bit.
The replay must also notice when it does not: a journal with a command taken out, a
log with a frame changed. One real-time run through the command line shows the same
on the wall clock, where missed deadlines and the program checker's thread make the
cycles irregular.
"""

from __future__ import annotations

import itertools
import json
import random
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from controller.trajectory import Target
from plant_sim.scenario import parse_scenario
from rig import canlog, protocol
from rig.cli import main
from rig.cli.lockstep import Lockstep
from rig.cli.replay import replay
from rig.config import config_hash
from rig.journal import JOURNAL_VERSION, Call, End, Header, Retimed, SendFailed
from rig.zenoh_session import free_loopback_endpoint

# a dropout long enough to trip the 15 ms watchdog, early in the run (armed at 0.1 s)
DROPOUT = """
name = "dropout for the log"
[[event]]
at_s = 0.4
fault = "drop_frames"
message = "TRANSDUCER_BETA"
count = 60
"""
RIGCTL = [sys.executable, "-m", "rig.cli"]


def _record(config, path: Path, seconds: float = 0.6, autostart=None, scenario=DROPOUT):
    """A lockstep run logged to `path`; the controller's faults as (after cycle, text)."""
    sc = parse_scenario(scenario, config.plant.mismatch) if scenario else None
    program = autostart if autostart is not None else [Target(0.05, -0.03, 0.0)]
    with Lockstep(config, sc, autostart=program, can_log=path) as ls:
        ls.run_for(seconds)
        history = list(ls.controller.fault_history)
    return history


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
@pytest.mark.lockstep
def test_a_logged_fault_is_reproduced_at_the_same_cycle(config, tmp_path, suffix) -> None:
    """Armed at cycle 101, moving to a target; the dropout starts at 0.4 s and the
    watchdog latches SENSOR_TIMEOUT 16 ms later (cycle 417): the replay repeats it."""
    path = tmp_path / f"run{suffix}"
    history = _record(config, path)
    assert [f.kind.name for f in history] == ["SENSOR_TIMEOUT"]
    result = replay(path)
    assert result.journal == str(canlog.journal_path(path))
    assert result.cycles == 600
    assert [(f.cycle, f.text) for f in result.live_faults] == [(417, str(history[0]))], (
        "the journal records the run's fault after its cycle"
    )
    assert [(f.cycle, f.text) for f in result.replay_faults] == [(417, str(history[0]))]
    assert result.reproduced, result.differences
    # every controller frame compared: a SYNC and two valve commands per cycle, and the
    # two nulls of the deactivation at the end
    assert result.frames_compared == 3 * 600 + 2
    assert result.final_mode == "fault"


@pytest.mark.lockstep
def test_the_log_holds_the_traffic_in_python_cans_format(config, tmp_path) -> None:
    path = tmp_path / "run.asc"
    _record(config, path, seconds=0.05, scenario=None)
    frames = list(can.LogReader(str(path)))
    ids = {f.arbitration_id for f in frames}
    assert protocol.SYNC_ID in ids and set(protocol.VALVE_CMD_IDS.values()) <= ids
    assert set(protocol.TRANSDUCER_IDS.values()) <= ids
    # direction: the controller's own frames are Tx, the nodes' Rx
    for frame in frames:
        assert frame.is_rx == (frame.arbitration_id not in canlog.CONTROLLER_IDS), frame
    syncs = [f for f in frames if f.arbitration_id == protocol.SYNC_ID]
    assert len(syncs) == 50
    # simulated time: the n-th SYNC at (n - 1) ms
    assert [round(s.timestamp, 6) for s in syncs[:3]] == [0.0, 0.001, 0.002]
    header = canlog.read_journal(canlog.journal_path(path))[0]
    assert isinstance(header, Header) and header.version == JOURNAL_VERSION
    assert header.get("run") == "lockstep"
    assert header.get("rate_hz") == config.controller.rate_hz
    # the configuration named as flight records name it: its own copy hashes to it
    assert header.get("config_hash") == config_hash(config) == config_hash(header.get("config"))


@pytest.mark.lockstep
def test_operator_commands_between_cycles_are_replayed(config, tmp_path) -> None:
    """Target, e-stop (null frames between cycles), reset, arm, a refused target:
    all journaled with their answers, all repeated."""
    path = tmp_path / "commands.blf"
    with Lockstep(config, autostart=[], can_log=path) as ls:
        ls.run_for(0.15)
        assert ls.node.apply("target", Target(0.08, 0.0, 0.0)) is None
        ls.run_for(0.2)
        assert ls.node.apply("estop", None) is None
        ls.run_for(0.05)
        assert ls.node.apply("target", Target(0.0, 0.0, 0.0)) is not None  # in ESTOP
        ls.run_for(0.3)
        assert ls.node.apply("reset", None) is None
        ls.run_for(0.15)
        assert ls.node.apply("arm", None) is None
        ls.run_for(0.05)
    events = canlog.read_journal(canlog.journal_path(path))
    names = [e.cmd for e in events if isinstance(e, Call)]
    assert names[-6:] == ["program", "estop", "program", "reset", "arm", "deactivate"]
    result = replay(path)
    assert result.reproduced, result.differences
    assert result.final_mode == "armed"
    # the e-stop latched after the cycle it came in; the next cycle reports it
    assert [f.text.split(":")[0] for f in result.replay_faults] == ["ESTOP"]
    assert result.replay_faults == result.live_faults


@pytest.mark.lockstep
def test_a_missing_command_is_a_divergence_at_its_cycle(config, tmp_path) -> None:
    path = tmp_path / "run.blf"
    _record(config, path)
    journal = canlog.journal_path(path)
    lines = journal.read_text().splitlines()
    arm = next(i for i, line in enumerate(lines) if '"cmd":"arm","refusal":null' in line)
    after = json.loads(lines[arm])["after"]
    del lines[arm]
    journal.write_text("\n".join(lines) + "\n")
    result = replay(path)
    assert not result.reproduced
    # the run armed after that cycle and started its program; unarmed, the replay's
    # program is refused there, and its valve commands stay null from the next cycle
    assert result.first_divergence_cycle == after
    assert result.differences[0] == (
        f"cycle {after}: command program: the run answered ok, the replay refused"
        " (not armed (mode IDLE); arm first)"
    )
    assert f"cycle {after + 1}: frame 2 sent: the log has VALVE_CMD_1" in result.differences[1]


@pytest.mark.lockstep
def test_a_changed_sample_is_a_divergence(config, tmp_path) -> None:
    path = tmp_path / "run.log"
    _record(config, path, seconds=0.3, scenario=None)
    text = path.read_text().splitlines()
    # the 250th alpha sample: its angle bytes changed, its CRC made right again
    alpha_id = protocol.TRANSDUCER_IDS[protocol.Axis.ALPHA]
    hits = [i for i, line in enumerate(text) if f" {alpha_id:03X}#" in line]
    i = hits[249]
    stamp, channel, frame, direction = text[i].split()
    data = bytearray.fromhex(frame.split("#")[1])
    decoded = protocol.decode(can.Message(arbitration_id=alpha_id, data=data, is_extended_id=False))
    moved = protocol.encode(
        type(decoded)(**{**_fields(decoded), "angle_rad": decoded.angle_rad + 0.002})
    )
    text[i] = f"{stamp} {channel} {alpha_id:03X}#{bytes(moved.data).hex().upper()} {direction}"
    path.write_text("\n".join(text) + "\n")
    result = replay(path)
    assert not result.reproduced
    assert result.first_divergence_cycle is not None and result.first_divergence_cycle > 200


def _fields(obj) -> dict:
    return {name: getattr(obj, name) for name in obj.__dataclass_fields__}


@pytest.mark.lockstep
def test_without_a_journal_cycles_come_from_the_sync_timestamps(config, tmp_path) -> None:
    """A log with no journal (say, a logger's own): no commands, so a run in which no
    one armed repeats exactly, with the missed deadlines read off the SYNC gaps."""
    path = tmp_path / "passive.blf"
    sc = parse_scenario(DROPOUT, config.plant.mismatch)
    with Lockstep(config, sc, autostart=None, can_log=path) as ls:
        for _ in range(300):
            ls.step()
        ls.k += 7  # the loop slept through 7 deadlines
        for _ in range(200):
            ls.step()
    canlog.journal_path(path).unlink()
    result = replay(path)
    assert result.journal is None and any("no journal" in n for n in result.notes)
    assert result.cycles == 500
    assert result.reproduced, result.differences


def test_bad_files_are_refused_naming_the_problem(tmp_path) -> None:
    with pytest.raises(canlog.CanLogError, match="no such file"):
        replay(tmp_path / "missing.blf")
    with pytest.raises(canlog.CanLogError, match=r"unknown log format '\.txt'"):
        replay(tmp_path / "run.txt")
    broken = tmp_path / "broken.blf"
    broken.write_bytes(b"not a BLF file at all" * 10)
    with pytest.raises(canlog.CanLogError, match=r"broken\.blf"):
        replay(broken)
    other = tmp_path / "other.log"
    other.write_text("(1.000000) can0 123#DEADBEEF R\n")
    with pytest.raises(canlog.CanLogError, match="no SYNC"):
        replay(other)
    with pytest.raises(canlog.CanLogError, match="unknown log format"):
        canlog.check_log_path(tmp_path / "run.mf4")
    with pytest.raises(canlog.CanLogError, match="no such directory"):
        canlog.check_log_path(tmp_path / "nowhere" / "run.blf")


@pytest.mark.lockstep
def test_a_broken_journal_names_its_line_and_a_cut_last_line_is_dropped(config, tmp_path):
    path = tmp_path / "run.blf"
    _record(config, path, seconds=0.2, scenario=None)
    journal = canlog.journal_path(path)
    good = journal.read_text()
    journal.write_text(good + '{"after": 3, "cmd": "ar')  # the run died mid-line
    assert replay(path).reproduced
    lines = good.splitlines()
    lines.insert(2, "garbage")
    journal.write_text("\n".join(lines) + "\n")
    with pytest.raises(canlog.CanLogError, match="line 3: not JSON"):
        replay(path)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_cli_refuses_bad_log_paths_before_anything_runs(tmp_path) -> None:
    out = subprocess.run(
        [*RIGCTL, "run", "--sim", "--lockstep", "--can-log", str(tmp_path / "x" / "run.blf")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and "no such directory" in out.stderr
    out = subprocess.run(
        [*RIGCTL, "replay", str(tmp_path / "none.asc")], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2 and "none.asc" in out.stderr and "no such file" in out.stderr


# rigctl's main, its flight recorder writing a record of the last cycles when it is
# closed (at the end of the run), whether the run faulted or not
DUMP_AT_CLOSE = """\
import sys
import controller.recorder

class FlightRecorder(controller.recorder.FlightRecorder):
    def close(self, timeout=None):
        if not self._closed:
            self.dump("end of the test run", 0.0)
        return super().close(timeout)

controller.recorder.FlightRecorder = FlightRecorder  # cmd_run imports it when it gets there
from rig.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.realtime
def test_a_real_time_run_replays_exactly(tmp_path, capsys) -> None:
    """On the wall clock: missed deadlines (this host has many), the checker thread
    starting the demo when its check is done, the nulls at shutdown. Whatever the run
    did, however late, the replay repeats it (a run that faulted on a stall too). The
    log, read by python-can, is in time order (frames the loop read after its sends
    but that arrived before them included: the journal's order events put them back
    for the replay); a flight record of the run names the configuration by the hash
    the journal's header carries."""
    path = tmp_path / "rt.blf"
    run = subprocess.run(
        [sys.executable, "-c", DUMP_AT_CLOSE, "run", "--sim", "--duration", "2",
         "--zenoh-listen", free_loopback_endpoint(), "--can-log", str(path),
         "--flight-dir", str(tmp_path / "flight")],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    # 1: the run ended with a fault latched (a stall here can fault it; replayed alike)
    assert run.returncode == (1 if "\nrun ended in " in run.stdout else 0), run.stderr[-2000:]
    assert f"CAN log: {path}" in run.stdout
    stamps = [frame.timestamp for frame in can.LogReader(str(path))]
    assert len(stamps) > 3000 and _non_decreasing(stamps)
    header = canlog.read_journal(canlog.journal_path(path))[0]
    sidecars = [json.loads(p.read_text()) for p in (tmp_path / "flight").glob("*.json")]
    assert sidecars and {s["config_hash"] for s in sidecars} == {header.get("config_hash")}
    assert header.get("config_hash") == config_hash(header.get("config"))
    # the replay in this process: `rigctl replay`'s main, without a second interpreter's
    # start-up (imports and compiled code loaded again: seconds on this host)
    status = main(["replay", str(path), "--json"])
    out = capsys.readouterr()
    assert status == 0, out.out[-3000:] + out.err[-2000:]
    body = json.loads(out.out)
    assert body["reproduced"] and body["difference_count"] == 0
    assert body["cycles"] > 500 and body["frames_compared"] >= 3 * body["cycles"]
    assert body["run_faults"] == body["replay_faults"]
    events = canlog.read_journal(canlog.journal_path(path))
    commands = [e.cmd for e in events if isinstance(e, Call)]
    assert commands.count("deactivate") == 5  # the nulls at shutdown, journaled too


@pytest.mark.lockstep
def test_a_journal_event_with_a_wrong_field_is_named(config, tmp_path) -> None:
    path = tmp_path / "run.blf"
    _record(config, path, seconds=0.2, scenario=None)
    journal = canlog.journal_path(path)
    lines = journal.read_text().splitlines()
    lines.insert(3, '{"after": "three", "cmd": "arm", "refusal": null}')
    journal.write_text("\n".join(lines) + "\n")
    with pytest.raises(canlog.CanLogError, match="line 4: 'after': expected int, got 'three'"):
        replay(path)
    lines[3] = '{"after": 3, "cmd": "program", "refusal": null}'
    journal.write_text("\n".join(lines) + "\n")
    with pytest.raises(canlog.CanLogError, match="line 4: 'items': expected list, got None"):
        replay(path)


@pytest.mark.lockstep
def test_a_replay_writes_its_cycles_as_a_recording_for_plot(config, tmp_path) -> None:
    """`rigctl replay FILE --mcap OUT`: the replayed cycles in rigctl record's format,
    stamped with the log's SYNC times: every cycle there, the fault where it latched."""
    from rig.recording import read_recording

    path = tmp_path / "run.blf"
    history = _record(config, path)
    out = tmp_path / "replayed.mcap"
    result = replay(path, recording=out)
    assert result.reproduced
    recording = read_recording(out)
    state = recording.state
    assert list(state.seq) == list(range(1, 601))
    modes = list(state.mode)
    first_fault = modes.index("fault")
    assert first_fault == 416  # the 417th cycle latched SENSOR_TIMEOUT
    assert state.faults[first_fault] == (str(history[0]),)
    assert state.faults[first_fault - 1] == ()
    # log times: the SYNCs' simulated times, 1 ms apart
    assert int(state.log_ns[1] - state.log_ns[0]) == 1_000_000


# --- what the review found (each was a false verdict or a crash before) -------------


@pytest.mark.lockstep
def test_a_cut_log_is_replayed_up_to_the_cut_and_never_called_reproduced(config, tmp_path, capsys):
    """The post-mortem case: the run died, its log is shorter than its journal."""
    path = tmp_path / "run.log"
    _record(config, path)
    lines = path.read_text().splitlines()
    cut = lines[: len(lines) * 2 // 5]
    path.write_text("\n".join(cut) + "\n" + cut[-1][:20])  # and half a frame at the end
    result = replay(path)
    assert result.truncated and not result.reproduced
    assert result.difference_count == 0  # up to the cut, the same
    assert 200 < result.cycles < 300 and result.journal_cycles == 600
    assert any("SENSOR_TIMEOUT" in line for line in result.beyond_log)
    capsys.readouterr()
    status = main(["replay", str(path)])  # `rigctl replay`, in this process
    assert status == 1 and f"reproduced up to cycle {result.cycles}" in capsys.readouterr().out


def test_every_frame_is_logged_on_one_channel_whatever_the_bus_calls_itself(tmp_path):
    """python-can's BLF writer makes a number of a channel name's trailing digits; a
    lockstep bus named lockstep-<uuid> ending in 5 digits once lost every Rx frame."""
    writer = canlog.CanLogWriter(tmp_path / "ch.blf", {"run": "test"})
    for i in range(50):
        frame = protocol.encode(protocol.Sync(i % 256))
        frame.channel = "lockstep-1f0c4d99999"
        writer.frame(i * 0.001, frame, bool(i % 2))
    writer.close()
    assert writer.error_count == 0 and writer.frames == 50
    frames = list(can.LogReader(str(tmp_path / "ch.blf")))
    assert len(frames) == 50 and {f.channel for f in frames} == {0}


@pytest.mark.lockstep
def test_an_exception_outside_the_controller_replays_as_the_same_fault(config, tmp_path):
    """A publisher that raised once in the run: the node latched INTERNAL_ERROR; the
    replay has no publisher, applies the journaled fault, and agrees."""
    from types import SimpleNamespace

    class FlakyZenoh:
        keys = SimpleNamespace(rig_id="tvc")
        calls = 0

        def publish_state(self, record, late_us, compute_us):
            FlakyZenoh.calls += 1
            if FlakyZenoh.calls == 300:
                raise RuntimeError("zenoh publisher closed")
            return True

        def status_wanted(self, key):
            return False

        def publish_status(self, *args, **kwargs):
            return False

        def pending_commands(self):
            return []

        def take_commands(self, limit=None):
            return []

    path = tmp_path / "flaky.blf"
    with Lockstep(
        config, autostart=[Target(0.05, 0.0, 0.0)], can_log=path, zenoh=FlakyZenoh()
    ) as ls:
        ls.run_for(0.4)
        assert [f.kind.name for f in ls.controller.fault_history] == ["INTERNAL_ERROR"]
    result = replay(path)
    assert result.reproduced, result.differences
    assert [f.text for f in result.replay_faults] == [f.text for f in result.live_faults]


@pytest.mark.lockstep
def test_a_failed_send_is_journaled_and_failed_again_in_the_replay(config, tmp_path):
    """A SYNC the bus refused (ENOBUFS on a short SocketCAN queue): logged all the same,
    its failure journaled, so the replay cuts its cycles at the same SYNCs."""
    path = tmp_path / "enobufs.blf"
    with Lockstep(config, autostart=[Target(0.05, 0.0, 0.0)], can_log=path) as ls:
        inner = ls.bus._bus
        real_send = inner.send
        sent = [0]

        def send(msg, timeout=None):
            sent[0] += 1
            if sent[0] in (400, 401):  # a SYNC and the valve command after it
                raise can.CanOperationError("[Errno 105] No buffer space available")
            return real_send(msg, timeout)

        inner.send = send
        ls.run_for(0.3)
        assert ls.controller.io.send_errors == 2
    events = canlog.read_journal(canlog.journal_path(path))
    failures = [e for e in events if isinstance(e, SendFailed)]
    assert [e.send_failed for e in failures] == [399, 400]
    result = replay(path)
    assert result.reproduced, result.differences


@pytest.mark.lockstep
def test_commands_before_the_first_cycle_are_replayed(config, tmp_path) -> None:
    path = tmp_path / "early.log"
    with Lockstep(config, autostart=None, can_log=path) as ls:
        ls.node.apply("estop", None)
        ls.run_for(0.2)
    result = replay(path)
    assert result.reproduced, result.differences
    assert result.final_mode == "estop"


def test_error_frames_are_inputs_and_a_frame_from_another_master_is_not_ours(tmp_path):
    path = tmp_path / "mixed.log"
    path.write_text(
        "(0.000100) can0 080#01 T\n"
        "(0.000500) can0 20000080#0000000000000000 R\n"  # an error frame
        "(0.000600) can0 080#07 R\n"  # a SYNC from another master: an input
        "(0.001000) can0 080#02 T\n"
    )
    log = canlog.read_can_log(path)
    assert len(log.cycles) == 2
    inputs = log.cycles[1].inputs
    assert [f.is_error_frame for f in inputs] == [True, False]
    assert inputs[1].arbitration_id == protocol.SYNC_ID and inputs[1].is_rx


@pytest.mark.lockstep
def test_the_journal_keeps_no_password(config, tmp_path) -> None:
    import dataclasses

    secret = dataclasses.replace(
        config, zenoh=dataclasses.replace(config.zenoh, user="operator", password="s3cret")
    )
    path = tmp_path / "run.asc"
    with Lockstep(secret, can_log=path) as ls:
        ls.run_for(0.01)
    text = canlog.journal_path(path).read_text()
    assert "s3cret" not in text and '"password":"(redacted)"' in text
    assert replay(path).reproduced


@pytest.mark.lockstep
def test_replay_mcap_never_overwrites_and_run_never_reuses_a_log(config, tmp_path, capsys):
    path = tmp_path / "run.log"
    _record(config, path, seconds=0.05, scenario=None)
    for target in (path, canlog.journal_path(path)):
        status = main(["replay", str(path), "--mcap", str(target)])  # in this process
        err = capsys.readouterr().err
        assert status == 2 and "exists" in err, err
    assert canlog.read_can_log(path).cycles  # the log is still a log
    with pytest.raises(canlog.CanLogError, match="exists"):
        canlog.check_log_path(path)


@pytest.mark.lockstep
def test_a_run_that_did_not_close_its_log_is_not_called_reproduced(config, tmp_path):
    """No end line in the journal: the run died; the log may have lost its last
    frames (BLF keeps up to one 16 KB container in memory), so no full verdict."""
    path = tmp_path / "died.blf"
    _record(config, path, seconds=0.2, scenario=None)
    journal = canlog.journal_path(path)
    lines = journal.read_text().splitlines()
    frames = canlog.read_can_log(path).frames
    assert json.loads(lines[-1]) == {
        "end": "closed", "frames": frames, "lost": 0, "restamped": 0, "retimed": 0,
        "journal_lost": 0,
    }  # fmt: skip
    journal.write_text("\n".join(lines[:-1]) + "\n")
    result = replay(path)
    assert result.difference_count == 0 and result.truncated and not result.reproduced
    assert "no end line" in result.beyond_log[0]


# --- time order ------------------------------------------------------------------------


def _numbered(n: int) -> can.Message:
    """A frame that says which it is (its first four bytes)."""
    return can.Message(arbitration_id=0x300, data=n.to_bytes(4, "little"), is_extended_id=False)


def _number(frame: can.Message) -> int:
    return int.from_bytes(bytes(frame.data[:4]), "little")


def _wait_written(writer: canlog.CanLogWriter, frames: int) -> None:
    deadline = time.monotonic() + 30.0
    while writer.frames < frames:
        assert time.monotonic() < deadline, f"{writer.frames} of {frames} frames written"
        time.sleep(0.01)


def _non_decreasing(stamps: list[float]) -> bool:
    return all(a <= b for a, b in itertools.pairwise(stamps))


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_handed_over_out_of_time_order_are_written_in_it(tmp_path, suffix) -> None:
    """As a real-time run hands them over: each cycle the loop reads what arrived since
    its last read (stamped on arrival: some before its last sends) and then sends
    (stamped at the send); now and then the sends are 20 ms late. The file, read by
    python-can, is in time order with every frame at its own time; the journal's order
    events give back the order they were handed over in, exactly; and the frames of
    the last 50 ms are written while the log is open, nothing newer coming."""
    path = tmp_path / f"order{suffix}"
    writer = canlog.CanLogWriter(path, {"run": "test"})
    rng = random.Random(13)
    handed: list[tuple[float, int]] = []  # (stamp, number) in the order handed over
    arrivals: list[float] = []
    t0 = time.time() - 60.0  # the log's clock's time base (and not ahead of it)
    read = t0
    for cycle in range(300):
        send = read + 0.0004 + (0.02 if cycle % 97 == 50 else rng.uniform(0, 0.0006))
        # frames answering this cycle's SYNC, some arriving before the sends are out
        arrivals += [read + rng.uniform(0.0001, 0.0011) for _ in range(3)]
        next_read = max(read + 0.001, send + 0.0001)
        for stamp in sorted(a for a in arrivals if a <= read):
            handed.append((stamp, len(handed)))
            writer.frame(stamp, _numbered(len(handed) - 1), True)
        arrivals = [a for a in arrivals if a > read]
        for k in range(3):
            handed.append((send + k * 1e-5, len(handed)))
            writer.frame(send + k * 1e-5, _numbered(len(handed) - 1), False)
        read = next_read
    _wait_written(writer, len(handed))  # held ones too, with nothing newer coming
    writer.close()
    assert (writer.frames, writer.retimed, writer.error_count) == (len(handed), 0, 0)
    frames = list(can.LogReader(str(path)))
    assert len(frames) == len(handed)
    stamps = [f.timestamp for f in frames]
    assert _non_decreasing(stamps)
    assert not _non_decreasing([stamp for stamp, _ in handed])  # they came out of order
    own = dict((n, stamp) for stamp, n in handed)
    offset = frames[0].timestamp - own[_number(frames[0])]  # BLF: its start, to the ms
    tolerance = 1.1e-5 if suffix == ".blf" else 1.1e-6  # BLF keeps 10 us
    for frame in frames:
        assert frame.timestamp - offset == pytest.approx(own[_number(frame)], abs=tolerance)
    events = canlog.read_journal(canlog.journal_path(path))
    order = canlog.read_order(events)
    assert order and not any(isinstance(e, Retimed) for e in events)
    back, positions = canlog.handed_order(frames, order)
    assert [_number(f) for f in back] == list(range(len(handed)))
    assert sorted(positions) == list(range(len(frames)))


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_frame_too_late_or_ahead_of_the_clock_is_retimed_and_its_time_journaled(tmp_path):
    """One frame handed over after frames 0.1 s newer were written (beyond the 50 ms
    window), one stamped far ahead of the log's clock: each is written at the time of
    the frame before it, so that the file's times never go back; both are counted and
    journaled with their own times; the frames after them keep theirs."""
    now = [0.0]
    path = tmp_path / "late.log"
    writer = canlog.CanLogWriter(path, {"run": "test"}, clock=lambda: now[0])
    stamps = [i * 0.002 for i in range(101)]  # 0 .. 0.2 s
    for n, stamp in enumerate(stamps):
        writer.frame(stamp, _numbered(n), True)
    now[0] = 0.2
    _wait_written(writer, len(stamps))
    writer.frame(0.1, _numbered(101), True)  # 0.1 s behind what is written
    writer.frame(5e8, _numbered(102), True)  # a driver's bad timestamp
    for n in range(103, 110):
        writer.frame(0.2 + (n - 102) * 0.002, _numbered(n), True)
    now[0] = 0.25
    writer.close()
    assert writer.retimed == 2 and writer.frames == 110
    frames = list(can.LogReader(str(path)))
    assert [_number(f) for f in frames] == list(range(110))  # in the order they came
    got = [f.timestamp for f in frames]
    assert _non_decreasing(got)
    assert got[101] == got[102] == pytest.approx(0.2)  # the time of the frame before
    assert got[103:] == pytest.approx([0.2 + k * 0.002 for k in range(1, 8)])
    events = canlog.read_journal(canlog.journal_path(path))
    retimed = [pair for e in events if isinstance(e, Retimed) for pair in e.retimed]
    assert retimed == [(101, 0.1), (102, 5e8)]
    assert isinstance(events[-1], End) and events[-1].retimed == 2


@pytest.mark.lockstep
def test_a_replay_puts_frames_back_in_the_order_the_controller_read_them(config, tmp_path):
    """A lockstep run whose sent frames are stamped 0.6 period after the cycle's start
    (as the wall clock stamps them after the cycle's compute): a node's answer stamped
    before that, read in the next cycle, sits before the SYNC in the time-ordered log.
    With the journal's order events the replay cuts the cycles as the controller read
    them and repeats the run exactly; without them, it does not."""
    path = tmp_path / "shifted.asc"
    with Lockstep(config, autostart=[Target(0.05, -0.03, 0.0)], can_log=path) as ls:
        ls.bus._clock = lambda: (ls.k + 0.6) * ls.period_s  # the LoggedBus's send times
        ls.run_for(0.6)
    frames = list(can.LogReader(str(path)))
    assert _non_decreasing([f.timestamp for f in frames])
    events = canlog.read_journal(canlog.journal_path(path))
    order = canlog.read_order(events)
    assert len(order) > 100  # frames written ahead of sends made before they were read
    result = replay(path)
    assert result.reproduced, result.differences
    assert result.cycles == 600 and result.frames_compared == 3 * 600 + 2
    journal = canlog.journal_path(path)
    lines = [line for line in journal.read_text().splitlines() if '"order":' not in line]
    journal.write_text("\n".join(lines) + "\n")
    assert not replay(path).reproduced


def test_a_logged_bus_offers_the_batch_calls_of_the_bus_it_wraps(tmp_path) -> None:
    """Over a bus with `drain` and `send_many` the log offers them too, logging every
    frame and journaling each frame of a failed batch as a failed send (a replay then
    fails the same sends one by one); over a bus without, it offers neither."""
    from tests.test_bus_io import _BatchBus

    channel = f"batch-{time.monotonic_ns()}"
    path = tmp_path / "batch.log"
    writer = canlog.CanLogWriter(path, {"run": "test"})
    with _BatchBus(channel) as inner, can.Bus(interface="virtual", channel=channel) as node:
        logged = canlog.LoggedBus(inner, writer)
        node.send(_numbered(1))
        node.send(_numbered(2))
        assert [_number(f) for f in logged.drain()] == [1, 2]
        assert logged.send_many([_numbered(3), _numbered(4)]) == 2
        inner.fail = True
        with pytest.raises(can.CanOperationError):
            logged.send_many([_numbered(5), _numbered(6)])
    writer.close()
    assert [_number(f) for f in can.LogReader(str(path))] == [1, 2, 3, 4, 5, 6]
    failed = [
        e for e in canlog.read_journal(canlog.journal_path(path)) if isinstance(e, SendFailed)
    ]
    assert [e.send_failed for e in failed] == [2, 3]  # the 3rd and 4th sends, from 0
    plain_path = tmp_path / "plain.log"
    plain_writer = canlog.CanLogWriter(plain_path, {"run": "test"})
    with can.Bus(interface="virtual", channel=channel + "-plain") as plain:
        bare = canlog.LoggedBus(plain, plain_writer)
        assert not hasattr(bare, "drain") and not hasattr(bare, "send_many")
    plain_writer.close()
