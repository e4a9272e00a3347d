"""Alive-counter supervision, separate from decoding (which is stateless):
`next_counter`, `check_counter`, `CounterMonitor`."""

from __future__ import annotations

from collections.abc import Hashable, Mapping

from rig.protocol.messages import COUNTER_MODULUS, CounterCheck

# --- alive counters


def next_counter(counter: int, modulus: int = COUNTER_MODULUS) -> int:
    """The counter value after `counter`: 15 -> 0 for the 4-bit alive counters."""
    return (counter + 1) % modulus


def check_counter(
    previous: int | None, current: int, modulus: int = COUNTER_MODULUS
) -> tuple[CounterCheck, int]:
    """Compare a received counter with the previous one on the same stream.

    Returns the outcome and the number of frames lost in between (non-zero only for
    SKIPPED). A counter that went backwards is indistinguishable from one that skipped
    modulus - 1 frames or fewer, and is reported as SKIPPED, as AUTOSAR does.
    """
    if previous is None:
        return CounterCheck.FIRST, 0
    delta = (current - previous) % modulus
    if delta == 1:
        return CounterCheck.OK, 0
    if delta == 0:
        return CounterCheck.REPEATED, 0
    return CounterCheck.SKIPPED, delta - 1


class CounterMonitor:
    """Last counter and outcome counts per stream (e.g. per arbitration id)."""

    def __init__(self, modulus: int = COUNTER_MODULUS) -> None:
        self.modulus = modulus
        self._last: dict[Hashable, int] = {}
        self._counts: dict[Hashable, dict[CounterCheck, int]] = {}
        self._skipped: dict[Hashable, int] = {}

    def check(self, stream: Hashable, counter: int) -> tuple[CounterCheck, int]:
        """`check_counter` against the stream's last counter, then remember `counter`."""
        result = check_counter(self._last.get(stream), counter, self.modulus)
        self._last[stream] = counter
        counts = self._counts.get(stream)
        if counts is None:
            counts = self._counts[stream] = dict.fromkeys(CounterCheck, 0)
            self._skipped[stream] = 0
        counts[result[0]] += 1
        self._skipped[stream] += result[1]
        return result

    def last(self, stream: Hashable) -> int | None:
        return self._last.get(stream)

    def counts(self, stream: Hashable) -> Mapping[CounterCheck, int]:
        """How often each outcome occurred on the stream (all zero if never seen)."""
        return dict(self._counts.get(stream) or dict.fromkeys(CounterCheck, 0))

    def skipped(self, stream: Hashable) -> int:
        """Frames lost on the stream, summed over all SKIPPED outcomes."""
        return self._skipped.get(stream, 0)

    def forget(self, stream: Hashable | None = None) -> None:
        """Drop the last counter (of one stream, or all), e.g. after a node reboots:
        the next frame is FIRST. Counts are kept."""
        if stream is None:
            self._last.clear()
        else:
            self._last.pop(stream, None)
