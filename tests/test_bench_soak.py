"""`rigctl bench soak`: a run's summary read into its figures (no process), and one
real run of 2 s (1 kHz, wall clock) beside its 2 s empty loop, through the rigctl of
this interpreter's install. The figures themselves are never asserted: they are the
host's."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from rig.cli.bench_soak import bench_soak, parse_summary, print_soak
from rig.config import DEFAULT_CONFIG_PATH

SUMMARY = """\
run: 2000 cycles, 2.00 s, final mode FAULT; tracking error against the estimate:
  hold                             RMS    0.012 mrad   max    0.040 mrad   (900 cycles)
timing: 1996 cycles, 4 missed (longest run 3); lateness p50 12.0 p99 80.5 p99.9 400.1 max 900.0 us; compute p50 401.2 p99 733.9 p99.9 1200.0 max 3000.0 us
fault: SENSOR_TIMEOUT: no alpha sample for 5.0 ms
fault: DEADLINE_MISSES: 3 in a row
"""


def test_a_summary_is_read_into_its_figures():
    run = parse_summary(3, 1, SUMMARY)
    assert (run.index, run.exit_status, run.error) == (3, 1, "")
    assert (run.cycles, run.missed, run.longest_miss_run) == (1996, 4, 3)
    assert (run.compute_p50_us, run.compute_p99_us) == (401.2, 733.9)
    assert run.faults == (
        "SENSOR_TIMEOUT: no alpha sample for 5.0 ms",
        "DEADLINE_MISSES: 3 in a row",
    )
    assert not run.clean
    clean = parse_summary(1, 0, SUMMARY.split("fault:")[0])
    assert clean.clean and clean.faults == ()
    assert not parse_summary(1, 1, SUMMARY.split("fault:")[0]).clean  # exit 1: not clean


def test_no_summary_is_an_error_with_the_last_lines():
    run = parse_summary(2, 1, "starting\nrigctl: the simulator did not start\n")
    assert run.error == "no timing line: starting | rigctl: the simulator did not start"
    assert not run.clean


@pytest.mark.realtime
def test_one_run_of_two_seconds(tmp_path, config, capsys):
    rigctl = Path(sys.executable).with_name("rigctl")
    runs = bench_soak(config, DEFAULT_CONFIG_PATH, [rigctl], 1, 2.0, tmp_path)
    assert len(runs) == 1
    run = runs[0]
    assert run.error == "" and run.exit_status in (0, 1)
    assert run.cycles + run.missed >= 1900  # 2 s at 1 kHz, a warm-up aside
    assert run.compute_p50_us > 0 and run.compute_p99_us >= run.compute_p50_us
    assert run.empty_cycles + run.empty_missed >= 1900
    assert run.clean == (not run.faults and run.exit_status == 0)
    # the host's steal beside both, on a Linux that counts it: one figure per CPU
    if run.steal_s is not None:
        assert run.empty_steal_s is not None
        assert set(run.steal_s) == set(run.empty_steal_s) and min(run.steal_s.values()) >= 0
    assert run.rigctl == str(rigctl)
    print_soak(runs, 2.0)
    out = capsys.readouterr().out
    assert f"runs without a fault: {int(run.clean)} of 1" in out


def test_several_rigctls_run_in_turn_the_first_rotating(monkeypatch, config, capsys):
    """Before and after side by side: each round, one empty loop, then a run through
    each script, the first of the round rotating (a host's drift weighs on both); one
    table per script and a line each of runs without a fault."""
    import types

    import rig.cli.bench_control as bench_control
    import rig.cli.bench_soak as bench_soak_module

    ran: list[tuple[int, str]] = []

    def fake_run(index, rigctl, seconds, config_path, flight_dir):
        ran.append((index, rigctl.name))
        if rigctl.name == "before" and index == 2:  # one run with faults
            return parse_summary(index, 1, SUMMARY)
        return parse_summary(index, 0, SUMMARY.split("fault:")[0])

    empty = types.SimpleNamespace(cycles=1000, misses=2, longest_miss_run=1)
    monkeypatch.setattr(bench_soak_module, "soak_run", fake_run)
    monkeypatch.setattr(bench_control, "measure_loop", lambda *a, **k: empty)
    scripts = [Path("/x/before"), Path("/y/after")]
    runs = bench_soak(config, None, scripts, 3, 1.0)
    assert ran == [
        (1, "before"),
        (1, "after"),
        (2, "after"),
        (2, "before"),
        (3, "before"),
        (3, "after"),
    ]
    assert [r.rigctl for r in runs] == [
        "/x/before",
        "/y/after",
        "/y/after",
        "/x/before",
        "/x/before",
        "/y/after",
    ]
    assert all(r.empty_cycles == 1000 and r.empty_missed == 2 for r in runs)
    print_soak(runs, 1.0)
    out = capsys.readouterr().out
    assert "/x/before: runs without a fault: 2 of 3" in out
    # the table names the kinds; the whole texts follow it, one line each
    assert "SENSOR_TIMEOUT, DEADLINE_MISSES" in out
    assert "  run 2: SENSOR_TIMEOUT: no alpha sample for 5.0 ms" in out
    assert "  run 2: DEADLINE_MISSES: 3 in a row" in out
    assert "/y/after: runs without a fault: 3 of 3" in out
