"""`rigctl step`: step responses of one axis at stated sizes, in lockstep, live over Zenoh
or from a recording: rise time (10-90 %), overshoot, settling time to the band,
steady-state error, and the force and spool peaks per step; step.csv, step.json and
step.png in --out (`rig.characterise` analyses and writes). Imports what it runs inside
the handler."""

from __future__ import annotations

import argparse

from rig.cli.characterise_common import (
    TEST_EXITS,
    WHERE_NOTES,
    TestProgress,
    add_where,
    guarded,
    mrad,
    plan_and_samples,
    report_results,
)
from rig.cli.client.common import CommandFailed
from rig.cli.usage import EXIT_USAGE, SECONDS, Number, add_command

PERCENT = Number("a percentage", above=0.0)

OPTIONS = ("axis", "size", "band", "hold")
"""The options that state the test: none of them with a --from recording that carries it."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "step",
        help="step-response test of an axis: rise, overshoot, settling, error, peaks",
        description=(
            "Step-response test of one axis: for each --size, a step from 0 to that angle,"
            " held --hold, and back to 0, held (both steps measured; the steps are the"
            " trajectory's jerk-limited moves, and the figures are reckoned against the"
            " command). Measured: q_meas against q_ref: rise time 10-90 %, overshoot %,"
            " settling time to ±--band % of the step, steady-state error over the hold's"
            " last quarter (at most 0.25 s), and the peaks of the demanded forces and the"
            " spool commands. Writes step.csv, step.json and step.png in --out."
        ),
        exits=TEST_EXITS,
        notes=WHERE_NOTES,
    )
    parser.add_argument("--axis", choices=("alpha", "beta"), default=None, help="the axis tested")
    parser.add_argument(
        "--size", type=mrad, action="append", metavar="MRAD",
        help="a step size, mrad, signed (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--band", type=PERCENT, default=None, metavar="PCT",
        help="the settling band, %% of the step (default: 2)",
    )  # fmt: skip
    parser.add_argument(
        "--hold", type=SECONDS, default=None, metavar="S",
        help="how long each level is held (default: 1)",
    )  # fmt: skip
    add_where(parser)
    parser.set_defaults(handler=guarded(cmd_step))


def plan_of(args: argparse.Namespace):
    from rig.characterise import Axis, StepPlan

    if args.axis is None:
        raise CommandFailed(EXIT_USAGE, "step: --axis alpha|beta is required")
    if not args.size:
        raise CommandFailed(EXIT_USAGE, "step: --size MRAD is required (repeatable)")
    try:
        return StepPlan(
            Axis(args.axis), tuple(s * 1e-3 for s in args.size),
            band_fraction=(2.0 if args.band is None else args.band) / 100.0,
            hold_s=1.0 if args.hold is None else args.hold,
        )  # fmt: skip
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"step: --{exc}") from None


def _progress(plan) -> TestProgress:
    return TestProgress([f"step to {target * 1e3:+g} mrad" for _, target in plan.steps()],
                        ("move", "dwell"))  # fmt: skip


def cmd_step(args: argparse.Namespace) -> int:
    from rig.characterise import StepPlan, analyse_steps

    plan, samples = plan_and_samples(args, StepPlan, OPTIONS, plan_of, _progress)
    return report_results(
        args,
        lambda: analyse_steps(plan, samples),
        lambda result: write_step(args.out, result, samples),
        "step.json",
        summary_lines,
    )


def write_step(out, result, samples) -> list:
    from rig.characterise.output import step_figure, write_csv, write_json
    from rig.characterise.step import MEASURED, StepRow

    title = f"{result.plan.axis.value}: steps, q_meas against q_ref"
    paths = [
        write_csv(out / "step.csv", StepRow, result.rows),
        write_json(out / "step.json", result.plan, MEASURED, {"steps": result.rows}),
        step_figure(out / "step.png", result, samples, title),
    ]
    return paths


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def summary_lines(result) -> list[str]:
    from rig.characterise.step import MEASURED

    lines = [
        f"step {result.plan.axis.value}: {MEASURED}",
        f"  {'step mrad':>10} {'rise ms':>8} {'overshoot %':>11} {'settle ms':>9}"
        f" {'ss err mrad':>11} {'force N (1, 2)':>18} {'spool (1, 2)':>15}",
    ]
    for r in result.rows:
        lines.append(
            f"  {r.step_mrad:+10.3f} {_ms(r.rise_time_ms):>8} {r.overshoot_percent:11.2f}"
            f" {_ms(r.settling_time_ms):>9} {r.steady_state_error_mrad:11.4f}"
            f" {r.force_1_peak_n:9.0f}{r.force_2_peak_n:9.0f} {r.spool_1_peak:+7.3f}"
            f" {r.spool_2_peak:+7.3f}"
        )
    return lines
