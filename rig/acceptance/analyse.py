"""Each kind of test, from its parameters to its figures: the program it runs
(`program`), and the analysis of the run's samples into measurements, each limit
judged on them (`analyse`, a `TestResult`'s checks and rows).

What is measured against what, for every kind: on the tested axis, `q_meas` (the angle
the transducer reported in that cycle) against `q_ref` (the reference the controller
followed in that cycle), read from the samples of the test's own trajectory segments
(`<item> sine`, `<item> move` / `<item> dwell`, ...), never the approaches between
them. Samples without a valid measurement (NaN) are left out.

- frequency_response and step: the characterisation tests' own plans and analyses
  (`rig.characterise`, what `rigctl fr --stepped` and `rigctl step` run: `FrPlan`,
  `analyse_fr`; `StepPlan`, `analyse_steps`), their rows the report's;
- slew and hysteresis: the triangle test's plan and analyses (`TrianglePlan`: a
  `Triangle` of the stated amplitude about 0 at the stated rate; `analyse_slew`, the
  slope over a 20 ms window, its peak and its median over the strokes, each way;
  `analyse_hysteresis` over its cycles after the first, the transient after the
  approach);
- drift: the hold test's (`HoldPlan`: a `Hold` at the point for `duration_s`;
  `analyse_hold`, `drift_at_hold` on each axis over its `hold` segment after the first
  `settle_s`).

Every kind has its plan, so a live run records it and `rigctl fr`, `step`, `triangle`
or `hold` `--from` analyses its recording again.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.acceptance.model import (
    AcceptanceTest,
    DriftTest,
    FrequencyResponseTest,
    HysteresisTest,
    SlewTest,
    StepTest,
    TestKind,
)
from rig.acceptance.verdict import FIGURES, Check, Measured, judge
from rig.characterise import (
    AnalysisError,
    Excitation,
    FrPlan,
    FrPoint,
    FrSummary,
    HoldPlan,
    Plan,
    Samples,
    StepPlan,
    StepRow,
    TrianglePlan,
    analyse_fr,
    analyse_steps,
)
from rig.characterise.hold import DriftRow, analyse_hold
from rig.characterise.output import drift_traces
from rig.characterise.triangle import (
    HysteresisRow,
    SlewRow,
    analyse_hysteresis,
    analyse_slew,
    axis_signals,
    uniform_signals,
)
from rig.program import ProgramItem

MRAD = 1e-3
SLEW_WINDOW_S = 0.02
"""The slope's window for the slew rate: 21 samples at 1 kHz (`rig.analysis.slew`)."""

__all__ = ["AnalysisError", "Samples"]  # (the characterisation tests', re-exported)


# --- the programs ----------------------------------------------------------------------


def plan(test: AcceptanceTest) -> Plan:
    """The test's characterisation plan (`rig.characterise`): what it runs, what a live
    run's recording carries."""
    p = test.parameters
    assert test.axis is not None or isinstance(p, DriftTest)
    if isinstance(p, FrequencyResponseTest):
        return FrPlan(
            test.axis, tuple(a * MRAD for a in p.amplitudes_mrad), Excitation.STEPPED,
            frequencies_hz=p.frequencies_hz, settle_cycles=p.settle_cycles,
            measure_cycles=p.measure_cycles,
        )  # fmt: skip
    if isinstance(p, StepTest):
        return StepPlan(
            test.axis, tuple(s * MRAD for s in p.sizes_mrad), p.band_pct / 100.0, p.hold_s
        )
    if isinstance(p, SlewTest):
        return TrianglePlan(
            test.axis, p.amplitude_mrad * MRAD, p.rate_rad_s, p.cycles, window_s=SLEW_WINDOW_S
        )
    if isinstance(p, HysteresisTest):
        return TrianglePlan(
            test.axis, p.amplitude_mrad * MRAD, p.rate_rad_s, p.cycles, p.levels, SLEW_WINDOW_S
        )
    assert isinstance(p, DriftTest)
    return HoldPlan(p.alpha_mrad * MRAD, p.beta_mrad * MRAD, p.duration_s, p.settle_s)


def program(test: AcceptanceTest) -> tuple[ProgramItem, ...]:
    """The program items a test runs: its plan's (the module's docstring says which)."""
    return plan(test).program()


# --- the results -----------------------------------------------------------------------


class Status(enum.Enum):
    """How a test ended: judged (PASS, FAIL), or not (REFUSED: its program was refused
    before anything moved; ERROR: the run faulted or its samples could not be analysed)."""

    PASS = "PASS"
    FAIL = "FAIL"
    REFUSED = "REFUSED"
    ERROR = "ERROR"


Row = FrPoint | FrSummary | StepRow | SlewRow | HysteresisRow | DriftRow
"""A row of a result: `rig.characterise`'s, the characterisation tests' own."""


@dataclass(frozen=True, slots=True)
class TestResult:
    """One test's outcome: its status, the message of a refusal or error, its checks
    (every limit on every measurement it applies to), its rows (the figures measured)
    and the figure files the report drew (names in the report's folder)."""

    __test__ = False

    index: int
    name: str
    kind: TestKind
    axis: str | None
    status: Status
    message: str
    checks: tuple[Check, ...]
    rows: tuple[Row, ...]
    figures: tuple[str, ...] = ()
    plot: Any = field(default=None, compare=False, metadata={"json": False})

    @property
    def passed(self) -> bool:
        return self.status is Status.PASS

    @property
    def failed_checks(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.passed)


def not_judged(test: AcceptanceTest, status: Status, message: str) -> TestResult:
    """A test that was refused or did not complete: FAIL, with why."""
    axis = test.axis.value if test.axis is not None else None
    return TestResult(test.index, test.name, test.kind, axis, status, message, (), ())


def _checks(test: AcceptanceTest, measured: list[tuple[str, str, float | None, Measured]]):
    """Every limit on every measurement of its figure: (figure, at, value, measured)."""
    units = FIGURES[test.kind]
    checks = []
    for limit in test.limits:
        for figure, at, value, how in measured:
            if figure == limit.figure:
                checks.append(judge(limit, units[figure].unit, at, value, how))
    return tuple(checks)


def analyse(test: AcceptanceTest, samples: Samples) -> TestResult:
    """The test's figures from its run's samples, and every limit judged on them.
    AnalysisError when the samples do not hold the test."""
    axis = test.axis.index if test.axis is not None else 0
    try:
        rows, measured, plot = _ANALYSE[test.kind](test, samples, axis)
    except ValueError as exc:  # rig.analysis names what was wrong with its input
        raise AnalysisError(str(exc)) from None
    checks = _checks(test, measured)
    status = Status.PASS if all(c.passed for c in checks) else Status.FAIL
    failed = [c for c in checks if not c.passed]
    message = "" if not failed else f"{len(failed)} of {len(checks)} checks fail"
    return TestResult(
        test.index, test.name, test.kind, test.axis.value if test.axis else None, status,
        message, checks, tuple(rows), (), plot,
    )  # fmt: skip


def _frequency_response(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    made = plan(test)
    assert isinstance(p, FrequencyResponseTest) and isinstance(made, FrPlan)
    result = analyse_fr(made, samples)
    measured = []
    for summary in result.summaries:
        at = f"{summary.amplitude_mrad:g} mrad"
        for figure, value in (("bandwidth_hz", summary.bandwidth_hz),
                              ("phase_crossing_hz", summary.minus90_hz)):  # fmt: skip
            if value is not None:
                measured.append((figure, at, value, Measured.VALUE))
            else:  # not reached below the highest frequency measured: above it
                measured.append((figure, at, summary.highest_hz, Measured.LOWER_BOUND))
    for point in result.points:
        if point.frequency_hz in p.check_at_hz:
            at = f"{point.amplitude_mrad:g} mrad, {point.frequency_hz:g} Hz"
            measured.append(("gain_error_db", at, abs(point.gain_db), Measured.VALUE))
            measured.append(("phase_lag_deg", at, -point.phase_deg, Measured.VALUE))
    # the checks in the order of the limits, then of the amplitudes
    curves = [(s.amplitude_mrad, c) for s, c in zip(result.summaries, result.curves, strict=True)]
    return [*result.points, *result.summaries], measured, ("bode", curves)


def _step(test: AcceptanceTest, samples: Samples, axis: int):
    made = plan(test)
    assert isinstance(made, StepPlan)
    result = analyse_steps(made, samples)
    measured, traces = [], []
    previous = 0.0  # the steps as commanded name them (a row's from_mrad is the reference's)
    for row, (start, stop) in zip(result.rows, result.windows, strict=True):
        label = f"{previous:g} -> {row.to_mrad:g} mrad"
        previous = row.to_mrad

        def s(ms: float | None) -> float | None:
            return None if ms is None else ms / 1e3

        measured += [
            ("rise_s", label, s(row.rise_time_ms), Measured.VALUE),
            ("overshoot_pct", label, row.overshoot_percent, Measured.VALUE),
            ("settling_s", label, s(row.settling_time_ms), Measured.VALUE),
            ("steady_state_error_mrad", label, abs(row.steady_state_error_mrad), Measured.VALUE),
        ]
        t, ref, meas = axis_signals(samples, start, stop, axis)
        moved = np.flatnonzero(np.abs(ref - ref[0]) > 1e-9 * abs(row.step_mrad) * MRAD)
        t0 = t[moved[0]] if moved.size else t[0]
        traces.append((label, t - t0, ref / MRAD, meas / MRAD, row.to_mrad, row.from_mrad))
    return list(result.rows), measured, ("step", (traces, made.band_fraction * 100.0))


def _slew(test: AcceptanceTest, samples: Samples, axis: int):
    made = plan(test)
    assert isinstance(test.parameters, SlewTest) and isinstance(made, TrianglePlan)
    result = analyse_slew(made, samples)
    # the limit is held to the median over the strokes (`stroke_rate_rad_s`) or to the
    # peak (`rate_rad_s`), as the file names it
    measured = [("rate_rad_s", r.direction, r.measured_rad_s, Measured.VALUE) for r in result.rows]
    measured += [
        ("stroke_rate_rad_s", r.direction, r.stroke_rad_s, Measured.VALUE) for r in result.rows
    ]
    t, ref, meas, _ = uniform_signals(samples, *result.window, axis)  # (as the analysis's)
    return list(result.rows), measured, ("slew", (t, ref, meas))


def _hysteresis(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    made = plan(test)
    assert isinstance(p, HysteresisTest) and isinstance(made, TrianglePlan)
    result = analyse_hysteresis(made, samples)
    row = result.row
    measured = [
        ("width_mrad", f"{p.amplitude_mrad:g} mrad", row.width_mrad, Measured.VALUE),
        ("dead_band_mrad", f"{p.amplitude_mrad:g} mrad", row.dead_band_mrad, Measured.VALUE),
    ]
    _, ref, meas = result.signals
    return [row], measured, ("hysteresis", (ref / MRAD, meas / MRAD, result.loop))


def _drift(test: AcceptanceTest, samples: Samples, axis: int):
    made = plan(test)
    assert isinstance(test.parameters, DriftTest) and isinstance(made, HoldPlan)
    result = analyse_hold(made, samples)
    measured = []
    for row in result.rows:
        measured += [
            ("drift_rate_mrad_s", row.axis, abs(row.drift_rate_mrad_s), Measured.VALUE),
            ("peak_to_peak_mrad", row.axis, row.peak_to_peak_mrad, Measured.VALUE),
        ]
    return list(result.rows), measured, ("drift", drift_traces(result, samples))


_ANALYSE = {
    TestKind.FREQUENCY_RESPONSE: _frequency_response,
    TestKind.STEP: _step,
    TestKind.SLEW: _slew,
    TestKind.HYSTERESIS: _hysteresis,
    TestKind.DRIFT: _drift,
}
