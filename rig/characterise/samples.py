"""A run's state samples as arrays (`Samples`), from the controller's cycle records
(lockstep) or from a recording's state channel (live, `--from`), and the runs of one
trajectory segment in them (`segment_runs`).

The state sample names its segment "<item> <phase>" (`4 sine`, `0 move`, or `hold`);
a measurement is read from the samples of one contiguous run of a phase. Both sources
give the same arrays for the same cycles: a recording's JSON carries each float as its
shortest repr, which parses back to the very float, and a null (no valid sample) is
NaN on either side.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class Samples:
    """n state samples: t (s), segment names, and (n, 2) pairs q_ref, q_meas (NaN where
    no valid sample arrived), force (N), spool; seq, the cycle counter."""

    t: NDArray
    seq: NDArray
    segment: tuple[str, ...]
    mode: tuple[str, ...]
    q_ref: NDArray
    q_meas: NDArray
    force: NDArray
    spool: NDArray

    def __len__(self) -> int:
        return int(self.t.size)

    def part(self, start: int, stop: int) -> Samples:
        s = slice(start, stop)
        return Samples(
            self.t[s], self.seq[s], self.segment[s], self.mode[s], self.q_ref[s],
            self.q_meas[s], self.force[s], self.spool[s],
        )  # fmt: skip

    @classmethod
    def from_records(cls, records: Iterable[Any]) -> Samples:
        """From `controller.service.CycleRecord`s (duck-typed)."""
        rows = list(records)

        def pairs(name: str) -> NDArray:
            return np.array(
                [[np.nan if x is None else x for x in getattr(r, name)] for r in rows], float
            ).reshape(len(rows), 2)

        return cls(
            t=np.array([r.t_s for r in rows], float),
            seq=np.array([r.seq for r in rows], np.int64),
            segment=tuple(r.segment for r in rows),
            mode=tuple(str(getattr(r.mode, "value", r.mode)) for r in rows),
            q_ref=pairs("q_ref"),
            q_meas=pairs("q_meas"),
            force=pairs("force_n"),
            spool=pairs("spool"),
        )

    @classmethod
    def from_state(cls, state: Any) -> Samples:
        """From a recording's `rig.recording.StateSamples` (one controller run)."""
        return cls(
            t=np.asarray(state.t, float),
            seq=np.asarray(state.seq, np.int64),
            segment=tuple(state.segment),
            mode=tuple(state.mode),
            q_ref=np.asarray(state.q_ref, float),
            q_meas=np.asarray(state.q_meas, float),
            force=np.asarray(state.force, float),
            spool=np.asarray(state.spool, float),
        )


def phase_of(segment: str) -> str:
    """A segment name's phase: `sine` of "4 sine", `hold` of "hold"."""
    return segment.rsplit(" ", 1)[-1]


def item_of(segment: str) -> int | None:
    """A segment name's program item (4 of "4 sine"), or None (hold, idle, stop)."""
    head, _, _ = segment.partition(" ")
    return int(head) if head.isdigit() and " " in segment else None


def segment_runs(segments: tuple[str, ...], phase: str) -> list[tuple[int, int]]:
    """[start, stop) of each contiguous run of samples whose segment's phase is
    `phase`, in order; a change of item name starts a new run too."""
    runs: list[tuple[int, int]] = []
    start: int | None = None
    for i, name in enumerate(segments):
        inside = phase_of(name) == phase
        if start is not None and (not inside or name != segments[start]):
            runs.append((start, i))
            start = None
        if inside and start is None:
            start = i
    if start is not None:
        runs.append((start, len(segments)))
    return runs
