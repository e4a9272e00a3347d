"""`rigctl fr` and `rigctl step` (rig.characterise, rig.cli.fr, rig.cli.step): the plans and
their checks, the segments, the analysis of known signals, a short stepped frequency
response and a step test in lockstep (figures asserted with margins measured on the
nominal plant), --from a run's recording giving the run's own figures, refused
programs and bad options named, and one real-time run against `rigctl run --sim`."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from rig.characterise import (
    AnalysisError,
    Axis,
    Excitation,
    FrPlan,
    Samples,
    StepPlan,
    analyse_fr,
    compare,
    plan_from_json,
    read_curves,
    segment_runs,
    to_json,
)
from rig.cli import main
from rig.cli.characterise_run import stream_decimation
from rig.program import Sine, SteppedSine, SweepSpacing, SweptSine, Target
from tests import live_runs


def _fr(tmp_path, *options: str) -> list[str]:
    return ["fr", "--out", str(tmp_path / "out"), *options]


# --- plans, segments, the analysis on known signals -----------------------------------


def test_a_stepped_plan_is_a_stepped_sine_per_amplitude_on_its_axis():
    plan = FrPlan(Axis.BETA, (1e-3, 2e-3), Excitation.STEPPED, (5.0, 10.0), 1, 3)
    assert plan.program() == (
        SteppedSine(0.0, 1e-3, (5.0, 10.0), 1, 3), SteppedSine(0.0, 2e-3, (5.0, 10.0), 1, 3)
    )  # fmt: skip
    sines = [sine for item in plan.program() for sine in item.sines()]
    assert sines == [  # the n-th `sine` segment is the n-th measurement
        Sine(0.0, 1e-3, 5.0, 4), Sine(0.0, 1e-3, 10.0, 4),
        Sine(0.0, 2e-3, 5.0, 4), Sine(0.0, 2e-3, 10.0, 4),
    ]  # fmt: skip
    assert plan.measurements() == [(1e-3, 5.0), (1e-3, 10.0), (2e-3, 5.0), (2e-3, 10.0)]
    assert plan_from_json(to_json(plan)) == plan
    swept = FrPlan(Axis.ALPHA, (2e-3,), Excitation.SWEPT, start_hz=1.0, end_hz=15.0,
                   duration_s=20.0, logarithmic=True)  # fmt: skip
    assert swept.program() == (SweptSine(2e-3, 0.0, 1.0, 15.0, 20.0, SweepSpacing.LOGARITHMIC),)
    assert swept.measurements() == [(2e-3, None)] and swept.segment_phase == "sweep"
    assert plan_from_json(to_json(swept)) == swept
    steps = StepPlan(Axis.ALPHA, (5e-3, -2e-3), 0.05, 0.5)
    assert steps.program() == (
        Target(5e-3, 0.0, 0.5), Target(0.0, 0.0, 0.5),
        Target(-2e-3, 0.0, 0.5), Target(0.0, 0.0, 0.5),
    )  # fmt: skip
    assert plan_from_json(to_json(steps)) == steps


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"amplitudes_rad": ()}, "amplitude: at least one"),
        ({"amplitudes_rad": (-1e-3,)}, "amplitude: -1 mrad (-0.001 rad)"),
        ({"frequencies_hz": ()}, "stepped: at least one frequency"),
        ({"frequencies_hz": (5.0, 5.0)}, "stepped: a frequency given twice"),
        ({"measure_cycles": 0}, "cycles: expected a whole number >= 1"),
        ({"excitation": Excitation.SWEPT, "start_hz": 10.0, "end_hz": 5.0, "duration_s": 2.0},
         "swept: F0 10 Hz must be below F1 5 Hz"),
    ],
)  # fmt: skip
def test_a_bad_plan_names_its_field(fields, named):
    base = {
        "axis": Axis.ALPHA, "amplitudes_rad": (1e-3,), "excitation": Excitation.STEPPED,
        "frequencies_hz": (5.0,),
    }  # fmt: skip
    with pytest.raises(ValueError, match=re.escape(named)):
        FrPlan(**{**base, **fields})


def test_segment_runs_are_the_contiguous_runs_of_a_phase_each_item_apart():
    names = ("idle", "0 sine_approach", "0 sine", "0 sine", "0 sine_stop", "1 sine",
             "2 sine", "2 sine", "hold")  # fmt: skip
    assert segment_runs(names, "sine") == [(2, 4), (5, 6), (6, 8)]
    assert segment_runs(names, "sweep") == []


def test_the_state_stream_decimation_is_its_most_common_seq_step():
    assert stream_decimation([1, 2, 3, 5, 6]) == 1
    assert stream_decimation([10, 14, 18, 22, 30]) == 4


def _synthetic(plan: FrPlan, responses: dict[float, tuple[float, float]], noise: float = 0.0):
    """Samples of the plan's sines through a known gain (dB) and phase (deg) per
    frequency, at 1 kHz, each sine segment preceded by an approach segment."""
    rng = np.random.default_rng(3)
    t0, rows = 0.0, []
    for i, (amplitude, f) in enumerate(plan.measurements()):
        gain_db, phase_deg = responses[f]
        n = round(plan.cycles / f * 1000)
        t = t0 + 0.1 + np.arange(n) / 1000.0
        w = 2 * math.pi * f
        ref = amplitude * np.sin(w * (t - t[0]) + 0.3)
        meas = (
            amplitude
            * 10 ** (gain_db / 20)
            * np.sin(w * (t - t[0]) + 0.3 + math.radians(phase_deg))
        )
        meas = meas + noise * rng.standard_normal(n)
        approach = t0 + np.arange(100) / 1000.0
        rows.append((approach, [f"{i} sine_approach"] * 100, np.zeros(100), np.zeros(100)))
        rows.append((t, [f"{i} sine"] * n, ref, meas))
        t0 = t[-1] + 0.001
    t = np.concatenate([r[0] for r in rows])
    ref = np.concatenate([r[2] for r in rows])
    meas = np.concatenate([r[3] for r in rows])
    segment = tuple(s for r in rows for s in r[1])
    zeros = np.zeros((t.size, 2))
    return Samples(
        t, np.arange(t.size), segment, ("running",) * t.size,
        np.column_stack((ref, zeros[:, 0])), np.column_stack((meas, zeros[:, 0])), zeros, zeros,
    )  # fmt: skip


def test_the_stepped_analysis_reads_a_known_response_and_its_figures():
    """A first-order lag of 8 Hz corner, stated per frequency: its gain and phase come
    back within 0.05 dB and 0.5 deg under noise (and within their stated bounds), and its -3 dB and -90 deg figures are
    the log-interpolated crossings of the points."""
    freqs = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0)
    truth = {}
    for f in freqs:
        h = 1 / (1 + 1j * f / 8.0) ** 2  # second order: the phase passes -90 at 8 Hz
        truth[f] = (20 * math.log10(abs(h)), math.degrees(np.angle(h)))
    plan = FrPlan(Axis.ALPHA, (2e-3,), Excitation.STEPPED, freqs, 2, 5)
    result = analyse_fr(plan, _synthetic(plan, truth, noise=2e-7))
    for point in result.points:
        gain, phase = truth[point.frequency_hz]
        # within 0.05 dB and 0.5 deg, and within the point's own 3-sigma bounds
        assert abs(point.gain_db - gain) < min(0.05, point.gain_error_db)
        assert abs(point.phase_deg - phase) < min(0.5, point.phase_error_deg)
        assert point.coherence > 0.99 and point.cycles == 5
    (summary,) = result.summaries
    assert summary.minus90_hz == pytest.approx(8.0, rel=0.01)  # a point on the crossing
    # -3 dB of (1 + jf/8)^-2 is at 8 * sqrt(sqrt(2) - 1) = 5.15 Hz; interpolated
    # between 4 and 8 Hz in log f it reads a little off
    assert 4.0 < summary.bandwidth_hz < 6.0


def test_samples_that_do_not_hold_the_plan_are_refused_saying_how():
    plan = FrPlan(Axis.ALPHA, (2e-3,), Excitation.STEPPED, (5.0, 10.0), 1, 2)
    samples = _synthetic(plan, {5.0: (0.0, 0.0), 10.0: (0.0, 0.0)})
    other = FrPlan(Axis.ALPHA, (2e-3,), Excitation.STEPPED, (5.0, 10.0, 20.0), 1, 2)
    with pytest.raises(AnalysisError, match="2 'sine' segments, the test 3"):
        analyse_fr(other, samples)


# --- the command: refused and bad options, before anything moves -------------------------


def test_a_program_beyond_the_jerk_limit_is_refused_naming_it_before_anything_moves(
    tmp_path, capsys
):
    code = main(_fr(tmp_path, "--axis", "alpha", "--amplitude", "2", "--stepped", "5,40",
                    "--lockstep"))  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err
    assert "program refused, nothing moved" in err
    assert "2 mrad" not in err and "0.002 rad at 40 Hz" in err
    assert "jerk" in err and "limit 2000 rad/s^3" in err
    assert not (tmp_path / "out" / "run.mcap").exists()


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (("--axis", "alpha", "--stepped", "5", "--lockstep"), "--amplitude MRAD is required"),
        (("--amplitude", "1", "--stepped", "5", "--lockstep"), "--axis alpha|beta is required"),
        (("--axis", "alpha", "--amplitude", "1", "--lockstep"), "--stepped FREQS or --swept"),
        (("--axis", "alpha", "--amplitude", "1", "--swept", "1", "5", "--lockstep"),
         "--swept needs --duration"),
        (("--axis", "alpha", "--amplitude", "1", "--stepped", "5", "--log", "--lockstep"),
         "--duration and --log are for --swept"),
        (("--axis", "alpha", "--amplitude", "1", "--amplitude", "1", "--stepped", "5",
          "--lockstep"), "amplitude: an amplitude given twice"),
        (("--axis", "alpha", "--amplitude", "-1", "--stepped", "5", "--lockstep"),
         "--amplitude: -1 mrad (-0.001 rad): expected a positive value"),
    ],
)  # fmt: skip
def test_bad_fr_options_are_named(tmp_path, capsys, options, named):
    assert main(_fr(tmp_path, *options)) == 2
    assert named in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (("--stepped", "5,x"), "argument --stepped: expected frequencies in Hz > 0"),
        (("--stepped", "5", "--lockstep", "--from", "x.mcap"), "not allowed with argument"),
        (("--stepped", "5", "--cycles", "0"), "argument --cycles: expected a whole number"),
    ],
)
def test_bad_fr_arguments_are_argparse_errors_naming_the_option(tmp_path, capsys, options, named):
    with pytest.raises(SystemExit) as exit:
        main(_fr(tmp_path, "--axis", "alpha", "--amplitude", "1", *options))
    assert exit.value.code == 2
    assert named in capsys.readouterr().err


def test_from_a_file_that_is_no_recording_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "run.mcap"
    bad.write_text("not mcap")
    assert main(["fr", "--from", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert f"--from: {bad}: not an MCAP file" in capsys.readouterr().err


def test_bad_step_options_are_named(tmp_path, capsys):
    out = str(tmp_path / "o")
    assert main(["step", "--axis", "alpha", "--lockstep", "--out", out]) == 2
    assert "--size MRAD is required" in capsys.readouterr().err
    assert main(["step", "--axis", "alpha", "--size", "0", "--lockstep", "--out", out]) == 2
    assert "--size: a step of 0 mrad: expected a size other than 0" in capsys.readouterr().err
    assert main(["step", "--axis", "alpha", "--size", "1", "--band", "150", "--lockstep",
                 "--out", out]) == 2  # fmt: skip
    assert "--band: 150 %: expected a percentage in (0, 100)" in capsys.readouterr().err


# --- in lockstep -------------------------------------------------------------------------

FR_OPTIONS = ("--axis", "alpha", "--amplitude", "0.5", "--amplitude", "2", "--stepped", "5,10",
              "--settle", "1", "--cycles", "3")  # fmt: skip


@pytest.fixture(scope="module")
def lockstep_fr(tmp_path_factory):
    """A short stepped frequency response in lockstep on the nominal plant (~3 s of
    simulated time), and the same test analysed --from its recording."""
    base = tmp_path_factory.mktemp("fr")
    code = main(["fr", *FR_OPTIONS, "--lockstep", "--out", str(base / "run")])
    again = main(["fr", "--from", str(base / "run" / "run.mcap"), "--out", str(base / "from")])
    return base, code, again


@pytest.mark.lockstep
def test_a_short_stepped_fr_in_lockstep_gives_the_nominal_plants_figures(lockstep_fr):
    """The figures measured on the nominal plant (seed 1), with margins: 5 and 10 Hz are
    well inside the loop's bandwidth (its gain within 0.5 dB of 0 dB, a lag of 2-11
    deg growing with frequency); the 0.5 mrad curve, five transducer counts peak, lags
    more at 10 Hz than the 2 mrad one (quantization and friction weigh more) and its
    fit is less certain (coherence 0.976-0.980 against 0.998)."""
    base, code, _ = lockstep_fr
    assert code == 0
    body = json.loads((base / "run" / "fr.json").read_text())
    assert body["measured"].startswith("q_meas")
    points = {(p["amplitude_mrad"], p["frequency_hz"]): p for p in body["points"]}
    measured = {  # gain dB, phase deg as measured (16:05 UTC run), each within margins
        (0.5, 5.0): (0.479, -2.11), (0.5, 10.0): (0.400, -10.64),
        (2.0, 5.0): (0.232, -2.09), (2.0, 10.0): (0.348, -6.15),
    }  # fmt: skip
    for key, (gain, phase) in measured.items():
        p = points[key]
        assert p["gain_db"] == pytest.approx(gain, abs=0.05), key
        assert p["phase_deg"] == pytest.approx(phase, abs=0.5), key
        assert p["cycles"] == 3 and p["samples"] == round(3 / key[1] * 1000)
    assert all(points[(2.0, f)]["coherence"] > 0.997 for f in (5.0, 10.0))
    assert all(0.97 < points[(0.5, f)]["coherence"] < 0.99 for f in (5.0, 10.0))
    assert points[(0.5, 10.0)]["phase_deg"] < points[(2.0, 10.0)]["phase_deg"] - 3.0
    for summary in body["summary"]:  # not reached below 10 Hz, and said so
        assert summary["bandwidth_hz"] is None and summary["minus90_hz"] is None
        assert "bandwidth above it" in summary["note"]
    csv_lines = (base / "run" / "fr.csv").read_text().splitlines()
    assert csv_lines[0].split(",") == list(body["points"][0])  # one schema
    assert len(csv_lines) == 5
    assert (base / "run" / "bode.png").stat().st_size > 10_000
    curves = read_curves(base / "run" / "fr.json")  # what compare() holds tests against
    assert sorted(curves) == [0.5, 2.0]
    assert curves[2.0].gain_db.tolist() == [points[(2.0, f)]["gain_db"] for f in (5.0, 10.0)]
    assert [(f, g, p) for f, g, p, _ in compare(curves[2.0], curves[2.0])] == [
        (5.0, 0.0, 0.0), (10.0, 0.0, 0.0)
    ]  # fmt: skip


@pytest.mark.lockstep
def test_fr_from_the_runs_recording_gives_the_runs_figures_exactly(lockstep_fr):
    base, code, again = lockstep_fr
    assert code == 0 and again == 0
    for name in ("fr.csv", "fr_summary.csv", "fr.json"):
        assert (base / "from" / name).read_text() == (base / "run" / name).read_text(), name


@pytest.mark.lockstep
def test_fr_from_a_recording_without_its_plan_takes_the_tests_options(
    lockstep_fr, tmp_path, capsys
):
    """A recording as `rigctl record` writes it carries no plan: the options say what it
    holds, and give the run's figures; without them the command says which is missing."""
    from mcap.reader import make_reader

    from rig.recording import RecordingWriter

    base = lockstep_fr[0]
    plain = tmp_path / "plain.mcap"
    with (
        open(base / "run" / "run.mcap", "rb") as stream,
        RecordingWriter.create(plain, "tvc") as writer,
    ):
        for _, channel, message in make_reader(stream).iter_messages():
            writer.write(channel.topic, message.data, message.log_time, message.publish_time)
    assert main(["fr", "--from", str(plain), "--out", str(tmp_path / "bare")]) == 2
    assert "--axis alpha|beta is required" in capsys.readouterr().err
    assert main(["fr", *FR_OPTIONS, "--from", str(plain), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "fr.csv").read_text() == (base / "run" / "fr.csv").read_text()
    given = ["fr", *FR_OPTIONS, "--from", str(base / "run" / "run.mcap"), "--out", str(tmp_path)]
    assert main(given) == 2
    assert "carries its test; give no --axis" in capsys.readouterr().err


@pytest.mark.lockstep
def test_a_step_test_in_lockstep(tmp_path, capsys):
    """5 mrad steps on the nominal plant: a rise of ~19.5 ms, a few % overshoot, settled
    to 5 % within 60 ms, no steady-state error beyond a transducer count, the spool and
    force peaks of the move; --from its recording gives the same table."""
    out = tmp_path / "run"
    code = main(["step", "--axis", "alpha", "--size", "5", "--band", "5", "--hold", "0.4",
                 "--lockstep", "--out", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    body = json.loads((out / "step.json").read_text())
    up, down = body["steps"]
    assert up["to_mrad"] == 5.0 and down["to_mrad"] == 0.0
    for step in (up, down):
        assert 17.0 < step["rise_time_ms"] < 22.0
        assert 0.0 < step["overshoot_percent"] < 8.0
        assert 0.0 < step["settling_time_ms"] < 60.0
        assert abs(step["steady_state_error_mrad"]) < 0.096
        assert 0.01 < abs(step["spool_2_peak"]) < 0.1 and 20.0 < abs(step["force_2_peak_n"]) < 100
    assert up["spool_2_peak"] < 0.0 < down["spool_2_peak"]  # opposite moves, opposite spools
    assert main(["step", "--from", str(out / "run.mcap"), "--out", str(tmp_path / "from")]) == 0
    assert (tmp_path / "from" / "step.csv").read_text() == (out / "step.csv").read_text()


# --- in real time ------------------------------------------------------------------------


@pytest.mark.realtime
def test_fr_live_against_rigctl_run_sim_is_close_to_lockstep(tmp_path, lockstep_fr):
    """The same test over Zenoh against `rigctl run --sim` on a free loopback port: it
    arms, runs, disarms, and its figures are close to the lockstep ones (loose: the
    real-time run's transport latency and jitter lag it a little more, and its noise
    is another draw).

    A live run whose figures are not that close is run once more, against a controller
    of its own (tests/live_runs.py says why)."""
    lockstep = json.loads((lockstep_fr[0] / "run" / "fr.json").read_text())["points"]
    live_runs.close_in_one_of_two(
        lambda attempt: live_runs.fr_differences(lockstep, _live_fr(tmp_path / f"attempt{attempt}"))
    )


def _live_fr(folder) -> list[dict]:
    """`rigctl fr` over Zenoh against a `rigctl run --sim` started for it: its points."""
    from rig.zenoh_session import free_loopback_endpoint
    from tests.host_tolerant import tolerant_config

    endpoint = free_loopback_endpoint()
    config = tolerant_config(folder)
    command = [sys.executable, "-m", "rig.cli", "fr", *FR_OPTIONS, "--zenoh-connect",
               endpoint, "--config", str(config), "--timeout", "60", "--out",
               str(folder / "live")]  # fmt: skip
    with live_runs.running(endpoint, config, folder / "flight"):
        live = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert live.returncode == 0, live.stderr[-2000:]
    return json.loads((folder / "live" / "fr.json").read_text())["points"]


# --- swept, against stepped --------------------------------------------------------------


def test_the_swept_segment_tiles_the_record_so_its_top_frequencies_are_analysed():
    """scipy.signal.welch drops a last segment the record does not fill: of a chirp,
    its top frequencies. The segment used is the nearest whose half-overlapping
    segments end within a few samples of the record's end."""
    from rig.analysis import tiled_segment_s

    t = np.arange(19_999) / 1000.0
    used = tiled_segment_s(5.0, t)
    samples = round(used * 1000)
    assert samples % 2 == 0 and abs(used - 5.0) < 0.5
    segments = (t.size - samples // 2) // (samples // 2)
    assert 0 <= t.size - (segments + 1) * samples // 2 < segments + 1


@pytest.mark.lockstep
def test_swept_and_stepped_agree_where_the_coherence_is_high(tmp_path):
    """2 mrad on the nominal plant: a 6 s linear sweep from 2 to 12 Hz against stepped
    sines at 3, 5 and 8 Hz agree within 0.1 dB and 0.5 deg (measured: within 0.03 dB
    and 0.02 deg) where the swept coherence is at least 0.9, and all three are compared;
    the issue's bound is 0.5 dB and 5 deg."""
    stepped, swept = tmp_path / "stepped", tmp_path / "swept"
    common = ("--axis", "alpha", "--amplitude", "2", "--lockstep")
    assert main(["fr", *common, "--stepped", "3,5,8", "--settle", "1", "--cycles", "3",
                 "--out", str(stepped)]) == 0  # fmt: skip
    assert main(["fr", *common, "--swept", "2", "12", "--duration", "6", "--out",
                 str(swept)]) == 0  # fmt: skip
    agreement = compare(read_curves(stepped / "fr.json")[2.0], read_curves(swept / "fr.json")[2.0])
    assert [f for f, *_ in agreement] == [3.0, 5.0, 8.0]
    for f, gain_db, phase_deg, coherence in agreement:
        assert abs(gain_db) < 0.1 and abs(phase_deg) < 0.5, (f, gain_db, phase_deg)
        assert coherence > 0.99
    body = json.loads((swept / "fr.json").read_text())
    (summary,) = body["summary"]
    assert summary["excitation"] == "swept" and summary["min_coherence"] >= 0.9
    assert summary["highest_hz"] > 11.0  # the band's top is analysed (tiled segments)


@pytest.mark.realtime
def test_live_fr_refuses_a_decimated_stream_and_disarms_on_ctrl_c(tmp_path):
    """Against a controller publishing every 2nd cycle, nothing moves: exit 2 naming the
    stream's rate and its Nyquist frequency. Against one publishing every cycle, Ctrl-C
    during the test ends it with 130 and the controller disarmed (idle)."""
    import re

    from rig.config import DEFAULT_CONFIG_PATH
    from rig.zenoh_session import free_loopback_endpoint
    from tests.host_tolerant import tolerant_config, tolerant_text

    text = re.sub(
        r"(?m)^state_decimation = 1", "state_decimation = 2", DEFAULT_CONFIG_PATH.read_text()
    )
    assert "state_decimation = 2" in text
    sparse = tolerant_config(tmp_path / "sparse", tolerant_text(text))
    endpoint = free_loopback_endpoint()
    sim = live_runs.start(endpoint, sparse, tmp_path / "sparse" / "flight")
    fr = [sys.executable, "-m", "rig.cli", "fr", "--axis", "alpha", "--amplitude", "2",
          "--stepped", "1,2", "--cycles", "20", "--timeout", "120"]  # fmt: skip
    try:
        refused = subprocess.run(
            [*fr, "--zenoh-connect", endpoint, "--config", str(sparse), "--out", str(tmp_path / "o1")],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    finally:
        told = live_runs.stop(sim)
    assert refused.returncode == 2, refused.stderr[-2000:] + told
    assert "state_decimation = 2" in refused.stderr and "500 samples/s" in refused.stderr
    assert "Nyquist frequency is 250 Hz" in refused.stderr

    outcomes = []
    for attempt in range(3):  # a run the host stalled into a fault before the signal: again
        outcome = _interrupted_run(fr, tmp_path / f"full{attempt}")
        if outcome is None:
            return
        outcomes.append(outcome)
    pytest.fail("\n\n".join(outcomes))


def _interrupted_run(fr: list[str], folder) -> str | None:
    """One live test Ctrl-C'd once its first sine runs: None when it exited 130 with the
    controller back in idle and no results written; else what happened."""
    import signal

    import zenoh

    from rig.config import load_config
    from rig.zenoh_session import (
        ZenohConfig,
        free_loopback_endpoint,
        session_config,
        wait_connected,
    )
    from tests.host_tolerant import tolerant_config

    config = tolerant_config(folder)
    endpoint = free_loopback_endpoint()
    sim = live_runs.start(endpoint, config, folder / "flight")
    states: list[tuple[str, str]] = []
    session = zenoh.open(
        session_config(ZenohConfig.from_rig(load_config(config), listen=(), connect=(endpoint,)))
    )
    try:
        assert wait_connected(session, 120.0), live_runs.stop(sim)
        subscriber = session.declare_subscriber(  # noqa: F841 (kept: undeclared when freed)
            "rig/tvc/state",
            lambda sample: states.append(
                (lambda b: (b["mode"], b["segment"]))(json.loads(sample.payload.to_bytes()))
            ),
        )
        live = subprocess.Popen(
            [*fr, "--zenoh-connect", endpoint, "--config", str(config), "--out", str(folder / "o")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and live.poll() is None:
            if states and states[-1][1].endswith(" sine"):
                break  # moving: the first sine runs
            time.sleep(0.05)
        signalled = live.poll() is None
        if signalled:
            live.send_signal(signal.SIGINT)
        _, err = live.communicate(timeout=60)
        if live.returncode != 130:
            return f"exit {live.returncode} (signalled: {signalled}): {err[-1500:]}\n{live_runs.stop(sim)}"
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and states[-1][0] != "idle":
            time.sleep(0.05)
        assert states[-1][0] == "idle", f"{states[-5:]}\n{live_runs.stop(sim)}"  # disarmed
        assert not (folder / "o" / "fr.csv").exists()  # no results from a cut test
        return None
    finally:
        session.close()
        if sim.poll() is None:
            live_runs.stop(sim)
