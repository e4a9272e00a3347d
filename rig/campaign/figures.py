"""A case's result: its figures, computed from a lockstep run's records, and its verdict.

`CaseResult` is the one definition of a case's row: the CSV's and the JSON's columns
are its fields, in order (`COLUMNS`), and `figures()` is the part that a run decides
(what two runs of one case, here and on a cluster, must agree on: everything but the
wall time and the command that reproduces it).

The figures come from what the run recorded, nothing else: the segments' tracking error
against the plant's true angles (`rig.cli.run.RunResult.segments`), the faults in the
order they latched, the cycle the first latched in (the first record that carries a
fault: its time over the period), and the true angles over the run's last seconds
(hold settling). A case's run stops at its first fault (what it does later is not the
question), so its segments end there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from rig.campaign.model import Case, Criteria
from rig.fault_kinds import kind_named

AT_REST_PHASES = ("dwell", "hold")
"""The phases a hold's settling is judged in: the reference at rest at a target."""


@dataclass(frozen=True, slots=True)
class SegmentFigure:
    """One segment's tracking error against the true angles, mrad."""

    name: str
    cycles: int
    rms_mrad: float
    max_mrad: float

    @property
    def phase(self) -> str:
        """'4 cone_sweep' -> 'cone_sweep'; 'hold' -> 'hold'."""
        return self.name.rsplit(" ", 1)[-1]


def _figure(**metadata: Any) -> Any:
    return field(metadata={"figure": True, **metadata})


def _fact(**metadata: Any) -> Any:
    return field(metadata={"figure": False, **metadata})


@dataclass(frozen=True, slots=True)
class CaseResult:
    """A case's row (module docstring): who it is, whether it passed and why not, its
    figures; then the wall time and the command that runs it alone."""

    case: str = _figure()
    matrix: str = _figure()
    scenario: str = _figure()
    plant: str = _figure()
    program: str = _figure()
    seed: int = _figure()
    passed: bool = _figure()
    why: str = _figure()
    """The criteria it failed, '; ' between them ('' when it passed)."""
    first_fault: str = _figure()
    """The first latched fault's kind ('' for none)."""
    fault_cycle: int | None = _figure()
    """The cycle the first fault latched in (k: t = k / rate)."""
    faults: str = _figure()
    """Every latched fault's line, 'KIND: cause', '; ' between them."""
    cycles: int = _figure()
    simulated_s: float = _figure()
    worst_rms_mrad: float | None = _figure()
    worst_rms_segment: str = _figure()
    worst_max_mrad: float | None = _figure()
    worst_max_segment: str = _figure()
    hold_pp_mrad: float | None = _figure()
    """The true angles' peak-to-peak over the hold criterion's tail (None: not asked)."""
    plant_detail: str = _figure()
    segments: tuple[SegmentFigure, ...] = _figure()
    wall_s: float = _fact()
    reproduce: str = _fact()

    def figures(self) -> dict[str, Any]:
        """The fields a run decides (module docstring), by name."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata["figure"]
        }

    def row(self) -> dict[str, Any]:
        """The CSV's row: plain values; the segments as 'name rms/max' text."""
        out = {name: getattr(self, name) for name in COLUMNS}
        out["segments"] = "; ".join(
            f"{s.name} {s.rms_mrad:.4f}/{s.max_mrad:.4f}" for s in self.segments
        )
        return out

    def json_row(self) -> dict[str, Any]:
        """The JSON's object: the CSV's columns, the segments as objects."""
        out = {name: getattr(self, name) for name in COLUMNS}
        out["segments"] = [dataclasses.asdict(s) for s in self.segments]
        return out


COLUMNS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(CaseResult))
"""The report table's columns: CaseResult's fields, in order."""


def case_result(
    case: Case,
    *,
    period_s: float,
    first_event_s: float | None,
    records: Sequence[Any],
    truth: Sequence[tuple[float, float]],
    faults: Sequence[str],
    segments: Sequence[SegmentFigure],
    wall_s: float,
    reproduce: str,
) -> CaseResult:
    """A run's figures and verdict. records and truth: per cycle, the run's records
    (anything with `t_s`, `segment` and `faults`) and the plant's true (alpha, beta),
    rad; faults: the latched faults' lines in order; first_event_s: the scenario's
    first event (None: it has none)."""
    fault_cycle = None
    for record in records:
        if record.faults:
            fault_cycle = round(record.t_s / period_s)
            break
    if faults and fault_cycle is None:  # the latching cycle raised: no record of it
        fault_cycle = round(records[-1].t_s / period_s) + 1 if records else 0
    first = kind_named(faults[0]) if faults else ""
    hold_pp = None
    why: list[str] = []
    criteria = case.criteria
    if criteria.hold is not None:
        hold_pp, reason = _hold(criteria, records, truth, period_s)
        if reason:
            why.append(reason)
    why[:0] = _fault_verdict(criteria, first, fault_cycle, first_event_s, period_s)
    why.extend(_tracking_verdict(criteria, segments, records, truth, period_s))
    rms = max(segments, key=lambda s: s.rms_mrad, default=None)
    peak = max(segments, key=lambda s: s.max_mrad, default=None)
    return CaseResult(
        case=case.id,
        matrix=case.matrix,
        scenario=case.scenario.label,
        plant=case.plant.label,
        program=case.program.label,
        seed=case.seed,
        passed=not why,
        why="; ".join(why),
        first_fault=first,
        fault_cycle=fault_cycle,
        faults="; ".join(faults),
        cycles=len(records),
        simulated_s=len(records) * period_s,
        worst_rms_mrad=rms.rms_mrad if rms is not None else None,
        worst_rms_segment=rms.name if rms is not None else "",
        worst_max_mrad=peak.max_mrad if peak is not None else None,
        worst_max_segment=peak.name if peak is not None else "",
        hold_pp_mrad=hold_pp,
        plant_detail=case.plant.detail,
        segments=tuple(segments),
        wall_s=wall_s,
        reproduce=reproduce,
    )


def error_result(case: Case, error: str, wall_s: float, reproduce: str) -> CaseResult:
    """A case that could not run (its program refused, a worker lost): failed, saying why."""
    return CaseResult(
        case=case.id, matrix=case.matrix, scenario=case.scenario.label, plant=case.plant.label,
        program=case.program.label, seed=case.seed, passed=False, why=f"error: {error}",
        first_fault="", fault_cycle=None, faults="", cycles=0, simulated_s=0.0,
        worst_rms_mrad=None, worst_rms_segment="", worst_max_mrad=None, worst_max_segment="",
        hold_pp_mrad=None, plant_detail=case.plant.detail, segments=(), wall_s=wall_s,
        reproduce=reproduce,
    )  # fmt: skip


def _fault_verdict(
    criteria: Criteria,
    first: str,
    cycle: int | None,
    first_event_s: float | None,
    period_s: float,
) -> list[str]:
    if criteria.fault is None:
        return [f"fault {first} latched in cycle {cycle} (expected none)"] if first else []
    expected = criteria.fault
    from_s = criteria.from_s
    if from_s is None:
        from_s = first_event_s if first_event_s is not None else 0.0
    window = (
        f" within {criteria.within_cycles} cycles of {from_s:g} s"
        if criteria.within_cycles is not None
        else ""
    )
    if not first:
        return [f"no fault latched (expected {expected}{window})"]
    if first != expected:
        return [f"first fault {first} in cycle {cycle} (expected {expected}{window})"]
    if criteria.within_cycles is not None and cycle is not None:
        start = round(from_s / period_s)
        if cycle < start:
            return [f"{first} latched in cycle {cycle}, before the window from cycle {start}"]
        if cycle - start > criteria.within_cycles:
            return [
                f"{first} latched in cycle {cycle}, {cycle - start} cycles after {from_s:g} s"
                f" (expected within {criteria.within_cycles})"
            ]
    return []


def _tracking_verdict(
    criteria: Criteria,
    segments: Sequence[SegmentFigure],
    records: Sequence[Any],
    truth: Sequence[tuple[float, float]],
    period_s: float,
) -> list[str]:
    bounds = dict(criteria.tracking)
    why = []
    for segment in segments:
        bound = bounds.get(segment.phase)
        if bound is None:
            continue
        figure, where = segment, ""
        if bound.after_s > 0:
            figure = _after(segment.name, round(bound.after_s / period_s), records, truth)
            where = f" after its first {bound.after_s:g} s"
            if figure is None:
                continue  # (the segment was shorter: nothing of it is bounded)
        if bound.rms_mrad is not None and figure.rms_mrad > bound.rms_mrad:
            why.append(
                f"segment '{segment.name}'{where} RMS {figure.rms_mrad:.4f} mrad"
                f" > {bound.rms_mrad:g}"
            )
        if bound.max_mrad is not None and figure.max_mrad > bound.max_mrad:
            why.append(
                f"segment '{segment.name}'{where} max {figure.max_mrad:.4f} mrad"
                f" > {bound.max_mrad:g}"
            )
    return why


def _after(
    name: str, skip: int, records: Sequence[Any], truth: Sequence[tuple[float, float]]
) -> SegmentFigure | None:
    """The segment's figures without its first `skip` cycles, computed as
    `rig.cli.run.RunResult.add` computes a segment's (the error's norm against the
    true angles); None when nothing is left."""
    import math

    errors = [
        math.hypot(actual[0] - record.q_ref[0], actual[1] - record.q_ref[1])
        for record, actual in zip(records, truth, strict=True)
        if record.segment == name
    ][skip:]
    if not errors:
        return None
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    return SegmentFigure(name, len(errors), rms * 1e3, max(errors) * 1e3)


def _hold(
    criteria: Criteria,
    records: Sequence[Any],
    truth: Sequence[tuple[float, float]],
    period_s: float,
) -> tuple[float | None, str]:
    """(the true angles' largest peak-to-peak over the judged tails, mrad, or None; why
    it fails, or ''). The tails: the run's last `tail_s`, or the `tail_s` before each of
    `ends_s` (records[i] is cycle i, at i * period)."""
    hold = criteria.hold
    assert hold is not None
    n = round(hold.tail_s / period_s)
    ends = [len(records)] if hold.ends_s is None else [round(t / period_s) for t in hold.ends_s]
    worst: float | None = None
    for end in ends:
        where = (
            f"the last {hold.tail_s:g} s"
            if hold.ends_s is None
            else (f"the {hold.tail_s:g} s before {end * period_s:g} s")
        )
        if hold.ends_s is None and (n > len(records) or n == 0):
            return worst, f"hold: the run is shorter than the {hold.tail_s:g} s tail"
        if end > len(records) or end < n:
            return worst, f"hold: the run ({len(records) * period_s:g} s) does not hold {where}"
        tail = records[end - n : end]
        angles = truth[end - n : end]
        pp = max(max(a[i] for a in angles) - min(a[i] for a in angles) for i in (0, 1)) * 1e3
        worst = pp if worst is None else max(worst, pp)
        moving = sorted(
            {r.segment for r in tail if r.segment.rsplit(" ", 1)[-1] not in AT_REST_PHASES}
        )
        if moving:
            return worst, f"hold: {where} are not at rest ({', '.join(moving)})"
        if not pp < hold.peak_to_peak_mrad:
            return worst, (
                f"hold: peak-to-peak {pp:.4f} mrad over {where}"
                f" (expected < {hold.peak_to_peak_mrad:g})"
            )
    return worst, ""


def segment_figures(segments: Any) -> list[SegmentFigure]:
    """`RunResult.segments` (name -> stats with cycles, rms and max_abs, rad) in mrad."""
    return [
        SegmentFigure(name, s.cycles, s.rms * 1e3, s.max_abs * 1e3)
        for name, s in segments.items()
        if s.cycles
    ]
