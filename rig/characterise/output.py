"""A test's results on disk: a table as CSV and JSON whose columns are one dataclass's
fields (`table_columns`, `write_table`), and the figures (`bode_figure`,
`step_figure`, PNG, drawn off-screen as every figure is: `rig.figures`).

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
