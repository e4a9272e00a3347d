"""What every client command shares: the exit statuses, the timeouts and environment
variables, the common options (`add_client_options`), the help texts, and the guard that turns
`CommandFailed` and Zenoh's errors into a one-line message and an exit status (`guard_failures`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rig.cli.usage import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    SECONDS,
    ExitStatus,
)

EXIT_REFUSED = EXIT_FAILURE  # the controller said no, or its reply could not be read
EXIT_NO_CONTROLLER = 3

COMMAND_TIMEOUT_S = 2.0
PROGRAM_TIMEOUT_S = 10.0
"""A program is answered once it is checked and started: its check costs ~0.1-1 ms an
item, and while the rig moves the controller plans ahead of it (up to 1.5 s), maybe
more than once: 10000 items take seconds."""
STATUS_TIMEOUT_S = 3.0  # status comes at 1 Hz: room for one period plus connecting
USER_ENV = "RIG_ZENOH_USER"
PASSWORD_ENV = "RIG_ZENOH_PASSWORD"
TLS_ROOT_CA_ENV = "RIG_ZENOH_TLS_ROOT_CA"
EXIT_CONFIG = EXIT_FAILURE  # an invalid or missing --config, as for every rigctl command
RIG_ID_ENV = "RIG_ID"
CONNECT_ENV = "RIG_ZENOH_CONNECT"
OLDER_CONTROLLER_GRACE_S = 0.2
"""How long after the controller's liveliness token a status queryable may still be
announced (both come in its first declarations); past it, the controller is taken
for an older one without a status queryable."""

POLL_S = 0.01

EXIT_STATUS = ExitStatus(
    (
        (
            EXIT_OK,
            "the controller replied ok (status: a status arrived; status --watch: also"
            " Ctrl-C); also when the reader of the output went away (a closed pipe)",
        ),
        (
            EXIT_REFUSED,
            "the controller refused (an error reply, its reason on stderr), or its reply"
            " was not valid JSON; or --config is invalid, or the output could not be"
            " written",
        ),
        (
            EXIT_USAGE,
            "nothing sent: a bad option, target, program file, endpoint or rig id, or a"
            " user without a password",
        ),
        (
            EXIT_NO_CONTROLLER,
            "no controller answered within --timeout (not running, wrong --zenoh-connect,"
            " --rig-id, user/password or --tls-root-ca, a user that may not command, or no"
            " reply)",
        ),
        (EXIT_INTERRUPTED, "interrupted (Ctrl-C) before a reply"),
    )
)
"""What a client command's exit status means (`guard_failures` and the commands return them)."""

CREDENTIALS = f"""\
credentials: --user/--password or the environment variables {USER_ENV} and
{PASSWORD_ENV} (preferred: a password on the command line shows in ps).
tls/ endpoints: --tls-root-ca FILE or {TLS_ROOT_CA_ENV}, the CA's PEM certificate."""

NEEDS_CONTROLLER = (
    " Needs a running controller (rigctl run) on Zenoh: --zenoh-connect, --rig-id and the"
    " credentials say where and as whom (defaults: the environment, then --config's"
    " [zenoh] section)."
)

PROGRAM_HELP = """\
program file formats (angles in rad, rates in rad/s, times in s; the payload of
rig/<id>/cmd/program, see rig/telemetry/__init__.py):

  JSON (any name not ending in .toml): a list of items, or {"items": [...]}
    [{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 2.0},
     {"cone": {"theta": 0.1745, "phi_rate": 1.0, "turns": 2}}]

  TOML (.toml): one [[items]] table per item, same fields
    [[items]]
    target = {alpha = 0.1, beta = 0.0}
    dwell_s = 2.0

    [[items]]
    cone = {theta = 0.1745, phi_rate = 1.0, turns = 2}

    [[items]]
    sine = {alpha_amplitude = 0.01, frequency_hz = 2.0, cycles = 5}

    [[items]]
    stepped_sine = {alpha_amplitude = 0.01, frequencies_hz = [1.0, 2.0], measuring_cycles = 5}

    [[items]]
    swept_sine = {alpha_amplitude = 0.005, start_frequency_hz = 0.5, end_frequency_hz = 10.0,
                  duration_s = 30.0, spacing = "logarithmic"}

    [[items]]
    triangle = {alpha_amplitude = 0.02, rate = 0.05, cycles = 3}

    [[items]]
    hold = {alpha = 0.0, beta = 0.0, duration_s = 60.0}

  target: alpha, beta (rad), dwell_s optional (s, default 0); cone: theta (rad),
  phi_rate (rad/s, sign = direction), turns, phi_start optional (rad, default 0);
  sine: alpha_amplitude, beta_amplitude (rad, >= 0, one > 0, default 0), frequency_hz,
  cycles (whole), alpha_offset, beta_offset, alpha_phase, beta_phase optional (rad, 0);
  stepped_sine: frequencies_hz (a list), measuring_cycles, settling_cycles (0), the rest
  as a sine's; swept_sine: start_frequency_hz, end_frequency_hz, duration_s, spacing
  ("linear", or "logarithmic"), the rest as a sine's; triangle: alpha_amplitude,
  beta_amplitude (rad), rate (rad/s), cycles, alpha_offset, beta_offset (rad, 0);
  hold: alpha, beta (rad), duration_s (s).
  Errors name the item counting from 0: program[1].cone.turns is the second item.

"""


LIVE_TEST_TIMEOUT_HELP = (
    "live: wait at most S s to connect, for the state stream and for each reply"
)
"""--timeout of the commands that run tests on a live controller (`rigctl fr`, `step`,
`triangle`, `hold`, `acceptance`): not one reply but a whole test's exchange."""


class CommandFailed(Exception):
    """A one-line message for stderr and the exit status that goes with it."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def add_client_options(
    parser: argparse.ArgumentParser,
    timeout_s: float,
    timeout_help: str = "wait at most S s to connect, and S s for the reply",
    json_help: str = "print the raw JSON (reply, status) instead",
) -> None:
    """The options every client command takes; the help of --timeout and --json
    says what they mean for the command (a reply, a recording, a view)."""
    parser.add_argument(
        "--rig-id",
        default=None,
        metavar="ID",
        help=f"the rig's id, keys rig/<ID>/... (default: ${RIG_ID_ENV}, else [zenoh] rig_id of"
        " --config)",
    )
    parser.add_argument(
        "--zenoh-connect",
        default=None,
        metavar="ENDPOINT",
        help=f"the controller's Zenoh endpoint (default: ${CONNECT_ENV}, else the first"
        " [zenoh] listen endpoint of --config, else its first connect endpoint)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="the rig's config: its [zenoh] section gives the defaults of the rig id, the"
        " endpoint and the credentials (default: the shipped config/rig.toml)",
    )
    parser.set_defaults(client_defaults=True)
    parser.add_argument(
        "--timeout",
        type=SECONDS,
        default=timeout_s,
        metavar="S",
        help=f"{timeout_help} (default: %(default)s)",
    )
    parser.add_argument("--user", default=None, help=f"Zenoh user (default: ${USER_ENV})")
    parser.add_argument(
        "--password", default=None, help=f"Zenoh password (default: ${PASSWORD_ENV})"
    )
    parser.add_argument(
        "--tls-root-ca",
        default=None,
        metavar="FILE",
        help=f"for tls/ endpoints: the CA certificate (PEM) the controller's certificate is"
        f" checked against (default: ${TLS_ROOT_CA_ENV}; none: the public web PKI)",
    )
    parser.add_argument("--json", action="store_true", help=json_help)


def _zenoh_message(exc: BaseException) -> str:
    """The readable part of a zenoh error (they carry Rust debug output and paths)."""
    text = str(exc)
    start = text.find('msg: "')
    if start >= 0:
        end = text.find('"', start + 6)
        text = text[start + 6 : end if end > 0 else None]
    cut = text.find(" at /")
    return (text[:cut] if cut > 0 else text).strip() or type(exc).__name__


def _with_field(reason: str, field: object) -> str:
    """The reason, and the field it is about unless the reason starts with it already."""
    return f"{reason} (field {field})" if field and not reason.startswith(str(field)) else reason


def _fields(values: dict[str, Any]) -> str:
    return ", ".join(f"{k} {_value(v)}" for k, v in values.items())


def _value(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, float):
        return f"{v:g}"
    return json.dumps(v, separators=(",", ":"))


def _clip(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
