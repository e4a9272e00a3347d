"""The program items (rig.program): one definition the parser, the generator and the
checker's rows share, and what an item says of its own fields."""

from __future__ import annotations

import math

import pytest

import controller.trajectory
from rig import program, telemetry
from rig.program import ConeSweep, Sine, Target


def test_the_controller_runs_the_types_the_parser_builds() -> None:
    """controller.trajectory re-exports rig.program's classes (no mirrored copy), and the
    command parser builds exactly those."""
    assert controller.trajectory.Target is Target
    assert controller.trajectory.ConeSweep is ConeSweep
    assert controller.trajectory.Sine is Sine
    parsed = telemetry.parse_program(
        b'[{"target": {"alpha": 0.1, "beta": 0}}, {"cone": {"theta": 0.2, "phi_rate": 1,'
        b' "turns": 2}}, {"sine": {"beta_amplitude": 0.01, "frequency_hz": 2, "cycles": 3}}]'
    )
    assert [type(item) for item in parsed] == [Target, ConeSweep, Sine]


@pytest.mark.parametrize(
    "item",
    [
        Target(0.1 / 3, -0.07, 1.25),
        ConeSweep(math.radians(10.0), -1 / 7, 2.5, 1.0),
        Sine(0.01 / 3, 0.0, 2.5, 7, 0.1 / 7, -0.02, 1 / 3, -2.0),
    ],
)
def test_an_item_crosses_as_a_row_and_comes_back_equal(item) -> None:
    """item_row -> item_from_row gives the same item (the checker's process boundary)."""
    assert program.item_from_row(program.item_row(item)) == item


def test_item_row_refuses_what_is_not_an_item() -> None:
    with pytest.raises(TypeError, match="not a program item"):
        program.item_row((0.1, 0.2))  # type: ignore[arg-type]


def test_an_item_names_its_own_bad_fields() -> None:
    """Not finite (a bool is not a number) before out of domain; a good item says None."""
    assert Target(0.1, 0.0, 1.0).not_finite() is None
    assert Target(0.1, 0.0, 1.0).out_of_domain() is None
    assert Target(True, 0.0).not_finite() == (  # type: ignore[arg-type]
        "alpha = True, beta = 0.0, dwell = 0.0 s: expected finite numbers"
    )
    assert Target(0.0, 0.0, -1.0).out_of_domain() == "dwell -1.0 s is negative"
    assert ConeSweep(0.2, math.inf, 1.0).not_finite().endswith(": expected finite numbers")
    assert ConeSweep(math.pi / 2, 1.0, 1.0).out_of_domain() == (
        "theta 1.5707963267948966 rad is not in (0, pi/2)"
    )
    assert ConeSweep(0.2, 0.0, 1.0).out_of_domain() == "phi_rate is 0"
    assert ConeSweep(0.2, 1.0, 0.0).out_of_domain() == "turns 0.0 is not positive"


def test_a_sine_names_its_own_bad_fields_and_knows_its_duration_and_end() -> None:
    sine = Sine(0.02, 0.01, 4.0, 3, 0.05, -0.02, 0.5 * math.pi, 0.0)
    assert sine.not_finite() is None and sine.out_of_domain() is None
    assert sine.duration_s == 0.75 and sine.omega_rad_s == 8.0 * math.pi
    assert sine.end_point == (0.07, -0.02)
    assert sine.state_at(sine.duration_s)[:2] == pytest.approx(sine.end_point, abs=1e-15)
    assert (
        Sine(0.01, 0.0, 1.0, 2, beta_phase_rad=math.nan)
        .not_finite()
        .endswith(": expected finite numbers")
    )
    assert Sine(0.0, 0.0, 1.0, 1).out_of_domain() == "amplitude is 0 on both axes"
    assert Sine(0.01, 0.0, -1.0, 1).out_of_domain() == "frequency -1.0 Hz is not positive"
    assert Sine(0.01, 0.0, 1.0, 1.5).out_of_domain() == "cycles 1.5 is not a whole number >= 1"


def test_a_cone_knows_its_duration_and_last_azimuth() -> None:
    cone = ConeSweep(0.2, -2.0, 1.5, 0.5)
    assert cone.sweep_duration_s == pytest.approx(1.5 * math.pi)
    assert cone.phi_end_rad == pytest.approx(0.5 - 3.0 * math.pi)
