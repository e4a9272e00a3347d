"""`rigctl fr`: a frequency-response test of one axis at one or more amplitudes, stepped
(a sine per frequency) or swept (a chirp), in lockstep, live over Zenoh, or from a
recording; per amplitude and frequency the gain, phase and confidence of the measured
angle against the reference, per amplitude the -3 dB bandwidth and the -90° frequency;
CSV, JSON and a Bode figure in --out (`rig.characterise` analyses and writes;
`rig.cli.characterise_run` runs). Imports what it runs inside the handler."""

from __future__ import annotations

import argparse
import math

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

HZ = Number("a frequency in Hz", above=0.0)
SETTLE = Number("a whole number", at_least=0, whole=True)


def _frequencies(text: str) -> tuple[float, ...]:
    """--stepped: comma-separated frequencies in Hz."""
    values = []
    for part in text.split(","):
        try:
            values.append(HZ(part.strip()))
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"expected frequencies in Hz > 0, separated by commas (e.g. 1,2,5,10), got"
                f" {part.strip()!r} in {text!r}"
            ) from None
    return tuple(values)


OPTIONS = ("axis", "amplitude", "stepped", "swept", "duration")
"""The options that state the test: none of them with a --from recording that carries it."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command(
        sub,
        "fr",
        help="frequency-response test of an axis at one or more amplitudes (Bode, bandwidth)",
        description=(
            "Frequency-response test of one axis: at each --amplitude, a stepped sine (one"
            " sine per --stepped frequency, --settle cycles left out, --cycles measured) or"
            " a swept sine (--swept F0 F1 over --duration, linear or --log). Measured: the"
            " transducer's angle q_meas against the reference q_ref (during a sine or sweep"
            " segment the reference is the formula itself): gain dB, phase deg, and the"
            " coherence (stepped: the fit's power fraction, and 3-sigma bounds on gain and"
            " phase); per amplitude the -3 dB bandwidth and the -90 deg frequency. Writes"
            " fr.csv, fr.json and bode.png (one curve per amplitude) in --out. A program"
            " the rig refuses (e.g. too fast for the jerk limit) exits 2 naming the limit,"
            " before anything moves."
        ),
        exits=TEST_EXITS,
        notes=WHERE_NOTES,
    )
    parser.add_argument("--axis", choices=("alpha", "beta"), default=None, help="the axis tested")
    parser.add_argument(
        "--amplitude", type=mrad, action="append", metavar="MRAD",
        help="a sine amplitude, mrad (repeatable: one curve each)",
    )  # fmt: skip
    how = parser.add_mutually_exclusive_group()
    how.add_argument(
        "--stepped", type=_frequencies, metavar="FREQS",
        help="stepped sine at these frequencies, Hz, comma-separated (e.g. 1,2,5,10)",
    )  # fmt: skip
    how.add_argument(
        "--swept", type=HZ, nargs=2, metavar=("F0", "F1"),
        help="swept sine from F0 to F1, Hz (with --duration)",
    )  # fmt: skip
    parser.add_argument("--duration", type=SECONDS, metavar="S", help="swept: the sweep's time")
    parser.add_argument("--log", action="store_true", help="swept: logarithmic (default linear)")
    parser.add_argument(
        "--settle", type=SETTLE, default=2, metavar="N",
        help="stepped: cycles left out before measuring (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--cycles", type=COUNT, default=5, metavar="N",
        help="stepped: cycles measured per frequency (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--segment", type=SECONDS, default=None, metavar="S",
        help="swept: the Welch segment (default: 8/F0, at most a quarter of the sweep)",
    )  # fmt: skip
    add_where(parser)
    parser.set_defaults(handler=guarded(cmd_fr))


def plan_of(args: argparse.Namespace):
    """The test the options describe; CommandFailed (exit 2) naming the option."""
    from rig.characterise import Axis, Excitation, FrPlan

    if args.axis is None:
        raise CommandFailed(EXIT_USAGE, "fr: --axis alpha|beta is required")
    if not args.amplitude:
        raise CommandFailed(EXIT_USAGE, "fr: --amplitude MRAD is required (repeatable)")
    if args.stepped is None and args.swept is None:
        raise CommandFailed(
            EXIT_USAGE, "fr: --stepped FREQS or --swept F0 F1 --duration S is required"
        )
    if args.swept is not None and args.duration is None:
        raise CommandFailed(EXIT_USAGE, "fr: --swept needs --duration S")
    if args.stepped is not None and (args.duration is not None or args.log):
        raise CommandFailed(EXIT_USAGE, "fr: --duration and --log are for --swept, not --stepped")
    try:
        if args.stepped is not None:
            return FrPlan(
                Axis(args.axis), tuple(a * 1e-3 for a in args.amplitude), Excitation.STEPPED,
                frequencies_hz=args.stepped, settle_cycles=args.settle,
                measure_cycles=args.cycles,
            )  # fmt: skip
        return FrPlan(
            Axis(args.axis), tuple(a * 1e-3 for a in args.amplitude), Excitation.SWEPT,
            start_hz=args.swept[0], end_hz=args.swept[1], duration_s=args.duration,
            logarithmic=args.log,
        )  # fmt: skip
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"fr: --{exc}") from None


def _progress(plan) -> TestProgress:
    if plan.frequencies_hz:
        labels = [f"{a * 1e3:g} mrad {f:g} Hz" for a, f in plan.measurements()]
    else:
        labels = [f"{a * 1e3:g} mrad sweep" for a in plan.amplitudes_rad]
    return TestProgress(labels, plan.segment_phase)


def cmd_fr(args: argparse.Namespace) -> int:
    from rig.characterise import FrPlan, analyse_fr

    plan, samples = plan_and_samples(
        args, FrPlan, OPTIONS, plan_of, _progress,
        lambda plan: max(plan.frequencies_hz) if plan.frequencies_hz else plan.end_hz,
    )  # fmt: skip
    return report_results(
        args,
        lambda: analyse_fr(plan, samples, segment_s=args.segment),
        lambda result: write_fr(args.out, result),
        "fr.json",
        summary_lines,
    )


def write_fr(out, result) -> list:
    from rig.characterise import MEASURED, FrPoint, FrSummary
    from rig.characterise.output import bode_figure, write_csv, write_json

    plan = result.plan
    title = f"{plan.axis.value}: {plan.excitation.value} sine, q_meas against q_ref" + (
        "" if not plan.frequencies_hz else f" ({plan.measure_cycles} cycles measured)"
    )
    paths = [
        write_csv(out / "fr.csv", FrPoint, result.points),
        write_csv(out / "fr_summary.csv", FrSummary, result.summaries),
        write_json(
            out / "fr.json",
            plan,
            MEASURED,
            {"points": result.points, "summary": result.summaries},
            swept_samples_filled=result.filled,
        ),
        bode_figure(out / "bode.png", result, title),
    ]
    return paths


def _figure(value: float | None, unit: str, fmt: str = ".3g") -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:{fmt}} {unit}"


def summary_lines(result) -> list[str]:
    """The table printed at the end: each point, then each amplitude's figures."""
    from rig.characterise import MEASURED

    plan = result.plan
    lines = [f"fr {plan.axis.value}, {plan.excitation.value}: {MEASURED}"]
    if plan.frequencies_hz:
        lines.append(
            f"  {'mrad':>6} {'Hz':>7} {'gain dB':>8} {'phase deg':>9} {'coherence':>9}"
            f" {'±dB':>6} {'±deg':>6} {'spool':>5}"
        )
        for p in result.points:
            lines.append(
                f"  {p.amplitude_mrad:6g} {p.frequency_hz:7g} {p.gain_db:8.3f} {p.phase_deg:9.2f}"
                f" {p.coherence:9.4f} {p.gain_error_db:6.3f} {p.phase_error_deg:6.2f}"
                f" {p.spool_peak:5.3f}"
            )
    for s in result.summaries:
        above = f"above {s.highest_hz:.4g} Hz (not reached)"
        bandwidth = above if s.bandwidth_hz is None else _figure(s.bandwidth_hz, "Hz")
        minus90 = above if s.minus90_hz is None else _figure(s.minus90_hz, "Hz")
        notes = [n for n in s.note.split("; ") if n.startswith(("bandwidth:", "-90 deg:", "one"))]
        lines.append(
            f"  {s.amplitude_mrad:g} mrad: -3 dB bandwidth {bandwidth}, -90 deg {minus90};"
            f" low-frequency gain {s.low_frequency_gain_db:.3f} dB, {s.lowest_hz:.4g}-"
            f"{s.highest_hz:.4g} Hz, coherence >= {s.min_coherence:.4f}"
            + (f" ({'; '.join(notes)})" if notes else "")
        )
    return lines
