"""The figures' common ground (`rig.figures`): drawn off-screen on a canvas of their own,
never through `matplotlib.use`, so a caller's pyplot backend is left as it was; the
Bode axes with their -3 dB and -90° levels and a frequency axis in plain numbers. No
clock, no process."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib
import numpy as np

from rig.characterise.output import bode_figure, step_figure
from rig.figures import agg_figure, bode_axes, finish_bode


def _stepped_fr() -> SimpleNamespace:
    """A frequency response as `bode_figure` reads it: one amplitude, three points."""
    curve = SimpleNamespace(
        frequencies_hz=np.array([1.0, 5.0, 20.0]),
        gain_db=np.array([0.0, -1.0, -6.0]),
        phase_deg=np.array([-5.0, -40.0, -120.0]),
    )
    summary = SimpleNamespace(amplitude_mrad=2.0, bandwidth_hz=12.0, minus90_hz=14.0)
    plan = SimpleNamespace(excitation=SimpleNamespace(value="stepped"))
    return SimpleNamespace(plan=plan, summaries=[summary], curves=[curve])


def _steps() -> tuple[SimpleNamespace, SimpleNamespace]:
    t = np.arange(0.0, 1.0, 0.01)
    q = np.column_stack([np.where(t > 0.5, 5e-3, 0.0), np.zeros_like(t)])
    result = SimpleNamespace(
        plan=SimpleNamespace(axis=SimpleNamespace(index=0)),
        rows=[SimpleNamespace(step_mrad=5.0)], windows=[(40, 100)],
    )  # fmt: skip
    return result, SimpleNamespace(t=t, q_meas=q, q_ref=q)


def test_the_figures_leave_the_callers_backend_alone(tmp_path):
    before = matplotlib.get_backend()
    other = "svg" if before.lower() != "svg" else "pdf"
    matplotlib.use(other)
    try:
        bode = bode_figure(tmp_path / "bode.png", _stepped_fr(), "a title")
        result, samples = _steps()
        step = step_figure(tmp_path / "step.png", result, samples, "a title")
        agg_figure(2.0, 1.0).savefig(tmp_path / "blank.png")
        assert matplotlib.get_backend() == other
    finally:
        matplotlib.use(before)
    for path in (bode, step, tmp_path / "blank.png"):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_bode_axes_carry_their_levels_labels_and_plain_frequencies():
    _, gain, phase = bode_axes()
    gain.semilogx([1.0, 100.0], [0.0, -10.0])
    phase.semilogx([1.0, 100.0], [0.0, -180.0])
    finish_bode(gain, phase)
    assert gain.get_shared_x_axes().joined(gain, phase)
    levels = {
        (ax is gain, line.get_label(), tuple(line.get_ydata()))
        for ax in (gain, phase)
        for line in ax.get_lines()
        if line.get_label().startswith("-")
    }
    assert levels == {(True, "-3 dB", (-3.0, -3.0)), (False, "-90°", (-90.0, -90.0))}
    assert (gain.get_ylabel(), phase.get_ylabel(), phase.get_xlabel()) == (
        "gain, dB", "phase, deg", "frequency, Hz"
    )  # fmt: skip
    major = phase.xaxis.get_major_formatter()
    minor = phase.xaxis.get_minor_formatter()
    assert [major(x, 0) for x in (1.0, 10.0, 100.0)] == ["1", "10", "100"]
    assert [minor(x, 0) for x in (2.0, 3.0, 5.0, 20.0, 70.0)] == ["2", "", "5", "20", ""]
