"""The valves' saturation in a frequency response (issue 17, Must show: "the amplitude
dependence visible where the valves saturate"): `FrPoint.spool_peak` on known samples,
config/characterise_saturation.toml (rig.toml but for the keys it says it raises, each
raise needed), and a short stepped sine at 50 and 300 mrad in lockstep on the nominal
plant, where the 300 mrad curve's valve is at its limit and its gain and phase fall
away from the 50 mrad one (figures asserted with margins measured, README
"Characterising the gimbal")."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rig import shipped
from rig.characterise import Axis, Excitation, FrPlan, Samples, analyse_fr
from rig.cli import characterise_run as run
from rig.cli import main
from rig.config import load_config
from rig.config.loading import config_from_mapping, read_toml_file

RAISED = {  # dotted key: (shipped in rig.toml, in characterise_saturation.toml)
    "controller.max_force_share": (0.8, 1.0),
    "controller.limits.velocity_rad_s": ([3.0, 3.0], [10.0, 10.0]),
    "controller.limits.acceleration_rad_s2": ([40.0, 40.0], [240.0, 240.0]),
    "controller.limits.jerk_rad_s3": ([2000.0, 2000.0], [7000.0, 7000.0]),
    "controller.estimator.gate_sigma": (6.0, 30.0),
    "safety.min_following_error_rad": (0.01, 0.3),
    "safety.max_following_error_rad": (0.06, 0.3),
    "safety.saturation_time_s": (0.05, 0.2),
}


def _flat(tables: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tables.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _with_shipped(keys: tuple[str, ...]):
    """The saturation configuration with `keys` back at rig.toml's values."""
    tables = read_toml_file(shipped.CHARACTERISE_SATURATION)
    for key in keys:
        *path, name = key.split(".")
        table = tables
        for part in path:
            table = table[part]
        table[name] = RAISED[key][0]
    return config_from_mapping(tables, f"{shipped.shown(shipped.CHARACTERISE_SATURATION)} {keys}")


# --- the spool peak on known samples ------------------------------------------------------


def test_the_spool_peak_is_the_largest_of_either_valve_over_the_cycles_measured():
    """Per point, the largest |spool| of the two valves within the cycles the fit reads:
    a larger one in the settling cycles or the approach is not counted, a negative one
    counts by its size, and either valve's does."""
    plan = FrPlan(Axis.ALPHA, (0.01,), Excitation.STEPPED, (5.0, 10.0), 2, 3)
    rows = []
    t0 = 0.0
    for i, f in enumerate(plan.frequencies_hz):
        n = round(plan.cycles / f * 1000)
        t = t0 + 0.05 + np.arange(n) / 1000.0
        ref = 0.01 * np.sin(2 * math.pi * f * (t - t[0]))
        rows.append((t0 + np.arange(50) / 1000.0, f"{i} sine_approach", np.zeros(50)))
        rows.append((t, f"{i} sine", ref))
        t0 = t[-1] + 0.001
    t = np.concatenate([r[0] for r in rows])
    segment = tuple(name for r in rows for name in [r[1]] * r[0].size)
    ref = np.concatenate([r[2] for r in rows])
    spool = np.zeros((t.size, 2))
    sines = [k for k, name in enumerate(segment) if name.endswith(" sine")]
    first = [k for k in sines if segment[k] == "0 sine"]
    second = [k for k in sines if segment[k] == "1 sine"]
    spool[first[10], 1] = 0.9  # a settling cycle of 5 Hz: left out
    spool[first[-5], 1] = -0.4  # measured, valve 2, negative
    spool[first[-6], 0] = 0.3
    spool[second[-1], 0] = 0.7  # measured, valve 1
    spool[second[-10], 1] = -0.2
    spool[second[0] - 10, 1] = 1.0  # the approach to 10 Hz: left out
    pairs = np.column_stack((ref, np.zeros(t.size)))
    samples = Samples(t, np.arange(t.size), segment, ("running",) * t.size, pairs, pairs,
                      np.zeros((t.size, 2)), spool)  # fmt: skip
    points = analyse_fr(plan, samples).points
    assert [p.spool_peak for p in points] == [0.4, 0.7]


# --- the configuration ------------------------------------------------------------------


def test_the_saturation_config_is_rig_toml_but_for_the_keys_it_raises():
    """Every key of config/characterise_saturation.toml is rig.toml's (the plant, its
    valves, the law and its gains nominal), but the raised ones; it loads, and is shipped
    (rig.shipped names it, the wheel holds it: tests/test_install.py). A key added to
    rig.toml and not here fails this test by name."""
    ours = _flat(read_toml_file(shipped.CHARACTERISE_SATURATION))
    nominal = _flat(read_toml_file(shipped.CONFIG))
    assert set(ours) == set(nominal), sorted(set(ours) ^ set(nominal))
    differ = {k: (nominal[k], ours[k]) for k in ours if ours[k] != nominal[k]}
    assert differ == RAISED
    assert load_config(shipped.CHARACTERISE_SATURATION).controller.law.value == "robust"


@pytest.mark.parametrize(
    ("keys", "named"),
    [
        (("controller.limits.jerk_rad_s3",), "needs peak jerk 6339 rad/s^3, 3.17 x its limit 2000"),
        (
            ("controller.max_force_share",),
            "actuator 2 needs 567.9 N at t = 0.110 s in the approach",
        ),
    ],
)
def test_without_a_raised_limit_the_saturating_sine_is_refused_naming_it(keys, named):
    plan = FrPlan(Axis.ALPHA, (0.3,), Excitation.STEPPED, (4.4,))
    assert run.refusal(load_config(shipped.CHARACTERISE_SATURATION), plan.program()) is None
    refused = run.refusal(_with_shipped(keys), plan.program())
    assert refused is not None and named in refused


@pytest.mark.lockstep
@pytest.mark.parametrize(
    ("keys", "fault"),
    [
        (("controller.estimator.gate_sigma",), "ESTIMATE_INVALID: estimate invalid: alpha"),
        (("safety.min_following_error_rad", "safety.max_following_error_rad"),
         "FOLLOWING_ERROR: alpha following error"),
        (("safety.saturation_time_s",), "SATURATION: actuator 2 spool saturated"),
    ],
)  # fmt: skip
def test_without_a_raised_check_the_saturating_sine_faults_on_it(keys, fault):
    """The 300 mrad sine at 4.4 Hz with one check back at rig.toml's value latches that
    check's fault within its first cycles (t 0.24-0.25 s, measured): each raise is
    needed."""
    plan = FrPlan(Axis.ALPHA, (0.3,), Excitation.STEPPED, (4.4,))
    with pytest.raises(run.TestFailed, match=fault) as failed:
        run.run_lockstep_test(_with_shipped(keys), plan, plan.program(), None)
    assert float(str(failed.value).split("fault at t ")[1].split(" s")[0]) < 0.5


# --- in lockstep -------------------------------------------------------------------------

OPTIONS = ("--axis", "alpha", "--amplitude", "50", "--amplitude", "300", "--stepped", "2,4,4.4")


@pytest.mark.lockstep
def test_the_large_amplitude_saturates_its_valve_and_falls_behind(tmp_path, capsys):
    """The nominal plant (seed 1) under config/characterise_saturation.toml, measured
    (16:15 UTC): at 50 mrad the valves stay below a quarter of their opening (0.100,
    0.202, 0.223) and the loop follows within 0.11 dB and 1.8 deg; at 300 mrad the 2 Hz
    point is the 50 mrad one (0.634 of the opening), and at 4 and 4.4 Hz the spool is at
    its limit and the curve falls away: -0.67 and -1.63 dB against 50 mrad, 24.0 and
    41.5 deg more lag, 280.5 and 251.7 mrad measured. Neither curve reaches -3 dB or
    -90 deg by 4.4 Hz (the top of the band: the actuator's force). The rig's own limits
    refuse the program, naming the velocity limit."""
    out = tmp_path / "sat"
    code = main(["fr", *OPTIONS, "--lockstep", "--config", str(shipped.CHARACTERISE_SATURATION),
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    body = json.loads((out / "fr.json").read_text())
    p = {(q["amplitude_mrad"], q["frequency_hz"]): q for q in body["points"]}
    assert all(p[(50.0, f)]["spool_peak"] < 0.25 for f in (2.0, 4.0, 4.4))
    assert all(abs(p[(50.0, f)]["gain_db"]) < 0.15 for f in (2.0, 4.0, 4.4))
    assert all(-2.2 < p[(50.0, f)]["phase_deg"] < 0.0 for f in (2.0, 4.0, 4.4))
    assert 0.55 < p[(300.0, 2.0)]["spool_peak"] < 0.7
    assert p[(300.0, 2.0)]["gain_db"] == pytest.approx(p[(50.0, 2.0)]["gain_db"], abs=0.02)
    assert p[(300.0, 2.0)]["phase_deg"] == pytest.approx(p[(50.0, 2.0)]["phase_deg"], abs=0.1)
    for f, drop, lag in ((4.0, 0.5, 20.0), (4.4, 1.4, 35.0)):  # measured 0.67/24.0, 1.63/41.5
        assert p[(300.0, f)]["spool_peak"] == 1.0  # at its limit (the law clamps it there)
        assert p[(300.0, f)]["gain_db"] < p[(50.0, f)]["gain_db"] - drop, f
        assert p[(300.0, f)]["phase_deg"] < p[(50.0, f)]["phase_deg"] - lag, f
    assert p[(300.0, 4.4)]["measured_amplitude_mrad"] < 270.0
    assert p[(300.0, 4.4)]["gain_db"] < p[(300.0, 4.0)]["gain_db"] - 0.5  # deeper with f
    for summary in body["summary"]:
        assert summary["bandwidth_hz"] is None and summary["minus90_hz"] is None
    printed = capsys.readouterr().out
    table = printed.splitlines()[1:8]
    assert table[0].split()[-1] == "spool" and [r.split()[-1] for r in table[-2:]] == ["1.000"] * 2
    assert main(["fr", *OPTIONS, "--lockstep", "--out", str(tmp_path / "no")]) == 2
    assert "needs peak velocity 3.77 rad/s, 1.26 x its limit 3 rad/s" in capsys.readouterr().err
