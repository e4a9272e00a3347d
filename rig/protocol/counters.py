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


_OK, _FIRST, _REPEATED, _SKIPPED = (
    CounterCheck.OK,
    CounterCheck.FIRST,
    CounterCheck.REPEATED,
    CounterCheck.SKIPPED,
)
if list(CounterCheck) != [_OK, _FIRST, _REPEATED, _SKIPPED]:
    raise ValueError("CounterMonitor's tally lists CounterCheck's outcomes; update it")


class CounterMonitor:
    """Last counter and outcome counts per stream (e.g. per arbitration id).

    `check` runs for every protected frame a cycle reads, so the counts are kept in a
    list per stream, picked by identity: an Enum key would cost a Python-level hash
    per use (about 0.25 us; two per count).
    """

    def __init__(self, modulus: int = COUNTER_MODULUS) -> None:
        self.modulus = modulus
        self._last: dict[Hashable, int] = {}
        # stream -> [OK, FIRST, REPEATED, SKIPPED outcomes, frames lost when SKIPPED]
        self._tally: dict[Hashable, list[int]] = {}

    def check(self, stream: Hashable, counter: int) -> tuple[CounterCheck, int]:
        """`check_counter` against the stream's last counter, then remember `counter`."""
        last = self._last
        result = check_counter(last.get(stream), counter, self.modulus)
        last[stream] = counter
        tally = self._tally.get(stream)
        if tally is None:
            tally = self._tally[stream] = [0, 0, 0, 0, 0]
        outcome = result[0]
        if outcome is _OK:
            tally[0] += 1
        elif outcome is _FIRST:
            tally[1] += 1
        elif outcome is _REPEATED:
            tally[2] += 1
        else:
            tally[3] += 1
            tally[4] += result[1]
        return result

    def last(self, stream: Hashable) -> int | None:
        return self._last.get(stream)

    def counts(self, stream: Hashable) -> Mapping[CounterCheck, int]:
        """How often each outcome occurred on the stream (all zero if never seen)."""
        tally = self._tally.get(stream) or [0, 0, 0, 0]
        return dict(zip((_OK, _FIRST, _REPEATED, _SKIPPED), tally[:4], strict=True))

    def skipped(self, stream: Hashable) -> int:
        """Frames lost on the stream, summed over all SKIPPED outcomes."""
        tally = self._tally.get(stream)
        return tally[4] if tally is not None else 0

    def forget(self, stream: Hashable | None = None) -> None:
        """Drop the last counter (of one stream, or all), e.g. after a node reboots:
        the next frame is FIRST. Counts are kept."""
        if stream is None:
            self._last.clear()
        else:
            self._last.pop(stream, None)
