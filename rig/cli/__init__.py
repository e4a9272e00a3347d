"""`rigctl`: the one front door that assembles the rig's parts.

This module holds only the parser's top (its description, its exit statuses, the
commands by task, the modules that add them, `--version`) and `main`; each command
lives in a module of its own, with its parser, its handler and its exit statuses:
`offline` (check-config, paper),
`bench_commands`, `campaign`, `run_command`, `sim_command`, `client` (arm ... status), `monitor`,
`record`, `plot`, `replay`, `can_info`, `fr`, `step`, `triangle` and `hold` (the
characterisation tests), `acceptance` (a procedure of them). Each imports what it
needs inside its handler, so that `rigctl check-config` does not pay for matplotlib, a
command for none of the others (`main` builds only the parser of the module that adds
it: `COMMAND_MODULES`), and so that `rig` never imports the controller or the
simulator at module level (docs/design.md, layout and boundaries).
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


COMMAND_MODULES = (
    ("offline", ("check-config", "paper")),
    ("bench_commands", ("bench",)),
    ("campaign", ("campaign",)),
    ("run_command", ("run",)),
    ("sim_command", ("sim",)),
    ("can_info", ("can-info",)),
    ("client", ("arm", "disarm", "estop", "reset", "target", "program", "status")),
    ("monitor", ("monitor",)),
    ("record", ("record",)),
    ("plot", ("plot",)),
    ("replay", ("replay",)),
    ("fr", ("fr",)),
    ("step", ("step",)),
    ("triangle", ("triangle",)),
    ("hold", ("hold",)),
    ("acceptance", ("acceptance",)),
)
"""The modules of `rig.cli` that add commands, in the order `build_parser` adds them
(the order `rigctl --help` lists them in), with the commands each one's `register`
adds (a test holds each to its `register`): `main` builds only the one module's for
the command it is given."""


def command_module(command: str) -> str | None:
    """The module of `COMMAND_MODULES` that adds `command` (None: no command's name)."""
    return next((module for module, names in COMMAND_MODULES if command in names), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """rigctl's parser; `command`: with only the commands of the module that adds that
    one (`command_module`; for a client command, all of `rig.cli.client.COMMANDS`),
    parsed the same way. `main` builds only that module's for a command named first,
    so that a command's start-up neither imports nor builds every other command (the
    whole parser costs ~0.13 s of CPU, `run`'s alone ~0.07 s: in `rigctl run --sim`, its
    simulator and every client command)."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="rigctl",
        description=_description(),
        epilog=RIGCTL_EXITS.epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    only = command_module(command) if command else None
    # imported here, not above: a command builds none of the others'
    for module, _ in COMMAND_MODULES:
        if only is None or module == only:
            importlib.import_module(f"rig.cli.{module}").register(sub)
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
    argv = list(sys.argv[1:] if argv is None else argv)
    # a command named first: only its module's parser (anything else, `--help` or a
    # name that is none, gets the whole one, which lists them all)
    command = argv[0] if argv and command_module(argv[0]) is not None else None
    args = build_parser(command=command).parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
