"""The hold program item (issue 17, Build 1): `rig.program.Hold`, a Target with a dwell
under its own segment names (`hold_approach`, `hold`), for a drift test."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller.trajectory import (
    Hold,
    RefusalKind,
    Segment,
    Target,
    item_from_row,
    item_kind,
    item_row,
)
from rig.config import ControllerConfig, RigConfig
from rig.model import RigModel
from rig.telemetry import CommandError, parse_program, program_items
from tests.checker_process import checked_in_the_checkers_process
from tests.test_trajectory import DT, assert_within_limits, make, run_until_done

HOLD = Hold(0.05, -0.03, 0.4)


@pytest.fixture(scope="module")
def cfg(config: RigConfig) -> ControllerConfig:
    return config.controller


def _order(refs) -> list[Segment]:
    return [r.segment for k, r in enumerate(refs) if k == 0 or r.segment != refs[k - 1].segment]


def test_a_hold_runs_as_its_target_with_a_dwell_under_its_own_segment_names(
    model: RigModel, cfg: ControllerConfig
) -> None:
    """hold_approach then hold (400 steps of 1 ms at the point, exactly, at rest), then
    the program's end: the references are the Target-with-dwell's, bit for bit, but for
    the segment names; within the limits all the way."""
    gen = make(model, cfg, -0.02, 0.01)
    start = gen.reference
    assert gen.run_program([HOLD]) is None
    refs = run_until_done(gen)
    twin = make(model, cfg, -0.02, 0.01)
    assert twin.run_program([Target(0.05, -0.03, 0.4)]) is None
    twins = run_until_done(twin)
    assert _order(refs) == [Segment.HOLD_APPROACH, Segment.HOLD_ITEM]
    assert _order(twins) == [Segment.MOVE, Segment.DWELL]
    names = {Segment.HOLD_APPROACH: Segment.MOVE, Segment.HOLD_ITEM: Segment.DWELL}
    assert [r._replace(segment=names.get(r.segment, r.segment)) for r in refs] == twins
    on = [r for r in refs if r.segment is Segment.HOLD_ITEM]
    assert len(on) * DT == pytest.approx(HOLD.duration_s, abs=DT)
    assert all(r.q_ref == (0.05, -0.03) and r.qd_ref == r.qdd_ref == (0.0, 0.0) for r in on)
    assert Segment.HOLD_ITEM.phase == "hold" and Segment.HOLD_APPROACH.phase == "hold_approach"
    assert_within_limits(refs, cfg, start)


def test_a_hold_outside_the_workspace_or_of_no_duration_is_refused_naming_it(
    model: RigModel, cfg: ControllerConfig
) -> None:
    gen = make(model, cfg)
    refusal = gen.run_program([Target(0.0, 0.0), Hold(0.6, 0.0, 1.0)])
    assert refusal is not None and refusal.kind is RefusalKind.OUTSIDE_WORKSPACE
    assert refusal.item_index == 1 and refusal.message.startswith("item 1 (Hold): ")
    assert "outside the workspace" in refusal.message and refusal.actuator in (1, 2)
    refusal = gen.run_program([Hold(0.0, 0.0, 0.0)])
    assert refusal is not None and refusal.kind is RefusalKind.INVALID_ITEM
    assert "item 0 (Hold): duration 0.0 s is not positive" in refusal.message
    refusal = gen.run_program([Hold(0.0, float("nan"), 1.0)])
    assert refusal is not None and refusal.kind is RefusalKind.NOT_FINITE


def test_a_hold_beyond_the_force_share_is_refused_naming_the_item(model, config) -> None:
    """Approached from a far point, at a tiny supply: EXCEEDS_FORCE naming the item."""
    from rig.hydraulics import hydraulic_params
    from tests.test_trajectory import make_hydraulic

    gen = make_hydraulic(model, config.controller, hydraulic_params(config), -0.1, 0.0)
    gen.set_supply(2.0e5)
    refusal = gen.run_program([Hold(0.1, 0.0, 1.0)])
    assert refusal is not None and refusal.kind is RefusalKind.EXCEEDS_FORCE, refusal
    assert "program item 0 (hold)" in refusal.message and refusal.actuator in (1, 2)


def test_hold_rows_kind_and_payload_round_trip() -> None:
    assert item_from_row(item_row(HOLD)) == HOLD and item_kind(HOLD) == "hold"
    items = parse_program(b'[{"hold": {"alpha": 0.01, "beta": 0, "duration_s": 30}}]')
    assert items == [Hold(0.01, 0.0, 30.0)]
    again = parse_program(json.dumps(program_items([HOLD, *items])).encode())
    assert again == [HOLD, *items]


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ('"alpha": 0, "beta": 0', "program[0].hold.duration_s", "missing field 'duration_s'"),
        ('"alpha": 0, "duration_s": 1', "program[0].hold.beta", "missing field 'beta'"),
        ('"alpha": 0, "beta": 0, "duration_s": 0', "program[0].hold.duration_s",
         "outside (0, 3600] s"),
        ('"alpha": 2, "beta": 0, "duration_s": 1', "program[0].hold.alpha",
         "outside [-1.5708, 1.5708] rad"),
        ('"alpha": 0, "beta": 0, "duration_s": 1, "dwell_s": 1', "program[0].hold.dwell_s",
         "unknown field 'dwell_s'"),
        ('"alpha": 0, "beta": true, "duration_s": 1', "program[0].hold.beta",
         "expected a number (rad)"),
    ],
)  # fmt: skip
def test_each_bad_hold_field_is_named(body: str, field: str, words: str) -> None:
    error = parse_program(('[{"hold": {' + body + "}}]").encode())
    assert isinstance(error, CommandError), error
    assert error.field == field and words in error.reason, error


def test_a_program_file_with_a_hold_reads_from_toml_and_json(tmp_path) -> None:
    from rig.cli.client.commands import read_program_file

    toml = tmp_path / "p.toml"
    toml.write_text("[[items]]\nhold = {alpha = 0.01, beta = 0.0, duration_s = 5.0}\n")
    payload, items = read_program_file(toml)
    assert items == [Hold(0.01, 0.0, 5.0)] and parse_program(payload) == items
    js = tmp_path / "p.json"
    js.write_text(json.dumps(program_items(items)))
    assert read_program_file(js)[1] == items


@pytest.mark.lockstep
def test_a_hold_is_held_in_lockstep_and_named_in_the_summary(config: RigConfig) -> None:
    """20 mrad on alpha, held 1.5 s, nominal plant, seeded: segments '0 hold_approach',
    '0 hold'; on the hold the true angle against the point (measured 15:14 UTC: max
    0.238 mrad as the move settles, 0.039 mrad after its first 0.2 s, least-squares
    drift -0.0019 mrad/s), held with a margin: < 0.4, < 0.08 mrad, < 0.02 mrad/s."""
    from rig.cli.lockstep import run_lockstep

    result = run_lockstep(config, [Hold(0.02, 0.0, 1.5)], 2.5)
    assert result.faults == () and result.final_mode == "armed"
    assert list(result.segments)[:2] == ["0 hold_approach", "0 hold"]
    on = [i for i, r in enumerate(result.records) if r.segment == "0 hold"]
    assert len(on) == pytest.approx(1500, abs=1)
    t = np.array([result.records[i].t_s for i in on])
    alpha = np.array([result.truth[i][0] for i in on])
    err = alpha - 0.02
    slope = float(np.polyfit(t - t[0], alpha, 1)[0])
    late = float(np.max(np.abs(err[200:])))
    print(f"hold: max {np.max(np.abs(err)) * 1e3:.4f} mrad, after 0.2 s {late * 1e3:.4f} mrad,"
          f" drift {slope * 1e3:.4f} mrad/s")  # fmt: skip
    assert np.max(np.abs(err)) < 0.4e-3 and late < 0.08e-3 and abs(slope) < 0.02e-3


def test_a_campaign_reads_the_characterisation_items_and_bounds_their_phases(
    config, tmp_path
) -> None:
    """A campaign's program file with a stepped sine, a swept sine, a triangle and a
    hold is read as `rigctl program` reads it and checked as a run would be; their
    phases (`sweep`, `triangle`, `hold`, ...) are ones a tracking bound may name; a
    triangle too fast is refused under the key naming its file, naming the limit."""
    from rig.cli.campaign_run import load, segment_phases
    from rig.config import ConfigError

    phases = segment_phases()
    assert {"sweep_approach", "sweep", "sweep_stop", "triangle_approach", "triangle",
            "triangle_stop", "hold_approach", "hold"} <= phases  # fmt: skip
    assert "hold_item" not in phases  # (named "<i> hold")
    (tmp_path / "items.toml").write_text(
        "[[items]]\nstepped_sine = {alpha_amplitude = 0.01, frequencies_hz = [1.0, 2.0],"
        " measuring_cycles = 2}\n"
        "[[items]]\nswept_sine = {alpha_amplitude = 0.01, start_frequency_hz = 0.5,"
        ' end_frequency_hz = 4.0, duration_s = 4.0, spacing = "logarithmic"}\n'
        "[[items]]\ntriangle = {alpha_amplitude = 0.02, rate = 0.05, cycles = 1}\n"
        "[[items]]\nhold = {alpha = 0.0, beta = 0.0, duration_s = 2.0}\n"
    )
    (tmp_path / "fast.toml").write_text(
        "[[items]]\ntriangle = {alpha_amplitude = 0.1, rate = 3.5, cycles = 1}\n"
    )
    campaign = tmp_path / "c.toml"
    campaign.write_text(
        'duration_s = 3.0\n[[matrix]]\nscenarios = ["nominal"]\nprograms = ["items.toml"]\n'
        "pass.tracking.sweep = { rms_mrad = 0.1, max_mrad = 0.5 }\n"
        "pass.tracking.triangle = { rms_mrad = 0.1, max_mrad = 0.5 }\n"
        "pass.tracking.hold = { rms_mrad = 0.1, max_mrad = 0.5 }\n"
    )
    (matrix,) = load(campaign, config).matrices
    assert sorted(phase for phase, _ in matrix.criteria.tracking) == ["hold", "sweep", "triangle"]
    campaign.write_text(campaign.read_text().replace("items.toml", "fast.toml"))
    with pytest.raises(ConfigError) as caught:
        load(campaign, config)
    (issue,) = caught.value.issues
    assert issue.key == "matrix[0].programs[0]" and "velocity 1.17 x its limit" in str(issue)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_checker_s_process_checks_from_a_snapshot_in_a_hold(config: RigConfig) -> None:
    """A program sent while a hold holds: the snapshot crosses to the checker's
    process, which steps a copy ahead and checks a new hold (parsed there from the
    payload) from that state, the state this process gets; one outside the workspace
    comes back refused naming the item."""
    from controller.trajectory import TrajectoryGenerator
    from rig.hydraulics import hydraulic_params

    period = 1.0 / config.controller.rate_hz
    model = RigModel.from_config(config)
    gen = TrajectoryGenerator(model, config.controller, period, hydraulic_params(config))
    assert gen.reset(0.0, 0.0) is None and gen.run_program([HOLD]) is None
    while gen.segment is not Segment.HOLD_ITEM:
        gen.step()
    snapshot, lead = gen.snapshot(), 50
    for _ in range(lead):
        gen.step()
    expected = gen.current_state()
    first, second = checked_in_the_checkers_process(
        config, snapshot, lead, [[Hold(0.0, 0.02, 3.0)], [Hold(0.6, 0.0, 3.0)]]
    )
    assert first.refusal is None, first.refusal
    assert first.start == expected and first.start_step == snapshot.steps + lead
    assert tuple(first.items.items) == (Hold(0.0, 0.02, 3.0),)
    assert (
        second.refusal.startswith("item 0 (Hold): ") and "outside the workspace" in second.refusal
    )
