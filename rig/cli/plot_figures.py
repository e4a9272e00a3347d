"""The figures of `rigctl plot` (rig.cli.plot, which lists them): for each controller run
of a recording, one matplotlib Figure per name of FIGURE_NAMES (`iter_figures`), written
as PNG files (`write_figures`). Matplotlib through `matplotlib.figure.Figure` with the
Agg canvas, no pyplot: no display needed, no global state.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.fault_kinds import kind_named
from rig.modes import Mode

if TYPE_CHECKING:
    import numpy as np  # at run time imported where used: not on every rigctl's start
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from rig.config import RigConfig
    from rig.recording import Message, Recording, StateSamples

DEFAULT_DPI = 100
MAX_LINE_POINTS = 40_000  # per line: beyond this, min/max per bucket (spikes kept)

MODE_COLOURS = {
    Mode.INIT.value: "#c7c7c7",
    Mode.IDLE.value: "#e3e3e3",
    Mode.ARMED.value: "#9ecae1",
    Mode.RUNNING.value: "#74c476",
    Mode.FAULT.value: "#fd8d3c",
    Mode.ESTOP.value: "#de2d26",
}
SHADED_MODES = (Mode.FAULT.value, Mode.ESTOP.value)
AXES = ("alpha", "beta")
ACTUATORS = ("actuator 1", "actuator 2")
PAIR_COLOURS = ("tab:blue", "tab:orange")
MOVING_MODES = (Mode.ARMED.value, Mode.RUNNING.value)
FIGURE_SIZES = {  # inches; pixels = inches x --dpi
    "angles": (10.0, 6.0),
    "tracking": (10.0, 4.5),
    "forces": (10.0, 4.5),
    "spools": (10.0, 4.5),
    "strokes": (10.0, 4.5),
    "timing": (10.0, 4.0),
    "modes": (10.0, 3.6),
}
FIGURE_NAMES = tuple(FIGURE_SIZES)


@dataclass(frozen=True, slots=True)
class _Run:
    """One controller run of a recording and what the figures need around it."""

    state: StateSamples
    status: tuple[Message, ...]
    title: str  # "run.mcap, rig tvc" (+ ", run 2 of 3")
    stroke_limits_m: tuple[float, float]
    stroke_margin_m: float
    period_us: float


def write_figures(
    recording: Recording, config: RigConfig, out_dir: Path, *, dpi: int = DEFAULT_DPI
) -> list[Path]:
    """The figures of every run of the recording as PNGs in out_dir; their paths."""
    paths = []
    for name, figure in iter_figures(recording, config):
        path = Path(out_dir) / f"{name}.png"
        figure.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def iter_figures(recording: Recording, config: RigConfig) -> Iterator[tuple[str, Figure]]:
    """(file name without .png, figure) of each figure of each run, in order."""
    from rig.model import RigModel

    model = RigModel.from_config(config)
    runs = recording.state.runs()
    stem = recording.path.stem
    base = f"{recording.path.name}, rig {recording.rig_id or '?'}"
    log_ns = recording.state.log_ns
    for k, (start, stop) in enumerate(runs, 1):
        state = recording.state.part(start, stop)
        if len(state) < 2:
            print(f"{recording.path}: run {k} has {len(state)} sample: not plotted")
            continue
        # a status belongs to the run whose first sample came before it
        lo = int(log_ns[start]) if k > 1 else -math.inf
        hi = int(log_ns[stop]) if stop < len(log_ns) else math.inf
        run = _Run(
            state=state,
            status=tuple(m for m in recording.status if lo <= m.log_ns < hi),
            title=base + (f", run {k} of {len(runs)}" if len(runs) > 1 else ""),
            stroke_limits_m=(model.stroke_min_m, model.stroke_max_m),
            stroke_margin_m=config.safety.stroke_margin_m,
            period_us=1e6 / config.controller.rate_hz,
        )
        prefix = f"{stem}-run{k}" if len(runs) > 1 else stem
        for name in FIGURE_NAMES:
            yield f"{prefix}-{name}", _BUILDERS[name](run)


def _new_figure(name: str) -> Figure:
    from rig.figures import agg_figure

    return agg_figure(*FIGURE_SIZES[name], layout="constrained")


def _spans(t: np.ndarray, labels: Sequence[str]) -> list[tuple[float, float, str]]:
    """(t_start, t_end, label) of each stretch of equal labels; a stretch ends where the
    next begins (the last at the last t)."""
    out: list[tuple[float, float, str]] = []
    n = len(labels)
    if n == 0:
        return out
    start = 0
    for i in range(1, n + 1):
        if i == n or labels[i] != labels[start]:
            end_t = float(t[i]) if i < n else float(t[-1])
            out.append((float(t[start]), end_t, labels[start]))
            start = i
    return out


def _shade_faults(ax: Axes, run: _Run) -> None:
    for t0, t1, mode in _spans(run.state.t, run.state.mode):
        if mode in SHADED_MODES:
            ax.axvspan(t0, max(t1, t0 + 1e-3), color=MODE_COLOURS[mode], alpha=0.25, lw=0)


def _shade_legend(ax: Axes, run: _Run) -> list[Any]:
    from matplotlib.patches import Patch

    present = {m for m in run.state.mode if m in SHADED_MODES}
    return [
        Patch(color=MODE_COLOURS[m], alpha=0.25, label=f"mode {m}")
        for m in SHADED_MODES
        if m in present
    ]


def _decimate(t: np.ndarray, y: np.ndarray, limit: int = MAX_LINE_POINTS):
    """t, y with at most ~limit points: the min and max of each bucket, in time order,
    so that spikes survive (plain striding would drop them)."""
    import numpy as np

    n = len(t)
    if n <= limit:
        return t, y
    buckets = limit // 2
    size = math.ceil(n / buckets)
    pad = buckets * size - n
    tb = np.concatenate([t, np.full(pad, t[-1])]).reshape(buckets, size)
    yb = np.concatenate([y, np.full(pad, np.nan)]).reshape(buckets, size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN buckets
        i_min = np.nanargmin(np.where(np.isnan(yb), np.inf, yb), axis=1)
        i_max = np.nanargmax(np.where(np.isnan(yb), -np.inf, yb), axis=1)
    rows = np.arange(buckets)
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    t_out = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    y_out = np.column_stack([yb[rows, first], yb[rows, second]]).ravel()
    return t_out, y_out


def _plot(ax: Axes, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    tt, yy = _decimate(t, y)
    ax.plot(tt, yy, **kw)


def _finish_time_axes(ax: Axes, run: _Run) -> None:
    import numpy as np

    ax.grid(True, alpha=0.3)
    t = run.state.t
    finite = t[np.isfinite(t)]
    if finite.size:
        ax.set_xlim(float(finite[0]), float(finite[-1]) if finite[-1] > finite[0] else None)


def _fig_angles(run: _Run) -> Figure:
    import numpy as np

    s = run.state
    fig = _new_figure("angles")
    axes = fig.subplots(2, 1, sharex=True)
    for i, ax in enumerate(axes):
        _shade_faults(ax, run)
        _plot(ax, s.t, np.degrees(s.q_meas[:, i]), color="0.55", lw=0.8, label="measured")
        _plot(ax, s.t, np.degrees(s.q_est[:, i]), color="tab:blue", lw=1.2, label="estimate")
        _plot(
            ax, s.t, np.degrees(s.q_ref[:, i]), color="tab:red", lw=1.0, ls="--", label="reference"
        )
        ax.set_ylabel(f"{AXES[i]} (deg)")
        _finish_time_axes(ax, run)
    handles, _ = axes[0].get_legend_handles_labels()
    axes[0].legend(
        handles=handles + _shade_legend(axes[0], run), loc="upper right", ncols=5, fontsize="small"
    )
    axes[-1].set_xlabel("controller time t (s)")
    fig.suptitle(f"Angles against the reference (deg) — {run.title}")
    return fig


def _fig_tracking(run: _Run) -> Figure:
    import numpy as np

    s = run.state
    fig = _new_figure("tracking")
    ax = fig.subplots()
    _shade_faults(ax, run)
    error_mrad = (s.q_est - s.q_ref) * 1e3
    moving = np.array([m in MOVING_MODES for m in s.mode], dtype=bool)
    for i in range(2):
        e = error_mrad[:, i]
        sel = e[moving & np.isfinite(e)]
        if sel.size:
            stats = f"RMS {np.sqrt(np.mean(sel**2)):.3g}, max {np.max(np.abs(sel)):.3g} mrad"
        else:
            stats = "never armed"
        _plot(ax, s.t, e, color=PAIR_COLOURS[i], lw=0.9, label=f"{AXES[i]}: {stats}")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_ylabel("q_est − q_ref (mrad)")
    ax.set_xlabel("controller time t (s)")
    _finish_time_axes(ax, run)
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(
        handles=handles + _shade_legend(ax, run),
        loc="upper right",
        fontsize="small",
        title="RMS and max while armed or running",
        title_fontsize="small",
    )
    fig.suptitle(f"Tracking error, estimate − reference (mrad) — {run.title}")
    return fig


def _fig_pair(
    name: str, run: _Run, values: np.ndarray, ylabel: str, title: str
) -> tuple[Figure, Axes]:
    s = run.state
    fig = _new_figure(name)
    ax = fig.subplots()
    _shade_faults(ax, run)
    for i in range(2):
        _plot(ax, s.t, values[:, i], color=PAIR_COLOURS[i], lw=0.9, label=ACTUATORS[i])
    ax.set_ylabel(ylabel)
    ax.set_xlabel("controller time t (s)")
    _finish_time_axes(ax, run)
    fig.suptitle(f"{title} — {run.title}")
    return fig, ax


def _fig_forces(run: _Run) -> Figure:
    fig, ax = _fig_pair("forces", run, run.state.force, "force (N)", "Demanded actuator forces (N)")
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + _shade_legend(ax, run), loc="upper right", fontsize="small")
    return fig


def _fig_spools(run: _Run) -> Figure:
    import numpy as np

    fig, ax = _fig_pair(
        "spools",
        run,
        run.state.spool,
        "spool (fraction of full opening)",
        "Spool commands (fraction of full opening, [−1, 1])",
    )
    for level in (-1.0, 1.0):
        ax.axhline(level, color="tab:red", lw=0.8, ls=":")
    ax.axhline(0.0, color="0.3", lw=0.6)
    spool = run.state.spool[np.isfinite(run.state.spool)]
    peak = float(np.max(np.abs(spool))) if spool.size else 0.0
    # most of the time far inside ±1: zoom, but keep full opening in view when reached
    limit = 1.05 if peak > 0.5 else max(peak * 1.2, 0.02)
    ax.set_ylim(-limit, limit)
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(
        handles=handles + _shade_legend(ax, run),
        loc="upper right",
        fontsize="small",
        title=f"peak |spool| {peak:.3f}",
        title_fontsize="small",
    )
    return fig


def _fig_strokes(run: _Run) -> Figure:
    s = run.state
    lo, hi = (x * 1e3 for x in run.stroke_limits_m)
    margin = run.stroke_margin_m * 1e3
    fig, ax = _fig_pair(
        "strokes",
        run,
        s.d * 1e3,
        "actuator length (mm)",
        "Actuator lengths against the stroke limits (mm)",
    )
    ax.axhline(lo, color="tab:red", lw=1.2, label=f"stroke limits {lo:.0f} / {hi:.0f} mm")
    ax.axhline(hi, color="tab:red", lw=1.2)
    if margin > 0:
        ax.axhline(
            lo + margin,
            color="tab:red",
            lw=0.8,
            ls="--",
            label=f"safety margin {margin:g} mm (fault)",
        )
        ax.axhline(hi - margin, color="tab:red", lw=0.8, ls="--")
    span = hi - lo
    ax.set_ylim(lo - 0.05 * span, hi + 0.05 * span)
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + _shade_legend(ax, run), loc="center right", fontsize="small")
    return fig


def _fig_timing(run: _Run) -> Figure:
    import numpy as np
    from matplotlib.ticker import NullFormatter

    s = run.state
    fig = _new_figure("timing")
    axes = fig.subplots(1, 2)
    series = (
        (s.late_us, "wake-up after the deadline, late_us (µs)", "tab:purple", False),
        (s.compute_us, "read → write in the controller, compute_us (µs)", "tab:green", True),
    )
    for ax, (values, label, colour, with_period) in zip(axes, series, strict=True):
        v = values[np.isfinite(values)]
        ax.set_xlabel(label)
        if v.size == 0:
            ax.text(
                0.5,
                0.5,
                "not measured (lockstep)",
                ha="center",
                va="center",
                transform=ax.transAxes,
                fontsize="large",
                color="0.35",
            )
            ax.set_yticks([])
            ax.set_xticks([])
            continue
        p50, p99, p999 = np.percentile(v, [50, 99, 99.9])
        peak = float(np.max(v))
        # a few stalls of 10+ ms would squeeze the rest into two bins: the axis ends
        # past the 99.9th percentile (and the period), the stalls are counted in a note
        top = max(min(p999 * 1.5, peak), run.period_us * 1.1 if with_period else 0.0, 1.0)
        low = min(0.0, float(np.min(v)))
        beyond = int(np.count_nonzero(v > top))
        ax.hist(
            np.minimum(v, top),
            bins=np.linspace(low, top, 101),
            color=colour,
            alpha=0.85,
            histtype="stepfilled",
        )
        ax.set_yscale("log")
        # unlabelled minor ticks: the labels cost most of the drawing, and say little
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_ylabel("cycles (log)")
        text = f"n {v.size}\np50 {p50:.0f} µs\np99 {p99:.0f} µs\nmax {peak:.0f} µs"
        if beyond:
            text += f"\n{beyond} beyond {top:.0f} µs\n(in the last bin)"
        ax.text(
            0.97,
            0.95,
            text,
            ha="right",
            va="top",
            transform=ax.transAxes,
            fontsize="small",
            bbox={"facecolor": "white", "alpha": 0.8, "lw": 0},
        )
        if with_period and run.period_us <= top:
            ax.axvline(run.period_us, color="tab:red", lw=1.0, ls="--")
            ax.annotate(
                f"period {run.period_us:.0f} µs",
                (run.period_us, 0.5),
                xycoords=ax.get_xaxis_transform(),
                xytext=(-4, 0),
                textcoords="offset points",
                rotation=90,
                ha="right",
                va="center",
                color="tab:red",
                fontsize="small",
            )
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Cycle timing (µs, count on a log scale) — {run.title}")
    return fig


def fault_onsets(run_state: StateSamples, status: Sequence[Message]) -> list[tuple[float, str]]:
    """(t, fault) for each fault when it first appears latched, in the state samples or
    in a status message (whichever says so first), in time order."""
    first: dict[str, float] = {}
    previous: tuple[str, ...] = ()
    for t, faults in zip(run_state.t.tolist(), run_state.faults, strict=True):
        if faults != previous:
            for f in faults:
                if f not in previous and (f not in first or t < first[f]):
                    first[f] = t
            previous = faults
    for message in status:
        body = message.body
        if not isinstance(body, dict) or not isinstance(body.get("faults"), list):
            continue
        t = body.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool):
            continue
        for f in body["faults"]:
            f = str(f)
            if f not in first or t < first[f]:
                first[f] = float(t)
    return sorted(((t, f) for f, t in first.items()), key=lambda x: x[0])


def _fig_modes(run: _Run) -> Figure:
    import numpy as np
    from matplotlib.patches import Patch

    s = run.state
    fig = _new_figure("modes")
    ax = fig.subplots()
    rows = {"mode": 2.0, "segment": 1.0, "status": 0.0}
    present = []
    for t0, t1, mode in _spans(s.t, s.mode):
        ax.broken_barh(
            [(t0, max(t1 - t0, 1e-3))],
            (rows["mode"] - 0.4, 0.8),
            color=MODE_COLOURS.get(mode, "white"),
            edgecolor="none",
        )
        if mode not in present:
            present.append(mode)
    t_all = s.t[np.isfinite(s.t)]
    width = float(t_all[-1] - t_all[0]) if t_all.size > 1 else 1.0
    for k, (t0, t1, seg) in enumerate(_spans(s.t, s.segment)):
        ax.broken_barh(
            [(t0, max(t1 - t0, 1e-3))],
            (rows["segment"] - 0.4, 0.8),
            color=("0.85", "0.93")[k % 2],
            edgecolor="none",
        )
        if t1 - t0 > 0.06 * width:  # a label only where it fits
            ax.text(
                (t0 + t1) / 2,
                rows["segment"],
                seg,
                ha="center",
                va="center",
                fontsize="x-small",
                clip_on=True,
            )
    status_t = [
        (float(m.body["t"]), str(m.body.get("mode", "")))
        for m in run.status
        if isinstance(m.body, dict) and isinstance(m.body.get("t"), int | float)
    ]
    for t, mode in status_t:
        ax.plot(
            [t], [rows["status"]], marker="|", ms=14, mew=1.5, color=MODE_COLOURS.get(mode, "0.3")
        )
    onsets = fault_onsets(s, run.status)
    for j, (t, fault) in enumerate(onsets):
        kind = kind_named(fault)
        ax.axvline(t, color="black", lw=1.0, ls="--")
        ax.text(
            t,
            2.55 + 0.28 * (j % 2),
            f" {kind} (t = {t:.3f} s)",
            fontsize="x-small",
            ha="left",
            va="bottom",
            clip_on=False,
        )
    ax.set_yticks(list(rows.values()), ["mode", "segment", f"status ({len(status_t)})"])
    ax.set_ylim(-0.6, 3.3)
    ax.set_xlabel("controller time t (s)")
    _finish_time_axes(ax, run)
    ax.grid(False)
    handles = [Patch(color=MODE_COLOURS.get(m, "white"), label=m) for m in present]
    if onsets:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="black", ls="--", label="fault onset"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="small")
    summary = f"{len(onsets)} fault(s)" if onsets else "no faults"
    fig.suptitle(f"Modes, program segments and faults ({summary}) — {run.title}")
    return fig


_BUILDERS = {
    "angles": _fig_angles,
    "tracking": _fig_tracking,
    "forces": _fig_forces,
    "spools": _fig_spools,
    "strokes": _fig_strokes,
    "timing": _fig_timing,
    "modes": _fig_modes,
}
