"""`rigctl check-config` and `rigctl paper`: the commands that need nothing running."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.common import CONFIG_HELP, add_config, load_or_report, unusable_here, with_config
from rig.cli.usage import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_USAGE,
    ExitStatus,
    add_command,
)
from rig.config import DEFAULT_CONFIG_PATH, RigConfig

if TYPE_CHECKING:
    pass


def cmd_check_config(args: argparse.Namespace) -> int:
    config = load_or_report(args.file)
    if config is None or unusable_here(config, args.file):
        return EXIT_FAILURE
    from rig.busload import schedule_note
    from rig.config import environment_notes
    from rig.kinematics import actuator_lengths
    from rig.model import RigModel

    model = RigModel.from_config(config)
    d1, d2 = actuator_lengths(model, 0.0, 0.0)
    print(f"{args.file}: OK")
    print(
        f"  actuator lengths at alpha = beta = 0: d1 = {d1 * 1e3:.2f} mm, d2 = {d2 * 1e3:.2f} mm"
        f" (strokes {model.stroke_min_m * 1e3:.1f}..{model.stroke_max_m * 1e3:.1f} mm)"
    )
    bus = schedule_note(config)
    for note in [*config.notes(), *environment_notes(config), *([bus] if bus else [])]:
        print(f"  note: {note}")
    return EXIT_OK


@with_config
def cmd_paper(args: argparse.Namespace, config: RigConfig) -> int:
    from rig.model import RigModel
    from rig.paper import simulate_cone, simulate_direct_dynamics, write_outputs
    from rig.paper_figures import write_figures

    if config.paper is None:
        print(
            f"rigctl: paper: {args.config} has no [paper] section (the two simulations'"
            " inputs: [paper.simulation1] and [paper.simulation2], as config/rig.toml has"
            " them)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    model = RigModel.from_config(config)
    sim1 = simulate_direct_dynamics(model, config.paper.simulation1)
    sim2 = simulate_cone(model, config.paper.simulation2)
    out: Path = args.out
    summary = write_outputs(out, model, sim1, sim2)
    figures = write_figures(out, model, sim1, sim2)
    s1, s2 = summary["simulation1"], summary["simulation2"]
    if s1["limit_actuator"] is None:
        end = "no stroke limit reached"
    else:
        end = f"actuator {s1['limit_actuator']} at its {s1['limit']} stroke {s1['limit_m']} m"
    print(
        f"simulation 1: {s1['rows']} rows, RK4 step {s1['step_s']} s;"
        f" ended at t = {s1['end_time_s']:.4f} s with {end};"
        f" alpha = {s1['alpha_end_deg']:.2f} deg, beta = {s1['beta_end_deg']:.2f} deg,"
        f" d1 = {s1['d1_end_m'] * 1e3:.2f} mm, d2 = {s1['d2_end_m'] * 1e3:.2f} mm;"
        f" max |mz| = {s1['max_abs_mz_n_m']:.3f} N*m"
    )
    zeros = ", ".join(f"{z:.4f}" for z in s2["mz_zero_phi_rad"])
    print(
        f"simulation 2: theta = {s2['theta_deg']:g} deg, max |mz| = {s2['max_abs_mz_n_m']:.3f} N*m"
        f" at phi = {s2['max_abs_mz_at_phi_deg']:.2f} deg; mz = 0 at phi = {zeros} rad"
    )
    print(f"ratio of the maxima (sim 2 / sim 1): {summary['max_abs_mz_ratio_sim2_over_sim1']:.2f}")
    written = ["sim1.csv", "sim2.csv", "summary.json", *(p.name for p in figures)]
    print(f"wrote {out}/: {', '.join(written)}")
    return EXIT_OK


CHECK_CONFIG_EXITS = ExitStatus(
    (
        (EXIT_OK, "the configuration is valid and this machine gives it what it needs"),
        (
            EXIT_FAILURE,
            "it is not: every error printed with its key, its value and what was expected",
        ),
        (EXIT_USAGE, "bad usage"),
    )
)

PAPER_EXITS = ExitStatus(
    (
        (EXIT_OK, "the tables, the summary and the figures were written into --out"),
        (EXIT_FAILURE, "the configuration is invalid"),
        (EXIT_USAGE, "bad usage"),
    )
)


def register(sub: argparse._SubParsersAction) -> None:
    check = add_command(
        sub,
        "check-config",
        help="validate a rig configuration file",
        description=(
            "Validate a rig configuration file (TOML): every key, its type and range,"
            " and the checks across keys; and what it needs of this machine (the Zenoh"
            " credentials and TLS files it names, the memory the flight recorder"
            " preallocates). Prints the actuator lengths at the centre and notes on legal"
            " but surprising values, or every error with its key, value and what was"
            " expected. Needs nothing else: no controller, no bus."
        ),
        exits=CHECK_CONFIG_EXITS,
    )
    check.add_argument(
        "file",
        nargs="?",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help="the configuration to check (default: %(default)s)",
    )
    check.set_defaults(handler=cmd_check_config)

    paper = add_command(
        sub,
        "paper",
        help="reproduce the seed paper's two simulations",
        description=(
            "Reproduce the seed paper's two simulations with the configured model: the"
            " direct dynamics under constant actuator forces, up to the first stroke limit"
            " (sim1.csv), and the moments along a cone swept at a constant rate"
            " (sim2.csv); with summary.json and the figures, all written into --out, and"
            " what they show printed. Runs offline, in seconds."
        ),
        exits=PAPER_EXITS,
    )
    paper.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="the folder to write into"
    )
    add_config(paper, f"{CONFIG_HELP}: the model and the [paper] inputs")
    paper.set_defaults(handler=cmd_paper)
