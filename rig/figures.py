"""Figures drawn off-screen, the way every figure of this project is made.

`agg_figure`: a matplotlib Figure with an Agg canvas of its own, never
`matplotlib.use`, so that a caller's own pyplot backend (a notebook, say) is left
alone. `bode_axes` and `finish_bode`: the gain and phase axes every frequency response
is drawn on (`rigctl fr`'s bode.png, an acceptance report's frequency-response test),
with the -3 dB and -90° levels and a log frequency axis in plain numbers
(`plain_frequency_ticks`). What is drawn on them is the caller's.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def agg_figure(width_in: float, height_in: float, **figure_options: Any) -> Figure:
    """A Figure of that size (inches) on its own Agg canvas (`savefig` writes PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in), **figure_options)
    FigureCanvasAgg(figure)
    return figure


def bode_axes(width_in: float = 7.5, height_in: float = 6.5) -> tuple[Figure, Axes, Axes]:
    """A figure with its gain axes above its phase axes, sharing the frequency axis."""
    figure = agg_figure(width_in, height_in)
    gain, phase = figure.subplots(2, 1, sharex=True)
    return figure, gain, phase


def finish_bode(gain: Axes, phase: Axes, gain_label: str = "gain, dB") -> None:
    """The levels read off a Bode plot (-3 dB, -90°, dotted grey: labelled, for a
    legend), the axes' labels, the grid, and the frequency axis in plain numbers."""
    gain.axhline(-3.0, color="0.6", linestyle=":", linewidth=1, label="-3 dB")
    phase.axhline(-90.0, color="0.6", linestyle=":", linewidth=1, label="-90°")
    gain.set_ylabel(gain_label)
    phase.set_ylabel("phase, deg")
    phase.set_xlabel("frequency, Hz")
    for ax in (gain, phase):
        ax.grid(True, which="both", alpha=0.3)
    plain_frequency_ticks(phase)


def plain_frequency_ticks(ax: Axes) -> None:
    """A log frequency axis labelled in plain numbers (1, 2, 5, 10, 20), not in
    matplotlib's default 2x10^0 for the minor ticks, which are labelled at 2 and 5 of
    each decade only so that a wide band stays readable."""
    from matplotlib.ticker import FuncFormatter

    def minor(x: float, _: Any) -> str:
        if x <= 0.0:
            return ""
        leading = round(x / 10.0 ** math.floor(math.log10(x)))
        return f"{x:g}" if leading in (2, 5) else ""

    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(minor))
