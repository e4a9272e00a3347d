"""Fixed-rate loop machinery: real-time setup, the rate loop, and its timing statistics.

- `setup_realtime(config)` asks the OS for what a hard loop wants (SCHED_FIFO, CPU
  affinity, locked memory, a short GIL switch interval, 1 ns timer slack), best effort:
  each item is tried, its outcome reported, nothing raises. `restore(report)` undoes it.
  Call both from the thread that runs the loop: on Linux the scheduler, the affinity and
  the timer slack belong to the calling thread, the memory lock, the switch interval and
  the garbage collector to the process.
- `RateLoop` calls `cycle(t_s, k)` on absolute deadlines `t0 + k * period` of
  CLOCK_MONOTONIC (`time.monotonic_ns`), so the schedule never drifts; a deadline that
  has already passed when the loop gets there is skipped and counted, never made up.
- `TimingStats` keeps wake lateness and compute time in log-spaced histograms (a few
  hundred nanoseconds per sample, no memory growth) and gives percentiles to within
  1/128 of the value (`LogHistogram`).
- `measure_loop` and `empty_cycle` are the timing benchmark's tools: the same loop and
  scheduler setup with a given cycle, or none.
"""

from __future__ import annotations

import ctypes
import dataclasses
import enum
import errno
import gc
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from rig.config import ControllerConfig, RealtimeConfig

logger = logging.getLogger(__name__)

Cycle = Callable[[float, int], None]

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_TIMER_SLACK_NS = 1
# Linux reports SCHED_RESET_ON_FORK or-ed into the policy; not every platform defines it.
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0x40000000)


# --------------------------------------------------------------------------- setup


class Outcome(enum.StrEnum):
    GRANTED = "granted"  # asked for and got
    SKIPPED = "skipped"  # not asked for by the configuration
    FAILED = "failed"  # asked for and refused (or unsupported); the reason is in `detail`


@dataclass(frozen=True, slots=True)
class ItemReport:
    """The outcome of one real-time setup item."""

    name: str
    outcome: Outcome
    detail: str

    def __str__(self) -> str:
        return f"{self.name}: {self.outcome} ({self.detail})"


@dataclass(frozen=True, slots=True)
class _Saved:
    """What setup changed and how to put it back (None: not changed)."""

    native_thread_id: int
    thread_ident: int
    scheduler: tuple[int, int] | None = None  # (policy, priority)
    affinity: frozenset[int] | None = None
    memory_locked: bool = False
    switch_interval_s: float | None = None
    timer_slack_ns: int | None = None


@dataclass(frozen=True, slots=True)
class RealtimeReport:
    """What `setup_realtime` got, item by item, and a one-line summary for humans."""

    scheduler: ItemReport
    affinity: ItemReport
    memory_lock: ItemReport
    switch_interval: ItemReport
    timer_slack: ItemReport
    summary: str
    saved: _Saved = field(repr=False, compare=False)

    @property
    def items(self) -> tuple[ItemReport, ...]:
        return (
            self.scheduler,
            self.affinity,
            self.memory_lock,
            self.switch_interval,
            self.timer_slack,
        )

    @property
    def fifo(self) -> bool:
        """True when SCHED_FIFO was granted (the loop will spin before its deadlines)."""
        return self.scheduler.outcome is Outcome.GRANTED

    def as_dict(self) -> dict[str, Any]:
        """Plain data for a JSON status payload."""
        out: dict[str, Any] = {
            item.name: {"outcome": str(item.outcome), "detail": item.detail} for item in self.items
        }
        out["summary"] = self.summary
        return out


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _os_error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.errno is not None:
        name = errno.errorcode.get(exc.errno, str(exc.errno))
        return f"{name}: {exc.strerror or os.strerror(exc.errno)}"
    if isinstance(exc, AttributeError):
        return "not supported on this platform"
    return f"{type(exc).__name__}: {exc}"


def _errno_error(what: str) -> OSError:
    code = ctypes.get_errno()
    return OSError(code, os.strerror(code), what)


def current_policy() -> int:
    """The calling thread's scheduling policy, without the reset-on-fork flag."""
    return os.sched_getscheduler(0) & ~_RESET_ON_FORK


def under_sched_fifo() -> bool:
    """True when the calling thread runs under SCHED_FIFO (False where unsupported)."""
    try:
        return current_policy() == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


def _setup_scheduler(priority: int) -> tuple[ItemReport, tuple[int, int] | None]:
    name = "sched_fifo"
    if priority == 0:
        return ItemReport(name, Outcome.SKIPPED, "priority 0: normal scheduling"), None
    try:
        previous = (current_policy(), os.sched_getparam(0).sched_priority)
        param = os.sched_param(priority)
        try:
            # Threads started later (zenoh's, python-can's) do not inherit the policy.
            os.sched_setscheduler(0, os.SCHED_FIFO | _RESET_ON_FORK, param)
            flag = ", reset on fork"
        except OSError as exc:
            if exc.errno != errno.EINVAL:
                raise
            os.sched_setscheduler(0, os.SCHED_FIFO, param)
            flag = ""
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("SCHED_FIFO priority %d refused (%s): normal scheduling", priority, reason)
        return ItemReport(name, Outcome.FAILED, f"{reason}; normal scheduling"), None
    return ItemReport(name, Outcome.GRANTED, f"priority {priority}{flag}"), previous


def _setup_affinity(cpu: int) -> tuple[ItemReport, frozenset[int] | None]:
    name = "affinity"
    if cpu == -1:
        return ItemReport(name, Outcome.SKIPPED, "cpu -1: left alone"), None
    try:
        previous = frozenset(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("CPU affinity %d refused (%s): left alone", cpu, reason)
        return ItemReport(name, Outcome.FAILED, f"cpu {cpu}: {reason}"), None
    return ItemReport(name, Outcome.GRANTED, f"cpu {cpu}"), previous


def _setup_memory_lock(lock_memory: bool) -> tuple[ItemReport, bool]:
    name = "mlockall"
    if not lock_memory:
        return ItemReport(name, Outcome.SKIPPED, "lock_memory false"), False
    try:
        libc = _libc()
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            raise _errno_error("mlockall")
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("mlockall refused (%s): memory may page", reason)
        return ItemReport(name, Outcome.FAILED, reason), False
    return ItemReport(name, Outcome.GRANTED, "current and future pages locked"), True


def _setup_switch_interval(interval_s: float) -> tuple[ItemReport, float | None]:
    name = "switch_interval"
    try:
        previous = sys.getswitchinterval()
        sys.setswitchinterval(interval_s)
        got = sys.getswitchinterval()
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("sys.setswitchinterval(%g) refused (%s)", interval_s, reason)
        return ItemReport(name, Outcome.FAILED, reason), None
    return ItemReport(name, Outcome.GRANTED, f"{got * 1e6:g} us"), previous


def _setup_timer_slack() -> tuple[ItemReport, int | None]:
    name = "timer_slack"
    try:
        libc = _libc()
        previous = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if previous < 0:
            raise _errno_error("prctl(PR_GET_TIMERSLACK)")
        if libc.prctl(_PR_SET_TIMERSLACK, _TIMER_SLACK_NS, 0, 0, 0) != 0:
            raise _errno_error("prctl(PR_SET_TIMERSLACK)")
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("timer slack %d ns refused (%s)", _TIMER_SLACK_NS, reason)
        return ItemReport(name, Outcome.FAILED, reason), None
    return ItemReport(name, Outcome.GRANTED, f"{_TIMER_SLACK_NS} ns (was {previous} ns)"), previous


def _summary(items: tuple[ItemReport, ...], config: RealtimeConfig) -> str:
    scheduler, affinity, memory, switch, slack = items
    parts = []
    if scheduler.outcome is Outcome.GRANTED:
        parts.append(f"SCHED_FIFO {config.priority}")
    elif scheduler.outcome is Outcome.SKIPPED:
        parts.append("normal scheduling (not asked)")
    else:
        parts.append(f"normal scheduling (SCHED_FIFO {config.priority} refused)")
    parts.append(
        {
            Outcome.GRANTED: f"cpu {config.cpu}",
            Outcome.SKIPPED: "any cpu",
            Outcome.FAILED: f"any cpu (cpu {config.cpu} refused)",
        }[affinity.outcome]
    )
    parts.append(
        {
            Outcome.GRANTED: "memory locked",
            Outcome.SKIPPED: "memory not locked",
            Outcome.FAILED: "memory not locked (refused)",
        }[memory.outcome]
    )
    if switch.outcome is Outcome.GRANTED:
        parts.append(f"switch interval {switch.detail}")
    else:
        parts.append("switch interval unchanged (refused)")
    if slack.outcome is Outcome.GRANTED:
        parts.append(f"timer slack {_TIMER_SLACK_NS} ns")
    else:
        parts.append("timer slack unchanged (refused)")
    return "realtime: " + ", ".join(parts)


def setup_realtime(config: RealtimeConfig) -> RealtimeReport:
    """Ask for each real-time item the configuration wants; report what was granted.

    Never raises: every refusal is caught, logged once and reported. Thread-scoped items
    (scheduler, affinity, timer slack) apply to the calling thread: call this from the
    loop's thread, after warm-up allocations if memory is locked.
    """
    # The slack first: Linux keeps none for real-time threads, and the value to restore
    # is the one the thread had under normal scheduling.
    slack, saved_slack = _setup_timer_slack()
    scheduler, saved_scheduler = _setup_scheduler(config.priority)
    affinity, saved_affinity = _setup_affinity(config.cpu)
    memory, locked = _setup_memory_lock(config.lock_memory)
    switch, saved_switch = _setup_switch_interval(config.switch_interval_s)
    items = (scheduler, affinity, memory, switch, slack)
    saved = _Saved(
        native_thread_id=threading.get_native_id(),
        thread_ident=threading.get_ident(),
        scheduler=saved_scheduler,
        affinity=saved_affinity,
        memory_locked=locked,
        switch_interval_s=saved_switch,
        timer_slack_ns=saved_slack,
    )
    report = RealtimeReport(*items, summary=_summary(items, config), saved=saved)
    logger.info("%s", report.summary)
    return report


def freeze_gc() -> None:
    """After warm-up: collect once, move every object to the permanent generation, and
    stop the cyclic collector, so that no collection pause lands inside a cycle."""
    gc.collect()
    gc.freeze()
    gc.disable()


def unfreeze_gc() -> None:
    """Undo `freeze_gc`: frozen objects become collectable again and the collector runs."""
    gc.unfreeze()
    gc.enable()


def restore(report: RealtimeReport) -> None:
    """Undo what `setup_realtime` (and `freeze_gc`) did, as far as it can; never raises.

    The scheduler and the affinity are put back on the thread that asked for them (by its
    native id, so this may run on another thread while that one is alive); the timer slack
    only when called from that thread (it dies with the thread anyway).
    """
    saved = report.saved
    tid = 0 if saved.thread_ident == threading.get_ident() else saved.native_thread_id
    steps: list[tuple[str, Callable[[], None]]] = []
    if saved.scheduler is not None:
        policy, priority = saved.scheduler
        steps.append(
            ("scheduler", lambda: os.sched_setscheduler(tid, policy, os.sched_param(priority)))
        )
    if saved.affinity is not None:
        affinity = saved.affinity
        steps.append(("affinity", lambda: os.sched_setaffinity(tid, affinity)))
    if saved.memory_locked:

        def unlock() -> None:
            if _libc().munlockall() != 0:
                raise _errno_error("munlockall")

        steps.append(("mlockall", unlock))
    if saved.switch_interval_s is not None:
        interval = saved.switch_interval_s
        steps.append(("switch_interval", lambda: sys.setswitchinterval(interval)))
    if saved.timer_slack_ns is not None and tid == 0:
        slack_ns = saved.timer_slack_ns

        def reset_slack() -> None:
            if _libc().prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0) != 0:
                raise _errno_error("prctl(PR_SET_TIMERSLACK)")

        steps.append(("timer_slack", reset_slack))
    steps.append(("gc", unfreeze_gc))
    for name, step in steps:
        try:
            step()
        except Exception as exc:
            logger.warning("could not restore %s: %s", name, _os_error_text(exc))


# --------------------------------------------------------------------------- statistics


class LogHistogram:
    """Counts of non-negative integers (nanoseconds) in log-spaced buckets.

    Values below 128 have a bucket each (exact); above, every octave [2^e, 2^(e+1)) is
    split into 64 equal buckets, so a bucket is at most 1/64 of its lower bound wide.
    `quantile(q)` finds the bucket of the order statistic of rank ceil(q * n) (numpy's
    `method="inverted_cdf"`) and returns the middle of its integer range, clamped to the
    exact maximum seen (which q = 1 returns): the error is below 1/128 of the value
    (0.8 %), and values below 128 ns are exact. Negative values count as 0. Adding is a
    few integer operations and an array increment (about 0.5 us, so `TimingStats.record`
    costs about 1 us a cycle); memory is fixed (3776 int64 counts, preallocated);
    `quantiles` costs about 20 us.
    """

    SUB_BITS = 6
    SUB = 1 << SUB_BITS
    EXACT_BELOW = 2 * SUB
    BUCKETS = (64 - SUB_BITS) * SUB + SUB  # covers every 64-bit value

    __slots__ = ("count", "counts", "max", "total")

    def __init__(self) -> None:
        self.counts = np.zeros(self.BUCKETS, dtype=np.int64)
        self.count = 0
        self.total = 0
        self.max = 0

    def reset(self) -> None:
        self.counts.fill(0)
        self.count = 0
        self.total = 0
        self.max = 0

    @classmethod
    def bucket(cls, value: int) -> int:
        if value < cls.EXACT_BELOW:
            return value
        shift = value.bit_length() - cls.SUB_BITS - 1
        return ((shift + 1) << cls.SUB_BITS) | ((value >> shift) & (cls.SUB - 1))

    @classmethod
    def bucket_range(cls, index: int) -> tuple[int, int]:
        """The integers [low, high] that fall in bucket `index`."""
        if index < cls.EXACT_BELOW:
            return index, index
        shift = (index >> cls.SUB_BITS) - 1
        low = (cls.SUB | (index & (cls.SUB - 1))) << shift
        return low, low + (1 << shift) - 1

    def add(self, value: int) -> None:
        if value < 0:
            value = 0
        if value < self.EXACT_BELOW:
            index = value
        else:
            shift = value.bit_length() - self.SUB_BITS - 1
            index = ((shift + 1) << self.SUB_BITS) | ((value >> shift) & (self.SUB - 1))
        self.counts[index] += 1
        if value > self.max:
            self.max = value
        self.count += 1
        self.total += value

    def quantiles(self, qs: tuple[float, ...]) -> tuple[float, ...]:
        """Values at the quantiles `qs` (fractions in [0, 1]); NaN when empty."""
        if self.count == 0:
            return tuple(math.nan for _ in qs)
        cumulative = np.cumsum(self.counts)
        out = []
        for q in qs:
            rank = max(1, math.ceil(q * self.count - 1e-9))
            if rank >= self.count:
                out.append(float(self.max))
                continue
            index = int(np.searchsorted(cumulative, rank, side="left"))
            low, high = self.bucket_range(index)
            value = (low + high) / 2
            out.append(float(min(value, self.max)))
        return tuple(out)

    def quantile(self, q: float) -> float:
        return self.quantiles((q,))[0]


@dataclass(frozen=True, slots=True)
class Distribution:
    """Percentiles of one timing quantity, in microseconds (NaN when nothing recorded)."""

    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    mean_us: float

    def line(self) -> str:
        return (
            f"p50 {self.p50_us:.1f} p99 {self.p99_us:.1f} "
            f"p99.9 {self.p999_us:.1f} max {self.max_us:.1f} us"
        )


@dataclass(frozen=True, slots=True)
class TimingSnapshot:
    """The loop's timing so far: for status lines, telemetry and benchmark summaries."""

    cycles: int  # cycles run
    misses: int  # deadlines skipped
    longest_miss_run: int  # most deadlines skipped in a row
    lateness: Distribution  # wake time - deadline
    compute: Distribution  # cycle end - cycle start

    def line(self) -> str:
        """One human line, e.g. for `rigctl status` and the live status line."""
        return (
            f"{self.cycles} cycles, {self.misses} missed (longest run {self.longest_miss_run}); "
            f"lateness {self.lateness.line()}; compute {self.compute.line()}"
        )

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON (NaN, i.e. nothing recorded yet, becomes None)."""

        def clean(value: Any) -> Any:
            if isinstance(value, dict):
                return {key: clean(item) for key, item in value.items()}
            if isinstance(value, float) and math.isnan(value):
                return None
            return value

        return clean(dataclasses.asdict(self))


_QUANTILES = (0.5, 0.99, 0.999)


class TimingStats:
    """Running statistics of a rate loop: lateness and compute histograms, miss counts.

    Written by the loop's thread (`record`, `record_missed`); `snapshot` is cheap (tens of
    microseconds) and may be taken from the loop or, racily but harmlessly, from a status
    thread. Whole-run statistics (since construction or `reset`).
    """

    __slots__ = ("_compute", "_lateness", "_miss_run", "longest_miss_run", "misses")

    def __init__(self) -> None:
        self._lateness = LogHistogram()
        self._compute = LogHistogram()
        self.misses = 0
        self.longest_miss_run = 0
        self._miss_run = 0

    def reset(self) -> None:
        self._lateness.reset()
        self._compute.reset()
        self.misses = 0
        self.longest_miss_run = 0
        self._miss_run = 0

    @property
    def cycles(self) -> int:
        return self._lateness.count

    def record(self, lateness_ns: int, compute_ns: int) -> None:
        """One cycle ran: it woke `lateness_ns` after its deadline and took `compute_ns`."""
        self._lateness.add(lateness_ns)
        self._compute.add(compute_ns)
        self._miss_run = 0

    def record_missed(self, count: int = 1) -> None:
        """`count` consecutive deadlines were skipped."""
        self.misses += count
        self._miss_run += count
        if self._miss_run > self.longest_miss_run:
            self.longest_miss_run = self._miss_run

    @staticmethod
    def _distribution(histogram: LogHistogram) -> Distribution:
        p50, p99, p999 = histogram.quantiles(_QUANTILES)
        if histogram.count:
            top, mean = float(histogram.max), histogram.total / histogram.count
        else:
            top = mean = math.nan
        return Distribution(p50 / 1e3, p99 / 1e3, p999 / 1e3, top / 1e3, mean / 1e3)

    def snapshot(self) -> TimingSnapshot:
        return TimingSnapshot(
            cycles=self.cycles,
            misses=self.misses,
            longest_miss_run=self.longest_miss_run,
            lateness=self._distribution(self._lateness),
            compute=self._distribution(self._compute),
        )


# --------------------------------------------------------------------------- the loop


@dataclass(frozen=True, slots=True)
class CycleFailure:
    """The exception that stopped the loop, and the cycle it came from."""

    k: int
    t_s: float
    exception: BaseException


class RateLoop:
    """Calls `cycle(t_s, k)` at `rate_hz` on absolute deadlines of the monotonic clock.

    Deadline k is `t0 + floor(k * period_ns)` with `t0` the clock at `run()` and the
    period kept as an exact fraction of nanoseconds (rate_hz rounded to a fraction with
    denominator at most 10^6), so the schedule never drifts. `t_s = k / rate_hz` is the
    cycle's nominal time since t0; the controller takes its time from there, never from
    the clock. The loop sleeps until the deadline; under SCHED_FIFO it sleeps until
    `spin_margin_s` before it and spins the rest (`spin=None`: decided by the calling
    thread's policy when `run` starts). If the loop gets to deadline k after deadline
    k+1 has passed (a long cycle, a long sleep), it skips to the first deadline still
    in the future and counts every deadline skipped; it never runs catch-up cycles.

    `clock_ns` and `sleep` are injectable for tests (a fake clock, a fake sleep that
    advances it). After `warm_up_cycles` cycles, `freeze_gc()` is called if
    `freeze_gc_after_warm_up`, and the statistics restart if `reset_stats_after_warm_up`
    (deadlines passed meanwhile are then skipped without being counted).

    An exception from `cycle` stops the loop; it is recorded (`failure`, the statistics,
    a log line) and re-raised by `run`.
    """

    def __init__(
        self,
        cycle: Cycle,
        rate_hz: float,
        *,
        spin_margin_s: float = 2e-4,
        spin: bool | None = None,
        warm_up_cycles: int = 0,
        freeze_gc_after_warm_up: bool = False,
        reset_stats_after_warm_up: bool = False,
        stats: TimingStats | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], object] = time.sleep,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        if spin_margin_s < 0:
            raise ValueError(f"spin_margin_s must be non-negative, got {spin_margin_s!r}")
        self.cycle = cycle
        self.rate_hz = float(rate_hz)
        self.period_ns = Fraction(1_000_000_000) / Fraction(rate_hz).limit_denominator(10**6)
        self.spin_margin_s = spin_margin_s
        self.spin = spin
        self.warm_up_cycles = warm_up_cycles
        self.freeze_gc_after_warm_up = freeze_gc_after_warm_up
        self.reset_stats_after_warm_up = reset_stats_after_warm_up
        self.stats = stats if stats is not None else TimingStats()
        self.clock_ns = clock_ns
        self.sleep = sleep
        self.failure: CycleFailure | None = None
        self.spinning = False  # what the last `run` decided
        self.t0_ns: int | None = None
        self.k = 0  # the next deadline's index

    @classmethod
    def from_config(cls, cycle: Cycle, controller: ControllerConfig, **kwargs: Any) -> RateLoop:
        """The loop at the configured rate and spin margin."""
        kwargs.setdefault("spin_margin_s", controller.realtime.spin_margin_s)
        return cls(cycle, controller.rate_hz, **kwargs)

    def deadline_ns(self, k: int) -> int:
        """Deadline k of the current (or last) run, on the monotonic clock."""
        if self.t0_ns is None:
            raise RuntimeError("the loop has not run")
        return self.t0_ns + (k * self.period_ns.numerator) // self.period_ns.denominator

    def snapshot(self) -> TimingSnapshot:
        return self.stats.snapshot()

    def run(
        self, duration_s: float | None = None, stop: threading.Event | None = None
    ) -> TimingSnapshot:
        """Run until `duration_s` has passed (no deadline at or after t0 + duration runs),
        `stop` is set (seen at the next deadline), or `cycle` raises (re-raised here).
        Both None: run until `cycle` raises. Returns the statistics."""
        clock = self.clock_ns
        sleep = self.sleep
        cycle = self.cycle
        stats = self.stats
        rate_hz = self.rate_hz
        num, den = self.period_ns.numerator, self.period_ns.denominator
        spin = under_sched_fifo() if self.spin is None else self.spin
        self.spinning = spin
        margin_ns = round(self.spin_margin_s * 1e9) if spin else 0
        warm_up_left = self.warm_up_cycles
        self.failure = None

        t0 = clock()
        self.t0_ns = t0
        end_ns = None if duration_s is None else t0 + round(duration_s * 1e9)
        k = 0
        deadline = t0
        while True:
            self.k = k
            if end_ns is not None and deadline >= end_ns:
                break
            if stop is not None and stop.is_set():
                break
            now = clock()
            if now < deadline:
                if spin:
                    wake_ns = deadline - margin_ns
                    if now < wake_ns:
                        sleep((wake_ns - now) * 1e-9)
                    now = clock()
                    while now < deadline:
                        now = clock()
                else:
                    sleep((deadline - now) * 1e-9)
                    now = clock()
            next_deadline = t0 + ((k + 1) * num) // den
            if now >= next_deadline:
                # Too late for deadline k: skip to the first deadline after now. Only
                # deadlines of the run count as missed, not those past its end.
                j = -(-(now - t0 + 1) * den // num)
                last = j if end_ns is None else min(j, -(-(end_ns - t0) * den // num))
                stats.record_missed(max(last - k, 0))
                k = j
                deadline = t0 + (k * num) // den
                continue
            t_s = k / rate_hz
            try:
                cycle(t_s, k)
            except BaseException as exc:
                stats.record(now - deadline, clock() - now)
                self.failure = CycleFailure(k, t_s, exc)
                logger.error("cycle %d (t = %.6f s) raised %r: the loop stops", k, t_s, exc)
                raise
            stats.record(now - deadline, clock() - now)
            k += 1
            deadline = next_deadline
            if warm_up_left > 0:
                warm_up_left -= 1
                if warm_up_left == 0:
                    if self.freeze_gc_after_warm_up:
                        freeze_gc()
                    if self.reset_stats_after_warm_up:
                        stats.reset()
                        # Skip, uncounted, the deadlines the warm-up's end took.
                        j = max(k, -(-(clock() - t0 + 1) * den // num))
                        k = j
                        deadline = t0 + (k * num) // den
        return stats.snapshot()


# --------------------------------------------------------------------------- benchmark


def empty_cycle(t_s: float, k: int) -> None:
    """No work: the baseline of the loop's own cost and the machine's wake-up jitter."""


def measure_loop(
    cycle: Cycle,
    rate_hz: float,
    duration_s: float,
    realtime_config: RealtimeConfig,
    *,
    warm_up_cycles: int = 100,
    freeze_gc_first: bool = True,
) -> TimingSnapshot:
    """Run `cycle` in a `RateLoop` for `duration_s` in the calling thread, under
    `setup_realtime(realtime_config)` (restored afterwards), and return the timing of
    the cycles after the first `warm_up_cycles`.

    The gc is frozen before the first deadline, as `rigctl run` does: collecting a
    large heap takes tens of milliseconds, which must not land inside the loop."""
    report = setup_realtime(realtime_config)
    try:
        if freeze_gc_first:
            freeze_gc()
        loop = RateLoop(
            cycle,
            rate_hz,
            spin_margin_s=realtime_config.spin_margin_s,
            warm_up_cycles=warm_up_cycles,
            reset_stats_after_warm_up=warm_up_cycles > 0,
        )
        duration = duration_s + warm_up_cycles / rate_hz
        return loop.run(duration_s=duration)
    finally:
        restore(report)
