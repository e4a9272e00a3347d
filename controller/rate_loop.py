"""The fixed-rate loop: `RateLoop` calls `cycle(t_s, k)` on absolute deadlines.

The deadlines are `t0 + k * period` of CLOCK_MONOTONIC (`time.monotonic_ns`), so the
schedule never drifts; a deadline that has already passed when the loop gets there is
skipped and counted, never made up. Its timing goes to a `TimingStats`
(controller/timing.py); the OS setup it runs under is controller/os_realtime.py's.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Protocol

from controller.os_realtime import freeze_gc, under_sched_fifo
from controller.timing import TimingSnapshot, TimingStats
from rig.config import ControllerConfig

logger = logging.getLogger(__name__)

Cycle = Callable[[float, int], None]


class StopRequest(Protocol):
    """What `RateLoop.run` polls at each deadline to know that the run should end: a
    `threading.Event`, or a flag of the caller's that a signal handler sets without
    taking a lock (`rigctl run`'s). Only polled, never waited on."""

    def is_set(self) -> bool: ...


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
    (deadlines passed meanwhile are then skipped without being counted, and the run's
    end moves on by as much: its statistics cover the deadlines it was asked for).

    An exception from `cycle` stops the loop; it is recorded (`failure`, the statistics,
    a log line) and re-raised by `run`.
    """

    def __init__(
        self,
        cycle: Cycle,
        rate_hz: float,
        *,
        spin_margin_s: float,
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
        self, duration_s: float | None = None, stop: StopRequest | None = None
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
                        # Skip, uncounted, the deadlines the warm-up's end took (a gc
                        # freeze: ~190 ms once on a busy host), and end that much later:
                        # the statistics cover as many deadlines as the run was asked for
                        j = max(k, -(-(clock() - t0 + 1) * den // num))
                        if end_ns is not None:
                            end_ns += (t0 + (j * num) // den) - deadline
                        k = j
                        deadline = t0 + (k * num) // den
        return stats.snapshot()
