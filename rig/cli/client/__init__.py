"""The operator's client commands: `rigctl arm|disarm|estop|reset|target|program|status`.

Each command opens its own Zenoh session (a peer that listens nowhere, multicast
scouting off, `rig.zenoh_session.session_config`), connects to
`--zenoh-connect` (default tcp/127.0.0.1:7447, where `rigctl run` listens), waits up to
`--timeout` for the connection, then up to `--timeout` for the reply: until the
controller's queryable `rig/<id>/cmd/<name>` is known (its declaration follows the
connection), then for the answer to one query on it (JSON, `application/json`, the
payloads of `rig.telemetry`). It prints the controller's reply: `arm: ok (mode armed)`
on stdout, or `rigctl: arm refused: <reason>` on stderr. Every query carries this
session's id as its source info (`query_source_info`): the controller's rate limit
counts per session; and it is sent with `CongestionControl.DROP`, which zenoh also
sends the reply with: a controller never waits on a client that stopped reading (with
zenoh's default, BLOCK, its replier would, for up to 5 s). `status` asks the
controller's queryable `rig/<id>/status` for the latest status (answered at once); a
controller without one (an older version), or one with no status yet, is waited for
on the subscription to `rig/<id>/status`, which comes on change and at 1 Hz
(`--watch`: every one, until Ctrl-C). It notes on stderr when no controller holds the
liveliness token `rig/<id>/alive`. `--json` prints the raw JSON instead of the human
lines.

Exit status: `EXIT_STATUS` below, which every subcommand's --help prints.

A command is validated here before anything is sent, with the same parsers the
controller uses (`rig.telemetry.parse_target` / `parse_program`), so a mistyped target
or program file costs no round trip and never reaches the rig.

Credentials for a service with Zenoh authentication: `--user` / `--password`, or the
environment variables RIG_ZENOH_USER / RIG_ZENOH_PASSWORD (a password on the command
line shows in `ps` and the shell history). A `tls/` endpoint is verified against the
CA certificate of `--tls-root-ca FILE` (or RIG_ZENOH_TLS_ROOT_CA); without one, zenoh
trusts only the public web PKI, and a private CA's controller is not connected to.

The parts, each a module of this package (every name other commands and the tests
import from `rig.cli.client` is re-exported here, the private helpers that `monitor` and
`record` share included):

| module | holds |
|---|---|
| `common` | exit statuses, timeouts, environment, help, `add_client_options`, `CommandFailed` |
| `session` | the shared Zenoh request code: the session, its defaults, the query's plumbing |
| `commands` | arm, disarm, estop, reset, target, program: one query each, the reply printed |
| `status` | status (and `--watch`), `format_status` |
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from rig import telemetry
from rig.cli import COMMAND_MODULES
from rig.cli.client.commands import (
    _command,
    _report,
    cmd_arm,
    cmd_disarm,
    cmd_estop,
    cmd_program,
    cmd_reset,
    cmd_target,
    load_program_file,
    read_program_file,
)
from rig.cli.client.common import (
    COMMAND_TIMEOUT_S,
    CONNECT_ENV,
    CREDENTIALS,
    EXIT_CONFIG,
    EXIT_NO_CONTROLLER,
    EXIT_REFUSED,
    EXIT_STATUS,
    NEEDS_CONTROLLER,
    OLDER_CONTROLLER_GRACE_S,
    PASSWORD_ENV,
    POLL_S,
    PROGRAM_HELP,
    PROGRAM_TIMEOUT_S,
    RIG_ID_ENV,
    STATUS_TIMEOUT_S,
    TLS_ROOT_CA_ENV,
    USER_ENV,
    CommandFailed,
    _clip,
    _fields,
    _value,
    _with_field,
    _zenoh_message,
    add_client_options,
)
from rig.cli.client.session import (
    WATCH_RETRY,
    _client_endpoint,
    _connected,
    _credentials,
    _keys,
    _tls_root_ca,
    apply_client_defaults,
    guard_failures,
    no_reply_line,
    open_watching_session,
    query_options,
    queryable_known,
)
from rig.cli.client.status import (
    _ask_status,
    _next_status,
    _show_status,
    _status,
    cmd_status,
    format_status,
)
from rig.cli.usage import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, add_command

COMMANDS = dict(COMMAND_MODULES)["client"]
"""The commands `register` adds (rigctl's main builds only these for one of them):
named once, in `rig.cli.COMMAND_MODULES`."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the client commands (`COMMANDS`) to rigctl's subparsers."""

    def add(
        name: str,
        help: str,
        handler: Callable[[argparse.Namespace], int],
        description: str,
        notes: str = CREDENTIALS,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> argparse.ArgumentParser:
        parser = add_command(
            sub,
            name,
            help=help,
            description=description + NEEDS_CONTROLLER,
            exits=EXIT_STATUS,
            notes=notes,
        )
        add_client_options(parser, timeout_s)
        parser.set_defaults(handler=guard_failures(handler))
        return parser

    add(
        "arm",
        "arm the controller: hold the measured pose, ready to move",
        cmd_arm,
        "Arm the controller (rig/<id>/cmd/arm): from idle it holds the measured pose with"
        " the spools active, ready for a target or a program; refused, with every reason,"
        " unless the interlocks pass (fresh transducers and a valid estimate, both valves"
        " ready, the HPU's supply pressure, deadlines kept, the pose within its limits,"
        " nothing latched).",
    )
    add(
        "disarm",
        "disarm: stop (jerk-limited if moving), then spools at null",
        cmd_disarm,
        "Disarm the controller (rig/<id>/cmd/disarm): a jerk-limited stop if it is"
        " moving, then idle with the spools at null; harmless in any mode.",
    )
    add(
        "estop",
        "emergency stop: spools at null at once, latched until reset",
        cmd_estop,
        "Emergency stop (rig/<id>/cmd/estop): both spools at null in the same cycle,"
        " latched until rigctl reset; never refused.",
    )
    add(
        "reset",
        "clear latched faults and e-stop, once every cause is gone",
        cmd_reset,
        "Clear the latched faults and the e-stop (rig/<id>/cmd/reset), back to idle;"
        " refused, naming it, while a cause persists.",
    )
    target = add(
        "target",
        "move to a target attitude (degrees here, sent in radians)",
        cmd_target,
        "Move to a target attitude and hold it. The angles are given in degrees and sent"
        ' as {"alpha": rad, "beta": rad} on rig/<id>/cmd/target; each must be finite and'
        f" within ±{math.degrees(telemetry.MAX_ANGLE_RAD):g} deg, checked before anything"
        " is sent (the controller then checks the workspace; accepted only when armed).",
    )
    target.add_argument(
        "--alpha-deg", type=float, required=True, metavar="A", help="alpha, deg (required)"
    )
    target.add_argument(
        "--beta-deg", type=float, required=True, metavar="B", help="beta, deg (required)"
    )
    program = add(
        "program",
        "run a program of targets and cone sweeps from a JSON or TOML file",
        cmd_program,
        "Run a program of targets and cone sweeps from a JSON or TOML file (formats"
        " below), checked here before it is sent on rig/<id>/cmd/program; answered once"
        " the controller has checked and started it (accepted only when armed).",
        notes=PROGRAM_HELP + CREDENTIALS,
        timeout_s=PROGRAM_TIMEOUT_S,
    )
    program.add_argument("file", type=Path, metavar="FILE", help="the program (.json or .toml)")
    status = add(
        "status",
        "print the controller's status: mode, latched faults, timing",
        cmd_status,
        "Print the controller's status: mode, latched faults, timing statistics. It is"
        " asked of the controller's queryable rig/<id>/status (answered at once), else"
        " (an older controller, or no status yet) waited for on the subscription to"
        " rig/<id>/status (on change and at 1 Hz); notes on stderr when no controller"
        " holds the liveliness token rig/<id>/alive.",
        timeout_s=STATUS_TIMEOUT_S,
    )
    status.add_argument(
        "--watch", action="store_true", help="print every status until Ctrl-C (exit 0)"
    )


__all__ = [
    "COMMANDS",
    "COMMAND_TIMEOUT_S",
    "CONNECT_ENV",
    "CREDENTIALS",
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EXIT_NO_CONTROLLER",
    "EXIT_OK",
    "EXIT_REFUSED",
    "EXIT_STATUS",
    "EXIT_USAGE",
    "NEEDS_CONTROLLER",
    "OLDER_CONTROLLER_GRACE_S",
    "PASSWORD_ENV",
    "POLL_S",
    "PROGRAM_HELP",
    "PROGRAM_TIMEOUT_S",
    "RIG_ID_ENV",
    "STATUS_TIMEOUT_S",
    "TLS_ROOT_CA_ENV",
    "USER_ENV",
    "WATCH_RETRY",
    "CommandFailed",
    "_ask_status",
    "_client_endpoint",
    "_clip",
    "_command",
    "_connected",
    "_credentials",
    "_fields",
    "_keys",
    "_next_status",
    "_report",
    "_show_status",
    "_status",
    "_tls_root_ca",
    "_value",
    "_with_field",
    "_zenoh_message",
    "add_client_options",
    "apply_client_defaults",
    "cmd_arm",
    "cmd_disarm",
    "cmd_estop",
    "cmd_program",
    "cmd_reset",
    "cmd_status",
    "cmd_target",
    "format_status",
    "guard_failures",
    "load_program_file",
    "no_reply_line",
    "open_watching_session",
    "query_options",
    "queryable_known",
    "read_program_file",
    "register",
]
