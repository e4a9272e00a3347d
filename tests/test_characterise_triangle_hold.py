"""The triangle and hold tests of `rig.characterise` (`TrianglePlan`, `HoldPlan`): their
plans' JSON (what a recording carries), their runs' recordings analysed again by
`rigctl triangle` / `rigctl hold --from`, and an acceptance procedure of slew,
hysteresis and drift tests run live against `rigctl run --sim`."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rig.characterise import (
    Axis,
    Excitation,
    FrPlan,
    HoldPlan,
    StepPlan,
    TrianglePlan,
    plan_from_json,
    to_json,
)
from rig.cli import main
from rig.program import Hold, Triangle


def test_every_plan_kind_round_trips_through_its_json():
    plans = [
        FrPlan(Axis.BETA, (5e-4, 5e-3), Excitation.STEPPED, frequencies_hz=(1.0, 2.0)),
        StepPlan(Axis.ALPHA, (5e-3, -0.05), 0.05, 0.6),
        TrianglePlan(Axis.BETA, 0.02, 0.1, 1, 12, 0.03),
        HoldPlan(1e-3, -2e-3, 2.0, 0.25),
    ]
    for plan in plans:
        text = to_json(plan)
        assert plan_from_json(text) == plan
    body = json.loads(to_json(plans[2]))
    assert body == {"kind": "triangle", "axis": "beta", "amplitude_rad": 0.02,
                    "rate_rad_s": 0.1, "cycles": 1, "levels": 12, "window_s": 0.03}  # fmt: skip
    assert json.loads(to_json(plans[3]))["kind"] == "hold"
    assert plans[2].program() == (Triangle(0.0, 0.02, 0.1, 1),)
    assert plans[3].program() == (Hold(1e-3, -2e-3, 2.0),)


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ('{"kind": "sine"}', "kind 'sine': expected one of fr, step, triangle, hold"),
        ('{"kind": "hold", "alpha_rad": 0, "beta_rad": 0, "duration_s": 1, "axis": "alpha"}',
         "unexpected keyword argument 'axis'"),
        ('{"kind": "triangle", "axis": "gamma", "amplitude_rad": 0.01, "rate_rad_s": 0.1}',
         "'gamma' is not a valid Axis"),
        ('{"kind": "triangle", "axis": "alpha", "amplitude_rad": -1, "rate_rad_s": 0.1}',
         "amplitude: -1000 mrad (-1 rad): expected a positive value"),
        ('{"kind": "hold", "alpha_rad": 0, "beta_rad": 0, "duration_s": 1, "settle_s": 1}',
         "settle: expected a time >= 0 s under the duration (1 s), got 1"),
    ],
)  # fmt: skip
def test_a_bad_plan_json_is_refused_naming_what(text, named):
    with pytest.raises(ValueError, match="not a test plan") as caught:
        plan_from_json(text)
    assert named in str(caught.value)


def _run_and_again(
    tmp_path, capsys, command: list[str], names: tuple[str, ...], figure: str
) -> None:
    """The command in lockstep, then --from its recording: the same files, its figure
    too, byte for byte, and each run lists what it wrote (the run's recording last;
    --from makes none)."""
    run, again = tmp_path / "run", tmp_path / "from"
    assert main([*command, "--lockstep", "--out", str(run)]) == 0
    wrote = capsys.readouterr().out.splitlines()[-1]
    assert wrote == "wrote: " + ", ".join(str(run / n) for n in (*names, figure, "run.mcap"))
    assert main([command[0], "--from", str(run / "run.mcap"), "--out", str(again)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "wrote: " + ", ".join(
        str(again / n) for n in (*names, figure)
    )
    for name in names:
        assert (again / name).read_text() == (run / name).read_text(), name
    assert (run / figure).stat().st_size > 20_000  # a PNG with something drawn on it
    assert (again / figure).read_bytes() == (run / figure).read_bytes()


@pytest.mark.lockstep
def test_triangle_from_its_runs_recording_gives_the_runs_figures(tmp_path, capsys):
    """The example procedure's hysteresis test as `rigctl triangle`: the figures the
    acceptance run reports (width 0.1110 mrad, dead band 0.0426 mrad), the slew's
    stroke medians within 2.5 % of the commanded 0.02 rad/s where the peaks read 34-36 %
    high, and `--from run.mcap` the same files, byte for byte."""
    command = ["triangle", "--axis", "alpha", "--amplitude", "5", "--rate", "0.02"]
    _run_and_again(tmp_path, capsys, command, ("slew.csv", "hysteresis.csv", "triangle.json"),
                   "triangle.png")  # fmt: skip
    body = json.loads((tmp_path / "run" / "triangle.json").read_text())
    assert body["test"]["kind"] == "triangle"
    (loop,) = body["hysteresis"]
    assert loop["width_mrad"] == pytest.approx(0.1110, abs=5e-5)
    assert loop["dead_band_mrad"] == pytest.approx(0.0426, abs=5e-5)
    for row in body["slew"]:
        assert row["stroke_rad_s"] == pytest.approx(0.02, rel=0.025)
        assert row["measured_rad_s"] > 1.3 * 0.02 and row["stroke_samples"] > 300
    # the recording of another kind is named, as is its own kind's command
    capsys.readouterr()
    code = main(["hold", "--from", str(tmp_path / "run" / "run.mcap"), "--out",
                 str(tmp_path / "x")])  # fmt: skip
    assert code == 2
    assert "is the recording of a triangle test (rigctl triangle --from reads it)" in (
        capsys.readouterr().err
    )


@pytest.mark.lockstep
def test_hold_from_its_runs_recording_gives_the_runs_figures(tmp_path, capsys):
    _run_and_again(tmp_path, capsys, ["hold", "--beta", "1", "--duration", "1.5", "--settle", "0.3"],
                   ("drift.csv", "hold.json"), "drift.png")  # fmt: skip
    body = json.loads((tmp_path / "run" / "hold.json").read_text())
    alpha, beta = body["drift"]
    assert (alpha["axis"], beta["axis"]) == ("alpha", "beta")
    assert beta["mean_mrad"] == pytest.approx(1.0, abs=0.01)
    for row in (alpha, beta):  # the nominal plant holds: no drift beyond its noise
        assert abs(row["drift_rate_mrad_s"]) < 4.0 * row["drift_std_error_mrad_s"] + 1e-3


LIVE = """
rig_id = "tvc"

[[test]]
name = "slew"
kind = "slew"
axis = "alpha"
amplitude_mrad = 10.0
rate_rad_s = 0.1
cycles = 1
limits = { min_stroke_rate_rad_s = 0.095, min_rate_rad_s = 0.095 }

[[test]]
name = "hysteresis"
kind = "hysteresis"
axis = "beta"
amplitude_mrad = 2.0
rate_rad_s = 0.02
cycles = 2
levels = 10
limits = { max_width_mrad = 0.3 }

[[test]]
name = "drift"
kind = "drift"
duration_s = 1.0
settle_s = 0.3
limits = { max_drift_rate_mrad_s = 0.2, max_peak_to_peak_mrad = 1.0 }
"""


@pytest.mark.realtime
def test_live_slew_hysteresis_and_drift_against_rigctl_run_sim(tmp_path):
    """A procedure of a slew, a hysteresis and a drift test over Zenoh against `rigctl
    run --sim`: it runs every one (no refusal), passes, records each run with its plan,
    and `rigctl triangle` / `hold --from` those recordings give the report's figures;
    the figures are close to lockstep's (loose: the live run's noise is another draw
    and its transport jitter another lag).

    A live run that does not pass, or whose figures are not that close, is run once
    more, against a controller of its own (tests/live_runs.py says why; seen under a
    helper's load: a gap in the live stream left a hysteresis level without samples,
    "not analysed")."""
    from rig.acceptance.report import JSON_NAME
    from rig.zenoh_session import free_loopback_endpoint
    from tests import live_runs
    from tests.host_tolerant import tolerant_config

    procedure = tmp_path / "live.toml"
    procedure.write_text(LIVE, "utf-8")
    config = tolerant_config(tmp_path)
    lockstep = subprocess.run(
        [sys.executable, "-m", "rig.cli", "acceptance", str(procedure), "--lockstep",
         "--config", str(config), "--out", str(tmp_path / "lockstep")],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert lockstep.returncode == 0, lockstep.stdout[-2000:]
    a = json.loads((tmp_path / "lockstep" / JSON_NAME).read_text("utf-8"))

    def differences_of_run(attempt: int) -> list[str]:
        endpoint = free_loopback_endpoint()
        with live_runs.running(endpoint, config, tmp_path / f"flight{attempt}"):
            live = subprocess.run(
                [sys.executable, "-m", "rig.cli", "acceptance", str(procedure),
                 "--zenoh-connect", endpoint, "--config", str(config), "--timeout", "60",
                 "--out", str(tmp_path / f"live{attempt}")],
                capture_output=True, text=True, timeout=180,
            )  # fmt: skip
        if live.returncode != 0 or "PASS: 3 of 3 tests pass" not in live.stdout:
            return [f"exit {live.returncode}:\n{live.stdout[-2000:]}{live.stderr[-2000:]}"]
        b = json.loads((tmp_path / f"live{attempt}" / JSON_NAME).read_text("utf-8"))
        found = []
        for x, y in zip(a["tests"][0]["rows"], b["tests"][0]["rows"], strict=True):
            stroke = y["stroke_rad_s"]  # the programmed rate, and lockstep's, within 3 %
            programmed = stroke == pytest.approx(0.1, rel=0.03)
            if not (programmed and stroke == pytest.approx(x["stroke_rad_s"], rel=0.03)):
                found.append(f"slew: lockstep {x}, live {y}")
        x, y = a["tests"][1]["rows"][0], b["tests"][1]["rows"][0]
        if y["width_mrad"] != pytest.approx(x["width_mrad"], abs=0.1):
            found.append(f"hysteresis: lockstep {x}, live {y}")
        return found

    folder = tmp_path / f"live{live_runs.close_in_one_of_two(differences_of_run)}"
    b = json.loads((folder / JSON_NAME).read_text("utf-8"))
    slew, loop, drift = (t["rows"] for t in b["tests"])
    assert [r["axis"] for r in drift] == ["alpha", "beta"]
    print(
        "live (lockstep): slew peak / stroke median, rising and falling "
        + ", ".join(
            f"{y['measured_rad_s']:.4f} / {y['stroke_rad_s']:.4f}"
            f" ({x['measured_rad_s']:.4f} / {x['stroke_rad_s']:.4f})"
            for x, y in zip(a["tests"][0]["rows"], slew, strict=True)
        )
        + f" rad/s; loop width {loop[0]['width_mrad']:.4f}"
        f" ({a['tests'][1]['rows'][0]['width_mrad']:.4f}) mrad; drift "
        + ", ".join(
            f"{y['drift_rate_mrad_s']:+.4f} ({x['drift_rate_mrad_s']:+.4f})"
            for x, y in zip(a["tests"][2]["rows"], drift, strict=True)
        )
        + f" mrad/s; wall {b['header']['wall_s']:.1f} s"
    )
    # each recording analysed again: the report's figures
    for name, command, table, rows in (
        ("test0_slew.mcap", "triangle", "slew", slew),
        ("test1_hysteresis.mcap", "triangle", "hysteresis", loop),
        ("test2_drift.mcap", "hold", "drift", drift),
    ):
        again = tmp_path / f"again_{name}"
        assert main([command, "--from", str(folder / name), "--out", str(again), "--json"]) == 0
        body = json.loads((again / f"{command}.json").read_text())
        for mine, theirs in zip(body[table], rows, strict=True):
            assert mine == {k: v for k, v in theirs.items() if k != "type"}
