"""The fixed-rate loop: statistics against numpy, deadline accounting on a fake clock,
a short real-time smoke run, and a real-time setup that never raises and is undone."""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import json
import logging
import os
import sys
import threading

import numpy as np
import pytest

from controller import os_realtime, rate_loop
from controller.os_realtime import Outcome, restore, setup_realtime
from controller.rate_loop import RateLoop
from controller.timing import LogHistogram, TimingStats
from rig.cli.bench_control import empty_cycle, measure_loop
from rig.config import load_config

MS = 1_000_000  # ns


# --------------------------------------------------------------------------- statistics


def _reference(data: np.ndarray, percent: float) -> float:
    return float(np.percentile(data, percent, method="inverted_cdf"))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_histogram_quantiles_within_stated_accuracy_of_numpy(seed):
    rng = np.random.default_rng(seed)
    # Log-normal around 20 us with a tail to tens of ms, plus some tiny values.
    data = np.concatenate(
        [
            rng.lognormal(mean=np.log(20e3), sigma=1.5, size=99_991).astype(np.int64),
            rng.integers(0, 200, size=1_000),
        ]
    )
    histogram = LogHistogram()
    for value in data.tolist():
        histogram.add(value)
    assert histogram.count == data.size
    assert histogram.max == data.max()
    assert histogram.total == data.sum()
    qs = (0.0, 0.01, 0.25, 0.5, 0.9, 0.99, 0.999, 0.9999, 1.0)
    got = histogram.quantiles(qs)
    for q, value in zip(qs, got, strict=True):
        want = _reference(data, 100 * q)
        assert abs(value - want) <= want / 128 + 0.5, (q, value, want)
    assert got[-1] == data.max()


def test_histogram_is_exact_for_small_values():
    data = np.random.default_rng(7).integers(0, 128, size=5_001)
    histogram = LogHistogram()
    for value in data.tolist():
        histogram.add(value)
    for percent in (1, 50, 99, 99.9, 100):
        assert histogram.quantile(percent / 100) == _reference(data, percent)


def test_histogram_buckets_cover_every_value_contiguously():
    previous_high = -1
    for index in range(LogHistogram.BUCKETS):
        low, high = LogHistogram.bucket_range(index)
        assert low == previous_high + 1
        assert LogHistogram.bucket(low) == index == LogHistogram.bucket(high)
        assert high - low + 1 <= max(1, low / 64)
        previous_high = high
    assert previous_high == 2**64 - 1


def test_timing_stats_snapshot_in_microseconds_and_miss_runs():
    stats = TimingStats()
    empty = stats.snapshot()
    assert empty.cycles == 0 and np.isnan(empty.lateness.p50_us)
    assert json.loads(json.dumps(empty.as_dict()))["lateness"]["p50_us"] is None
    lateness_ns = np.arange(1, 1001) * 1_000  # 1 .. 1000 us
    for value in lateness_ns.tolist():
        stats.record(value, 2 * value)
    stats.record_missed(2)
    stats.record(5_000, 5_000)
    stats.record_missed(3)
    stats.record_missed(1)  # same run: 4 in a row
    stats.record(5_000, 5_000)
    stats.record_missed(1)
    snap = stats.snapshot()
    assert (snap.cycles, snap.misses, snap.longest_miss_run) == (1002, 7, 4)
    assert snap.lateness.max_us == 1000.0
    assert snap.compute.max_us == 2000.0
    assert abs(snap.lateness.p50_us - 501.0) <= 501.0 / 128
    assert abs(snap.compute.p99_us - 2 * 991.0) <= 2 * 991.0 / 128
    assert "1002 cycles, 7 missed (longest run 4)" in snap.line()
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.cycles = 0  # type: ignore[misc]
    stats.reset()
    assert stats.snapshot().cycles == 0 and stats.misses == 0


# --------------------------------------------------------------------------- fake clock


class FakeTime:
    """A monotonic clock in ns and a sleep that advances it, with optional oversleep;
    `spin_step_ns` advances the clock on every read (so a spin loop ends)."""

    def __init__(self, oversleep_ns=None, spin_step_ns: int = 0) -> None:
        self.now = 5_000_000_000
        self.oversleep_ns = oversleep_ns or (lambda: 0)
        self.spin_step_ns = spin_step_ns
        self.sleeps: list[float] = []

    def clock_ns(self) -> int:
        self.now += self.spin_step_ns
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        self.sleeps.append(seconds)
        self.now += round(seconds * 1e9) + self.oversleep_ns()


class Recorder:
    """A cycle that records (k, t_s, clock at the call) and takes `compute_ns(k)`."""

    def __init__(self, fake: FakeTime, compute_ns=lambda k: 0) -> None:
        self.fake = fake
        self.compute_ns = compute_ns
        self.calls: list[tuple[int, float, int]] = []

    def __call__(self, t_s: float, k: int) -> None:
        self.calls.append((k, t_s, self.fake.now))
        self.fake.now += self.compute_ns(k)


SPIN_MARGIN_S = load_config().controller.realtime.spin_margin_s  # the rig's


def _loop(fake: FakeTime, cycle, rate_hz: float = 1000.0, **kwargs) -> RateLoop:
    kwargs.setdefault("spin", False)
    kwargs.setdefault("spin_margin_s", SPIN_MARGIN_S)
    return RateLoop(cycle, rate_hz, clock_ns=fake.clock_ns, sleep=fake.sleep, **kwargs)


def test_overrun_of_three_periods_skips_and_counts_without_catch_up():
    fake = FakeTime()
    cycle = Recorder(fake, compute_ns=lambda k: 3 * MS + MS // 2 if k == 5 else 100_000)
    loop = _loop(fake, cycle)
    snap = loop.run(duration_s=0.020)
    ks = [k for k, _, _ in cycle.calls]
    assert ks == [0, 1, 2, 3, 4, 5, *range(9, 20)]  # 6, 7, 8 skipped, no burst
    assert (snap.misses, snap.longest_miss_run, snap.cycles) == (3, 3, 17)
    t0 = loop.t0_ns
    for k, t_s, called_at in cycle.calls:
        assert called_at == t0 + k * MS  # every cycle run on its own deadline
        assert t_s == k / 1000.0
    assert snap.lateness.max_us == 0.0
    assert snap.compute.max_us == 3500.0


def test_exact_multiple_overrun_skips_to_a_future_deadline():
    fake = FakeTime()
    cycle = Recorder(fake, compute_ns=lambda k: 3 * MS if k == 2 else 0)
    snap = _loop(fake, cycle).run(duration_s=0.010)
    ks = [k for k, _, _ in cycle.calls]
    # Cycle 2 ends exactly on deadline 5, which is no longer in the future.
    assert ks == [0, 1, 2, 6, 7, 8, 9]
    assert (snap.misses, snap.longest_miss_run) == (3, 3)


def test_late_wake_within_a_period_runs_late_and_is_not_a_miss():
    fake = FakeTime(oversleep_ns=lambda: 600_000)
    cycle = Recorder(fake)
    snap = _loop(fake, cycle).run(duration_s=0.010)
    assert [k for k, _, _ in cycle.calls] == list(range(10))
    assert snap.misses == 0
    assert 590.0 <= snap.lateness.p50_us <= 610.0


def test_oversleeping_past_the_next_deadline_is_a_run_of_misses():
    sleeps = iter([0, 0, 2_500_000] + [0] * 100)  # the third sleep wakes 2.5 periods late
    fake = FakeTime(oversleep_ns=lambda: next(sleeps))
    cycle = Recorder(fake)
    snap = _loop(fake, cycle).run(duration_s=0.010)
    ks = [k for k, _, _ in cycle.calls]
    # Cycle 0 runs at t0 without sleeping; sleeping for 3 wakes at 5.5 ms: 3, 4, 5 missed.
    assert ks == [0, 1, 2, 6, 7, 8, 9]
    assert (snap.misses, snap.longest_miss_run) == (3, 3)


def test_absolute_deadlines_do_not_drift():
    rng = np.random.default_rng(3)
    fake = FakeTime(oversleep_ns=lambda: int(rng.integers(0, 300_000)))
    cycle = Recorder(fake, compute_ns=lambda k: int(rng.integers(0, 400_000)))
    rate_hz = 300.0  # a period of 3333333.33 ns: a rounded period would drift
    loop = _loop(fake, cycle, rate_hz=rate_hz)
    snap = loop.run(duration_s=100.0)
    assert snap.misses == 0 and snap.cycles == 30_000
    t0 = loop.t0_ns
    for k, t_s, called_at in cycle.calls:
        deadline = t0 + (k * 10**9) // 300
        assert 0 <= called_at - deadline < 300_000
        assert t_s == k / rate_hz
    assert loop.deadline_ns(30_000) == t0 + 100 * 10**9


def test_spin_sleeps_to_the_margin_then_spins_to_the_deadline():
    fake = FakeTime(spin_step_ns=1_000)
    cycle = Recorder(fake)
    loop = _loop(fake, cycle, spin=True, spin_margin_s=2e-4)
    snap = loop.run(duration_s=0.005)
    assert loop.spinning and snap.cycles == 5
    for seconds in fake.sleeps:  # wakes 200 us early, never sleeps to the deadline
        assert seconds < 0.8e-3 + 1e-9
    t0 = loop.t0_ns
    for k, _, called_at in cycle.calls:
        assert 0 <= called_at - (t0 + k * MS) <= 1_000  # one clock read of spin at most


def test_no_spin_by_default_under_normal_scheduling():
    if os_realtime.under_sched_fifo():
        pytest.skip("the test process runs under SCHED_FIFO")
    fake = FakeTime()
    loop = RateLoop(
        Recorder(fake),
        1000.0,
        spin_margin_s=SPIN_MARGIN_S,
        clock_ns=fake.clock_ns,
        sleep=fake.sleep,
    )
    loop.run(duration_s=0.003)
    assert not loop.spinning
    assert fake.sleeps and all(abs(s - 1e-3) < 1e-9 for s in fake.sleeps)


def test_cycle_exception_stops_the_loop_and_is_reraised(caplog):
    fake = FakeTime()

    def cycle(t_s: float, k: int) -> None:
        if k == 4:
            raise ZeroDivisionError("bug in the cycle")

    loop = _loop(fake, cycle)
    with caplog.at_level(logging.ERROR), pytest.raises(ZeroDivisionError, match="bug"):
        loop.run(duration_s=1.0)
    assert loop.failure is not None and loop.failure.k == 4
    assert isinstance(loop.failure.exception, ZeroDivisionError)
    assert loop.stats.cycles == 5  # the failing cycle is recorded too
    assert "cycle 4" in caplog.text


def test_stop_event_ends_the_loop():
    fake = FakeTime()
    stop = threading.Event()

    def cycle(t_s: float, k: int) -> None:
        if k == 6:
            stop.set()

    snap = _loop(fake, cycle).run(stop=stop)
    assert snap.cycles == 7


def test_warm_up_freezes_gc_and_restarts_the_statistics(monkeypatch):
    fake = FakeTime()
    frozen_after: list[int] = []
    cycle = Recorder(fake, compute_ns=lambda k: 5 * MS if k == 0 else 0)
    monkeypatch.setattr(rate_loop, "freeze_gc", lambda: frozen_after.append(len(cycle.calls)))
    loop = _loop(
        fake,
        cycle,
        warm_up_cycles=3,
        freeze_gc_after_warm_up=True,
        reset_stats_after_warm_up=True,
    )
    snap = loop.run(duration_s=0.020)
    assert frozen_after == [3]
    # The slow first cycle's misses belong to the warm-up and are forgotten with it.
    assert snap.misses == 0 and snap.compute.max_us == 0.0
    assert snap.cycles == len(cycle.calls) - 3


def test_a_long_warm_up_end_still_leaves_the_asked_for_deadlines_measured(monkeypatch):
    """1 ms deadlines, 3 warm-up cycles, then the gc freeze takes 50 ms (a busy host):
    the 50 deadlines it takes are skipped uncounted, and the run ends 50 ms later, so
    the statistics cover the 17 deadlines of the 20 ms asked for after the warm-up."""
    fake = FakeTime()
    cycle = Recorder(fake)
    monkeypatch.setattr(rate_loop, "freeze_gc", lambda: setattr(fake, "now", fake.now + 50 * MS))
    loop = _loop(
        fake, cycle, warm_up_cycles=3, freeze_gc_after_warm_up=True, reset_stats_after_warm_up=True
    )
    snap = loop.run(duration_s=0.020)
    assert snap.cycles + snap.misses == 17 and snap.misses == 0
    assert [k for k, _, _ in cycle.calls][3:] == list(range(53, 70))


def test_from_config_takes_rate_and_spin_margin(config):
    loop = RateLoop.from_config(empty_cycle, config.controller)
    assert loop.rate_hz == config.controller.rate_hz
    assert loop.spin_margin_s == config.controller.realtime.spin_margin_s


# --------------------------------------------------------------------------- real clock


@pytest.mark.realtime
def test_real_time_smoke_run_at_1_khz():
    loop = RateLoop(empty_cycle, 1000.0, spin_margin_s=SPIN_MARGIN_S)
    snap = loop.run(duration_s=0.3)
    print(snap.line())
    assert 200 <= snap.cycles <= 300
    assert snap.cycles + snap.misses <= 301
    assert snap.lateness.max_us >= snap.lateness.p99_us >= snap.lateness.p50_us >= 0.0
    assert snap.compute.max_us >= 0.0


# --------------------------------------------------------------------------- setup


def _timer_slack_ns() -> int:
    return ctypes.CDLL(None).prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK


@pytest.fixture
def process_state():
    """The thread's and process's real-time state before, checked after the test."""
    before = (
        os.sched_getscheduler(0),
        os.sched_getparam(0).sched_priority,
        os.sched_getaffinity(0),
        sys.getswitchinterval(),
        _timer_slack_ns(),
        gc.isenabled(),
    )
    yield before
    after = (
        os.sched_getscheduler(0),
        os.sched_getparam(0).sched_priority,
        os.sched_getaffinity(0),
        sys.getswitchinterval(),
        _timer_slack_ns(),
        gc.isenabled(),
    )
    if after != before:  # never leave the test process real-time
        os.sched_setscheduler(0, before[0], os.sched_param(before[1]))
        os.sched_setaffinity(0, before[2])
        sys.setswitchinterval(before[3])
        gc.enable()
    assert after == before


def test_setup_realtime_reports_every_item_and_restores(config, process_state):
    # (its spinner, a process: tests/test_idle_poll.py)
    wanted = dataclasses.replace(config.controller.realtime, cpu=0, idle_poll=False)
    report = setup_realtime(wanted)
    try:
        assert [item.name for item in report.items] == [
            "sched_fifo",
            "affinity",
            "mlockall",
            "switch_interval",
            "timer_slack",
            "idle_poll",
        ]
        assert all(item.outcome in tuple(Outcome) and item.detail for item in report.items)
        assert report.summary.startswith("realtime: ") and "\n" not in report.summary
        assert report.fifo == os_realtime.under_sched_fifo()
        if report.affinity.outcome is Outcome.GRANTED:
            assert os.sched_getaffinity(0) == {0}
        if report.switch_interval.outcome is Outcome.GRANTED:
            assert sys.getswitchinterval() == pytest.approx(wanted.switch_interval_s)
        json.dumps(report.as_dict())
        os_realtime.freeze_gc()
        assert not gc.isenabled()
    finally:
        restore(report)
    assert not os_realtime.under_sched_fifo()
    assert gc.isenabled()


def test_setup_realtime_skips_what_is_not_asked(config, process_state):
    quiet = dataclasses.replace(config.controller.realtime, priority=0, cpu=-1, lock_memory=False)
    report = setup_realtime(quiet)
    try:
        assert report.scheduler.outcome is Outcome.SKIPPED
        assert report.affinity.outcome is Outcome.SKIPPED
        assert report.memory_lock.outcome is Outcome.SKIPPED
        assert not report.fifo
        assert "normal scheduling" in report.summary
    finally:
        restore(report)


def test_setup_realtime_never_raises_on_refusals(config, process_state, monkeypatch, caplog):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})  # a host of two
    monkeypatch.delattr(os, "sched_setaffinity")
    monkeypatch.setattr(os_realtime, "_libc", lambda: (_ for _ in ()).throw(OSError(2, "no libc")))
    monkeypatch.setattr(sys, "setswitchinterval", lambda s: refuse())
    wanted = dataclasses.replace(config.controller.realtime, priority=80, cpu=1)
    with caplog.at_level(logging.WARNING):
        report = setup_realtime(wanted)
    try:
        *asked, idle_poll = report.items
        assert all(item.outcome is Outcome.FAILED for item in asked)
        # refused a CPU, the loop has none to keep awake: not tried, said why
        assert idle_poll.outcome is Outcome.SKIPPED and "not pinned" in idle_poll.detail
        assert "EPERM" in report.scheduler.detail
        assert "normal scheduling" in report.scheduler.detail
        assert "not supported" in report.affinity.detail
        assert "SCHED_FIFO priority 80 refused" in caplog.text
        assert "refused" in report.summary and not report.fifo
    finally:
        restore(report)


def test_setup_realtime_reports_a_cpu_that_does_not_exist(config, process_state):
    wanted = dataclasses.replace(
        config.controller.realtime, priority=0, cpu=4095, lock_memory=False
    )
    report = setup_realtime(wanted)
    try:
        assert report.affinity.outcome is Outcome.FAILED
        assert "cpu 4095" in report.affinity.detail
    finally:
        restore(report)


def test_with_one_cpu_nothing_is_placed_apart_and_nothing_warns(
    config, process_state, monkeypatch, caplog
):
    """The shipped pins ([controller.realtime] cpu, [plant] cpu) are for hosts of two or
    more CPUs: on one, the affinity is left alone, said as skipped, with no warning."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    pinned = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: pinned.append(cpus))
    wanted = dataclasses.replace(config.controller.realtime, priority=0, cpu=1, lock_memory=False)
    with caplog.at_level(logging.WARNING):
        report = setup_realtime(wanted)
    try:
        assert report.affinity.outcome is Outcome.SKIPPED and not pinned
        assert "one CPU" in report.affinity.detail and "affinity" not in caplog.text.lower()
        assert "any cpu" in report.summary
    finally:
        restore(report)


@pytest.mark.realtime
def test_measure_loop_restores_the_scheduler(config, process_state):
    snap = measure_loop(empty_cycle, 1000.0, 0.1, config.controller.realtime, warm_up_cycles=10)
    # what this test is about is the restoring below; how many cycles ran depends on how
    # long gc.collect() at the end of warm-up takes, i.e. on the size of the heap of the
    # whole test session, so only that it ran is checked
    assert snap.cycles >= 1


def test_a_stall_across_the_end_counts_only_the_run_s_deadlines():
    """10 deadlines in 10 ms; cycle 5 stalls 20 ms: deadlines 6..9 are missed, not the
    ones after the end (before the fix: 20 counted, cycles + misses = 26 > 10)."""
    now = [0]

    def clock() -> int:
        return now[0]

    def sleep(seconds: float) -> None:
        now[0] += max(1, round(seconds * 1e9))

    def cycle(t_s: float, k: int) -> None:
        now[0] += 20_000_000 if k == 5 else 100_000

    loop = RateLoop(
        cycle, 1000.0, spin_margin_s=SPIN_MARGIN_S, clock_ns=clock, sleep=sleep, spin=False
    )
    snap = loop.run(duration_s=0.01)
    assert snap.cycles == 6 and snap.misses == 4


def test_the_loops_cpu_is_its_own_and_restored(config, process_state):
    """With the loop pinned, the process's other threads go to the other CPUs and come
    back to where they were on restore (a host of two or more CPUs)."""
    import threading as _threading

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU here: nothing to place apart")
    stop = _threading.Event()
    other = _threading.Thread(target=stop.wait, name="other", daemon=True)
    other.start()
    try:
        before = os.sched_getaffinity(other.native_id)
        wanted = dataclasses.replace(
            config.controller.realtime, priority=0, lock_memory=False, idle_poll=False
        )
        cpu = min(os.sched_getaffinity(0))
        report = setup_realtime(dataclasses.replace(wanted, cpu=cpu))
        try:
            assert report.affinity.outcome is Outcome.GRANTED
            assert os.sched_getaffinity(0) == {cpu}
            assert os.sched_getaffinity(other.native_id) == before - {cpu}
            assert "other threads on cpu" in report.affinity.detail
            assert "other threads on cpu" in report.summary
        finally:
            restore(report)
        assert os.sched_getaffinity(other.native_id) == before
        kept = setup_realtime(dataclasses.replace(wanted, cpu=cpu), others_elsewhere=False)
        try:
            assert os.sched_getaffinity(other.native_id) == before  # left where it was
            assert "other threads" not in kept.affinity.detail
        finally:
            restore(kept)
    finally:
        stop.set()
        other.join()
