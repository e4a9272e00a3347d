"""Alive-counter supervision, separate from decoding (which is stateless):
`next_counter`, `check_counter`, `CounterMonitor`."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping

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
# the outcomes with no frame lost, made once (a check returns them, not a new tuple)
_OK_RESULT, _FIRST_RESULT, _REPEATED_RESULT = (_OK, 0), (_FIRST, 0), (_REPEATED, 0)


class CounterMonitor:
    """Last counter and outcome counts per stream (e.g. per arbitration id).

    `check` runs for every protected frame a cycle reads, so each stream's state is one
    list (last counter, then the outcomes' counts: an Enum key would cost a Python-level
    hash per use), and `checker` hands a loop the check of one stream bound to it, with
    no lookup by the stream's name per frame.
    """

    def __init__(self, modulus: int = COUNTER_MODULUS) -> None:
        self.modulus = modulus
        # stream -> [last counter or None, OK, FIRST, REPEATED, SKIPPED outcomes, frames
        # lost when SKIPPED]; a list is never replaced (a checker holds it)
        self._state: dict[Hashable, list] = {}
        self._checkers: dict[Hashable, Callable[[int], tuple[CounterCheck, int]]] = {}

    def checker(self, stream: Hashable) -> Callable[[int], tuple[CounterCheck, int]]:
        """`check` bound to `stream`: ``checker(stream)(counter) == check(stream, counter)``.

        The comparison is `check_counter`'s, written out (a call per frame saved; the
        tests hold the two equal over every pair of counters)."""
        found = self._checkers.get(stream)
        if found is not None:
            return found
        state = self._state.setdefault(stream, [None, 0, 0, 0, 0, 0])
        modulus = self.modulus

        def check(counter: int) -> tuple[CounterCheck, int]:
            previous = state[0]
            state[0] = counter
            if previous is None:
                state[2] += 1
                return _FIRST_RESULT
            delta = (counter - previous) % modulus
            if delta == 1:
                state[1] += 1
                return _OK_RESULT
            if delta == 0:
                state[3] += 1
                return _REPEATED_RESULT
            state[4] += 1
            state[5] += delta - 1
            return _SKIPPED, delta - 1

        self._checkers[stream] = check
        return check

    def tally(self, stream: Hashable) -> list:
        """The stream's state as `checker` keeps it, for a reader that checks counters
        inline (the bus I/O's read: a call per frame saved): ``[last counter or None,
        OK, FIRST, REPEATED, SKIPPED outcomes, frames lost when SKIPPED]``, the same
        list for the stream's life (never replaced); `check_counter`'s comparison is
        what the reader must do with it (its tests hold it to `check`)."""
        self.checker(stream)
        return self._state[stream]

    def check(self, stream: Hashable, counter: int) -> tuple[CounterCheck, int]:
        """`check_counter` against the stream's last counter, then remember `counter`."""
        found = self._checkers.get(stream)
        if found is None:
            found = self.checker(stream)
        return found(counter)

    def last(self, stream: Hashable) -> int | None:
        state = self._state.get(stream)
        return state[0] if state is not None else None

    def counts(self, stream: Hashable) -> Mapping[CounterCheck, int]:
        """How often each outcome occurred on the stream (all zero if never seen)."""
        state = self._state.get(stream) or [None, 0, 0, 0, 0]
        return dict(zip((_OK, _FIRST, _REPEATED, _SKIPPED), state[1:5], strict=True))

    def skipped(self, stream: Hashable) -> int:
        """Frames lost on the stream, summed over all SKIPPED outcomes."""
        state = self._state.get(stream)
        return state[5] if state is not None else 0

    def forget(self, stream: Hashable | None = None) -> None:
        """Drop the last counter (of one stream, or all), e.g. after a node reboots:
        the next frame is FIRST. Counts are kept."""
        states = self._state.values() if stream is None else [self._state.get(stream)]
        for state in states:
            if state is not None:
                state[0] = None
