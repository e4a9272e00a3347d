"""The rate loop's timing statistics: wake lateness and compute time per cycle.

`TimingStats` keeps them in log-spaced histograms (a few hundred nanoseconds per
sample, no memory growth) and gives percentiles to within 1/128 of the value
(`LogHistogram`); `TimingSnapshot` is what it has so far, for status lines, telemetry
and benchmark summaries.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np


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
