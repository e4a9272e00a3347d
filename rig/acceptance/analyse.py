"""Each kind of test, from its parameters to its figures: the program it runs
(`program`), and the analysis of the run's samples through `rig.analysis` into
measurements, each limit judged on them (`analyse`, a `TestResult`'s checks and rows).

What is measured against what, for every kind: on the tested axis, `q_meas` (the angle
the transducer reported in that cycle) against `q_ref` (the reference the controller
followed in that cycle), read from the samples of the test's own trajectory segments
(`<item> sine`, `<item> move` / `<item> dwell`, ...), never the approaches between
them. Samples without a valid measurement (NaN) are left out.

- frequency_response: a `SteppedSine` per amplitude (run as one `Sine` per frequency);
  `sine_response` over the last `measure_cycles` whole cycles of each `sine` segment
  (the n-th is the n-th frequency), `stepped_curve` per amplitude, its `bandwidth_hz`
  (against the lowest frequency's gain) and `phase_crossing_hz`;
- step: per size a `Target` there held `hold_s`, then one back at 0: `step_figures` of
  each against the command, its steady-state error over the hold's last quarter (at
  most 0.25 s);
- slew and hysteresis: a `Triangle` of the stated amplitude about 0 at the stated
  rate; `slew_rate` over its `triangle` segment (a 20 ms window), `hysteresis` over
  its cycles after the first (the transient after the approach);
- drift: a `Hold` at the point for `duration_s`; `drift_at_hold` on each axis over its
  `hold` segment after the first `settle_s`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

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
from rig.analysis import (
    bandwidth_hz,
    drift_at_hold,
    hysteresis,
    phase_crossing_hz,
    sine_response,
    slew_rate,
    step_figures,
    stepped_curve,
)
from rig.program import Hold, ProgramItem, SteppedSine, Target, Triangle

MRAD = 1e-3
SLEW_WINDOW_S = 0.02
"""The slope's window for the slew rate: 21 samples at 1 kHz (`rig.analysis.slew`)."""
STEADY_WINDOW_S = 0.25


class AnalysisError(ValueError):
    """The samples do not hold the test its parameters describe (the message says how)."""


@dataclass(frozen=True, eq=False)
class Samples:
    """n state samples of one run: t (s), segment names, and (n, 2) pairs q_ref, q_meas
    (NaN where no valid sample arrived), [alpha, beta]."""

    t: NDArray
    segment: tuple[str, ...]
    q_ref: NDArray
    q_meas: NDArray

    @classmethod
    def from_records(cls, records: list[Any]) -> Samples:
        """From `controller.service.CycleRecord`s (duck-typed)."""
        return cls(
            t=np.array([r.t_s for r in records], float),
            segment=tuple(r.segment for r in records),
            q_ref=np.array([r.q_ref for r in records], float).reshape(len(records), 2),
            q_meas=np.array(
                [[np.nan if x is None else x for x in r.q_meas] for r in records], float
            ).reshape(len(records), 2),
        )


def runs_of(samples: Samples, phase: str) -> list[tuple[int, int]]:
    """[start, stop) of each contiguous run of samples of one segment `<i> phase`."""
    runs: list[tuple[int, int]] = []
    start: int | None = None
    names = samples.segment
    for i, name in enumerate(names):
        inside = name.rsplit(" ", 1)[-1] == phase and " " in name
        if start is not None and (not inside or name != names[start]):
            runs.append((start, i))
            start = None
        if inside and start is None:
            start = i
    if start is not None:
        runs.append((start, len(names)))
    return runs


def item_run(samples: Samples, item: int) -> tuple[int, int]:
    """[start, stop) of the samples of program item `item` (all its segments)."""
    prefix = f"{item} "
    inside = [i for i, name in enumerate(samples.segment) if name.startswith(prefix)]
    if not inside:
        raise AnalysisError(f"no samples of program item {item} in the run")
    return inside[0], inside[-1] + 1


def _axis_signals(samples: Samples, start: int, stop: int, axis: int):
    t = samples.t[start:stop]
    ref = samples.q_ref[start:stop, axis]
    meas = samples.q_meas[start:stop, axis]
    valid = np.isfinite(meas)
    return t[valid], ref[valid], meas[valid]


def _pair(axis: int, value: float) -> tuple[float, float]:
    return (value, 0.0) if axis == 0 else (0.0, value)


# --- the programs ----------------------------------------------------------------------


def program(test: AcceptanceTest) -> tuple[ProgramItem, ...]:
    """The program items a test runs (the module's docstring says which)."""
    p = test.parameters
    axis = test.axis.index if test.axis is not None else 0
    if isinstance(p, FrequencyResponseTest):
        return tuple(
            SteppedSine(*_pair(axis, a * MRAD), p.frequencies_hz, p.settle_cycles,
                        p.measure_cycles)
            for a in p.amplitudes_mrad
        )  # fmt: skip
    if isinstance(p, StepTest):
        items: list[ProgramItem] = []
        for size in p.sizes_mrad:
            items += [Target(*_pair(axis, size * MRAD), p.hold_s), Target(0.0, 0.0, p.hold_s)]
        return tuple(items)
    if isinstance(p, SlewTest | HysteresisTest):
        return (Triangle(*_pair(axis, p.amplitude_mrad * MRAD), p.rate_rad_s, p.cycles),)
    assert isinstance(p, DriftTest)
    return (Hold(p.alpha_mrad * MRAD, p.beta_mrad * MRAD, p.duration_s),)


# --- the results -----------------------------------------------------------------------


class Status(enum.Enum):
    """How a test ended: judged (PASS, FAIL), or not (REFUSED: its program was refused
    before anything moved; ERROR: the run faulted or its samples could not be analysed)."""

    PASS = "PASS"
    FAIL = "FAIL"
    REFUSED = "REFUSED"
    ERROR = "ERROR"


@dataclass(frozen=True, slots=True)
class FrRow:
    amplitude_mrad: float
    frequency_hz: float
    gain_db: float
    phase_deg: float
    coherence: float  # the fit's power fraction (a conservative coherence)
    gain_error_db: float  # 3-sigma bounds
    phase_error_deg: float


@dataclass(frozen=True, slots=True)
class FrSummaryRow:
    amplitude_mrad: float
    bandwidth_hz: float | None  # None: not reached below `highest_hz`
    phase_crossing_hz: float | None
    highest_hz: float


@dataclass(frozen=True, slots=True)
class StepRow:
    step: str  # "0 -> 5 mrad"
    size_mrad: float
    rise_s: float | None
    overshoot_pct: float
    settling_s: float | None
    steady_state_error_mrad: float


@dataclass(frozen=True, slots=True)
class SlewRow:
    direction: str  # rising or falling
    measured_rad_s: float
    reference_rad_s: float


@dataclass(frozen=True, slots=True)
class HysteresisRow:
    width_mrad: float
    width_at_mrad: float
    dead_band_mrad: float
    gain: float


@dataclass(frozen=True, slots=True)
class DriftRow:
    axis: str
    mean_mrad: float
    drift_rate_mrad_s: float
    drift_std_error_mrad_s: float
    peak_to_peak_mrad: float
    rms_about_trend_mrad: float


Row = FrRow | FrSummaryRow | StepRow | SlewRow | HysteresisRow | DriftRow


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
    assert isinstance(p, FrequencyResponseTest)
    runs = runs_of(samples, "sine")
    planned = [(a, f) for a in p.amplitudes_mrad for f in p.frequencies_hz]
    if len(runs) != len(planned):
        raise AnalysisError(f"{len(runs)} sine segments in the run, {len(planned)} planned")
    rows, summaries, measured, curves = [], [], [], []
    for amplitude in p.amplitudes_mrad:
        responses = []
        for (a, f), (start, stop) in zip(planned, runs, strict=True):
            if a != amplitude:
                continue
            t, ref, meas = _axis_signals(samples, start, stop, axis)
            step_s = float(np.median(np.diff(t)))
            period = 1.0 / f
            # the last measure_cycles whole cycles: the record starts a fraction of a
            # period after the sine (the approach ends between two cycles)
            first = t[-1] + step_s - p.measure_cycles * period
            keep = t >= first - 0.5 * step_s
            r = sine_response(
                t[keep], ref[keep], meas[keep], frequency_hz=f, settle_cycles=0,
                measure_cycles=p.measure_cycles,
            )  # fmt: skip
            responses.append(r)
            rows.append(
                FrRow(amplitude, f, r.gain_db, r.phase_deg, r.power_fraction, r.gain_error_db,
                      r.phase_error_deg)
            )  # fmt: skip
        curve = stepped_curve(responses)
        curves.append((amplitude, curve))
        highest = float(curve.frequencies_hz[-1])
        at = f"{amplitude:g} mrad"
        if curve.frequencies_hz.size >= 2:
            bw = bandwidth_hz(curve.frequencies_hz, curve.gain_db)
            crossing = phase_crossing_hz(curve.frequencies_hz, curve.phase_deg)
        else:
            bw = crossing = None
        summaries.append(FrSummaryRow(amplitude, bw, crossing, highest))
        for figure, value in (("bandwidth_hz", bw), ("phase_crossing_hz", crossing)):
            how = Measured.VALUE if value is not None else Measured.LOWER_BOUND
            measured.append((figure, at, value if value is not None else highest, how))
        for f, g, ph in zip(curve.frequencies_hz, curve.gain_db, curve.phase_deg, strict=True):
            if float(f) in p.check_at_hz:
                where = f"{amplitude:g} mrad, {float(f):g} Hz"
                measured.append(("gain_error_db", where, abs(float(g)), Measured.VALUE))
                measured.append(("phase_lag_deg", where, -float(ph), Measured.VALUE))
    return [*rows, *summaries], measured, ("bode", curves)


def _step(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    assert isinstance(p, StepTest)
    rows, measured, traces = [], [], []
    previous = 0.0
    steady = min(STEADY_WINDOW_S, 0.25 * p.hold_s)
    for i, size in enumerate(p.sizes_mrad):
        for item, target in ((2 * i, size), (2 * i + 1, 0.0)):
            start, stop = item_run(samples, item)
            t, ref, meas = _axis_signals(samples, start, stop, axis)
            label = f"{previous:g} -> {target:g} mrad"
            s = step_figures(
                t, ref, meas, step_size=(target - previous) * MRAD,
                settling_band_fraction=p.band_pct / 100.0, steady_window_s=steady,
            )  # fmt: skip
            error = abs(s.steady_state_error) / MRAD
            rows.append(
                StepRow(label, target - previous, s.rise_time_s, s.overshoot_percent,
                        s.settling_time_s, error)
            )  # fmt: skip
            measured += [
                ("rise_s", label, s.rise_time_s, Measured.VALUE),
                ("overshoot_pct", label, s.overshoot_percent, Measured.VALUE),
                ("settling_s", label, s.settling_time_s, Measured.VALUE),
                ("steady_state_error_mrad", label, error, Measured.VALUE),
            ]
            traces.append((label, t - s.step_time_s, ref / MRAD, meas / MRAD, target, previous))
            previous = target
    return rows, measured, ("step", (traces, p.band_pct))


def _segment(samples: Samples, phase: str) -> tuple[int, int]:
    runs = runs_of(samples, phase)
    if len(runs) != 1:
        raise AnalysisError(f"{len(runs)} {phase} segments in the run, 1 planned")
    return runs[0]


def _slew(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    assert isinstance(p, SlewTest)
    start, stop = _segment(samples, "triangle")
    t, ref, meas = _axis_signals(samples, start, stop, axis)
    s = slew_rate(t, ref, meas, window_s=SLEW_WINDOW_S)
    rows = [
        SlewRow("rising", s.measured.rising_rad_s, s.reference.rising_rad_s),
        SlewRow("falling", -s.measured.falling_rad_s, -s.reference.falling_rad_s),
    ]
    measured = [("rate_rad_s", r.direction, r.measured_rad_s, Measured.VALUE) for r in rows]
    return rows, measured, ("slew", (t, ref, meas))


def _hysteresis(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    assert isinstance(p, HysteresisTest)
    start, stop = _segment(samples, "triangle")
    t, ref, meas = _axis_signals(samples, start, stop, axis)
    period = (t[-1] - t[0]) / p.cycles  # whole periods of the formula
    if p.cycles >= 2:  # the first cycle left out: the transient after the approach
        keep = t >= t[0] + period
        t, ref, meas = t[keep], ref[keep], meas[keep]
    h = hysteresis(t, ref, meas, levels=p.levels)
    row = HysteresisRow(h.width_rad / MRAD, h.width_at_rad / MRAD, h.dead_band_rad / MRAD, h.gain)
    measured = [
        ("width_mrad", f"{p.amplitude_mrad:g} mrad", row.width_mrad, Measured.VALUE),
        ("dead_band_mrad", f"{p.amplitude_mrad:g} mrad", row.dead_band_mrad, Measured.VALUE),
    ]
    return [row], measured, ("hysteresis", (ref / MRAD, meas / MRAD, h))


def _drift(test: AcceptanceTest, samples: Samples, axis: int):
    p = test.parameters
    assert isinstance(p, DriftTest)
    start, stop = _segment(samples, "hold")
    rows, measured, traces = [], [], []
    for index, name in ((0, "alpha"), (1, "beta")):
        t, _, meas = _axis_signals(samples, start, stop, index)
        begin = float(t[0]) + p.settle_s
        d = drift_at_hold(t, meas, start_s=begin, hold_s=float(t[-1]) - begin)
        row = DriftRow(
            name, d.mean_rad / MRAD, d.drift_rate_rad_s / MRAD, d.drift_std_error_rad_s / MRAD,
            d.peak_to_peak_rad / MRAD, d.rms_about_trend_rad / MRAD,
        )  # fmt: skip
        rows.append(row)
        measured += [
            ("drift_rate_mrad_s", name, abs(row.drift_rate_mrad_s), Measured.VALUE),
            ("peak_to_peak_mrad", name, row.peak_to_peak_mrad, Measured.VALUE),
        ]
        traces.append((name, t, meas / MRAD, begin))
    return rows, measured, ("drift", traces)


_ANALYSE = {
    TestKind.FREQUENCY_RESPONSE: _frequency_response,
    TestKind.STEP: _step,
    TestKind.SLEW: _slew,
    TestKind.HYSTERESIS: _hysteresis,
    TestKind.DRIFT: _drift,
}
