"""Campaign files (`rig.campaign.parse`, `rig.cli.campaign_run.load`): what a valid one
parses into (axes, defaults, criteria merged key by key, the cases and their ids), and
every error path, each naming its key, its value and what was expected, all of a
file's errors at once; `rigctl campaign` on a malformed file exits 2 naming each bad key.
Unit tests: nothing here runs a case."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import shipped
from rig.campaign.model import (
    Criteria,
    HoldSettling,
    PlantSet,
    PlantSpec,
    SegmentBound,
    expand,
)
from rig.campaign.parse import parse_campaign
from rig.cli import main
from rig.cli.campaign_run import envelope_corners, load, plant_sets, segment_phases
from rig.config import ConfigError, IssueKind

PHASES = segment_phases()


def parse(config, text: str, folder: Path | None = None):
    source = (folder or shipped.CAMPAIGNS) / "test.toml"
    return parse_campaign(text, source, config, shipped.SCENARIOS, PHASES)


def issues_of(config, text: str, folder: Path | None = None) -> dict[str, str]:
    """key -> the issue's text, for a file that must be refused."""
    with pytest.raises(ConfigError) as caught:
        parse(config, text, folder)
    return {issue.key: str(issue) for issue in caught.value.issues}


GOOD = """
name = "good"
description = "a bit of everything"
duration_s = 2.0
seeds = [1, 7]

[pass]
fault = "none"
tracking.move = { rms_mrad = 1.0, max_mrad = 3.0 }
tracking.dwell = { rms_mrad = 0.5 }

[[matrix]]
name = "quiet"
scenarios = ["nominal", "bad_crc"]
plants = ["nominal", { name = "heavy", load_mass_factor = 2.0, transducer_latency_s = 1.2e-3 }]
pass.tracking.move = { max_mrad = 5.0 }
pass.hold = { tail_s = 0.3, peak_to_peak_mrad = 0.25 }

[[matrix]]
name = "link"
scenarios = ["silent_bus"]
programs = ["programs/step_hold.toml"]
seeds = [3]
duration_s = 2.1
pass = { fault = "SENSOR_TIMEOUT", within_cycles = 16, from_s = 2.0 }
"""


def test_a_campaign_parses_into_its_matrices_with_the_defaults_and_the_criteria_merged(config):
    campaign = parse(config, GOOD)
    assert (campaign.name, campaign.description) == ("good", "a bit of everything")
    quiet, link = campaign.matrices
    assert [s.label for s in quiet.scenarios] == ["nominal", "bad_crc"]
    assert quiet.scenarios[0].path is None
    assert quiet.scenarios[1].path == shipped.SCENARIOS / "bad_crc.toml"
    assert quiet.seeds == (1, 7) and quiet.duration_s == 2.0  # the campaign's
    assert [p.label for p in quiet.programs] == ["demo"] and quiet.programs[0].path is None
    nominal, heavy = quiet.plants
    assert nominal == PlantSpec("nominal", config.plant.mismatch)
    assert heavy.mismatch.load_mass_factor == 2.0
    assert heavy.mismatch.friction_factor == config.plant.mismatch.friction_factor
    assert heavy.transducer_latency_s == 1.2e-3
    assert heavy.detail == "load_mass_factor x2, transducer_latency_s 0.0012"
    # the matrix's move bound replaces the campaign's, phase by phase; dwell is kept
    assert quiet.criteria == Criteria(
        fault=None,
        tracking=(("dwell", SegmentBound(rms_mrad=0.5)), ("move", SegmentBound(max_mrad=5.0))),
        hold=HoldSettling(0.3, 0.25),
    )
    assert link.seeds == (3,) and link.duration_s == 2.1
    assert link.programs[0].path == shipped.CAMPAIGNS / "programs" / "step_hold.toml"
    assert link.criteria.fault == "SENSOR_TIMEOUT"
    assert (link.criteria.within_cycles, link.criteria.from_s) == (16, 2.0)
    assert link.criteria.tracking == (
        ("dwell", SegmentBound(rms_mrad=0.5)),
        ("move", SegmentBound(rms_mrad=1.0, max_mrad=3.0)),
    )


def test_the_cases_are_every_combination_in_the_order_of_the_axes(config):
    cases = expand(parse(config, GOOD), plant_sets(config))
    assert [c.id for c in cases] == [
        "quiet/nominal/nominal/demo/s1",
        "quiet/nominal/nominal/demo/s7",
        "quiet/nominal/heavy/demo/s1",
        "quiet/nominal/heavy/demo/s7",
        "quiet/bad_crc/nominal/demo/s1",
        "quiet/bad_crc/nominal/demo/s7",
        "quiet/bad_crc/heavy/demo/s1",
        "quiet/bad_crc/heavy/demo/s7",
        "link/silent_bus/nominal/step_hold/s3",
    ]
    assert cases[-1].criteria.fault == "SENSOR_TIMEOUT" and cases[-1].duration_s == 2.1


def test_the_envelope_corners_are_bench_robustness_corners(config):
    """'envelope_corners': the 64 corners as `rigctl bench robustness` applies them to
    the plant (its plant_config), each with its own label."""
    from rig.cli.bench_robustness import LATE_SAMPLE_LATENCY_S, corners, plant_config

    campaign = parse(
        config,
        'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nplants = ["envelope_corners"]\n',
    )
    assert campaign.matrices[0].plants == (PlantSet.ENVELOPE_CORNERS,)
    cases = expand(campaign, plant_sets(config))
    assert len(cases) == 64 == len({c.id for c in cases})
    for case, corner in zip(cases, corners(), strict=True):
        made = plant_config(config, corner)
        assert case.plant.mismatch == made.plant.mismatch
        assert case.plant.transducer_latency_s == (
            LATE_SAMPLE_LATENCY_S if corner.late_samples else None
        )
        assert case.plant.detail == corner.label()
    assert envelope_corners(config)[0].label == "corner00"


def test_the_full_regression_campaign_judges_every_corner_as_bench_robustness_does(config):
    """The 64 corners are run here, in the full campaign (before a rig session), not in
    the test suite: regression.toml's envelope matrices give every corner and the
    nominal plant the bench's demo and its cone and hold, each with the bench's sensor
    steps at the bench's times, and judge them by the bench's bounds (cone RMS after
    its first turn, the hold's peak-to-peak over its tail before each next step and at
    the end). The fast campaign gives two opposite corners the same cone and hold."""
    import math

    from controller.trajectory import ConeSweep, Target
    from plant_sim.scenario import SensorOffsetStep, load_scenario
    from rig.cli.bench_robustness import (
        CONE_RATE_RAD_S,
        CONE_RMS_LIMIT_RAD,
        CONE_THETA_DEG,
        DEMO_STEP_AT_S,
        DEMO_STEP_RAD,
        HOLD_DEG,
        HOLD_STEPS_RAD,
        SETTLED_PP_RAD,
        SETTLED_TAIL_S,
        STEP_SETTLE_S,
        hold_start_s,
    )
    from rig.cli.client.commands import read_program_file

    campaign = load(shipped.CAMPAIGNS / "regression.toml", config)
    matrices = {m.name: m for m in campaign.matrices}
    bounds = (("cone_sweep", SegmentBound(rms_mrad=CONE_RMS_LIMIT_RAD * 1e3, after_s=1.0)),)
    assert 2.0 * math.pi / CONE_RATE_RAD_S == 1.0  # after_s: the cone's first turn
    cone = ConeSweep(math.radians(CONE_THETA_DEG), CONE_RATE_RAD_S, 3.0)
    hold = Target(math.radians(HOLD_DEG[0]), math.radians(HOLD_DEG[1]), 60.0)
    steps_at = hold_start_s(config, [cone, hold]) + 0.3
    steps = [(steps_at + i * STEP_SETTLE_S, step) for i, step in enumerate(HOLD_STEPS_RAD)]
    ends = tuple(at + STEP_SETTLE_S for at, _ in steps)
    for name, program, events, duration, hold_ends in (
        ("envelope-demo", None, [(DEMO_STEP_AT_S, DEMO_STEP_RAD)], 12.0, None),
        ("envelope-cone", [cone, hold], steps, ends[-1], ends),
    ):
        matrix = matrices[name]
        labels = [p if isinstance(p, PlantSet) else p.label for p in matrix.plants]
        assert labels == ["nominal", PlantSet.ENVELOPE_CORNERS], matrix.plants
        assert matrix.duration_s == pytest.approx(duration, abs=1e-9)
        assert matrix.criteria == Criteria(
            tracking=bounds,
            hold=HoldSettling(SETTLED_TAIL_S, SETTLED_PP_RAD * 1e3, hold_ends),
        ), matrix.criteria
        assert [p.path for p in matrix.programs] == [
            None if program is None else shipped.CAMPAIGNS / "programs" / "cone_hold.toml"
        ]
        if program is not None:
            assert read_program_file(matrix.programs[0].path)[1] == program
        (scenario,) = matrix.scenarios
        loaded = load_scenario(scenario.path, config.plant.mismatch)
        found = [(e.at_s, e.offset_rad, str(e.axis.value)) for e in loaded.events]
        assert all(isinstance(e, SensorOffsetStep) for e in loaded.events)
        assert found == [(pytest.approx(at, abs=1e-9), step, "alpha") for at, step in events]
    fast = {m.name: m for m in load(shipped.CAMPAIGNS / "regression_fast.toml", config).matrices}
    for axis in ("scenarios", "programs"):  # the same files (the keys naming them differ)
        paths = [
            [r.path for r in getattr(m, axis)]
            for m in (fast["envelope"], matrices["envelope-cone"])
        ]
        assert paths[0] == paths[1], axis
    assert fast["envelope"].duration_s == matrices["envelope-cone"].duration_s
    assert fast["envelope"].criteria == matrices["envelope-cone"].criteria
    assert len(fast["envelope"].plants) == 2


@pytest.mark.parametrize(
    ("name", "cases"), [("regression_fast.toml", 13), ("regression.toml", 166)]
)
def test_the_shipped_campaigns_load_with_every_file_they_name(config, name, cases):
    campaign = load(shipped.CAMPAIGNS / name, config)
    expanded = expand(campaign, plant_sets(config))
    assert len(expanded) == cases
    shipped_scenarios = {p.stem for p in shipped.SCENARIOS.glob("*.toml")}
    named = {s.label for m in campaign.matrices for s in m.scenarios}
    own = {p.stem for p in (shipped.CAMPAIGNS / "scenarios").glob("*.toml")}
    assert named - own == shipped_scenarios | {"nominal"}, "every shipped scenario, and no fault"


# --- every error, named ----------------------------------------------------------------


def test_every_error_of_a_file_is_reported_at_once_each_with_its_key(config):
    text = """
naem = "typo"
duration_s = -1
[pass]
fault = "SENSOR_TIMOUT"
tracking.moving = { rms_mrad = 1.0 }
hold = { tail_s = 0.3 }
[[matrix]]
name = "has space"
scenarios = ["no_such_scenario", "nominal", "nominal", 3]
plants = ["corners", { load_mass_factr = 2.0 }, { friction_factor = -1.0 }, 5]
programs = ["missing.toml", ""]
seeds = [-1, true, 2, 2]
colour = "red"
pass = { within_cycles = -3, from_s = "soon" }
[[matrix]]
name = "m"
scenarios = []
"""
    issues = issues_of(config, text)
    expected = {
        "naem": "unknown key; expected one of name, description, duration_s",
        "pass.fault": "expected 'none' or a fault kind: SENSOR_TIMEOUT",
        "pass.tracking.moving": "unknown key; expected one of cone_approach",
        "pass.hold.peak_to_peak_mrad": "missing (required, no default)",
        "matrix[0].name": "'has space': expected a name of letters, digits",
        "matrix[0].scenarios[0]": "'no_such_scenario': expected 'nominal', a shipped scenario (bad_crc,",
        "matrix[0].scenarios": "'nominal': expected each scenario listed once",
        "matrix[0].scenarios[3]": "3: expected 'nominal', a shipped scenario's name or a path",
        "matrix[0].plants[0]": "'corners': expected 'nominal', one of 'envelope_corners' or a table",
        "matrix[0].plants[1].load_mass_factr": "unknown key; expected one of load_mass_factor",
        "matrix[0].plants[2].friction_factor": "-1.0: expected a number >= 0",
        "matrix[0].plants[3]": "5: expected 'nominal', a named set or a table",
        "matrix[0].programs[0]": "'missing.toml': expected a readable program file",
        "matrix[0].programs[1]": "'': expected 'demo' or a program file's path",
        "matrix[0].seeds[0]": "-1: expected an integer >= 0",
        "matrix[0].seeds[1]": "true: expected an integer >= 0",
        "matrix[0].seeds": "'2': expected each seed listed once",
        "matrix[0].colour": "unknown key; expected one of name, scenarios",
        "matrix[0].pass.within_cycles": "-3: expected an integer >= 0 (cycles)",
        "matrix[0].pass.from_s": "'soon': expected a time >= 0 (s)",
        "duration_s": "-1: expected a simulated time > 0 (s)",
        "matrix[1].scenarios": "[]: expected a list of one or more scenarios",
    }
    for key, words in expected.items():
        assert key in issues, (key, sorted(issues))
        assert words in issues[key], (key, issues[key])
    assert "did you mean 'name'" in issues["naem"]
    assert "did you mean 'load_mass_factor'" in issues["matrix[0].plants[1].load_mass_factr"]


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        (
            "duration_s = 1.0\n",
            "matrix",
            "missing (required, no default); expected one or more [[matrix]]",
        ),
        ("duration_s = 1.0\nmatrix = 3\n", "matrix", "3: expected one or more [[matrix]] tables"),
        ("duration_s = 1.0\nmatrix = [3]\n", "matrix[0]", "3: expected a table"),
        ('duration_s = 1.0\n[[matrix]]\nname = "a"\n', "matrix[0].scenarios", "missing (required"),
        (
            '[[matrix]]\nscenarios = ["nominal"]\n',
            "matrix[0].duration_s",
            "missing (required, no default); expected a simulated time > 0 (s)",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nname = "a"\nscenarios = ["nominal"]\n[[matrix]]\nname = "a"\nscenarios = ["nominal"]\n',
            "matrix[1].name",
            "'a': expected a name no other matrix has",
        ),
        (
            'duration_s = 1.0\nscenarios = "nominal"\n[[matrix]]\n',
            "scenarios",
            "'nominal': expected a list of one or more scenarios",
        ),
        (
            'duration_s = 1.0\nname = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "name",
            "3: expected a string",
        ),
        (
            'duration_s = 1.0\npass = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass",
            "3: expected a table",
        ),
        (
            'duration_s = 1.0\n[pass]\nwithin_cycles = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.within_cycles",
            "3: expected a fault kind in `fault` as well",
        ),
        (
            'duration_s = 1.0\n[pass]\nfault = "none"\nfrom_s = 2.0\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.from_s",
            "expected a fault kind in `fault` as well",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\npass = { within_cycles = 3 }\n',
            "matrix[0].pass.within_cycles",
            "3: expected a fault kind in `fault` as well",
        ),
        (
            'duration_s = 1.0\n[pass]\nwithin_cycles = true\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.within_cycles",
            "true: expected an integer >= 0",
        ),
        (
            'duration_s = 1.0\n[pass]\ncolour = 1\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.colour",
            "unknown key; expected one of fault, within_cycles, from_s, tracking, hold",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking",
            "3: expected a table of phases",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move",
            "3: expected a table of rms_mrad and/or max_mrad",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = {}\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move",
            "expected a table of rms_mrad and/or max_mrad",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = { rms = 1 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move.rms",
            "unknown key; expected one of rms_mrad, max_mrad",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = { rms_mrad = 0 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move.rms_mrad",
            "0: expected a bound > 0 (mrad)",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = { rms_mrad = 1, after_s = -1 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move.after_s",
            "-1: expected a time >= 0 (s)",
        ),
        (
            'duration_s = 1.0\n[pass]\ntracking.move = { after_s = 1 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.tracking.move",
            "{...}: expected a table of rms_mrad and/or max_mrad (and after_s)",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 0, peak_to_peak_mrad = 1 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.tail_s",
            "0.0: expected a positive duration (s)",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 1, peak_to_peak_mrad = -1 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.peak_to_peak_mrad",
            "-1.0: expected a bound > 0 (mrad)",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 0.3, peak_to_peak_mrad = 1, ends_s = 2 }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.ends_s",
            "2: expected a list of one or more run times (s), each > 0, rising",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 0.3, peak_to_peak_mrad = 1, ends_s = [1, "2"] }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.ends_s[1]",
            "'2': expected a time > 0 (s)",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 0.3, peak_to_peak_mrad = 1, ends_s = [2, 1] }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.ends_s",
            "[2, 1]: expected a list of one or more run times (s), each > 0, rising",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = { tail_s = 0.3, peak_to_peak_mrad = 1, ends_s = [0.2] }\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold.ends_s[0]",
            "0.2: expected a time >= tail_s (0.3 s)",
        ),
        (
            'duration_s = 1.0\n[pass]\nhold = 3\n[[matrix]]\nscenarios = ["nominal"]\n',
            "pass.hold",
            "3: expected a table",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nplants = [{ transducer_latency_s = -1 }]\n',
            "matrix[0].plants[0].transducer_latency_s",
            "-1: expected a latency >= 0 (s)",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nplants = [{ valve_null_bias = [0.5] }]\n',
            "matrix[0].plants[0].valve_null_bias",
            "expected a list of 2 numbers strictly between -1 and 1",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nplants = ["nominal", { name = "nominal" }]\n',
            "matrix[0].plants",
            "'nominal': expected each plant listed once",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nprograms = ["demo", "demo"]\n',
            "matrix[0].programs",
            "'demo': expected each program listed once",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\nseeds = []\n',
            "matrix[0].seeds",
            "[]: expected a list of one or more seeds",
        ),
        (
            'duration_s = inf\n[[matrix]]\nscenarios = ["nominal"]\n',
            "duration_s",
            "inf: expected a simulated time > 0 (s)",
        ),
        (
            'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"\n',
            "(syntax)",
            "expected valid TOML",
        ),
    ],
)
def test_each_error_names_its_key_value_and_what_was_expected(config, text, key, words):
    issues = issues_of(config, text)
    assert key in issues, (key, issues)
    assert words in issues[key], issues[key]


def test_a_fault_kind_is_a_fault_kinds_name(config):
    from rig.fault_kinds import FaultKind

    for kind in FaultKind:
        text = f'duration_s = 1.0\n[[matrix]]\nscenarios = ["nominal"]\npass = {{ fault = "{kind.name}" }}\n'
        assert parse(config, text).matrices[0].criteria.fault == kind.name
    issues = issues_of(config, text.replace(kind.name, kind.value))  # the value is not the name
    assert "matrix[0].pass.fault" in issues


def test_the_files_a_campaign_names_are_read_and_their_errors_named_there(config, tmp_path):
    """A scenario file with an error and a program file that is not a program, or that
    the trajectory refuses (outside the workspace): each named under the key that names
    it, the file's own problem said (load: the command's parse)."""
    (tmp_path / "bad_scenario.toml").write_text(
        '[[event]]\nat_s = 1.0\nfault = "drop_frames"\nmessage = "TRANSDUCER_ALPHA"\ncount = 0\n'
    )
    (tmp_path / "not_a_program.toml").write_text("[[items]]\ntarget = { alpha = 0.1 }\n")
    (tmp_path / "too_far.toml").write_text("[[items]]\ntarget = { alpha = 1.2, beta = 1.2 }\n")
    campaign = tmp_path / "c.toml"
    campaign.write_text(
        'duration_s = 1.0\n[[matrix]]\nscenarios = ["bad_scenario.toml"]\n'
        'programs = ["not_a_program.toml", "too_far.toml"]\n'
    )
    with pytest.raises(ConfigError) as caught:
        load(campaign, config)
    issues = {issue.key: str(issue) for issue in caught.value.issues}
    assert set(issues) == {
        "matrix[0].scenarios[0]",
        "matrix[0].programs[0]",
        "matrix[0].programs[1]",
    }
    assert (
        "expected a valid scenario file (event[0].count = 0: expected an integer >= 1"
        in issues["matrix[0].scenarios[0]"]
    )
    assert "expected a valid program (program file" in issues["matrix[0].programs[0]"]
    assert "beta" in issues["matrix[0].programs[0]"]
    assert "expected a program the rig accepts (" in issues["matrix[0].programs[1]"]


def test_rigctl_campaign_exits_2_naming_each_bad_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'duration_s = 0\n[[matrix]]\nscenarios = ["nowhere"]\nseeds = [-2]\n'
        'pass = { fault = "SOMETHING" }\n'
    )
    assert main(["campaign", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rigctl: invalid campaign {bad}: 4 error(s)\n"), err
    for key in ("duration_s = 0", "matrix[0].scenarios[0] = 'nowhere'", "matrix[0].seeds[0] = -2",
                "matrix[0].pass.fault = 'SOMETHING'"):  # fmt: skip
        assert f"\n  {key}: expected" in err, (key, err)


def test_rigctl_campaign_lists_its_cases_and_refuses_an_unknown_one(capsys):
    fast = shipped.CAMPAIGNS / "regression_fast.toml"
    assert main(["campaign", str(fast), "--list"]) == 0
    ids = capsys.readouterr().out.split()
    assert len(ids) == 13 and ids[0] == "ride-through/nominal/nominal/demo/s1"
    assert main(["campaign", str(fast), "--case", ids[3], "--list"]) == 0
    assert capsys.readouterr().out.split() == [ids[3]]
    assert main(["campaign", str(fast), "--case", "no/such/case"]) == 2
    err = capsys.readouterr().err
    assert "no case 'no/such/case'" in err and "--list prints its 13 ids" in err


def test_an_issue_of_a_missing_key_says_missing(config):
    with pytest.raises(ConfigError) as caught:
        parse(config, '[[matrix]]\nscenarios = ["nominal"]\n')
    (issue,) = caught.value.issues
    assert issue.kind is IssueKind.MISSING
