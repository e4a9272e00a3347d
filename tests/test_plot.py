"""`rigctl plot`: PNG figures of a recording, from recordings made here (RecordingWriter
with state payloads built by rig.telemetry, seeded): sizes, content, runs, bad input."""

from __future__ import annotations

import math
import random
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.image import imread

from rig import telemetry
from rig.cli import main, plot_figures
from rig.cli import plot as plot_cli
from rig.recording import RecordingWriter, read_recording

FAULT = "FOLLOWING_ERROR: alpha 12.0 mrad > 10.0 mrad"


def _state(seq: int, t: float, mode: str, faults: tuple, rng: random.Random):
    alpha = 0.1 * math.sin(2 * math.pi * 0.5 * t) if mode == "running" else 0.0
    beta = 0.05 * math.cos(2 * math.pi * 0.5 * t) - 0.05 if mode == "running" else 0.0
    err = 1e-4 * math.sin(40 * t)
    meas = (alpha + rng.gauss(0, 1e-4), None if seq % 97 == 0 else beta + rng.gauss(0, 1e-4))
    return SimpleNamespace(
        seq=seq, t_s=t, mode=mode, segment="1 cone_sweep" if mode == "running" else "hold",
        q_meas=meas, q_est=(alpha + err, beta), qd_est=(0.3, 0.1), q_ref=(alpha, beta),
        qd_ref=(0.3, 0.1), force_n=(200 * alpha, -150 * beta), spool=(5 * alpha, -3 * beta),
        d_m=(0.248 + 0.2 * alpha, 0.248 - 0.2 * beta), faults=faults,
    )  # fmt: skip


def _write(path: Path, runs: list[int], *, timed: bool = True, fault_at: float | None = None):
    """A recording of len(runs) controller runs of n cycles each (1 kHz), the first with
    a fault latched at fault_at (s) and an e-stop 0.2 s later; status at 10 Hz."""
    rng = random.Random(7)
    writer = RecordingWriter.create(path, "tvc")
    ns = 1_700_000_000 * 10**9
    writer.write_alive(True, ns)
    for r, n in enumerate(runs):
        for seq in range(1, n + 1):
            t = (seq - 1) * 1e-3
            mode, faults = ("init" if t < 0.05 else "armed" if t < 0.1 else "running"), ()
            if r == 0 and fault_at is not None and t >= fault_at:
                mode, faults = "fault", (FAULT,)
                if t >= fault_at + 0.2:
                    mode, faults = "estop", (FAULT, "ESTOP: operator")
            late = rng.expovariate(1 / 20.0) if timed else math.nan
            compute = rng.gauss(420.0, 40.0) if timed else math.nan
            ns += 10**6
            record = _state(seq, t, mode, faults, rng)
            writer.write("rig/tvc/state", telemetry.state_payload(record, late, compute), ns)
            if seq % 100 == 0:
                status = telemetry.status_payload(mode, faults, {}, rig_id="tvc", seq=seq, t=t)
                writer.write("rig/tvc/status", status, ns + 1)
    writer.close()
    return path


@pytest.fixture(scope="module")
def faulted(tmp_path_factory) -> Path:
    """A fault, an e-stop, then a controller restart: two runs."""
    return _write(tmp_path_factory.mktemp("rec") / "faulted.mcap", [1500, 300], fault_at=0.9)


def _check_png(path: Path, width_in: float, height_in: float, dpi: int) -> None:
    image = imread(path)
    assert image.shape[:2] == (round(height_in * dpi), round(width_in * dpi)), path
    rgb = image[..., :3]
    assert float(rgb.std()) > 0.05, f"{path}: nearly blank"
    colours = np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50, f"{path}: only {len(colours)} colours"


def test_plot_writes_every_figure_of_every_run(faulted, tmp_path, capsys):
    out = tmp_path / "figs" / "new"  # created, parents too
    assert main(["plot", str(faulted), "--out", str(out), "--dpi", "50"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert "2 controller runs" in printed[0] and "one set of figures per run" in printed[0]
    expected = [
        (name, out / f"faulted-run{k}-{name}.png") for k in (1, 2) for name in plot_cli.FIGURE_NAMES
    ]
    assert printed[1:] == [str(path) for _, path in expected]
    for name, path in expected:
        _check_png(path, *plot_cli.FIGURE_SIZES[name], dpi=50)


def test_one_run_one_set_named_after_the_file(tmp_path, config):
    path = _write(tmp_path / "bench.mcap", [300])
    names = [name for name, _ in plot_cli.iter_figures(read_recording(path), config)]
    assert names == [f"bench-{name}" for name in plot_cli.FIGURE_NAMES]


def _texts(figure) -> str:
    parts = [t.get_text() for t in figure.texts]
    for ax in figure.axes:
        parts += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
        parts += [t.get_text() for t in ax.texts]
        legend = ax.get_legend()
        if legend is not None:
            parts += [t.get_text() for t in legend.get_texts()]
    if figure._suptitle is not None:
        parts.append(figure._suptitle.get_text())
    return "\n".join(parts)


def test_figures_say_their_units_and_faults(faulted, config):
    figures = dict(plot_cli.iter_figures(read_recording(faulted), config))
    texts = {
        name.removeprefix("faulted-run1-"): _texts(fig)
        for name, fig in figures.items()
        if name.startswith("faulted-run1-")
    }
    assert "alpha (deg)" in texts["angles"] and "beta (deg)" in texts["angles"]
    assert "controller time t (s)" in texts["angles"]
    assert "mode fault" in texts["angles"] and "mode estop" in texts["angles"]  # shaded
    assert "(mrad)" in texts["tracking"] and "RMS" in texts["tracking"]
    assert "force (N)" in texts["forces"]
    assert "fraction of full opening" in texts["spools"]
    assert "stroke limits 198 / 298 mm" in texts["strokes"]
    assert "safety margin 2 mm" in texts["strokes"]
    assert "late_us (µs)" in texts["timing"] and "period 1000 µs" in texts["timing"]
    assert "FOLLOWING_ERROR (t = 0.900 s)" in texts["modes"]
    assert "ESTOP (t = 1.100 s)" in texts["modes"]
    assert "2 fault(s)" in texts["modes"]


def test_lockstep_recording_says_timing_not_measured(tmp_path, config):
    path = _write(tmp_path / "lockstep.mcap", [400], timed=False)
    figures = dict(plot_cli.iter_figures(read_recording(path), config))
    timing = _texts(figures["lockstep-timing"])
    assert timing.count("not measured (lockstep)") == 2
    assert "no faults" in _texts(figures["lockstep-modes"])


def test_fault_onsets_from_state_and_status(faulted):
    rec = read_recording(faulted)
    start, stop = rec.state.runs()[0]
    run1 = rec.state.part(start, stop)
    onsets = plot_cli.fault_onsets(run1, rec.status)
    assert [(round(t, 3), f) for t, f in onsets] == [(0.9, FAULT), (1.1, "ESTOP: operator")]
    # a status can tell of a fault before any state sample does (samples lost)
    early = SimpleNamespace(body={"t": 0.5, "faults": [FAULT]})
    assert plot_cli.fault_onsets(run1, [early])[0] == (0.5, FAULT)


def test_decimation_keeps_spikes():
    t = np.arange(1_000_000) * 1e-3
    y = np.zeros_like(t)
    y[123_457] = 5.0
    tt, yy = plot_figures._decimate(t, y, limit=2000)
    assert len(tt) <= 2000 and yy.max() == 5.0
    assert np.all(np.diff(tt) >= 0)


def test_bad_inputs_are_one_line_and_exit_2(tmp_path, capsys):
    cases = []
    missing = tmp_path / "missing.mcap"
    cases.append((missing, "no such file"))
    text = tmp_path / "run.csv"
    text.write_text("t,alpha\n0,1\n")
    cases.append((text, "not an MCAP file"))
    no_state = tmp_path / "status_only.mcap"
    writer = RecordingWriter.create(no_state, "tvc")
    writer.write("rig/tvc/status", telemetry.status_payload("idle"), 1)
    writer.close()
    cases.append((no_state, "no state channel"))
    for path, words in cases:
        assert main(["plot", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert str(path) in err and words in err, err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err

    good = _write(tmp_path / "ok.mcap", [50])
    bad_config = tmp_path / "nope.toml"
    assert main(["plot", str(good), "--out", str(tmp_path), "--config", str(bad_config)]) == 2
    assert "invalid configuration" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["plot", str(good), "--out", str(tmp_path), "--dpi", "0"])
    assert exit_.value.code == 2
    assert "--dpi" in capsys.readouterr().err


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_recording_with_nothing_to_plot_exits_2(tmp_path) -> None:
    """One state sample: no figure can be drawn; the operator is told, exit 2."""
    import subprocess
    import sys

    from rig.recording import RecordingWriter

    path = tmp_path / "one.mcap"
    with RecordingWriter.create(path, "tvc") as writer:
        writer.write("rig/tvc/state", b'{"v":1,"seq":1,"t":0.0,"mode":"idle"}', 1)
    out = subprocess.run(
        [sys.executable, "-m", "rig.cli", "plot", str(path), "--out", str(tmp_path / "figs")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    assert "nothing to plot" in out.stderr and "one.mcap" in out.stderr
