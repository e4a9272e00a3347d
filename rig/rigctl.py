"""The `rigctl` command's entry point: `rig.cli.main`, with Ctrl-C during its start.

Importing the command line and loading the config take up to a second or two on a
busy host, before any command has installed its own signal handlers (`rigctl run`:
nulls first, then close). A Ctrl-C in that window used to end in a KeyboardInterrupt
traceback; here it ends the command at once and quietly, with the status the command
gives a Ctrl-C: 0 for `run` and `sim` (Ctrl-C is how they are stopped), 130 for the
others (interrupted before they did anything, so not done). And a reader that goes
away (`rigctl can-info | head`) ends any command quietly, with exit 0, as a filter.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence

STOPPED_BY_CTRL_C = ("run", "sim")


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    try:
        from rig.cli import main as run_command

        status = run_command(arguments)
        sys.stdout.flush()  # here, where a reader gone away is caught below
        return status
    except BrokenPipeError:
        # the reader went away (`rigctl can-info | head`): end quietly, as a filter does
        discard_stdout()
        return 0
    except KeyboardInterrupt:
        # imported here, not above: at the top it would widen the window in which a
        # Ctrl-C is a traceback (the interpreter's own start and this module's imports)
        from rig.cli.usage import EXIT_INTERRUPTED

        command = next((a for a in arguments if not a.startswith("-")), "")
        done = command in STOPPED_BY_CTRL_C
        sys.stderr.write(
            f"rigctl: interrupted (Ctrl-C) before {command or 'the command'} started"
            + (": nothing was running\n" if done else ": nothing was done\n")
        )
        return 0 if done else EXIT_INTERRUPTED


def discard_stdout() -> None:
    """After the reader of stdout went away: stdout to /dev/null, so that the
    interpreter's last flush of it does not complain in turn (a BrokenPipeError
    traceback at exit). For every command here, and for a client that ends itself."""
    with contextlib.suppress(OSError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
