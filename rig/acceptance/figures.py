"""The report's figures, one PNG per test (matplotlib, the Agg canvas per figure: a
caller's pyplot backend is left alone), each with its limits drawn where a figure has a
place on the plot: the Bode plot with the -3 dB and -90° levels and the bandwidth and
gain limits, the step responses with their settling band, the hysteresis loop with its
branches, the slew's strokes, the drift's holds with their trend."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rig.acceptance.analyse import TestResult
from rig.acceptance.model import AcceptanceTest, Bound
from rig.characterise.output import draw_drift, draw_hysteresis, draw_slew
from rig.figures import agg_figure, bode_axes, finish_bode


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (7.5, 4.5), **kw: Any):
    fig = agg_figure(*size)
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def _limit(test: AcceptanceTest, figure: str) -> list[tuple[Bound, float]]:
    return [(lim.bound, lim.value) for lim in test.limits if lim.figure == figure]


def draw(path: Path, test: AcceptanceTest, result: TestResult) -> Path | None:
    """The test's figure in `path` (None: the test has no samples to draw)."""
    if result.plot is None:
        return None
    kind, data = result.plot
    title = f"{test.key} {test.name} ({test.kind.value}): {result.status.value}"
    fig = _DRAW[kind](test, data)
    fig.axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _bode(test: AcceptanceTest, curves: Any):
    fig, gain, phase = bode_axes()
    for amplitude, curve in curves:
        (line,) = gain.semilogx(
            curve.frequencies_hz, curve.gain_db, marker="o", markersize=4,
            label=f"{amplitude:g} mrad",
        )  # fmt: skip
        phase.semilogx(curve.frequencies_hz, curve.phase_deg, marker="o", markersize=4,
                       color=line.get_color())  # fmt: skip
    finish_bode(gain, phase, "gain, dB (measured / reference)")
    for bound, value in _limit(test, "bandwidth_hz"):
        gain.axvline(value, color="tab:red", linestyle="--", linewidth=1,
                     label=f"{bound.value} bandwidth {value:g} Hz")  # fmt: skip
    for bound, value in _limit(test, "phase_crossing_hz"):
        phase.axvline(value, color="tab:red", linestyle="--", linewidth=1,
                      label=f"{bound.value} -90° frequency {value:g} Hz")  # fmt: skip
    for bound, value in _limit(test, "gain_error_db"):
        if bound is Bound.MAX:
            gain.axhspan(-value, value, color="tab:green", alpha=0.1,
                         label=f"|gain| <= {value:g} dB")  # fmt: skip
    for bound, value in _limit(test, "phase_lag_deg"):
        if bound is Bound.MAX:
            phase.axhline(-value, color="tab:red", linestyle="--", linewidth=1,
                          label=f"lag <= {value:g}°")  # fmt: skip
    for ax in (gain, phase):
        ax.legend(fontsize=7)
    return fig


def _step(test: AcceptanceTest, data: Any):
    traces, band_pct = data
    n = len(traces)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = _figure(rows, cols, (7.5, 2.4 * rows + 0.8))
    for k, (label, t, ref, meas, target, previous) in enumerate(traces):
        ax = axes[k // cols][k % cols]
        ax.plot(t, meas, label="measured")
        ax.plot(t, ref, linestyle=":", color="0.3", label="reference")
        band = abs(target - previous) * band_pct / 100.0
        ax.axhspan(target - band, target + band, color="tab:green", alpha=0.15,
                   label=f"±{band_pct:g} % band")  # fmt: skip
        ax.set_xlabel(f"s from the step ({label})", fontsize=8)
        ax.set_ylabel("mrad", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    axes[0][0].legend(fontsize=7)
    return fig


def _slew(test: AcceptanceTest, data: Any):
    t, ref, meas = data
    fig, axes = _figure(1, 1)
    ax = axes[0][0]
    draw_slew(ax, t, ref, meas)
    for figure, what in (("rate_rad_s", "peak"), ("stroke_rate_rad_s", "stroke median")):
        for bound, value in _limit(test, figure):
            label = f"{what} {bound.value} {value:g} rad/s"
            for sign in (1.0, -1.0):
                ax.axhline(sign * value, color="tab:red", linestyle="--", linewidth=1,
                           label=label if sign > 0 else None)  # fmt: skip
    ax.legend(fontsize=7)
    return fig


def _hysteresis(test: AcceptanceTest, data: Any):
    ref, meas, loop = data
    fig, axes = _figure(1, 1, (6.5, 5.5))
    ax = axes[0][0]
    draw_hysteresis(ax, ref, meas, loop)
    limits = ", ".join(f"{b.value} {f} {v:g}" for f in ("width_mrad", "dead_band_mrad")
                       for b, v in _limit(test, f))  # fmt: skip
    ax.text(0.02, 0.02, f"width {loop.width_rad / 1e-3:.4f} mrad; limits: {limits}",
            transform=ax.transAxes, fontsize=7)  # fmt: skip
    ax.legend(fontsize=7)
    return fig


def _drift(test: AcceptanceTest, traces: Any):
    fig, axes = _figure(2, 1, (7.5, 5.5), sharex=True)
    draw_drift([row[0] for row in axes], traces)
    return fig


_DRAW = {
    "bode": _bode,
    "step": _step,
    "slew": _slew,
    "hysteresis": _hysteresis,
    "drift": _drift,
}
