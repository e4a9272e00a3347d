"""`rigctl campaign` running cases: a tiny campaign (three lockstep runs of under half a
second, one deliberately failing) in this process exits 1 and names the failing case
first, on the terminal and in every table; the command it prints runs that case alone
with the same figures; and the same campaign through a Dask LocalCluster on loopback
(started here, two worker processes) gives the same results, case by case."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import main

SCENARIO = """name = "beta dropout"
description = "TRANSDUCER_BETA silent for 50 frames from 0.3 s"
[[event]]
at_s = 0.3
fault = "drop_frames"
message = "TRANSDUCER_BETA"
count = 50
"""

PROGRAM = """[[items]]
target = { alpha = 0.0349, beta = -0.0175 }
dwell_s = 5.0
"""

CAMPAIGN = """name = "tiny"
description = "a step held, a dropout expected, a dropout wrongly expected to pass"
duration_s = 0.45
programs = ["step.toml"]

[[matrix]]
name = "quiet"
scenarios = ["nominal"]
pass.tracking.move = { rms_mrad = 5.0, max_mrad = 10.0 }

[[matrix]]
name = "dropout"
scenarios = ["dropout.toml"]
pass = { fault = "SENSOR_TIMEOUT", within_cycles = 16 }

# deliberately failing: the same dropout, but no fault allowed
[[matrix]]
name = "wrong"
scenarios = ["dropout.toml"]
"""

FAILING = "wrong/dropout/nominal/step/s1"
IDS = ["quiet/nominal/nominal/step/s1", "dropout/dropout/nominal/step/s1", FAILING]


@pytest.fixture
def tiny(tmp_path) -> Path:
    (tmp_path / "dropout.toml").write_text(SCENARIO)
    (tmp_path / "step.toml").write_text(PROGRAM)
    path = tmp_path / "tiny.toml"
    path.write_text(CAMPAIGN)
    return path


def cases(out: Path) -> dict[str, dict]:
    """The report's cases by id, without what differs between runs (wall time)."""
    document = json.loads((out / "cases.json").read_text())
    return {c["case"]: {k: v for k, v in c.items() if k != "wall_s"} for c in document["cases"]}


def case_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(("pass  ", "FAIL  "))]


@pytest.mark.lockstep
def test_a_failing_case_exits_1_and_is_named_first(tiny, tmp_path, capfd):
    out = tmp_path / "report"
    assert main(["campaign", str(tiny), "--workers", "1", "--out", str(out)]) == 1
    stdout = capfd.readouterr().out
    lines = case_lines(stdout)
    assert lines[0] == f"FAIL  {FAILING}: fault SENSOR_TIMEOUT latched in cycle 316 (expected none)"
    final = [line for line in lines if "  fault " in line]  # the summary's, failing first
    assert [line.split()[1] for line in final] == [FAILING, IDS[0], IDS[1]]
    assert "2 of 3 cases pass, 1 fail" in stdout
    found = cases(out)
    assert list(found) == [FAILING, IDS[0], IDS[1]]  # failing first in the JSON, as in the CSV
    quiet, dropout, wrong = found[IDS[0]], found[IDS[1]], found[FAILING]
    assert quiet["passed"] and quiet["first_fault"] == "" and quiet["cycles"] == 450
    assert dropout["passed"] and (dropout["first_fault"], dropout["fault_cycle"]) == (
        "SENSOR_TIMEOUT",
        316,
    )  # 15 ms watchdog + 1 cycle after the last sample (tests/fault_bench.py)
    assert dropout["cycles"] == 317  # the run stops with the cycle that latched
    assert not wrong["passed"] and wrong["fault_cycle"] == 316
    # the same run, judged two ways: the same figures
    assert {k: v for k, v in wrong.items() if k not in ("case", "matrix", "passed", "why")} == {
        k: v for k, v in dropout.items() if k not in ("case", "matrix", "passed", "why")
    } | {"reproduce": wrong["reproduce"]}
    assert wrong["reproduce"] == f"rigctl campaign {tiny} --case {FAILING}"
    summary = (out / "summary.md").read_text()
    assert summary.index(FAILING) < summary.index(IDS[0])
    assert (out / "cases.csv").read_text().splitlines()[1].startswith(FAILING + ",")
    # the command it prints runs the failing case alone, with the same figures
    alone = tmp_path / "alone"
    assert main([*wrong["reproduce"].split()[1:], "--out", str(alone)]) == 1
    assert cases(alone) == {FAILING: wrong}
    assert "1 case in lockstep in this process" in capfd.readouterr().out


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_dask_cluster_on_loopback_gives_the_same_results_case_by_case(tiny, tmp_path):
    """`--scheduler tcp://127.0.0.1:PORT` of a LocalCluster started here (two worker
    processes, no dashboard), `rigctl campaign` in its own process as a user runs it;
    against the campaign run in this process."""
    from distributed import LocalCluster

    local = tmp_path / "local"
    assert main(["campaign", str(tiny), "--workers", "1", "--out", str(local)]) == 1
    with LocalCluster(
        host="127.0.0.1", n_workers=2, threads_per_worker=1, processes=True,
        dashboard_address=None,
    ) as cluster:  # fmt: skip
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        done = subprocess.run(
            [sys.executable, "-m", "rig.cli", "campaign", str(tiny), "--scheduler", address,
             "--out", str(tmp_path / "dask")],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"on the Dask cluster at {address} (2 worker threads)" in done.stdout
    assert case_lines(done.stdout)[0].startswith(f"FAIL  {FAILING}: ")
    dask = cases(tmp_path / "dask")
    assert list(dask) == list(cases(local))
    for case_id, figures in cases(local).items():
        assert dask[case_id] == figures, case_id


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_scheduler_that_does_not_answer_is_an_engine_error(monkeypatch):
    """Nothing listens on the port: `--scheduler` gives up after its connect timeout
    (made short here) with one line naming the address (the command: exit 2)."""
    import socket

    from rig.cli import campaign_run
    from rig.cli.campaign_run import Engine, EngineError, Where

    with socket.socket() as s:  # a free loopback port, closed again: nobody listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setattr(campaign_run, "DASK_CONNECT_TIMEOUT_S", 0.5)
    engine = Engine(Where.DASK, scheduler=f"tcp://127.0.0.1:{port}")
    with pytest.raises(EngineError, match=rf"^no Dask scheduler at tcp://127.0.0.1:{port}: "):
        engine.start()
    assert engine.client is None
