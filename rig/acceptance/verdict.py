"""The figures each kind of test yields, and how a limit on one is judged: PASS or
FAIL and by how much (`judge`).

A figure's measurement is a value in its unit, or a bound: `LOWER_BOUND` when the test
shows only that the figure lies above the value (a -3 dB bandwidth not reached below
the highest frequency measured lies above it), or no value at all (a step that never
settles into its band). The margin is what stands between the value and the limit, on
the passing side positive: for `max_X`, limit - value; for `min_X`, value - limit; and
in percent of the limit's magnitude. A bound passes only where it decides the verdict
(a lower bound above a `min_` limit); where it cannot decide, the check fails and says
why (the test did not measure far enough), as does a figure with no value.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from rig.acceptance.model import Bound, Limit, TestKind


@dataclass(frozen=True, slots=True)
class Figure:
    unit: str
    meaning: str


FIGURES: dict[TestKind, dict[str, Figure]] = {
    TestKind.FREQUENCY_RESPONSE: {
        "bandwidth_hz": Figure("Hz", "the -3 dB bandwidth, per amplitude"),
        "phase_crossing_hz": Figure("Hz", "the -90° frequency, per amplitude"),
        "gain_error_db": Figure("dB", "|gain| at each of check_at_hz, per amplitude"),
        "phase_lag_deg": Figure("deg", "the lag (-phase) at each of check_at_hz, per amplitude"),
    },
    TestKind.STEP: {
        "rise_s": Figure("s", "rise time 10-90 %, per step"),
        "overshoot_pct": Figure("%", "overshoot in % of the step, per step"),
        "settling_s": Figure("s", "settling time to the band, per step"),
        "steady_state_error_mrad": Figure("mrad", "|steady-state error|, per step"),
    },
    TestKind.SLEW: {
        "rate_rad_s": Figure("rad/s", "the measured peak rate, each direction"),
        "stroke_rate_rad_s": Figure(
            "rad/s", "the measured rate's median over the constant-rate strokes, each direction"
        ),
    },
    TestKind.HYSTERESIS: {
        "width_mrad": Figure("mrad", "the loop's largest width"),
        "dead_band_mrad": Figure("mrad", "the dead band (mean width over the gain)"),
    },
    TestKind.DRIFT: {
        "drift_rate_mrad_s": Figure("mrad/s", "|drift rate| over the hold, per axis"),
        "peak_to_peak_mrad": Figure("mrad", "peak-to-peak over the hold, per axis"),
    },
}
"""Every figure a limit may name, per kind: `min_NAME` or `max_NAME` in the file."""


class Measured(enum.Enum):
    """What a measurement says of its figure."""

    VALUE = "value"  # the figure is the value
    LOWER_BOUND = "lower_bound"  # the figure lies above the value (not reached below it)
    NONE = "none"  # no value (never reached: a step that never settles)


class Verdict(enum.Enum):
    PASS = "PASS"
    FAIL = "FAIL"


@dataclass(frozen=True, slots=True)
class Check:
    """One limit judged on one measurement: `at` says which (an amplitude and
    frequency, a step, an axis); `difference` (the figure's unit) and `percent` (of the
    limit) the margin, positive on the passing side, None when there is no value."""

    figure: str
    at: str
    unit: str
    bound: Bound
    limit: float
    key: str
    value: float | None
    measured: Measured
    verdict: Verdict
    difference: float | None
    percent: float | None
    note: str = ""

    @property
    def passed(self) -> bool:
        return self.verdict is Verdict.PASS

    def describe(self) -> str:
        """One line: `overshoot_pct (0 -> 5 mrad) 6 %, limit <= 5 %: FAIL by 1 % (20 % of
        the limit)`."""
        unit = f" {self.unit}"
        sign = "<=" if self.bound is Bound.MAX else ">="
        if self.value is None:
            shown = "no value"
        else:
            shown = f"{'> ' if self.measured is Measured.LOWER_BOUND else ''}{self.value:.4g}{unit}"
        text = f"{self.figure} ({self.at}) {shown}, limit {sign} {self.limit:g}{unit}: "
        text += self.verdict.value
        if self.difference is not None:
            word = "margin" if self.passed else "by"
            text += f" {word} {abs(self.difference):.4g}{unit}"
            if self.percent is not None:
                text += f" ({abs(self.percent):.3g} % of the limit)"
        if self.note:
            text += f"; {self.note}"
        return text


def margin(bound: Bound, value: float, limit: float) -> tuple[float, float | None]:
    """(difference, percent): how far `value` is inside `limit` (negative: outside),
    in the figure's unit and in % of |limit| (None for a limit of 0)."""
    difference = limit - value if bound is Bound.MAX else value - limit
    percent = 100.0 * difference / abs(limit) if limit != 0.0 else None
    return difference, percent


def judge(
    limit: Limit, unit: str, at: str, value: float | None, measured: Measured = Measured.VALUE
) -> Check:
    """The check of `limit` on one measurement (the module's docstring says how)."""
    if value is None or measured is Measured.NONE or not math.isfinite(value):
        return Check(
            limit.figure, at, unit, limit.bound, limit.value, limit.key, None, Measured.NONE,
            Verdict.FAIL, None, None, "not measured (never reached)",
        )  # fmt: skip
    value = float(value)
    difference, percent = margin(limit.bound, value, limit.value)
    passed = difference >= 0.0
    note = ""
    if measured is Measured.LOWER_BOUND:
        # the figure is above `value`: that decides a min limit it clears, nothing else
        if limit.bound is Bound.MAX:
            passed = False  # a lower bound under a max limit decides nothing
            note = (
                "the figure lies above the value, beyond the limit"
                if difference < 0.0
                else "only a lower bound: the figure lies above the value (measure further)"
            )
        elif passed:
            note = "not reached within the frequencies measured: at least this margin"
        else:
            note = "not reached within the frequencies measured, which end below the limit"
    verdict = Verdict.PASS if passed else Verdict.FAIL
    return Check(
        limit.figure, at, unit, limit.bound, limit.value, limit.key, value, measured, verdict,
        difference, percent, note,
    )  # fmt: skip
