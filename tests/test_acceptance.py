"""Acceptance procedures (`rig.acceptance`, `rigctl acceptance`): the file's parse (a
valid one, every bad key named with its value and what was expected, all at once, exit
2 before anything moves), the verdict and margin arithmetic, the analysis of each kind
against known answers on synthetic samples, the report's header and its formats, and
in lockstep: the shipped example passing (exit 0), the same with one limit too tight
(exit 1, naming the test, the limit and by how much), a refused program, the run
exactly reproducible."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rig import shipped
from rig.acceptance import analyse as an
from rig.acceptance.model import (
    AcceptanceTest,
    Axis,
    Bound,
    DriftTest,
    FrequencyResponseTest,
    Limit,
    TestKind,
)
from rig.acceptance.parse import load_procedure, parse_procedure
from rig.acceptance.report import (
    HTML_NAME,
    JSON_NAME,
    MARKDOWN_NAME,
    SCHEMA,
    ReportHeader,
    write_report,
)
from rig.acceptance.verdict import FIGURES, Measured, Verdict, judge, margin
from rig.characterise import FrPoint, FrSummary, StepRow
from rig.cli import acceptance as command
from rig.cli import main
from rig.config import ConfigError, IssueKind
from tests import live_runs

EXAMPLE = shipped.ACCEPTANCE / "tvc_rig.toml"
SOURCE = Path("procedure.toml")


def issues_of(text: str) -> dict[str, str]:
    """key -> the issue's text, for a file that must be refused."""
    with pytest.raises(ConfigError) as caught:
        parse_procedure(text, SOURCE)
    return {issue.key: str(issue) for issue in caught.value.issues}


STEP = """
[[test]]
name = "steps"
kind = "step"
axis = "alpha"
sizes_mrad = [5.0]
hold_s = 0.4
band_pct = 5.0
limits = { max_overshoot_pct = 10.0, max_settling_s = 0.2 }
"""


# --- the file --------------------------------------------------------------------------


def test_the_shipped_example_parses_into_its_tests_in_order():
    procedure = load_procedure(EXAMPLE)
    assert procedure.rig_id == "tvc"
    assert [(t.index, t.name, t.kind, t.axis) for t in procedure.tests] == [
        (0, "fr_alpha", TestKind.FREQUENCY_RESPONSE, Axis.ALPHA),
        (1, "fr_beta", TestKind.FREQUENCY_RESPONSE, Axis.BETA),
        (2, "steps_alpha", TestKind.STEP, Axis.ALPHA),
        (3, "slew_alpha", TestKind.SLEW, Axis.ALPHA),
        (4, "hysteresis_alpha", TestKind.HYSTERESIS, Axis.ALPHA),
        (5, "drift_centre", TestKind.DRIFT, None),
    ]
    fr = procedure.tests[0]
    assert fr.parameters == FrequencyResponseTest((0.5, 5.0), (1.0, 2.0, 5.0, 10.0), 1, 3,
                                                  (1.0, 2.0, 5.0, 10.0))  # fmt: skip
    assert fr.limits[0] == Limit("bandwidth_hz", Bound.MIN, 8.0, "test[0].limits.min_bandwidth_hz")
    assert procedure.tests[5].parameters == DriftTest(0.0, 0.0, 2.0, 0.5)
    # every kind in the example, every limit a figure of its kind
    assert {t.kind for t in procedure.tests} == set(TestKind)
    for test in procedure.tests:
        assert all(lim.figure in FIGURES[test.kind] for lim in test.limits)


def test_defaults_fill_what_a_test_leaves_out():
    procedure = parse_procedure(
        """
[[test]]
kind = "frequency_response"
axis = "beta"
amplitudes_mrad = [1.0]
frequencies_hz = [2.0, 4.0]
limits = { max_gain_error_db = 1.0 }
""",
        SOURCE,
    )
    test = procedure.tests[0]
    assert (procedure.name, procedure.rig_id, test.name) == ("procedure", None, "test0")
    assert test.parameters == FrequencyResponseTest((1.0,), (2.0, 4.0), 2, 4, (2.0, 4.0))


@pytest.mark.parametrize(
    ("text", "key", "found"),
    [
        (STEP.replace("max_overshoot_pct = 10.0", "max_overshoot_pct = 'ten'"),
         "test[0].limits.max_overshoot_pct", "'ten': expected a number (%)"),
        (STEP.replace("max_overshoot_pct", "max_overshot_pct"),
         "test[0].limits.max_overshot_pct", "did you mean 'max_overshoot_pct'"),
        (STEP.replace("max_overshoot_pct", "max_bandwidth_hz"),
         "test[0].limits.max_bandwidth_hz", "unknown key; expected one of min_rise_s"),
        (STEP.replace('kind = "step"', 'kind = "stepp"'),
         "test[0].kind", "one of frequency_response, step, slew, hysteresis, drift"),
        (STEP.replace('axis = "alpha"', 'axis = "gamma"'), "test[0].axis", "alpha or beta"),
        (STEP.replace('axis = "alpha"\n', ""), "test[0].axis", "missing"),
        (STEP.replace("sizes_mrad = [5.0]", "sizes_mrad = [5.0, 0.0]"),
         "test[0].sizes_mrad", "a list of non-zero step sizes (mrad), each once"),
        (STEP.replace("sizes_mrad = [5.0]", "sizes_mrad = [5.0, 5.0]"),
         "test[0].sizes_mrad", "each once"),
        (STEP.replace("band_pct = 5.0", "band_pct = 100"),
         "test[0].band_pct", "a settling band in (0, 100) (%)"),
        (STEP.replace("hold_s = 0.4", "hold_s = -1"), "test[0].hold_s", "a hold > 0 (s)"),
        (STEP.replace("hold_s = 0.4", "hold = 0.4"), "test[0].hold", "did you mean 'hold_s'"),
        (STEP.replace('name = "steps"', 'name = "two words"'), "test[0].name", "letters, digits"),
        (STEP.replace("limits = { max_overshoot_pct = 10.0, max_settling_s = 0.2 }\n", ""),
         "test[0].limits", "missing"),
        (STEP.replace("limits = { max_overshoot_pct = 10.0, max_settling_s = 0.2 }", "limits = {}"),
         "test[0].limits", "a table of one or more of min_rise_s, max_rise_s"),
        ("rig_id = 7\n" + STEP, "rig_id", "a non-empty string"),
        ("titel = 'x'\n" + STEP, "titel", "unknown key"),
        ("name = 'no tests'\n", "test", "missing"),
        (STEP + STEP, "test[1].name", "a name no other test has"),
        ("[[test]]\nkind = 'drift'\nduration_s = 1.0\nsettle_s = 1.0\n"
         "limits = { max_peak_to_peak_mrad = 1 }\n", "test[0].settle_s", "under duration_s (1 s)"),
        ("[[test]]\nkind = 'drift'\naxis = 'alpha'\nduration_s = 1.0\n"
         "limits = { max_peak_to_peak_mrad = 1 }\n", "test[0].axis", "unknown key"),
        ("[[test]]\nkind = 'frequency_response'\naxis = 'alpha'\namplitudes_mrad = [1]\n"
         "frequencies_hz = [1, 2]\ncheck_at_hz = [3]\nlimits = { max_gain_error_db = 1 }\n",
         "test[0].check_at_hz[0]", "3: expected one of frequencies_hz (1, 2)"),
        ("[[test]]\nkind = 'slew'\naxis = 'alpha'\nrate_rad_s = 0.1\ncycles = 0\n"
         "limits = { min_rate_rad_s = 0.1 }\n", "test[0].amplitude_mrad", "missing"),
        ("[[test]]\nkind = 'hysteresis'\naxis = 'beta'\namplitude_mrad = 1\nrate_rad_s = 0.1\n"
         "levels = 2\nlimits = { max_width_mrad = 0.1 }\n", "test[0].levels", ">= 4"),
    ],
)  # fmt: skip
def test_each_bad_key_is_named_with_its_value_and_what_was_expected(text, key, found):
    issues = issues_of(text)
    assert key in issues, issues
    assert found in issues[key]


def test_every_error_of_a_file_is_reported_at_once():
    text = STEP.replace("hold_s = 0.4", "hold_s = 0").replace("band_pct = 5.0", "band_pct = 0")
    text = text.replace("max_settling_s", "max_settle_s")
    issues = issues_of(text)
    assert set(issues) == {"test[0].hold_s", "test[0].band_pct", "test[0].limits.max_settle_s"}
    missing = issues_of("[[test]]\nkind = 'slew'\n")
    assert {
        "test[0].axis",
        "test[0].amplitude_mrad",
        "test[0].rate_rad_s",
        "test[0].limits",
    } <= set(missing)
    with pytest.raises(ConfigError) as caught:
        parse_procedure("[[test]]\nkind = 'slew'\n", SOURCE)
    assert all(i.kind is IssueKind.MISSING for i in caught.value.issues)


def test_a_bad_file_exits_2_before_anything_moves(tmp_path, capfd):
    bad = tmp_path / "bad.toml"
    bad.write_text(STEP.replace("max_overshoot_pct = 10.0", "max_overshoot_pct = -"), "utf-8")
    out = tmp_path / "out"
    assert main(["acceptance", str(bad), "--lockstep", "--out", str(out)]) == 2
    assert "(syntax)" in capfd.readouterr().err
    bad.write_text(STEP.replace("band_pct = 5.0", "band_pct = 120"), "utf-8")
    assert main(["acceptance", str(bad), "--lockstep", "--out", str(out)]) == 2
    err = capfd.readouterr().err
    assert "invalid acceptance procedure" in err
    assert "test[0].band_pct = 120: expected a settling band in (0, 100) (%)" in err
    assert not out.exists()


def test_a_procedure_for_another_rig_exits_2_naming_both(tmp_path, capfd):
    other = tmp_path / "other.toml"
    other.write_text('rig_id = "bench-7"\n' + STEP, "utf-8")
    assert main(["acceptance", str(other), "--lockstep", "--out", str(tmp_path / "o")]) == 2
    err = capfd.readouterr().err
    assert "rig_id = 'bench-7'" in err and "'tvc'" in err and "nothing moved" in err


# --- the verdict -----------------------------------------------------------------------


def _limit(bound: Bound, value: float) -> Limit:
    return Limit("overshoot_pct", bound, value, "test[0].limits.x")


def test_the_margin_is_positive_inside_a_limit_and_in_percent_of_it():
    assert margin(Bound.MAX, 7.5, 10.0) == (2.5, 25.0)
    assert margin(Bound.MAX, 12.0, 10.0) == (-2.0, -20.0)
    assert margin(Bound.MIN, 12.0, 10.0) == (2.0, 20.0)
    assert margin(Bound.MIN, 9.0, -10.0) == (19.0, 190.0)
    assert margin(Bound.MAX, 0.5, 0.0) == (-0.5, None)


def test_judge_passes_on_the_limit_itself_and_fails_beyond_it_by_the_difference():
    on = judge(_limit(Bound.MAX, 5.0), "%", "a", 5.0)
    assert on.verdict is Verdict.PASS and on.difference == 0.0
    over = judge(_limit(Bound.MAX, 5.0), "%", "0 -> 5 mrad", 6.0)
    assert (over.verdict, over.difference, over.percent) == (Verdict.FAIL, -1.0, -20.0)
    assert over.describe() == (
        "overshoot_pct (0 -> 5 mrad) 6 %, limit <= 5 %: FAIL by 1 % (20 % of the limit)"
    )
    under = judge(_limit(Bound.MIN, 5.0), "%", "a", 4.0)
    assert (under.verdict, under.difference) == (Verdict.FAIL, -1.0)


def test_a_lower_bound_decides_only_a_min_limit_it_clears():
    cleared = judge(_limit(Bound.MIN, 8.0), "Hz", "a", 10.0, Measured.LOWER_BOUND)
    assert cleared.verdict is Verdict.PASS and cleared.difference == 2.0
    assert "at least this margin" in cleared.note
    short = judge(_limit(Bound.MIN, 12.0), "Hz", "a", 10.0, Measured.LOWER_BOUND)
    assert short.verdict is Verdict.FAIL and "end below the limit" in short.note
    for value in (9.0, 11.0):  # under a max limit a lower bound decides nothing or fails
        capped = judge(_limit(Bound.MAX, 10.0), "Hz", "a", value, Measured.LOWER_BOUND)
        assert capped.verdict is Verdict.FAIL
    assert capped.describe().startswith("overshoot_pct (a) > 11 Hz, limit <= 10 Hz: FAIL by 1")


def test_no_value_fails_with_no_margin():
    for value in (None, math.nan):
        check = judge(_limit(Bound.MAX, 0.2), "s", "a", value)
        assert (check.verdict, check.value, check.difference, check.percent) == (
            Verdict.FAIL, None, None, None,
        )  # fmt: skip
        assert "never reached" in check.note


# --- the analysis on synthetic samples -------------------------------------------------


def _samples(t, segments, ref, meas, other=None) -> an.Samples:
    """Samples of a run on alpha (beta at `other`, default 0)."""
    other = np.zeros_like(t) if other is None else other
    pairs = np.zeros((t.size, 2))
    return an.Samples(
        t=t, seq=np.arange(t.size), segment=tuple(segments), mode=("running",) * t.size,
        q_ref=np.column_stack((ref, np.zeros_like(t))), q_meas=np.column_stack((meas, other)),
        force=pairs, spool=pairs,
    )  # fmt: skip


def _test(kind: TestKind, parameters, limits: tuple[Limit, ...], axis=Axis.ALPHA):
    return AcceptanceTest(0, "t", kind, axis, parameters, limits)


def test_a_frequency_response_is_read_from_the_last_whole_cycles_of_each_sine_segment():
    """Two sine segments that start a fraction of a period late, each with a settling
    transient; the measured sine has gain 0.8 and lags 30° at 2 Hz, 0.5 and 80° at 5 Hz."""
    period = 1e-3
    parts_t, parts_seg, parts_ref, parts_meas = [], [], [], []
    t0 = 0.0
    known = {2.0: (0.8, -30.0), 5.0: (0.5, -80.0)}
    for item, (f, (gain, phase)) in enumerate(known.items()):
        n = round(3.0 / f / period)
        s = np.arange(n) * period
        t = t0 + 0.37e-3 + s
        w = 2 * math.pi * f
        ref = 1e-3 * np.sin(w * s)
        meas = gain * 1e-3 * np.sin(w * s + math.radians(phase))
        meas[: n // 3] += 2e-4 * np.exp(-s[: n // 3] / 0.02)  # the first cycle's transient
        parts_t += [t]
        parts_seg += [f"{item} sine"] * n
        parts_ref += [ref]
        parts_meas += [meas]
        t0 = float(t[-1]) + 0.05
    samples = _samples(np.concatenate(parts_t), parts_seg, np.concatenate(parts_ref),
                       np.concatenate(parts_meas))  # fmt: skip
    limits = (
        Limit("gain_error_db", Bound.MAX, 3.0, "k1"),
        Limit("phase_lag_deg", Bound.MAX, 45.0, "k2"),
        Limit("bandwidth_hz", Bound.MIN, 3.5, "k3"),
    )
    test = _test(TestKind.FREQUENCY_RESPONSE,
                 FrequencyResponseTest((1.0,), (2.0, 5.0), 1, 2, (2.0, 5.0)), limits)  # fmt: skip
    result = an.analyse(test, samples)
    rows = [r for r in result.rows if isinstance(r, FrPoint)]
    for row, (f, (gain, phase)) in zip(rows, known.items(), strict=True):
        assert row.frequency_hz == f
        assert row.gain_db == pytest.approx(20 * math.log10(gain), abs=1e-9)
        assert row.phase_deg == pytest.approx(phase, abs=1e-7)
    (summary,) = [r for r in result.rows if isinstance(r, FrSummary)]
    # -3 dB below 2 Hz's gain: interpolated in log f between 2 Hz (-1.94 dB) and 5 Hz (-6.02)
    level = 20 * math.log10(0.8) - 3.0
    fraction = (20 * math.log10(0.8) - level) / (20 * math.log10(0.8) - 20 * math.log10(0.5))
    expected = 10 ** (math.log10(2) + fraction * (math.log10(5) - math.log10(2)))
    assert summary.bandwidth_hz == pytest.approx(expected, rel=1e-9)
    by = {(c.figure, c.at): c for c in result.checks}
    assert by["phase_lag_deg", "1 mrad, 5 Hz"].verdict is Verdict.FAIL
    assert by["phase_lag_deg", "1 mrad, 5 Hz"].difference == pytest.approx(-35.0, abs=1e-6)
    assert by["gain_error_db", "1 mrad, 5 Hz"].difference == pytest.approx(3 + 20 * math.log10(0.5))
    assert by["bandwidth_hz", "1 mrad"].verdict is Verdict.PASS
    assert result.status is an.Status.FAIL and result.message == "2 of 5 checks fail"


def test_a_drift_is_judged_on_each_axis_over_the_hold_after_its_settling():
    t = np.arange(2000) * 1e-3
    alpha = 1e-3 + 4e-6 * t  # 0.004 mrad/s
    alpha[:300] += 5e-4  # an offset in the settling time, left out
    samples = _samples(t, ("0 hold",) * t.size, np.zeros_like(t), alpha, np.full_like(t, -2e-4))
    limits = (Limit("drift_rate_mrad_s", Bound.MAX, 0.005, "k"),
              Limit("peak_to_peak_mrad", Bound.MAX, 0.005, "p"))  # fmt: skip
    result = an.analyse(_test(TestKind.DRIFT, DriftTest(1.0, -0.2, 2.0, 0.5), limits, None),
                        samples)  # fmt: skip
    alpha_row, beta_row = result.rows
    assert alpha_row.drift_rate_mrad_s == pytest.approx(0.004, rel=1e-9)
    assert alpha_row.peak_to_peak_mrad == pytest.approx(0.004 * 1.499, rel=1e-6)
    assert beta_row.drift_rate_mrad_s == pytest.approx(0.0, abs=1e-12)
    verdicts = [(c.figure, c.at, c.verdict) for c in result.checks]
    assert verdicts == [
        ("drift_rate_mrad_s", "alpha", Verdict.PASS), ("drift_rate_mrad_s", "beta", Verdict.PASS),
        ("peak_to_peak_mrad", "alpha", Verdict.FAIL), ("peak_to_peak_mrad", "beta", Verdict.PASS),
    ]  # fmt: skip


def test_samples_that_do_not_hold_the_test_are_an_analysis_error():
    t = np.arange(100) * 1e-3
    samples = _samples(t, ["0 sine"] * 100, np.sin(t), np.sin(t))
    fr = _test(TestKind.FREQUENCY_RESPONSE, FrequencyResponseTest((1.0,), (2.0, 5.0), 1, 2, ()),
               (Limit("gain_error_db", Bound.MAX, 1.0, "k"),))  # fmt: skip
    with pytest.raises(an.AnalysisError, match="the samples hold 1 'sine' segments, the test 2"):
        an.analyse(fr, samples)


# --- the report ------------------------------------------------------------------------

HEADER = ReportHeader(
    "acceptance", "what it is", "procedure.toml", "ab" * 32, "tvc", "config/rig.toml",
    "cd" * 32, "what is hashed", "0.1.0", "0123abcd", "2026-12-18T15:00:00+00:00",
    "lockstep, seed 1", 1.5,
)  # fmt: skip


def _results():
    good = judge(Limit("rise_s", Bound.MAX, 0.1, "test[0].limits.max_rise_s"), "s", "0 -> 5", 0.04)
    bad = judge(Limit("overshoot_pct", Bound.MAX, 5.0, "test[1].limits.max_overshoot_pct"), "%",
                "0 -> 5 mrad", 6.0)  # fmt: skip
    row = StepRow(0, 0.0, 5.0, 5.0, 40.0, 6.0, None, 5.0, 0.01, 120.0, -80.0, 0.2, -0.1)
    return [
        an.TestResult(0, "quick", TestKind.STEP, "alpha", an.Status.PASS, "", (good,), (row,)),
        an.TestResult(
            1,
            "tight",
            TestKind.STEP,
            "alpha",
            an.Status.FAIL,
            "1 of 1 checks fail",
            (bad,),
            (row,),
            ("test1_tight.png",),
            plot=("step", None),
        ),
        an.TestResult(
            2,
            "fast",
            TestKind.FREQUENCY_RESPONSE,
            "beta",
            an.Status.REFUSED,
            "program refused: jerk",
            (),
            (),
        ),
    ]


def test_the_report_names_its_header_and_puts_the_failing_tests_first(tmp_path):
    paths = write_report(tmp_path, HEADER, _results())
    assert [p.name for p in paths] == [MARKDOWN_NAME, HTML_NAME, JSON_NAME]
    md = (tmp_path / MARKDOWN_NAME).read_text("utf-8")
    for text in ("| rig id | tvc |", "| configuration sha256 | " + "cd" * 32 + " (what is hashed) |",
                 "| software | rig 0.1.0, git 0123abcd |", "| mode | lockstep, seed 1 |",
                 "| date (UTC) | 2026-12-18T15:00:00+00:00 |", "| procedure file sha256 | " + "ab" * 32,
                 "**FAIL: 1 of 3 tests pass**", "![tight](test1_tight.png)"):  # fmt: skip
        assert text in md
    headings = [line for line in md.splitlines() if line.startswith("## ")]
    assert headings == [
        "## FAIL: test[1] tight (step)", "## REFUSED: test[2] fast (frequency_response)",
        "## PASS: test[0] quick (step)",
    ]  # fmt: skip
    assert "| overshoot_pct (%) | 0 -> 5 mrad | 6 | <= 5 | -1 | -20 % | FAIL |  |" in md
    html = (tmp_path / HTML_NAME).read_text("utf-8")
    assert "<th>rig id</th><td>tvc</td>" in html and '<img src="test1_tight.png"' in html
    assert html.index("tight") < html.index("fast") < html.index("quick")
    assert '<td class="FAIL">FAIL</td>' in html
    document = json.loads((tmp_path / JSON_NAME).read_text("utf-8"))
    assert document["schema"] == SCHEMA
    assert document["header"] == {
        "procedure": "acceptance", "description": "what it is", "file": "procedure.toml",
        "file_sha256": "ab" * 32, "rig_id": "tvc", "config_file": "config/rig.toml",
        "config_sha256": "cd" * 32, "config_hashed": "what is hashed",
        "software_version": "0.1.0", "git_commit": "0123abcd",
        "date_utc": "2026-12-18T15:00:00+00:00", "mode": "lockstep, seed 1", "wall_s": 1.5,
    }  # fmt: skip
    assert (document["verdict"], document["passed"], document["failed"]) == ("FAIL", 1, 2)
    tight = document["tests"][1]
    # the dataclass's fields (but its plot), the rows tagged with their type
    assert set(tight) == {"index", "name", "kind", "axis", "status", "message", "checks", "rows",
                          "figures", "passed"}  # fmt: skip
    assert tight["rows"][0] == {
        "type": "StepRow", "item": 0, "from_mrad": 0.0, "to_mrad": 5.0, "step_mrad": 5.0,
        "rise_time_ms": 40.0, "overshoot_percent": 6.0, "settling_time_ms": None,
        "band_percent": 5.0, "steady_state_error_mrad": 0.01, "force_1_peak_n": 120.0,
        "force_2_peak_n": -80.0, "spool_1_peak": 0.2, "spool_2_peak": -0.1,
    }  # fmt: skip
    check = tight["checks"][0]
    assert (check["value"], check["limit"], check["difference"], check["percent"]) == (
        6.0, 5.0, -1.0, -20.0,
    )  # fmt: skip
    assert check["key"] == "test[1].limits.max_overshoot_pct" and check["verdict"] == "FAIL"


# --- in lockstep -----------------------------------------------------------------------


@pytest.fixture
def fixed_version(monkeypatch):
    """The version without `git` (a process: the wall clock's door, tests/conftest.py);
    `software_version` itself is held to git below."""
    monkeypatch.setattr(command, "software_version", lambda: ("0.1.0", "cafe"))


def _run(procedure: Path, out: Path, *extra: str) -> int:
    return main(["acceptance", str(procedure), "--lockstep", "--out", str(out), *extra])


@pytest.mark.lockstep
def test_the_example_passes_in_lockstep_and_writes_its_report(tmp_path, capfd, fixed_version):
    out = tmp_path / "report"
    assert _run(EXAMPLE, out) == 0
    stdout = capfd.readouterr().out
    assert "PASS: 6 of 6 tests pass" in stdout
    # each passing test with the check closest to its limit
    assert (
        "pass  test[2] steps_alpha (step): 16 checks\n      closest: overshoot_pct (0 -> 5 mrad)"
        " 5.431 %, limit <= 10 %: PASS margin 4.569 % (45.7 % of the limit)\n"
    ) in stdout
    document = json.loads((out / JSON_NAME).read_text("utf-8"))
    header = document["header"]
    assert (header["rig_id"], header["mode"], header["git_commit"]) == ("tvc", "lockstep, seed 1",
                                                                        "cafe")  # fmt: skip
    from rig.config import config_hash, load_config

    assert header["config_sha256"] == config_hash(load_config(shipped.CONFIG))
    assert header["file_sha256"] == __import__("hashlib").sha256(EXAMPLE.read_bytes()).hexdigest()
    assert [t["status"] for t in document["tests"]] == ["PASS"] * 6
    slew = document["tests"][3]  # held to the strokes' median rate, each way
    assert [(c["figure"], c["at"]) for c in slew["checks"]] == [
        ("stroke_rate_rad_s", "rising"), ("stroke_rate_rad_s", "falling")
    ]  # fmt: skip
    for check, row in zip(slew["checks"], slew["rows"], strict=True):
        assert check["value"] == row["stroke_rad_s"] < row["measured_rad_s"]
    for test in document["tests"]:
        (figure,) = test["figures"]
        assert (out / figure).stat().st_size > 10_000
        assert test["checks"] and all(c["percent"] >= 25.0 for c in test["checks"])
    assert {p.name for p in out.iterdir()} >= {MARKDOWN_NAME, HTML_NAME, JSON_NAME}


def _example_tests(*names: str) -> str:
    """The example procedure with only the tests named, in that order (its header kept):
    each test runs from the same start and seed wherever it stands, so its figures are
    those of the whole procedure's run."""
    text = EXAMPLE.read_text("utf-8")
    header, *tests = text.split("[[test]]")
    chosen = [next(t for t in tests if f'name = "{name}"' in t) for name in names]
    return header + "".join("[[test]]" + t for t in chosen)


@pytest.mark.lockstep
def test_a_limit_too_tight_exits_1_naming_the_test_and_by_how_much(tmp_path, capfd,
                                                                   fixed_version):  # fmt: skip
    """The example's step test with its overshoot limit halved, after its drift test
    (which passes): the step test fails, named with its figure, the limit and by how
    much (the whole example's figures: tests/test_acceptance.py's example test), and
    comes first in the report; the drift test still runs and passes."""
    text = _example_tests("drift_centre", "steps_alpha")
    assert "max_overshoot_pct = 10.0" in text
    tight = tmp_path / "tight.toml"
    tight.write_text(text.replace("max_overshoot_pct = 10.0", "max_overshoot_pct = 5.0"), "utf-8")
    out = tmp_path / "report"
    assert _run(tight, out) == 1
    stdout = capfd.readouterr().out
    assert "FAIL: 1 of 2 tests pass" in stdout
    failing = (
        "test[1].limits.max_overshoot_pct: overshoot_pct (0 -> 5 mrad) 5.431 %, limit <= 5 %:"
        " FAIL by 0.4313 % (8.63 % of the limit)"
    )
    assert f"      {failing}" in stdout
    assert "FAIL  test[1] steps_alpha (step): 16 checks, 1 fail\n" in stdout
    assert "pass  test[0] drift_centre (drift)" in stdout
    md = (out / MARKDOWN_NAME).read_text("utf-8")
    assert md.index("## FAIL: test[1] steps_alpha (step)") < md.index(
        "## PASS: test[0] drift_centre"
    )
    document = json.loads((out / JSON_NAME).read_text("utf-8"))
    assert [t["status"] for t in document["tests"]] == ["PASS", "FAIL"]
    steps = document["tests"][1]
    (check,) = [c for c in steps["checks"] if c["verdict"] == "FAIL"]
    assert (check["at"], check["limit"]) == ("0 -> 5 mrad", 5.0)
    assert check["difference"] == pytest.approx(-0.4313, abs=5e-5)


@pytest.mark.lockstep
def test_a_refused_program_fails_its_test_naming_the_limit_and_the_others_run(
    tmp_path, capfd, fixed_version
):
    procedure = tmp_path / "refused.toml"
    procedure.write_text(
        """
[[test]]
name = "too_fast"
kind = "frequency_response"
axis = "alpha"
amplitudes_mrad = [2.0]
frequencies_hz = [5, 40]
limits = { max_gain_error_db = 1.0 }
"""
        + STEP,
        "utf-8",
    )
    out = tmp_path / "report"
    assert _run(procedure, out) == 1
    stdout = capfd.readouterr().out
    assert "REFUSED  test[0] too_fast (frequency_response)\n" in stdout
    assert "pass  test[1] steps (step): 4 checks\n" in stdout
    document = json.loads((out / JSON_NAME).read_text("utf-8"))
    refused, steps = document["tests"]
    assert refused["status"] == "REFUSED" and refused["figures"] == []
    assert refused["message"].startswith(
        "program refused: item 0 (SteppedSine), frequency 1 of 2 (40 Hz): a sine of 0.002 rad"
        " at 40 Hz on alpha needs peak jerk 3.175e+04 rad/s^3, 15.88 x its limit 2000 rad/s^3"
    )
    assert "jerk" in refused["message"] and "15.88 x its limit" in refused["message"]
    assert steps["status"] == "PASS"
    assert "## REFUSED: test[0] too_fast" in (out / MARKDOWN_NAME).read_text("utf-8")


@pytest.mark.lockstep
def test_a_lockstep_run_is_exactly_reproducible_and_its_seed_is_reported(
    tmp_path, capfd, fixed_version
):
    """Two runs give the same figures, bit for bit (the second with --json: its stdout
    is report.json's document alone); another seed other ones."""
    procedure = tmp_path / "steps.toml"
    procedure.write_text(STEP, "utf-8")
    runs = []
    for name, extra in (("a", ()), ("b", ("--json",)), ("c", ("--seed", "7"))):
        capfd.readouterr()
        assert _run(procedure, tmp_path / name, *extra) == 0
        document = json.loads((tmp_path / name / JSON_NAME).read_text("utf-8"))
        runs.append(document)
        if extra == ("--json",):
            printed = capfd.readouterr()
            assert json.loads(printed.out) == document
            assert "PASS: 1 of 1 tests pass" in printed.err
    a, b, c = (d["tests"] for d in runs)
    assert a == b  # every figure, bit for bit
    assert c != a  # another seed, other noise
    assert [d["header"]["mode"] for d in runs] == ["lockstep, seed 1"] * 2 + ["lockstep, seed 7"]
    assert runs[2]["header"]["config_sha256"] != runs[0]["header"]["config_sha256"]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_software_version_is_the_package_s_and_the_checkout_s_commit():
    import subprocess

    version, commit = command.software_version()
    from importlib.metadata import version as installed

    assert version == installed("rig")
    root = Path(command.__file__).resolve().parents[2]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()  # fmt: skip
    assert commit is not None and commit.removesuffix("+dirty") == head


# --- live, over Zenoh --------------------------------------------------------------------

LIVE = (
    """
rig_id = "tvc"

[[test]]
name = "fr"
kind = "frequency_response"
axis = "alpha"
amplitudes_mrad = [0.5]
frequencies_hz = [2, 5]
settle_cycles = 1
measure_cycles = 3
limits = { max_gain_error_db = 1.0, max_phase_lag_deg = 15.0 }
"""
    + STEP
)


def test_seed_is_the_lockstep_simulators_and_refused_live_before_anything_moves(tmp_path, capfd):
    """(Every kind runs live: tests/test_characterise_triangle_hold.py runs a slew, a
    hysteresis and a drift test against `rigctl run --sim`.)"""
    out = tmp_path / "out"
    assert main(["acceptance", str(EXAMPLE), "--seed", "3", "--out", str(out)]) == 2
    assert "--seed is the lockstep simulator's" in capfd.readouterr().err
    assert not out.exists()


@pytest.mark.realtime
def test_live_against_rigctl_run_sim_gives_figures_close_to_lockstep(tmp_path):
    """The same procedure over Zenoh against `rigctl run --sim` on a free loopback port:
    it arms, runs each test, disarms, records each run, and its figures are close to
    the lockstep ones (loose, as `rigctl fr`'s: the real-time run's transport latency
    and jitter lag it a little more, and its noise is another draw).

    A live run whose figures are not that close is run once more, against a controller
    of its own (tests/live_runs.py says why)."""
    import subprocess
    import sys

    from tests.host_tolerant import tolerant_config

    procedure = tmp_path / "live.toml"
    procedure.write_text(LIVE, "utf-8")
    config = tolerant_config(tmp_path)
    lockstep = subprocess.run(
        [sys.executable, "-m", "rig.cli", "acceptance", str(procedure), "--lockstep",
         "--config", str(config), "--out", str(tmp_path / "lockstep")],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert lockstep.returncode == 0, lockstep.stdout[-2000:]
    a = json.loads((tmp_path / "lockstep" / JSON_NAME).read_text("utf-8"))

    def differences_of_run(attempt: int) -> list[str]:
        out = tmp_path / f"live{attempt}"
        b, endpoint = _live_acceptance(procedure, config, out, tmp_path / f"flight{attempt}")
        assert b["header"]["mode"] == f"live, rig tvc at {endpoint}"
        assert {p.name for p in out.glob("*.mcap")} == {"test0_fr.mcap", "test1_steps.mcap"}
        return _live_differences(a, b)

    live_runs.close_in_one_of_two(differences_of_run)


def _live_acceptance(procedure: Path, config: Path, out: Path, flight: Path) -> tuple[dict, str]:
    """`rigctl acceptance` over Zenoh against a `rigctl run --sim` started for it: the
    report's JSON and the endpoint."""
    import subprocess
    import sys

    from rig.zenoh_session import free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    command = [sys.executable, "-m", "rig.cli", "acceptance", str(procedure),
               "--zenoh-connect", endpoint, "--config", str(config), "--timeout", "60",
               "--out", str(out)]  # fmt: skip
    with live_runs.running(endpoint, config, flight):
        live = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert live.returncode == 0, live.stdout[-2000:] + live.stderr[-2000:]
    return json.loads((out / JSON_NAME).read_text("utf-8")), endpoint


def _live_differences(a: dict, b: dict) -> list[str]:
    """Where the live report `b` is not close to the lockstep one `a`: within 0.5 dB and
    4 deg per frequency-response point, 5 ms of rise time per step (the rows pair up)."""
    fr_a, fr_b = ([r for r in d["tests"][0]["rows"] if r["type"] == "FrPoint"] for d in (a, b))
    found = [f"fr: {d}" for d in live_runs.fr_differences(fr_a, fr_b)]
    steps_a, steps_b = (d["tests"][1]["rows"] for d in (a, b))
    for x, y in zip(steps_a, steps_b, strict=True):
        if abs(y["rise_time_ms"] - x["rise_time_ms"]) > 5.0:
            found.append(f"step: lockstep {x}, live {y}")
    return found
