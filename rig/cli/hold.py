"""`rigctl hold`: a hold at a point, in lockstep, live over Zenoh or from a recording:
per axis the drift rate (with its standard error), the peak-to-peak and the RMS about
the trend after the first --settle; drift.csv, hold.json and drift.png in --out
(`rig.characterise` analyses and writes). Imports what it runs inside the handler."""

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

SETTLE = Number("a number of seconds", at_least=0.0)
OPTIONS = ("alpha", "beta", "duration", "settle")


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "hold",
        help="hold test at a point: drift rate, peak-to-peak and noise per axis",
        description=(
            "Hold test: go to (--alpha, --beta), arriving at rest, and hold there"
            " --duration. Measured: q_meas on each axis over the hold after its first"
            " --settle: the drift rate (a least-squares line; its 1-sigma standard error"
            " beside it), the peak-to-peak and the RMS about the trend. Writes drift.csv,"
            " hold.json and drift.png (each axis over the hold, with its trend) in --out."
        ),
        exits=TEST_EXITS,
        notes=WHERE_NOTES,
    )
    parser.add_argument("--alpha", type=mrad, default=None, metavar="MRAD",
                        help="the point's alpha, mrad (default: 0)")  # fmt: skip
    parser.add_argument("--beta", type=mrad, default=None, metavar="MRAD",
                        help="the point's beta, mrad (default: 0)")  # fmt: skip
    parser.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                        help="how long it is held")  # fmt: skip
    parser.add_argument("--settle", type=SETTLE, default=None, metavar="S",
                        help="the start of the hold left out (default: 0.5)")  # fmt: skip
    add_where(parser)
    parser.set_defaults(handler=guarded(cmd_hold))


def plan_of(args: argparse.Namespace):
    from rig.characterise import HoldPlan

    if args.duration is None:
        raise CommandFailed(EXIT_USAGE, "hold: --duration S is required")
    try:
        return HoldPlan(
            (args.alpha or 0.0) * 1e-3, (args.beta or 0.0) * 1e-3, args.duration,
            0.5 if args.settle is None else args.settle,
        )  # fmt: skip
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"hold: --{exc}") from None


def cmd_hold(args: argparse.Namespace) -> int:
    from rig.characterise import HoldPlan, analyse_hold

    plan, samples = plan_and_samples(
        args, HoldPlan, OPTIONS, plan_of, lambda plan: TestProgress(["hold"], "hold")
    )
    return report_results(
        args,
        lambda: analyse_hold(plan, samples),
        lambda result: write_hold(args.out, result, samples),
        "hold.json",
        summary_lines,
    )


def write_hold(out, result, samples) -> list:
    from rig.characterise.hold import MEASURED, DriftRow
    from rig.characterise.output import hold_figure, write_csv, write_json

    plan = result.plan
    title = (
        f"hold at ({plan.alpha_rad * 1e3:g}, {plan.beta_rad * 1e3:g}) mrad for"
        f" {plan.duration_s:g} s: q_meas"
    )
    return [
        write_csv(out / "drift.csv", DriftRow, result.rows),
        write_json(out / "hold.json", result.plan, MEASURED, {"drift": result.rows}),
        hold_figure(out / "drift.png", result, samples, title),
    ]


def summary_lines(result) -> list[str]:
    from rig.characterise.hold import MEASURED

    plan = result.plan
    lines = [
        f"hold at ({plan.alpha_rad * 1e3:g}, {plan.beta_rad * 1e3:g}) mrad for"
        f" {plan.duration_s:g} s: {MEASURED}",
        f"  {'axis':>6} {'mean mrad':>10} {'drift mrad/s':>13} {'± (1 sigma)':>11}"
        f" {'p-p mrad':>9} {'rms mrad':>9}",
    ]
    for r in result.rows:
        lines.append(
            f"  {r.axis:>6} {r.mean_mrad:+10.4f} {r.drift_rate_mrad_s:+13.5f}"
            f" {r.drift_std_error_mrad_s:11.5f} {r.peak_to_peak_mrad:9.4f}"
            f" {r.rms_about_trend_mrad:9.4f}"
        )
    return lines
