"""`[controller.realtime] idle_poll`: the loop's CPU kept out of idle by a spinner process
at SCHED_IDLE pinned to it (controller/idle_poll.py), started by `setup_realtime` once
the loop is pinned, stopped by `restore`, and never outliving the process that started
it. No timing is asserted here: what it buys is measured by `rigctl bench timing`."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest

from controller import idle_poll as idle_poll_module
from controller.idle_poll import IdlePoller, IdlePollerError
from controller.os_realtime import Outcome, restore, setup_realtime
from rig.config import load_config

CPUS = sorted(os.sched_getaffinity(0))
needs_two_cpus = pytest.mark.skipif(
    len(CPUS) < 2, reason="the loop is pinned only on a host of two or more CPUs"
)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _cpu_ticks(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def _wait_until(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def _wanted(**changes):
    quiet = dict(priority=0, lock_memory=False)  # nothing the test process must not keep
    return dataclasses.replace(load_config().controller.realtime, **{**quiet, **changes})


@pytest.mark.realtime
@needs_two_cpus
def test_the_pinned_loops_cpu_gets_a_spinner_at_sched_idle_until_restore():
    before = os.sched_getaffinity(0)
    cpu = CPUS[-1]
    report = setup_realtime(_wanted(cpu=cpu, idle_poll=True))
    try:
        assert report.affinity.outcome is Outcome.GRANTED
        assert report.idle_poll.outcome is Outcome.GRANTED, report.idle_poll
        poller = report.saved.idle_poller
        assert poller is not None and poller.pid is not None
        pid = poller.pid
        assert f"pid {pid}" in report.idle_poll.detail
        assert f"cpu {cpu} kept out of idle" in report.summary
        # on the loop's CPU alone, below every other thread there
        assert os.sched_getaffinity(pid) == {cpu}
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        # and it runs: its CPU time grows while this thread sleeps
        ticks = _cpu_ticks(pid)
        assert _wait_until(lambda: _cpu_ticks(pid) > ticks, 5.0)
    finally:
        restore(report)
    assert not _alive(pid), "restore left the spinner running"
    assert os.sched_getaffinity(0) == before


@pytest.mark.realtime
@needs_two_cpus
def test_the_spinner_dies_with_the_process_that_started_it():
    """SIGKILL of the controller's process (no restore runs): the kernel kills the
    spinner (PR_SET_PDEATHSIG), so a crashed run never leaves a CPU spinning."""
    program = (
        "import dataclasses, sys, time\n"
        "from controller.os_realtime import setup_realtime\n"
        "from rig.config import load_config\n"
        "rt = dataclasses.replace(load_config().controller.realtime, priority=0,"
        f" lock_memory=False, cpu={CPUS[-1]}, idle_poll=True)\n"
        "report = setup_realtime(rt)\n"
        "print(report.saved.idle_poller.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", program], stdout=subprocess.PIPE)
    try:
        assert parent.stdout is not None
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        assert _wait_until(lambda: not _alive(pid), 5.0), "the spinner outlived its parent"
    finally:
        parent.kill()
        parent.wait(10)


@pytest.mark.parametrize(
    ("changes", "why"),
    [
        ({"idle_poll": False}, "idle_poll false"),
        ({"idle_poll": True, "cpu": -1}, "not pinned"),
    ],
)
def test_no_spinner_when_not_asked_or_the_loop_is_not_pinned(changes, why):
    report = setup_realtime(_wanted(**changes))
    try:
        assert report.idle_poll.outcome is Outcome.SKIPPED
        assert why in report.idle_poll.detail
        assert report.saved.idle_poller is None
        assert "idle" not in report.summary
    finally:
        restore(report)


@pytest.mark.realtime
@needs_two_cpus
def test_a_spinner_that_cannot_start_is_reported_and_nothing_is_left(monkeypatch, caplog):
    """An interpreter that cannot run the spinner (here: one that exits at once with
    an error) fails the item with what it said; the loop runs on, its CPU idling."""
    monkeypatch.setattr(idle_poll_module, "_PROGRAM", "import sys; sys.exit('no spinner for you')")
    report = setup_realtime(_wanted(cpu=CPUS[-1], idle_poll=True))
    try:
        assert report.idle_poll.outcome is Outcome.FAILED
        assert "no spinner for you" in report.idle_poll.detail
        assert "idle poll refused" in report.summary
        assert report.saved.idle_poller is None
        assert "idle poll on cpu" in caplog.text
    finally:
        restore(report)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_poller_that_is_not_there_raises_with_the_os_reason(monkeypatch):
    monkeypatch.setattr(sys, "executable", "/nonexistent/python")
    poller = IdlePoller(0)
    with pytest.raises(IdlePollerError, match="could not start it"):
        poller.start()
    assert poller.process is None
    poller.stop()  # stopping what never started is a no-op
