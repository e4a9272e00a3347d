"""A case's figures and verdict (`rig.campaign.figures`) from records made here, whose
answers are known: the cycle a fault latched in and its window, the tracking bounds
per phase, the hold's settling; and the report's tables (`rig.campaign.report`): their
columns are CaseResult's fields, the failing cases come first. Unit tests."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, fields, replace

import pytest

from rig.campaign.figures import COLUMNS, CaseResult, SegmentFigure, case_result
from rig.campaign.model import (
    Case,
    Criteria,
    HoldSettling,
    PlantSpec,
    ProgramRef,
    ScenarioRef,
    SegmentBound,
)
from rig.campaign.report import ReportHeader, failing_first, markdown, write_report

PERIOD = 1e-3


@dataclass(frozen=True)
class Record:
    """What the figures read of a CycleRecord."""

    t_s: float
    segment: str
    faults: tuple[str, ...] = ()
    q_ref: tuple[float, float] = (0.0, 0.0)


def case(config, criteria: Criteria, name: str = "m/s/p/demo/s1") -> Case:
    return Case(
        name, "m", ScenarioRef("s", None), PlantSpec("p", config.plant.mismatch),
        ProgramRef("demo", None), 1, 1.0, criteria,
    )  # fmt: skip


def run(config, criteria, records, truth=None, faults=(), segments=(), first_event_s=None):
    truth = truth if truth is not None else [(0.0, 0.0)] * len(records)
    return case_result(
        case(config, criteria), period_s=PERIOD, first_event_s=first_event_s, records=records,
        truth=truth, faults=list(faults), segments=list(segments), wall_s=0.5,
        reproduce="rigctl campaign c.toml --case m/s/p/demo/s1",
    )  # fmt: skip


def faulted_at(k: int, n: int, kind: str = "SENSOR_TIMEOUT") -> list[Record]:
    """n records, a fault latched from cycle k on."""
    line = f"{kind}: TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    return [Record(i * PERIOD, "0 dwell", (line,) if i >= k else ()) for i in range(n)]


EXPECT = Criteria(fault="SENSOR_TIMEOUT", within_cycles=16)


@pytest.mark.parametrize(
    ("k", "criteria", "why"),
    [
        (316, EXPECT, ""),  # 16 cycles after the event at 0.3 s: the edge of the window
        (300, EXPECT, ""),
        (
            317,
            EXPECT,
            "SENSOR_TIMEOUT latched in cycle 317, 17 cycles after 0.3 s (expected within 16)",
        ),
        (299, EXPECT, "SENSOR_TIMEOUT latched in cycle 299, before the window from cycle 300"),
        (250, replace(EXPECT, from_s=0.25), ""),
        (299, replace(EXPECT, within_cycles=None), ""),  # no window: any time
        (316, Criteria(), "fault SENSOR_TIMEOUT latched in cycle 316 (expected none)"),
        (
            316,
            replace(EXPECT, fault="PRESSURE_TIMEOUT"),
            "first fault SENSOR_TIMEOUT in cycle 316 (expected PRESSURE_TIMEOUT within 16 cycles of 0.3 s)",
        ),
    ],
)
def test_the_fault_criterion_judges_the_first_fault_and_its_cycle(config, k, criteria, why):
    n = k + 1  # the run stops with the cycle that latched
    records = faulted_at(k, n)
    result = run(config, criteria, records, faults=[records[-1].faults[0]], first_event_s=0.3)
    assert (result.first_fault, result.fault_cycle) == ("SENSOR_TIMEOUT", k)
    assert result.why == why and result.passed is (why == "")
    assert result.cycles == n and result.simulated_s == pytest.approx(n * PERIOD)


def test_an_expected_fault_that_never_came_fails_and_says_what_was_expected(config):
    result = run(config, EXPECT, faulted_at(10**6, 400), first_event_s=None)
    assert result.fault_cycle is None and result.first_fault == ""
    assert result.why == "no fault latched (expected SENSOR_TIMEOUT within 16 cycles of 0 s)"


def test_tracking_bounds_apply_to_every_segment_of_their_phase(config):
    segments = [
        SegmentFigure("0 move", 200, 0.4, 1.5),
        SegmentFigure("0 dwell", 500, 0.05, 0.2),
        SegmentFigure("1 move", 200, 1.2, 2.5),
        SegmentFigure("hold", 100, 0.01, 0.02),
    ]
    criteria = Criteria(
        tracking=(("dwell", SegmentBound(max_mrad=0.1)), ("move", SegmentBound(1.0, 2.0)))
    )
    records = [Record(i * PERIOD, "0 move") for i in range(1000)]
    result = run(config, criteria, records, segments=segments)
    assert not result.passed
    assert result.why.split("; ") == [
        "segment '0 dwell' max 0.2000 mrad > 0.1",
        "segment '1 move' RMS 1.2000 mrad > 1",
        "segment '1 move' max 2.5000 mrad > 2",
    ]
    assert (result.worst_rms_mrad, result.worst_rms_segment) == (1.2, "1 move")
    assert (result.worst_max_mrad, result.worst_max_segment) == (2.5, "1 move")
    assert result.segments == tuple(segments)


def test_a_bound_after_a_segments_first_seconds_leaves_out_its_transient(config):
    """after_s: the bound holds over the segment but its first cycles (the figures
    computed from the records and the true angles as the run's own are: the error's
    norm against the reference)."""
    records = [Record(i * PERIOD, "0 cone_sweep", q_ref=(0.001, 0.0)) for i in range(10)]
    truth = [(0.001 + (0.003 if i < 4 else 0.0004), 0.0003 if i >= 4 else 0.0) for i in range(10)]
    whole = SegmentFigure("0 cone_sweep", 10, 2.0, 3.0)  # as the run reported it
    late = Criteria(tracking=(("cone_sweep", SegmentBound(rms_mrad=0.6, after_s=0.004)),))
    assert run(config, late, records, truth, segments=[whole]).passed  # 0.5 mrad after
    later = Criteria(tracking=(("cone_sweep", SegmentBound(max_mrad=0.4, after_s=0.004)),))
    assert run(config, later, records, truth, segments=[whole]).why == (
        "segment '0 cone_sweep' after its first 0.004 s max 0.5000 mrad > 0.4"
    )
    at_once = Criteria(tracking=(("cone_sweep", SegmentBound(rms_mrad=0.6)),))
    assert run(config, at_once, records, truth, segments=[whole]).why == (
        "segment '0 cone_sweep' RMS 2.0000 mrad > 0.6"
    )
    longer = Criteria(tracking=(("cone_sweep", SegmentBound(rms_mrad=0.1, after_s=0.05)),))
    assert run(config, longer, records, truth, segments=[whole]).passed  # nothing left


def test_the_hold_settles_on_the_true_angles_peak_to_peak_over_its_tail(config):
    """The larger axis' peak-to-peak over the last tail_s, at rest; a tail still moving,
    or a run shorter than the tail, fails saying so."""
    hold = Criteria(hold=HoldSettling(tail_s=0.1, peak_to_peak_mrad=0.25))
    records = [Record(i * PERIOD, "0 move" if i < 100 else "hold") for i in range(300)]
    # alpha wanders 0.2 mrad in the tail, beta 0.3 mrad, but only before it
    truth = [(0.0002 * (i % 2), 0.0003 * (i % 2) if i < 200 else 0.0) for i in range(300)]
    result = run(config, hold, records, truth)
    assert result.hold_pp_mrad == pytest.approx(0.2) and result.passed
    tighter = replace(hold, hold=HoldSettling(0.1, 0.2))
    assert run(config, tighter, records, truth).why.startswith(
        "hold: peak-to-peak 0.2000 mrad over the last 0.1 s (expected < 0.2)"
    )
    longer = replace(hold, hold=HoldSettling(0.25, 1.0))  # reaches back into the move
    assert (
        run(config, longer, records, truth).why == "hold: the last 0.25 s are not at rest (0 move)"
    )
    short = replace(hold, hold=HoldSettling(0.5, 1.0))
    assert run(config, short, records, truth).why == "hold: the run is shorter than the 0.5 s tail"
    assert run(config, Criteria(), records, truth).hold_pp_mrad is None  # not asked


def test_a_hold_disturbed_in_steps_is_judged_before_each_of_its_ends(config):
    """With ends_s, the tail_s before each listed time: each at rest and under the bound,
    the worst of them the figure; a tail reaching past the run, or into a move, fails
    naming its end."""
    records = [Record(i * PERIOD, "0 move" if i < 100 else "0 dwell") for i in range(400)]
    # alpha 0.1 mrad p-p in [150, 200), 0.2 in [250, 300) (disturbed between), 0 after
    truth = [(0.0001 * (i % 2) if 150 <= i < 200 else 0.0002 * (i % 2) if 250 <= i < 300 else 0.0, 0.0) for i in range(400)]  # fmt: skip
    steps = Criteria(hold=HoldSettling(0.05, 0.25, ends_s=(200 * PERIOD, 300 * PERIOD)))
    result = run(config, steps, records, truth)
    assert result.passed and result.hold_pp_mrad == pytest.approx(0.2)
    tight = replace(steps, hold=HoldSettling(0.05, 0.15, ends_s=(200 * PERIOD, 300 * PERIOD)))
    assert run(config, tight, records, truth).why == (
        f"hold: peak-to-peak 0.2000 mrad over the 0.05 s before {300 * PERIOD:g} s (expected < 0.15)"
    )
    # judged at the run's end instead, the same hold passes: the disturbance is over
    assert run(config, replace(steps, hold=HoldSettling(0.05, 0.15)), records, truth).passed
    early = replace(steps, hold=HoldSettling(0.05, 0.25, ends_s=(120 * PERIOD,)))
    assert run(config, early, records, truth).why == (
        f"hold: the 0.05 s before {120 * PERIOD:g} s are not at rest (0 move)"
    )
    late = replace(steps, hold=HoldSettling(0.05, 0.25, ends_s=(500 * PERIOD,)))
    assert run(config, late, records, truth).why == (
        f"hold: the run ({400 * PERIOD:g} s) does not hold the 0.05 s before {500 * PERIOD:g} s"
    )


def test_a_case_result_is_its_columns_and_its_figures_leave_out_the_wall_time(config):
    result = run(
        config, Criteria(), [Record(0.0, "idle")], segments=[SegmentFigure("idle", 1, 0.0, 0.0)]
    )
    assert tuple(f.name for f in fields(CaseResult)) == COLUMNS
    assert COLUMNS[:3] == ("case", "matrix", "scenario")
    assert set(result.figures()) == set(COLUMNS) - {"wall_s", "reproduce"}
    assert replace(result, wall_s=9.0).figures() == result.figures()
    assert result.row()["segments"] == "idle 0.0000/0.0000"
    assert result.json_row()["segments"] == [
        {"name": "idle", "cycles": 1, "rms_mrad": 0.0, "max_mrad": 0.0}
    ]


def test_the_report_puts_the_failing_cases_first_in_every_table(config, tmp_path):
    records = faulted_at(316, 317)
    line = records[-1].faults[0]
    good = run(config, EXPECT, records, faults=[line], first_event_s=0.3)
    bad = replace(
        run(config, Criteria(), records, faults=[line], first_event_s=0.3),
        case="m/s/p/demo/s2", reproduce="rigctl campaign c.toml --case m/s/p/demo/s2",
    )  # fmt: skip
    results = [good, bad]
    assert failing_first(results) == [bad, good]
    header = ReportHeader("c", "a campaign", "c.toml", "abc", "in this process", 1.5, 3)
    paths = write_report(tmp_path / "out", header, results)
    assert [p.name for p in paths] == ["cases.csv", "cases.json", "summary.md"]
    rows = list(csv.DictReader(paths[0].open()))
    assert [r["case"] for r in rows] == [bad.case, good.case]
    assert tuple(rows[0]) == COLUMNS
    assert (rows[0]["passed"], rows[1]["passed"]) == ("False", "True")
    assert float(rows[0]["simulated_s"]) == bad.simulated_s  # every digit
    document = json.loads(paths[1].read_text())
    assert [c["case"] for c in document["cases"]] == [bad.case, good.case]
    assert (document["passed"], document["failed"], document["cases_planned"]) == (1, 1, 3)
    assert document["columns"] == list(COLUMNS)
    summary = paths[2].read_text()
    assert summary == markdown(header, [bad, good])
    assert (
        summary.index("## Failing cases")
        < summary.index(f"`{bad.case}`")
        < summary.index("## Passing cases")
        < summary.index(f"`{good.case}`")
    )
    assert "1 of 2 cases pass**, 1 fail; 1 not run (interrupted)" in summary
    assert f"```sh\n{bad.reproduce}\n```" in summary
    assert "SENSOR_TIMEOUT @ 316" in summary
