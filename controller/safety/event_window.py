"""A sliding-window event count (the E2E and bus error limits)."""

from __future__ import annotations

import math

__all__ = ["EventWindow"]


class EventWindow:
    """Whether more than `limit` events fell within the last `window_s` seconds.

    Keeps the times of the last limit + 1 events in a ring: the oldest of them is the
    (limit + 1)-th most recent, and the limit is exceeded while it is younger than the
    window. Adding n events costs n list stores; the test is one subtraction.
    """

    __slots__ = ("_next", "_ring", "limit", "window_s")

    def __init__(self, limit: int, window_s: float) -> None:
        self.limit = limit
        self.window_s = window_s
        self._ring = [-math.inf] * (limit + 1)
        self._next = 0

    def add(self, t_s: float, count: int) -> None:
        ring = self._ring
        size = len(ring)
        i = self._next
        for _ in range(count if count < size else size):
            ring[i] = t_s
            i = (i + 1) % size
        self._next = i

    def exceeded(self, t_s: float) -> bool:
        return t_s - self._ring[self._next] < self.window_s

    def span_s(self, t_s: float) -> float:
        """The time the last limit + 1 events took (inf when there were fewer)."""
        return t_s - self._ring[self._next]
