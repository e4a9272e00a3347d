"""`rigctl`: the one front door that assembles the rig's parts.

This module holds only the parser's top (its description, its exit statuses, the
commands by task, `--version`) and `main`; each command lives in a module of its own,
with its parser, its handler and its exit statuses: `offline` (check-config, paper),
`bench_commands`, `campaign`, `run_command`, `sim_command`, `client` (arm ... status), `monitor`,
`record`, `plot`, `replay`, `can_info`, `fr`, `step`, `triangle` and `hold` (the
characterisation tests), `acceptance` (a procedure of them). Each imports what it
needs inside its handler, so that `rigctl check-config` does not pay for matplotlib, a
client command for none of the others (`build_parser(clients_only=True)`), and so that
`rig` never imports the controller or the simulator at module level (docs/design.md,
layout and boundaries).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Sequence
from typing import Any

from rig.cli.usage import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, WIDTH, ExitStatus

RIGCTL_EXITS = ExitStatus(
    (
        (
            EXIT_OK,
            "--help or --version; for a command, what its --help says; also when the reader"
            " of its output went away (a closed pipe: quietly, as a filter)",
        ),
        (
            EXIT_FAILURE,
            "a command failed, as its --help says (an unexpected error, with a traceback,"
            " is 1 too)",
        ),
        (EXIT_USAGE, "bad usage, for every command: a bad option or value, nothing done"),
        (
            EXIT_INTERRUPTED,
            "Ctrl-C before the command started, nothing done (run and sim: 0, as a Ctrl-C"
            " ends them)",
        ),
    )
)

COMMAND_GROUPS = (
    ("run the rig", ("run", "sim")),
    ("command a running controller", ("arm", "disarm", "estop", "reset", "target", "program")),
    ("watch it", ("status", "monitor", "record")),
    ("characterise the gimbal", ("fr", "step", "triangle", "hold", "acceptance")),
    ("offline", ("plot", "replay", "check-config", "can-info", "paper", "bench", "campaign")),
)

"""The commands as `rigctl --help` introduces them (each named once: a test holds this
to the parser's commands)."""


def _description() -> str:
    groups = "; ".join(f"{what}: {', '.join(names)}" for what, names in COMMAND_GROUPS)
    return textwrap.fill(
        "Controller, simulator and tools of the TVC test rig. `rigctl run --sim` runs the"
        " controller against the plant simulator, serving telemetry and commands on"
        " Zenoh (on the endpoints of config/rig.toml's [zenoh] section unless told"
        " otherwise), where the client commands find it."
        f" Commands by task: {groups}. `rigctl COMMAND --help` says what each does, what"
        " it needs, its options and its exit statuses.",
        WIDTH,
        break_on_hyphens=False,
    )


def build_parser(clients_only: bool = False) -> argparse.ArgumentParser:
    """rigctl's parser; `clients_only`: with only the client commands
    (`rig.cli.client.COMMANDS`), parsed the same way: `main` builds that one for them,
    so that a client's start-up neither imports nor builds every other command (the
    whole parser costs ~0.15 s, a third of what a client command may take)."""
    parser = argparse.ArgumentParser(
        prog="rigctl",
        description=_description(),
        epilog=RIGCTL_EXITS.epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    if clients_only:
        from rig.cli import client

        client.register(sub)
        return parser
    # imported here, not above: a client command builds none of them (clients_only)
    from rig.cli import (
        acceptance,
        bench_commands,
        campaign,
        can_info,
        client,
        fr,
        hold,
        monitor,
        offline,
        plot,
        record,
        replay,
        run_command,
        sim_command,
        step,
        triangle,
    )

    offline.register(sub)
    bench_commands.register(sub)
    campaign.register(sub)
    run_command.register(sub)
    sim_command.register(sub)
    can_info.register(sub)
    client.register(sub)
    monitor.register(sub)
    record.register(sub)
    plot.register(sub)
    replay.register(sub)
    fr.register(sub)
    step.register(sub)
    triangle.register(sub)
    hold.register(sub)
    acceptance.register(sub)
    return parser


class _VersionAction(argparse.Action):
    """`--version`, looked up only when asked for: importlib.metadata costs ~25-200 ms,
    which every client command would pay at start-up (argparse's own "version" action
    takes the text when the parser is built)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("help", "print rigctl's version and exit")
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(f"rigctl {_version()}")
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rig")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    from rig.cli.client import COMMANDS as CLIENT_COMMANDS

    argv = list(sys.argv[1:] if argv is None else argv)
    clients_only = bool(argv) and argv[0] in CLIENT_COMMANDS
    args = build_parser(clients_only).parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
