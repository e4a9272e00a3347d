"""A test's results on disk: a table as CSV and JSON whose columns are one dataclass's
fields (`table_columns`, `write_table`), and the figures (`bode_figure`,
`step_figure`, `triangle_figure`, `hold_figure`, PNG, drawn off-screen as every figure
is: `rig.figures`; the acceptance report draws its tests with the same `draw_`
functions).

JSON: {"test": the plan, "measured": what against what, "<rows>": [one object per row,
the CSV's columns as keys], "summary": [...]}; a number that is not finite, or a
figure not reached, is null in JSON and empty in CSV.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rig.characterise.plan import Plan, to_json


def table_columns(row_type: type) -> tuple[str, ...]:
    """The columns of a table of `row_type` (a dataclass): its fields, in order."""
    return tuple(f.name for f in dataclasses.fields(row_type))


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def row_values(row: Any) -> dict[str, Any]:
    return {name: _plain(getattr(row, name)) for name in table_columns(type(row))}


def write_csv(path: Path, row_type: type, rows: Sequence[Any]) -> Path:
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(table_columns(row_type))
        for row in rows:
            writer.writerow(["" if v is None else v for v in row_values(row).values()])
    return path


def write_json(
    path: Path, plan: Plan, measured: str, tables: dict[str, Sequence[Any]], **extra: Any
) -> Path:
    body: dict[str, Any] = {"test": json.loads(to_json(plan)), "measured": measured}
    for name, rows in tables.items():
        body[name] = [row_values(row) for row in rows]
    body.update({k: _plain(v) for k, v in extra.items()})
    path.write_text(json.dumps(body, indent=1, allow_nan=False) + "\n")
    return path


def bode_figure(path: Path, result: Any, title: str) -> Path:
    """Gain (dB) and phase (deg) against frequency (log), one curve per amplitude
    (stepped: markers on each point; swept: the line where the coherence is >= 0.9)."""
    from rig.figures import bode_axes, finish_bode

    fig, gain, phase = bode_axes()
    stepped = result.plan.excitation.value == "stepped"
    for summary, curve in zip(result.summaries, result.curves, strict=True):
        label = f"{summary.amplitude_mrad:g} mrad"
        if summary.bandwidth_hz is not None:
            label += f", -3 dB {summary.bandwidth_hz:.3g} Hz"
        if summary.minus90_hz is not None:
            label += f", -90° {summary.minus90_hz:.3g} Hz"
        shown = curve if stepped else curve.above(0.9)
        style = dict(marker="o", markersize=4) if stepped else {}
        (line,) = gain.semilogx(shown.frequencies_hz, shown.gain_db, label=label, **style)
        phase.semilogx(shown.frequencies_hz, shown.phase_deg, color=line.get_color(), **style)
    finish_bode(gain, phase)
    gain.set_title(title, fontsize=10)
    gain.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def step_figure(path: Path, result: Any, samples: Any, title: str) -> Path:
    """Each step's reference and measured angle (mrad) against time from its start."""
    from rig.figures import agg_figure

    axis = result.plan.axis.index
    fig = agg_figure(7.5, 4.5)
    ax = fig.subplots()
    for row, (start, stop) in zip(result.rows, result.windows, strict=True):
        t = samples.t[start:stop] - samples.t[start]
        (line,) = ax.plot(
            t, samples.q_meas[start:stop, axis] * 1e3, label=f"{row.step_mrad:+g} mrad"
        )
        ax.plot(t, samples.q_ref[start:stop, axis] * 1e3, color=line.get_color(), linestyle=":")
    ax.set_xlabel("time from the step, s")
    ax.set_ylabel("angle, mrad (dotted: reference)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def draw_slew(ax: Any, t: Any, ref: Any, meas: Any, window_s: float = 0.02) -> None:
    """The measured and the reference rate (rad/s: the slope over `window_s`, as the
    slew analysis takes it) against run time, on uniform samples (`uniform_signals`)."""
    import numpy as np

    from rig.analysis.slew import rate_rad_s

    samples = 2 * round(0.5 * window_s / float(np.median(np.diff(t)))) + 1
    ax.plot(t, rate_rad_s(t, meas, samples), label="measured rate")
    ax.plot(t, rate_rad_s(t, ref, samples), linestyle=":", color="0.3", label="reference rate")
    ax.set_xlabel("run time, s")
    ax.set_ylabel(f"rate, rad/s ({window_s * 1e3:g} ms slope)")
    ax.grid(True, alpha=0.3)


def draw_hysteresis(ax: Any, ref_mrad: Any, meas_mrad: Any, loop: Any) -> None:
    """The loop (`rig.analysis.Hysteresis`): the samples, and each stroke's level means,
    less the loop's gain times the reference, so that its width shows."""
    ax.plot(ref_mrad, meas_mrad - loop.gain * ref_mrad, color="0.75", linewidth=0.6,
            label="samples")  # fmt: skip
    levels = loop.levels_rad / 1e-3
    ax.plot(levels, loop.up_rad / 1e-3 - loop.gain * levels, marker=".", label="up stroke")
    ax.plot(levels, loop.down_rad / 1e-3 - loop.gain * levels, marker=".", label="down stroke")
    ax.set_xlabel("reference, mrad")
    ax.set_ylabel(f"measured - {loop.gain:.4f} x reference, mrad")
    ax.grid(True, alpha=0.3)


def drift_traces(result: Any, samples: Any) -> list[tuple[str, Any, Any, float]]:
    """A hold's (axis, t, q_meas in mrad, when it is judged from) per axis."""
    from rig.characterise.triangle import MRAD, axis_signals

    traces = []
    for row, figures in zip(result.rows, result.figures, strict=True):
        t, _, meas = axis_signals(samples, *result.window, 0 if row.axis == "alpha" else 1)
        traces.append((row.axis, t, meas / MRAD, figures.start_s))
    return traces


def draw_drift(axes: Sequence[Any], traces: Sequence[tuple[str, Any, Any, float]]) -> None:
    """Each axis's hold (`drift_traces`) on its own axes: the measured angle, where the
    hold is judged from, and the least-squares trend from there."""
    import numpy as np

    for ax, (name, t, meas, begin) in zip(axes, traces, strict=True):
        ax.plot(t, meas, linewidth=0.8, label=f"{name} measured")
        ax.axvline(begin, color="0.5", linestyle=":", linewidth=1, label="hold judged from")
        held = t >= begin
        if np.count_nonzero(held) >= 2:
            slope, offset = np.polyfit(t[held], meas[held], 1)
            ax.plot(t[held], slope * t[held] + offset, color="tab:red", linewidth=1,
                    label=f"trend {slope:.3g} mrad/s")  # fmt: skip
        ax.set_ylabel("mrad")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("run time, s")


def triangle_figure(path: Path, result: Any, samples: Any, title: str) -> Path:
    """The slew rates over the triangle, and below them its hysteresis loop (when it
    has one: a triangle of two cycles or more)."""
    from rig.characterise.triangle import MRAD, uniform_signals
    from rig.figures import agg_figure

    loop = result.hysteresis
    fig = agg_figure(7.5, 4.5 if loop is None else 9.0)
    axes = fig.subplots(1 if loop is None else 2, 1, squeeze=False)[:, 0]
    t, ref, meas, _ = uniform_signals(samples, *result.slew.window, result.plan.axis.index)
    draw_slew(axes[0], t, ref, meas, result.plan.window_s)
    axes[0].legend(fontsize=8)
    if loop is not None:
        _, loop_ref, loop_meas = loop.signals
        draw_hysteresis(axes[1], loop_ref / MRAD, loop_meas / MRAD, loop.loop)
        axes[1].legend(fontsize=8)
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def hold_figure(path: Path, result: Any, samples: Any, title: str) -> Path:
    """Each axis's angle over the hold, with its trend (`draw_drift`)."""
    from rig.figures import agg_figure

    fig = agg_figure(7.5, 5.5)
    axes = fig.subplots(2, 1, sharex=True)
    draw_drift(axes, drift_traces(result, samples))
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def read_curves(path: Path) -> dict[float, Any]:
    """An `fr.json`'s curves, one `rig.analysis.FrequencyResponse` per amplitude (mrad):
    what `rig.characterise.compare` takes, to hold one test against another."""
    import numpy as np

    from rig.analysis import FrequencyResponse

    body = json.loads(Path(path).read_text())
    rows: dict[float, list[dict[str, Any]]] = {}
    for point in body["points"]:
        rows.setdefault(point["amplitude_mrad"], []).append(point)

    def column(points: list[dict[str, Any]], name: str) -> Any:
        return np.array([np.nan if p[name] is None else p[name] for p in points], float)

    curves = {}
    for amplitude, points in rows.items():
        points.sort(key=lambda p: p["frequency_hz"])
        curves[amplitude] = FrequencyResponse(
            column(points, "frequency_hz"), column(points, "gain_db"),
            column(points, "phase_deg"), column(points, "coherence"),
        )  # fmt: skip
    return curves
