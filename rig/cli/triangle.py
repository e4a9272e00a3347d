"""`rigctl triangle`: a triangle on one axis, in lockstep, live over Zenoh or from a
recording: the slew rate each way (the slope's peak and its median over the
constant-rate strokes, beside the reference's) and the hysteresis loop (width, dead
band, gain); slew.csv, hysteresis.csv, triangle.json and triangle.png in --out (`rig.characterise`
analyses and writes). Imports what it runs inside the handler."""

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
from rig.cli.usage import COUNT, EXIT_USAGE, SECONDS, Number, add_command

RATE = Number("a rate in rad/s", above=0.0)
LEVELS = Number("a whole number of levels", at_least=4, whole=True)
OPTIONS = ("axis", "amplitude", "rate", "cycles", "levels", "window")


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "triangle",
        help="triangle test of an axis: slew rate (peak and stroke median) and hysteresis",
        description=(
            "Triangle test of one axis: strokes between -/+ --amplitude at --rate for"
            " --cycles whole periods (jerk-limited turnarounds). Measured: q_meas against"
            " q_ref over the triangle: the slew rate each way, the least-squares slope"
            " over --window, its peak and its median over the constant-rate strokes (the"
            " peak is biased up by the slope's noise; the median is the rate held), beside"
            " the reference's; and the hysteresis loop on --levels bins over the cycles"
            " after the first: its largest width, dead band and gain. Writes slew.csv,"
            " hysteresis.csv, triangle.json and triangle.png (the rates, the loop) in --out."
        ),
        exits=TEST_EXITS,
        notes=WHERE_NOTES,
    )
    parser.add_argument("--axis", choices=("alpha", "beta"), default=None, help="the axis tested")
    parser.add_argument("--amplitude", type=mrad, default=None, metavar="MRAD",
                        help="the triangle's amplitude about 0, mrad")  # fmt: skip
    parser.add_argument("--rate", type=RATE, default=None, metavar="RAD_S",
                        help="the strokes' rate, rad/s")  # fmt: skip
    parser.add_argument("--cycles", type=COUNT, default=None, metavar="N",
                        help="whole periods (default: 2)")  # fmt: skip
    parser.add_argument("--levels", type=LEVELS, default=None, metavar="N",
                        help="the hysteresis loop's bins (default: 20)")  # fmt: skip
    parser.add_argument("--window", type=SECONDS, default=None, metavar="S",
                        help="the slope's window (default: 0.02)")  # fmt: skip
    add_where(parser)
    parser.set_defaults(handler=guarded(cmd_triangle))


def plan_of(args: argparse.Namespace):
    from rig.characterise import Axis, TrianglePlan

    for name in ("axis", "amplitude", "rate"):
        if getattr(args, name) is None:
            raise CommandFailed(EXIT_USAGE, f"triangle: --{name} is required")
    try:
        return TrianglePlan(
            Axis(args.axis), args.amplitude * 1e-3, args.rate,
            2 if args.cycles is None else args.cycles,
            20 if args.levels is None else args.levels,
            0.02 if args.window is None else args.window,
        )  # fmt: skip
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"triangle: --{exc}") from None


def cmd_triangle(args: argparse.Namespace) -> int:
    from rig.characterise import TrianglePlan, analyse_triangle

    plan, samples = plan_and_samples(
        args, TrianglePlan, OPTIONS, plan_of,
        lambda plan: TestProgress([f"triangle of {plan.cycles} cycles"], "triangle"),
    )  # fmt: skip
    return report_results(
        args,
        lambda: analyse_triangle(plan, samples),
        lambda result: write_triangle(args.out, result, samples),
        "triangle.json",
        summary_lines,
    )


def write_triangle(out, result, samples) -> list:
    from rig.characterise.output import triangle_figure, write_csv, write_json
    from rig.characterise.triangle import MEASURED, HysteresisRow, SlewRow

    loop = () if result.hysteresis is None else (result.hysteresis.row,)
    paths = [write_csv(out / "slew.csv", SlewRow, result.slew.rows)]
    if loop:
        paths.append(write_csv(out / "hysteresis.csv", HysteresisRow, loop))
    paths.append(
        write_json(
            out / "triangle.json",
            result.plan,
            MEASURED,
            {"slew": result.slew.rows, "hysteresis": loop},
            note=result.note,
            filled=result.slew.filled,
        )
    )
    plan = result.plan
    title = (
        f"{plan.axis.value}: triangle ±{plan.amplitude_rad * 1e3:g} mrad at"
        f" {plan.rate_rad_s:g} rad/s, q_meas against q_ref"
    )
    paths.append(triangle_figure(out / "triangle.png", result, samples, title))
    return paths


def summary_lines(result) -> list[str]:
    from rig.characterise.triangle import MEASURED

    plan = result.plan
    lines = [
        f"triangle {plan.axis.value}, ±{plan.amplitude_rad * 1e3:g} mrad at"
        f" {plan.rate_rad_s:g} rad/s: {MEASURED}",
        f"  {'slew':>8} {'peak rad/s':>11} {'stroke median':>14} {'reference':>10}",
    ]
    for r in result.slew.rows:
        lines.append(
            f"  {r.direction:>8} {r.measured_rad_s:11.5f} {r.stroke_rad_s:14.5f}"
            f" {r.reference_rad_s:10.5f}"
        )
    if result.slew.filled:
        lines.append(f"  (slew: {result.slew.filled} missing or invalid samples interpolated)")
    if result.hysteresis is None:
        lines.append(f"  {result.note}")
    else:
        h = result.hysteresis.row
        lines.append(
            f"  hysteresis: width {h.width_mrad:.4f} mrad (at {h.width_at_mrad:+.3f} mrad),"
            f" dead band {h.dead_band_mrad:.4f} mrad, gain {h.gain:.5f}"
        )
    return lines
