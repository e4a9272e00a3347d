"""Evidence kept, or its loss known: the CAN log's write errors, restamped frames, link
failures in the journal, replays over a hole, and journals of an older version.

A full disk is a file object whose writes and flushes fail with ENOSPC (the file the
python-can writer writes to, swapped for one that fails on demand): the loop must hear
of it at once (take_errors), the journal must say which frames were lost, and a replay
must not call such a log reproduced.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import time
from pathlib import Path
from typing import Any

import can
import pytest

from controller.trajectory import Target
from rig import canlog, canlog_read, protocol
from rig.cli import main
from rig.cli.lockstep import Lockstep
from rig.cli.replay import fill_missing_keys, replay
from rig.config import ConfigError, config_to_mapping, load_config
from rig.journal import JOURNAL_VERSION, Call, End, Header, Lost, Order, RecvFailed, Retimed, encode

WAIT_S = 30.0  # bounds on waiting for the log's thread; no timing is asserted


class FailingFile:
    """A file object that writes through to `real` until `failing`, then raises what a
    full disk raises, on write and on flush (nothing of a failed write arrives)."""

    def __init__(self, real: Any) -> None:
        self.real = real
        self.failing = False

    def _check(self) -> None:
        if self.failing:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def write(self, data: Any) -> int:
        self._check()
        return self.real.write(data)

    def flush(self) -> None:
        self._check()
        self.real.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.real, name)


def _fail_the_log_file(writer: canlog.CanLogWriter) -> FailingFile:
    failing = FailingFile(writer._writer.file)
    writer._writer.file = failing
    return failing


def _wait_for(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.005)


def _sync(n: int) -> can.Message:
    return protocol.encode(protocol.Sync(n % protocol.SYNC_COUNTER_MODULUS))


# --- the writer -----------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_failing_file_is_reported_at_once_and_the_lost_frames_journaled(tmp_path) -> None:
    path = tmp_path / "full.log"
    writer = canlog.CanLogWriter(path, {"run": "test"})
    file = _fail_the_log_file(writer)
    try:
        for i in range(100):
            writer.frame(i * 1e-3, _sync(i), False)
        _wait_for(lambda: writer.frames == 100, "the first 100 frames written")
        assert writer.take_errors() == []
        file.failing = True
        for i in range(100, 130):
            writer.frame(i * 1e-3, _sync(i), False)
        errors: list[str] = []
        # (the thread drains every 0.1 s: the 30 frames may come in one batch or more)
        _wait_for(
            lambda: errors.extend(writer.take_errors()) or writer.lost == 30, "30 frames lost"
        )
        errors.extend(writer.take_errors())
        # while the run goes on, not at its end; said once while the failure goes on
        assert not writer._stop.is_set()
        assert len(errors) == 1 and "No space left on device" in errors[0], errors
        assert "full.log" in errors[0] and re.search(r"write failed, \d+ frames? lost", errors[0])
        assert (writer.frames, writer.lost) == (100, 30)
        for i in range(130, 140):  # still failing: counted, not said again
            writer.frame(i * 1e-3, _sync(i), False)
        _wait_for(lambda: writer.lost == 40, "the next batch lost")
        assert writer.take_errors() == []
        file.failing = False
        for i in range(140, 150):
            writer.frame(i * 1e-3, _sync(i), False)
        _wait_for(lambda: writer.frames == 110, "writing again")
    finally:
        writer.close()
    assert writer.take_errors() == []
    events = canlog.read_journal(canlog.journal_path(path))
    holes = [e for e in events if isinstance(e, Lost)]
    assert sum(e.lost for e in holes) == 40
    assert {e.after_frames for e in holes} == {100}  # nothing written in between
    assert all("No space left on device" in e.error for e in holes)
    assert events[-1] == End("closed", frames=110, lost=40, restamped=0, retimed=0)
    assert len(list(can.LogReader(str(path)))) == 110


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_failing_journal_is_reported_and_counted(tmp_path) -> None:
    writer = canlog.CanLogWriter(tmp_path / "j.asc", {"run": "test"})
    journal = FailingFile(writer._journal)
    writer._journal = journal
    try:
        _wait_for(lambda: writer.events == 1, "the header written")
        journal.failing = True
        writer.event(Call(after=1, cmd="arm", refusal=None))
        errors: list[str] = []
        _wait_for(lambda: errors.extend(writer.take_errors()) or errors, "the error")
        assert "j.asc.journal.jsonl" in errors[0] and "1 lines lost" in errors[0]
        assert writer.journal_lost == 1
        journal.failing = False
    finally:
        writer.close()
    assert canlog.read_journal(canlog.journal_path(tmp_path / "j.asc"))[-1].journal_lost == 1


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_frames_stamped_nan_or_inf_are_written_with_the_clocks_time(tmp_path, suffix) -> None:
    path = tmp_path / f"nan{suffix}"
    writer = canlog.CanLogWriter(path, {"run": "test"}, clock=lambda: 12.5)
    stamps = [0.001, math.nan, 0.003, math.inf, -math.inf, 0.006]
    for i, stamp in enumerate(stamps):
        writer.frame(stamp, _sync(i), bool(i % 2))
    writer.close()
    assert (writer.frames, writer.lost, writer.restamped) == (6, 0, 3)
    frames = list(can.LogReader(str(path)))
    # in time order: the clock's 12.5 s after the others; the journal has their order
    assert [f.data[0] for f in frames] == [0, 2, 5, 1, 3, 4]
    # BLF keeps its start time to the millisecond
    want = [0.001, 0.003, 0.006, 12.5, 12.5, 12.5]
    assert [f.timestamp for f in frames] == pytest.approx(want, abs=1.1e-3)
    events = canlog.read_journal(canlog.journal_path(path))
    handed, _ = canlog.handed_order(frames, canlog.read_order(events))
    assert [f.data[0] for f in handed] == list(range(6))
    assert events[-1].restamped == 3 and events[-1].lost == 0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_blf_batch_is_in_the_file_before_the_log_is_closed(tmp_path) -> None:
    """Each batch ends its BLF container: what was counted written can be read while
    the run goes on (a run that dies keeps it)."""
    path = tmp_path / "open.blf"
    writer = canlog.CanLogWriter(path, {"run": "test"})
    try:
        for i in range(40):
            writer.frame(i * 1e-3, _sync(i), False)
        _wait_for(lambda: writer.frames == 40, "the batch written")
        assert len(canlog_read._read_all(path)[0]) == 40
    finally:
        writer.close()


# --- the journal's new events -----------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ('{"lost": "many", "after_frames": 3, "error": "x"}', "'lost': expected int"),
        ('{"lost": 3, "error": "x"}', "'after_frames': expected int, got None"),
        ('{"lost": 3, "after_frames": 1}', "'error': expected str, got None"),
        ('{"recv_failed": 3}', "'error': expected str, got None"),
        ('{"recv_failed": true, "error": "x"}', "'recv_failed': expected int, got True"),
        ('{"end": "closed", "frames": 3, "lost": "2"}', "'lost': expected int, got '2'"),
        ('{"order": 3}', "'order': expected list, got 3"),
        ('{"order": [[4, 2], [5, "1"]]}', r"'order': expected \[position, place\] pairs"),
        ('{"order": [[-1, 2]]}', r"'order': expected \[position, place\] pairs"),
        ('{"retimed": [[7]]}', r"'retimed': expected \[position, timestamp\] pairs"),
        ('{"retimed": [[7, true]]}', r"'retimed': expected \[position, timestamp\] pairs"),
    ],
)
def test_the_new_journal_events_are_checked(tmp_path, line, problem) -> None:
    journal = tmp_path / "j.journal.jsonl"
    header = json.dumps({"journal": JOURNAL_VERSION, "can_log": "j.log"})
    journal.write_text(f"{header}\n{line}\n")
    with pytest.raises(canlog.CanLogError, match=f"line 2: {problem}"):
        canlog.read_journal(journal)


def test_the_new_journal_events_are_read(tmp_path) -> None:
    journal = tmp_path / "j.journal.jsonl"
    lines = [
        {"journal": JOURNAL_VERSION, "can_log": "j.log"},
        {"recv_failed": 7, "error": "socketcand: connection closed"},
        {"lost": 12, "after_frames": 40, "error": "OSError: No space left on device"},
        {"order": [[6, 9], [7, 10]]},
        {"retimed": [[101, 0.1], [102, 500000000]]},
        {"end": "closed", "frames": 3},  # an end line of an older version
    ]
    journal.write_text("".join(json.dumps(e) + "\n" for e in lines))
    assert canlog.read_journal(journal) == [
        Header("j.log"),
        RecvFailed(7, "socketcand: connection closed"),
        Lost(12, 40, "OSError: No space left on device"),
        Order(((6, 9), (7, 10))),
        Retimed(((101, 0.1), (102, 500000000.0))),
        End("closed", 3),
    ]
    # and written back, each is its line again (the header's version included)
    events = canlog.read_journal(journal)
    assert [encode(e) for e in events][:5] == lines[:5]


def test_each_event_is_checked_and_written_from_its_dataclass() -> None:
    """The line checks come from the events' dataclasses: for every kind, a line
    without one of its fields that have no default is refused naming that field, a
    line with a default-valued field of the wrong type is refused naming it, and the
    whole line reads back as its event and is written back as the same line."""
    import dataclasses

    from rig import journal

    whole = {
        journal.CycleMark: {"cycle": 3, "k": 4, "t": 0.004},
        journal.Call: {"after": 2, "cmd": "arm", "refusal": "not ready"},
        journal.FaultLatched: {"after": 5, "t": 0.1, "fault": "K: c", "kind": "K", "reaction": "r"},
        journal.SendFailed: {"send_failed": 3, "error": "E"},
        journal.RecvFailed: {"recv_failed": 3, "error": "E"},
        journal.Lost: {"lost": 3, "after_frames": 1, "error": "E"},
        journal.Order: {"order": [[1, 2]]},
        journal.Retimed: {"retimed": [[1, 0.5]]},
        journal.End: {"end": "closed", "frames": 3, "lost": 1, "restamped": 0, "retimed": 0,
                      "journal_lost": 0},
    }  # fmt: skip
    for kind, line in whole.items():
        assert journal.problem(line) is None
        event = journal.decode(line)
        assert type(event) is kind and journal.encode(event) == line
        for f in dataclasses.fields(kind):
            if f.name not in line or f.name == kind.key:
                continue
            if f.default is dataclasses.MISSING:
                cut = {k: v for k, v in line.items() if k != f.name}
                assert journal.problem(cut) == f"{f.name!r}: expected " + (
                    "a number, got None" if f.type == "float" else f"{f.type}, got None"
                ), (kind, f.name)
            else:
                wrong = {**line, f.name: [1]}
                assert journal.problem(wrong).startswith(f"{f.name!r}: expected "), (kind, f.name)


# --- link failures ----------------------------------------------------------------------


def test_a_failed_read_is_journaled_and_raised_on(tmp_path) -> None:
    inner = can.Bus(interface="virtual", channel=f"evidence-{os.getpid()}-recv")
    log = canlog.CanLogWriter(tmp_path / "recv.log", {"run": "test"})
    bus = canlog.LoggedBus(inner, log)
    try:
        bus.send(_sync(1))
        bus.send(_sync(2))
        cause = can.CanOperationError("socketcand at 127.0.0.1:29536: connection reset")

        def recv(timeout=None):
            raise cause

        inner.recv = recv
        with pytest.raises(can.CanOperationError) as raised:
            bus.recv(0.0)
        assert raised.value is cause
    finally:
        bus.shutdown()
        log.close()
    events = canlog.read_journal(canlog.journal_path(tmp_path / "recv.log"))
    failed = [e for e in events if isinstance(e, RecvFailed)]
    assert failed == [RecvFailed(2, protocol.link_error_text(cause))]


def test_the_replay_bus_fails_a_read_after_as_many_sends_once() -> None:
    bus = canlog.ReplayBus(recv_failures={1: "link gone", 2: ["again", "and again"]})
    first, second = _sync(1), _sync(2)
    bus.load([first])
    assert bus.recv(0.0) is first and bus.recv(0.0) is None  # 0 sends: no failure
    bus.send(_sync(3))
    bus.load([second])
    assert bus.recv(0.0) is second  # this cycle's inputs first
    with pytest.raises(can.CanOperationError) as raised:
        bus.recv(0.0)
    assert protocol.link_error_text(raised.value) == "link gone"
    assert bus.recv(0.0) is None  # once
    bus.send(_sync(4))
    texts = []
    for _ in range(2):
        with pytest.raises(can.CanOperationError) as raised:
            bus.recv(0.0)
        texts.append(str(raised.value))
    assert texts == ["again", "and again"] and bus.recv(0.0) is None
    bus.shutdown()


@pytest.mark.lockstep
def test_a_lost_link_replays_as_the_same_fault(config, tmp_path) -> None:
    """A read that failed in the run (the socketcand daemon went away for a moment):
    BUS_LINK_LOST latched with its cause; the replay fails the same read and agrees."""
    path = tmp_path / "link.blf"
    with Lockstep(config, autostart=[Target(0.05, 0.0, 0.0)], can_log=path) as ls:
        inner = ls.bus._bus
        real_recv = inner.recv
        reads = [0]

        def recv(timeout=None):
            reads[0] += 1
            if reads[0] == 1000:
                raise can.CanOperationError("socketcand: connection reset by peer")
            return real_recv(timeout)

        inner.recv = recv
        ls.run_for(0.3)
        kinds = [f.kind.name for f in ls.controller.fault_history]
    assert "BUS_LINK_LOST" in kinds
    events = canlog.read_journal(canlog.journal_path(path))
    failed = [e for e in events if isinstance(e, RecvFailed)]
    assert [e.error for e in failed] == ["socketcand: connection reset by peer"]
    result = replay(path)
    assert result.reproduced, result.differences
    link = [f for f in result.replay_faults if f.text.startswith("BUS_LINK_LOST")]
    assert link and "socketcand: connection reset by peer" in link[0].text
    assert result.replay_faults == result.live_faults


# --- replay over a hole -------------------------------------------------------------------


def _run_with_a_hole(config, path: Path) -> dict[str, Any]:
    """A lockstep run whose log fails for a while in the middle; its hole (the lost
    events' frames and position)."""
    with Lockstep(config, autostart=[Target(0.04, 0.0, 0.0)], can_log=path) as ls:
        log = ls.can_log
        given = [0]
        log_frame = log.frame

        def frame(*args):
            given[0] += 1
            log_frame(*args)

        log.frame = frame  # counts what the bus logged, to wait for the log's thread
        ls.run_for(0.2)
        _wait_for(lambda: log.frames == given[0], "the first cycles written")
        file = _fail_the_log_file(log)
        file.failing = True
        ls.run_for(0.05)
        _wait_for(lambda: log.frames + log.lost == given[0], "a batch lost")
        assert log.take_errors() and log.lost > 0
        file.failing = False
        ls.run_for(0.2)
    holes = [e for e in canlog.read_journal(canlog.journal_path(path)) if isinstance(e, Lost)]
    # one batch or more, failed one after the other: nothing written in between
    assert holes and {e.after_frames for e in holes} == {holes[0].after_frames}
    return {**encode(holes[0]), "lost": sum(e.lost for e in holes)}


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_replay_over_lost_frames_is_not_reproduced(config, tmp_path, capsys) -> None:
    path = tmp_path / "hole.log"
    hole = _run_with_a_hole(config, path)
    log = canlog.read_can_log(path)
    whole_cycles = log.cycles_before(hole["after_frames"])
    assert 150 < whole_cycles < 210  # about 0.2 s of cycles before the hole
    result = replay(path)
    assert not result.reproduced and result.difference_count == 0
    assert result.cycles == whole_cycles and result.lost_after_cycle == whole_cycles
    assert result.lost_frames == hole["lost"] > 0
    assert "No space left on device" in (result.lost_error or "")

    # `rigctl replay`, in this process (no second interpreter's start-up)
    capsys.readouterr()
    status = main(["replay", str(path)])
    out = capsys.readouterr()
    assert status == 1, out.out + out.err
    assert (
        f"reproduced up to cycle {whole_cycles}; the log lost {hole['lost']} frames after it"
        " (write errors in the run: OSError: No space left on device)"
    ) in out.out
    status = main(["replay", str(path), "--json"])
    assert status == 1
    body = json.loads(capsys.readouterr().out)
    assert body["reproduced"] is False and body["lost_frames"] == hole["lost"]
    assert body["lost_after_cycle"] == whole_cycles


@pytest.mark.lockstep
def test_a_log_with_fewer_frames_than_written_is_not_reproduced(config, tmp_path) -> None:
    """The run closed its log whole; frames went missing after it (a copy cut short,
    a line taken out): the end line's count says so."""
    path = tmp_path / "short.log"
    with Lockstep(config, autostart=[], can_log=path) as ls:
        ls.run_for(0.2)
    lines = path.read_text().splitlines()
    assert replay(path).reproduced
    rx = [i for i, line in enumerate(lines) if line.endswith(" R")]
    del lines[rx[100]]  # one frame from the middle
    path.write_text("\n".join(lines) + "\n")
    result = replay(path)
    assert not result.reproduced and result.lost_frames == 1
    assert result.lost_after_cycle is None  # where, the journal does not say
    path.write_text("\n".join(lines[:-40]) + "\n")  # and the last 40 frames
    result = replay(path)
    assert not result.reproduced and result.lost_frames == 41
    assert result.lost_after_cycle == result.cycles  # the log's end


# --- journals of an older version ---------------------------------------------------------


def test_fill_missing_keys_fills_recursively_and_names_what_it_filled() -> None:
    shipped = config_to_mapping(load_config())
    old = json.loads(json.dumps(shipped))
    section = next(iter(old["safety"]))
    del old["safety"][section]
    last = list(old)[-1]
    del old[last]
    old["zenoh"]["from_the_future"] = 1  # unknown: kept, for the config to refuse
    merged, filled = fill_missing_keys(old, shipped)
    assert filled == (f"safety.{section}", last)
    assert merged["safety"][section] == shipped["safety"][section]
    assert merged[last] == shipped[last] and merged["zenoh"]["from_the_future"] == 1
    assert section not in old["safety"] and last not in old  # the arguments unchanged
    merged[last].clear()
    assert shipped[last]  # a copy, not the shipped table itself
    assert fill_missing_keys(shipped, shipped) == (shipped, ())


def _rewrite_header(path: Path, change) -> None:
    journal = canlog.journal_path(path)
    lines = journal.read_text().splitlines()
    header = json.loads(lines[0])
    change(header["config"])
    lines[0] = json.dumps(header)
    journal.write_text("\n".join(lines) + "\n")


@pytest.mark.lockstep
def test_a_journal_of_an_older_version_is_replayed_with_a_note(config, tmp_path) -> None:
    path = tmp_path / "old.log"
    with Lockstep(config, autostart=[], can_log=path) as ls:
        ls.run_for(0.1)
    key = next(iter(config_to_mapping(config)["safety"]))
    _rewrite_header(path, lambda c: c["safety"].pop(key))
    result = replay(path)
    assert result.reproduced, result.differences
    assert f"journal from an older version: 1 key taken from config/rig.toml: safety.{key}" in (
        result.notes
    )
    _rewrite_header(path, lambda c: c["safety"].update(not_a_key=1))
    with pytest.raises(ConfigError, match=r"safety\.not_a_key"):
        replay(path)


BEFORE_ISSUE_14 = Path(__file__).parent / "data" / "before_issue14.blf"
"""A CAN log and its journal recorded by c1a49c8, before issue 14 reshaped the cycle and
its layers: `rigctl run --sim --lockstep --duration 2.5 --scenario
config/scenarios/sensor_faults.toml --can-log before_issue14.blf` (1 ms cycles, 2500 of
them; FOLLOWING_ERROR latches after cycle 2035). A change that alters the controller's
decisions on purpose re-records it, saying so in its commit."""


def test_a_log_recorded_before_the_reshaping_is_reproduced_bit_for_bit(tmp_path) -> None:
    """The controller of today, replayed at the log's 2500 deadlines under the run's own
    configuration (the journal's), sends the very frames the old one sent and latches
    the same fault at the same cycle."""
    result = replay(BEFORE_ISSUE_14)
    assert result.reproduced, result.differences
    assert result.cycles == 2500
    latched = [(f.cycle, f.text.split(":")[0], f.reaction) for f in result.replay_faults]
    assert latched == [(2035, "FOLLOWING_ERROR", "hold_stop")]
    assert [(f.cycle, f.text) for f in result.live_faults] == [
        (f.cycle, f.text) for f in result.replay_faults
    ]


def test_a_journal_of_another_format_version_is_refused_naming_both(tmp_path) -> None:
    """A journal whose header says another format version is not guessed at: the error
    names its version and the one this rigctl reads, and who wrote it."""
    log = tmp_path / "x.blf"
    log.write_bytes(BEFORE_ISSUE_14.read_bytes())
    lines = canlog.journal_path(BEFORE_ISSUE_14).read_text().splitlines()
    header = json.loads(lines[0])
    for version, writer in ((JOURNAL_VERSION + 1, "a newer"), (0, "an older")):
        header["journal"] = version
        canlog.journal_path(log).write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
        with pytest.raises(canlog.CanLogError) as caught:
            replay(log)
        message = str(caught.value)
        assert f"format version {version}; this rigctl reads version {JOURNAL_VERSION}" in message
        assert f"written by {writer} rigctl" in message
