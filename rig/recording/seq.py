"""Sequence numbers of the state samples: the runs, gaps and restarts they show
(`SeqCounter`, `count_seq`, `SeqReport`)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

# --- sequence numbers ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SeqRun:
    """The samples of one controller run (between restarts). missing: seqs not received
    between first and last, in `gaps` separate holes."""

    first: int
    last: int
    samples: int
    missing: int
    gaps: int


@dataclass(frozen=True, slots=True)
class SeqReport:
    """What the seqs of a recording's state samples say. runs: one per controller run
    seen, in order (more than one: the controller restarted); duplicates: samples with
    the seq of the one before."""

    samples: int = 0
    runs: tuple[SeqRun, ...] = ()
    duplicates: int = 0

    @property
    def first(self) -> int | None:
        return self.runs[0].first if self.runs else None

    @property
    def last(self) -> int | None:
        return self.runs[-1].last if self.runs else None

    @property
    def missing(self) -> int:
        return sum(r.missing for r in self.runs)

    @property
    def gaps(self) -> int:
        return sum(r.gaps for r in self.runs)

    @property
    def restarts(self) -> int:
        return max(len(self.runs) - 1, 0)


class SeqCounter:
    """Counts gaps in a stream of state seqs, one seq at a time (`add`), cheaply.

    A seq one above the last is the normal case; higher leaves a gap of the seqs in
    between; equal is a duplicate; lower is a controller restart (its seq starts again
    from 1; the first samples of the new run may have been lost while Zenoh
    reconnected, so any step back counts as a restart, never as a gap). The first seq of
    a run may be anything: a recording starts wherever the controller was.
    """

    __slots__ = ("_duplicates", "_first", "_gaps", "_last", "_missing", "_runs", "_samples")

    def __init__(self) -> None:
        self._runs: list[SeqRun] = []
        self._first: int | None = None
        self._last = 0
        self._samples = 0
        self._missing = 0
        self._gaps = 0
        self._duplicates = 0

    def add(self, seq: int) -> None:
        last = self._last
        if self._first is not None and seq == last + 1:
            self._last = seq
            self._samples += 1
            return
        if self._first is None:
            self._start(seq)
        elif seq > last:
            self._missing += seq - last - 1
            self._gaps += 1
            self._last = seq
            self._samples += 1
        elif seq == last:
            self._duplicates += 1
        else:
            self._close_run()
            self._start(seq)

    def _start(self, seq: int) -> None:
        self._first = self._last = seq
        self._samples = 1
        self._missing = self._gaps = 0

    def _close_run(self) -> None:
        if self._first is not None:
            self._runs.append(
                SeqRun(self._first, self._last, self._samples, self._missing, self._gaps)
            )

    @property
    def missing(self) -> int:
        return sum(r.missing for r in self._runs) + self._missing

    @property
    def gaps(self) -> int:
        return sum(r.gaps for r in self._runs) + self._gaps

    @property
    def restarts(self) -> int:
        return len(self._runs)

    def report(self) -> SeqReport:
        runs = list(self._runs)
        if self._first is not None:
            runs.append(SeqRun(self._first, self._last, self._samples, self._missing, self._gaps))
        return SeqReport(sum(r.samples for r in runs), tuple(runs), self._duplicates)


def count_seq(seqs: Iterable[int]) -> SeqReport:
    """Gaps, restarts and duplicates in a sequence of state seqs (see `SeqCounter`)."""
    counter = SeqCounter()
    for seq in seqs:
        counter.add(int(seq))
    return counter.report()
