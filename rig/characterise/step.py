"""A step test's analysis (`analyse_steps`): per step the rise time (10-90 %), the
overshoot, the settling time to the band, the steady-state error (`rig.analysis.
step_figures`, reckoned against the commanded step), and the peaks of the demanded
force and the spool command on each actuator (`peak_abs`).

What against what: on the tested axis, `q_meas` against `q_ref`. A step is the
trajectory generator's jerk-limited move to the target (segment `<item> move`) and
the dwell after it (`<item> dwell`); the record of a step starts one sample before
its move (at rest at the previous level) and ends with its dwell. The steady-state
error is over the dwell's last quarter (at most 0.25 s)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.analysis import peak_abs, step_figures
from rig.characterise.fr import AnalysisError
from rig.characterise.plan import StepPlan
from rig.characterise.samples import Samples

MEASURED = "q_meas (the transducer's angle) against q_ref (the jerk-limited reference)"


@dataclass(frozen=True, slots=True)
class StepRow:
    """One step: the row of step.csv and of step.json's steps (angles in mrad, times
    in ms; None where the figure is not reached: rise or settling)."""

    item: int
    from_mrad: float
    to_mrad: float
    step_mrad: float
    rise_time_ms: float | None
    overshoot_percent: float
    settling_time_ms: float | None
    band_percent: float
    steady_state_error_mrad: float
    force_1_peak_n: float
    force_2_peak_n: float
    spool_1_peak: float
    spool_2_peak: float


@dataclass(frozen=True)
class StepResult:
    plan: StepPlan
    rows: tuple[StepRow, ...]
    windows: tuple[tuple[int, int], ...]  # each step's [start, stop) in the samples


def _window(samples: Samples, item: int) -> tuple[int, int]:
    names = (f"{item} move", f"{item} dwell")
    inside = np.flatnonzero([s in names for s in samples.segment])
    if inside.size == 0:
        raise AnalysisError(
            f"no '{item} move' segment in the samples: a run cut short, or a recording of"
            " another test"
        )
    start, stop = int(inside[0]), int(inside[-1]) + 1
    return max(start - 1, 0), stop


def analyse_steps(plan: StepPlan, samples: Samples) -> StepResult:
    axis = plan.axis.index
    rows, windows = [], []
    for item, target in plan.steps():
        start, stop = _window(samples, item)
        t = samples.t[start:stop]
        ref = samples.q_ref[start:stop, axis]
        meas = samples.q_meas[start:stop, axis]
        ok = np.isfinite(meas)
        t, ref_ok, meas = t[ok], ref[ok], meas[ok]
        size = target - float(ref[0])
        figures = step_figures(
            t, ref_ok, meas, step_size=size, settling_band_fraction=plan.band_fraction,
            steady_window_s=min(0.25, plan.hold_s / 4.0),
        )  # fmt: skip
        ts = samples.t[start:stop]
        peaks = [
            peak_abs(ts, np.nan_to_num(samples.force[start:stop, k])).value for k in (0, 1)
        ] + [peak_abs(ts, np.nan_to_num(samples.spool[start:stop, k])).value for k in (0, 1)]

        def ms(x: float | None) -> float | None:
            return None if x is None else x * 1e3

        rows.append(
            StepRow(
                item, float(ref[0]) * 1e3, target * 1e3, size * 1e3, ms(figures.rise_time_s),
                figures.overshoot_percent, ms(figures.settling_time_s),
                plan.band_fraction * 100.0, figures.steady_state_error * 1e3, *peaks,
            )
        )  # fmt: skip
        windows.append((start, stop))
    return StepResult(plan, tuple(rows), tuple(windows))
