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
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import queue
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rig import telemetry
from rig.cli.usage import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    SECONDS,
    ExitStatus,
    add_command,
)
from rig.config import TLS_PROTOCOLS, endpoint_protocol
from rig.program import ProgramItem

EXIT_REFUSED = EXIT_FAILURE  # the controller said no, or its reply could not be read
EXIT_NO_CONTROLLER = 3

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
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

_POLL_S = 0.01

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
"""What a client command's exit status means (`_guarded` and the commands return them)."""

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
rig/<id>/cmd/program, see rig/telemetry.py):

  JSON (any name not ending in .toml): a list of items, or {"items": [...]}
    [{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 2.0},
     {"cone": {"theta": 0.1745, "phi_rate": 1.0, "turns": 2}}]

  TOML (.toml): one [[items]] table per item, same fields
    [[items]]
    target = {alpha = 0.1, beta = 0.0}
    dwell_s = 2.0

    [[items]]
    cone = {theta = 0.1745, phi_rate = 1.0, turns = 2}

  target: alpha, beta (rad), dwell_s optional (s, default 0); cone: theta (rad),
  phi_rate (rad/s, sign = direction), turns, phi_start optional (rad, default 0).
  Errors name the item counting from 0: program[1].cone.turns is the second item.

"""


class _Fail(Exception):
    """A one-line message for stderr and the exit status that goes with it."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


# --- the parser ---------------------------------------------------------------------


COMMANDS = ("arm", "disarm", "estop", "reset", "target", "program", "status")
"""The commands `register` adds (rigctl's main builds only these for one of them)."""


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
        _add_common(parser, timeout_s)
        parser.set_defaults(handler=_guarded(handler))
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


def _add_common(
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
        f" --config, else {telemetry.DEFAULT_RIG_ID})",
    )
    parser.add_argument(
        "--zenoh-connect",
        default=None,
        metavar="ENDPOINT",
        help=f"the controller's Zenoh endpoint (default: ${CONNECT_ENV}, else the first"
        f" [zenoh] listen endpoint of --config, else {DEFAULT_CONNECT})",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="the rig's config: its [zenoh] section gives the defaults of the rig id, the"
        " endpoint and the credentials (default: config/rig.toml when there is one)",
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


def _guarded(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """The handler with its failures as one line on stderr and an exit status."""
    import functools

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        import zenoh

        problem = apply_client_defaults(args)
        if problem is not None:
            print(f"rigctl: {problem}", file=sys.stderr)
            return EXIT_CONFIG
        try:
            return handler(args)
        except _Fail as exc:
            print(f"rigctl: {exc.message}", file=sys.stderr)
            return exc.code
        except zenoh.ZError as exc:
            print(f"rigctl: {args.command}: zenoh error: {_zenoh_message(exc)}", file=sys.stderr)
            return EXIT_NO_CONTROLLER
        except KeyboardInterrupt:
            print(f"rigctl: {args.command}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except BrokenPipeError:
            # the reader went away (`rigctl status --watch | head`): end quietly, as a
            # filter does (caught here, before the OSError below would say it)
            from rig.rigctl import discard_stdout

            discard_stdout()
            return EXIT_OK
        except OSError as exc:  # a full disk, a file that went away: one line, not a trace
            where = f" {exc.filename}" if exc.filename else ""
            reason = exc.strerror or exc
            print(f"rigctl: {args.command}: I/O error{where}: {reason}", file=sys.stderr)
            return EXIT_REFUSED

    return run


def _zenoh_message(exc: BaseException) -> str:
    """The readable part of a zenoh error (they carry Rust debug output and paths)."""
    text = str(exc)
    start = text.find('msg: "')
    if start >= 0:
        end = text.find('"', start + 6)
        text = text[start + 6 : end if end > 0 else None]
    cut = text.find(" at /")
    return (text[:cut] if cut > 0 else text).strip() or type(exc).__name__


# --- the session --------------------------------------------------------------------


def apply_client_defaults(args: argparse.Namespace, environ: Any = os.environ) -> str | None:
    """Fill what the command line left unset: the rig id, the endpoint, the user and
    password and the TLS CA, from the environment (RIG_ID, RIG_ZENOH_CONNECT,
    RIG_ZENOH_USER / _PASSWORD / _TLS_ROOT_CA), then from the [zenoh] section of
    --config (config/rig.toml when none is named and it exists), then the built-in
    defaults. The error of a config that cannot be read (exit status 1, as for every
    command with --config), or None."""
    from rig.config import DEFAULT_CONFIG_PATH, ConfigError, load_config

    if getattr(args, "client_defaults_applied", False):
        return None
    path = args.config
    if path is None and DEFAULT_CONFIG_PATH.exists():
        path = DEFAULT_CONFIG_PATH
    zenoh = None
    if path is not None:
        try:
            zenoh = load_config(path).zenoh
        except ConfigError as exc:  # as every command with --config says it
            return f"invalid configuration {exc}"
        args.config = path
    if args.rig_id is None:
        args.rig_id = environ.get(RIG_ID_ENV) or (zenoh.rig_id if zenoh else None)
        args.rig_id = args.rig_id or telemetry.DEFAULT_RIG_ID
    if args.zenoh_connect is None:
        endpoint = environ.get(CONNECT_ENV) or (_client_endpoint(zenoh) if zenoh else None)
        args.zenoh_connect = endpoint or DEFAULT_CONNECT
    if zenoh is not None:
        # the config's credentials are the controller's own when it connects out: a
        # client on the same rig uses them unless told otherwise
        unset = args.user is None and args.password is None and USER_ENV not in environ
        if unset and zenoh.user and zenoh.password:
            args.user, args.password = zenoh.user, zenoh.password
        if args.tls_root_ca is None and TLS_ROOT_CA_ENV not in environ:
            args.tls_root_ca = zenoh.tls_root_ca_file or None
    args.client_defaults_applied = True
    return None


def _client_endpoint(zenoh: Any) -> str | None:
    """Where a client on this host reaches the controller of this [zenoh] section: its
    first listen endpoint (a wildcard address made loopback), else its first connect."""
    for endpoint in (*zenoh.listen, *zenoh.connect):
        return endpoint.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")
    return None


def _credentials(args: argparse.Namespace) -> tuple[str | None, str | None]:
    user = args.user if args.user is not None else os.environ.get(USER_ENV) or None
    password = args.password if args.password is not None else os.environ.get(PASSWORD_ENV)
    if (user is None) != (password is None):
        missing = "--password (or $" + PASSWORD_ENV if user else "--user (or $" + USER_ENV
        raise _Fail(EXIT_USAGE, f"{args.command}: a user needs a password: give {missing})")
    return user, password


def _tls_root_ca(args: argparse.Namespace) -> str | None:
    """--tls-root-ca, else $RIG_ZENOH_TLS_ROOT_CA, else None."""
    path = getattr(args, "tls_root_ca", None)
    return path if path is not None else os.environ.get(TLS_ROOT_CA_ENV) or None


def _keys(args: argparse.Namespace) -> telemetry.Keys:
    try:
        return telemetry.keys(args.rig_id)
    except ValueError as exc:
        raise _Fail(EXIT_USAGE, f"{args.command}: --rig-id: {exc}") from None


WATCH_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How a watching session retries its endpoint: zenoh's default backs off to 4 s, so a
controller started after the monitor or recorder would be found up to 4 s late."""


def open_watching_session(
    endpoint: str,
    rig_id: str = telemetry.DEFAULT_RIG_ID,
    user: str | None = None,
    password: str | None = None,
    tls_root_ca: str | None = None,
) -> Any:
    """A Zenoh peer session to `endpoint` for tools that watch (monitor, record):
    open() returns at once, connected or not, and zenoh keeps retrying the endpoint
    in the background, forever, also after the controller went away. tls_root_ca: the
    CA certificate (PEM path) a tls/ endpoint is verified against (`_tls_root_ca`).

    Raises ValueError for a malformed endpoint, rig id, credentials or an unreadable
    CA file, zenoh.ZError if zenoh refuses."""
    import zenoh

    from rig.zenoh_session import ZenohConfig, session_config

    with contextlib.suppress(Exception):
        zenoh.try_init_log_from_env()  # RUST_LOG=debug for a look inside; silent otherwise
    cfg = ZenohConfig(
        rig_id=rig_id,
        mode="peer",
        listen=(),
        connect=(endpoint,),
        user=user,
        password=password,
        tls_root_ca=tls_root_ca,
    )
    conf = session_config(cfg)
    settings = {
        # a peer's defaults, set here because watching depends on them: retry forever
        # (-1), in the background (no exit on failure)
        "connect/timeout_ms": -1,
        "connect/exit_on_failure": False,
        "connect/retry": WATCH_RETRY,
        # and do not wait in open() for scouting or declarations (up to 500 ms)
        "open/return_conditions/connect_scouted": False,
        "open/return_conditions/declares": False,
    }
    for key, value in settings.items():
        with contextlib.suppress(zenoh.ZError):  # older zenoh without the key
            conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


@contextlib.contextmanager
def _connected(args: argparse.Namespace) -> Iterator[Any]:
    """A zenoh.Session connected to --zenoh-connect within --timeout; always closed."""
    import zenoh

    from rig.zenoh_session import ZenohConfig, session_config, wait_connected

    with contextlib.suppress(Exception):
        zenoh.try_init_log_from_env()  # RUST_LOG=debug for a look inside; silent otherwise
    user, password = _credentials(args)
    endpoint = args.zenoh_connect
    try:
        cfg = ZenohConfig(
            rig_id=args.rig_id,
            mode="peer",
            listen=(),
            connect=(endpoint,),
            user=user,
            password=password,
            tls_root_ca=_tls_root_ca(args),
        )
    except ValueError as exc:
        raise _Fail(EXIT_USAGE, f"{args.command}: {exc}") from None
    deadline = time.monotonic() + args.timeout
    try:
        # ValueError: the --tls-root-ca file cannot be read; ZError: a malformed endpoint
        conf = session_config(cfg)
        # A peer's open() otherwise waits for scouting and the first declarations, up
        # to scouting/delay (500 ms) and often all of it; what a command needs, it waits
        # for itself: the connection here, the controller's queryable in _queryable_known.
        for condition in ("connect_scouted", "declares"):
            with contextlib.suppress(zenoh.ZError):
                conf.insert_json5(f"open/return_conditions/{condition}", "false")
        session = zenoh.open(conf)
    except ValueError as exc:
        raise _Fail(EXIT_USAGE, f"{args.command}: {exc}") from None
    except zenoh.ZError as exc:
        raise _Fail(
            EXIT_USAGE, f"cannot open a Zenoh session to {endpoint}: {_zenoh_message(exc)}"
        ) from None
    try:
        if not wait_connected(session, deadline - time.monotonic(), _POLL_S):
            tls = (
                ", or the --tls-root-ca that signed its certificate?"
                if endpoint_protocol(endpoint) in TLS_PROTOCOLS
                else "?"
            )
            raise _Fail(
                EXIT_NO_CONTROLLER,
                f"no controller at {endpoint}: could not connect within {args.timeout:g} s"
                f" (is rigctl run going? wrong --zenoh-connect, or wrong user/password{tls})",
            )
        yield session
    finally:
        with contextlib.suppress(Exception):
            session.close()


# --- commands -----------------------------------------------------------------------


def cmd_arm(args: argparse.Namespace) -> int:
    return _command(args, "arm", b"{}")


def cmd_disarm(args: argparse.Namespace) -> int:
    return _command(args, "disarm", b"{}")


def cmd_estop(args: argparse.Namespace) -> int:
    return _command(args, "estop", b"{}")


def cmd_reset(args: argparse.Namespace) -> int:
    return _command(args, "reset", b"{}")


def cmd_target(args: argparse.Namespace) -> int:
    alpha_deg, beta_deg = args.alpha_deg, args.beta_deg
    # json.dumps writes NaN/Infinity literals, which parse_target refuses by name
    payload = json.dumps({"alpha": math.radians(alpha_deg), "beta": math.radians(beta_deg)})
    parsed = telemetry.parse_target(payload.encode())
    if isinstance(parsed, telemetry.CommandError):
        limit = math.degrees(telemetry.MAX_ANGLE_RAD)
        raise _Fail(
            EXIT_USAGE,
            f"target not sent: {parsed.reason} (--alpha-deg {alpha_deg:g}, --beta-deg"
            f" {beta_deg:g}: each finite and within ±{limit:g} deg)",
        )
    return _command(args, "target", payload.encode())


def read_program_file(path: Path) -> tuple[bytes, list[ProgramItem]]:
    """A program file (.toml: TOML, any other name: JSON) -> (JSON payload, parsed items).

    The payload is what `rigctl program` sends on rig/<id>/cmd/program; the items are
    `rig.program`'s (as `rig.telemetry.parse_program` builds them). Raises ValueError
    naming the file and, for an invalid program, the field.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"program file {path}: cannot read it: {exc.strerror or exc}") from None
    if path.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise ValueError(f"program file {path}: not UTF-8 text ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"program file {path}: not valid TOML: {exc}") from None
        # TOML dates become strings, which parse_program then refuses by field name
        payload = json.dumps(data, default=str).encode()
    else:
        payload = raw  # validated and sent as written
    parsed = telemetry.parse_program(payload)
    if isinstance(parsed, telemetry.CommandError):
        raise ValueError(f"program file {path}: {_with_field(parsed.reason, parsed.field)}")
    return payload, parsed


def load_program_file(path: Path) -> list[ProgramItem] | str:
    """A program file as `rig.program` Target / ConeSweep items (for `rigctl run
    --program`), or the reason it is refused, naming the file and the field."""
    try:
        return read_program_file(Path(path))[1]
    except ValueError as exc:
        return str(exc)


def cmd_program(args: argparse.Namespace) -> int:
    try:
        payload, _ = read_program_file(args.file)
    except ValueError as exc:
        raise _Fail(EXIT_USAGE, f"program not sent: {exc}") from None
    return _command(args, "program", payload)


def _command(args: argparse.Namespace, name: str, payload: bytes) -> int:
    """Send one command query; print its reply; the exit status."""
    key = _keys(args).commands[name]
    with _connected(args) as session:
        deadline = time.monotonic() + args.timeout
        if not _queryable_known(session, key, deadline):
            raise _Fail(EXIT_NO_CONTROLLER, _no_reply(args, key))
        replies = session.get(
            key,
            payload=payload,
            timeout=max(deadline - time.monotonic(), _POLL_S),
            **_query_options(session),
        )
        for reply in replies:
            if reply.ok is not None:
                return _report(args, name, True, reply.ok.payload.to_bytes())
            raw = reply.err.payload.to_bytes()
            if raw == b"Timeout" and str(reply.err.encoding) != "application/json":
                break  # zenoh's own error reply on a timeout, not the controller's
            return _report(args, name, False, raw)
    raise _Fail(EXIT_NO_CONTROLLER, _no_reply(args, key))


def _query_options(session: Any) -> dict[str, Any]:
    """What every get() of ours passes besides the key, the payload and the timeout:
    the JSON encoding, and these two.

    congestion_control DROP: zenoh sends the controller's reply with the query's
    congestion control, so with zenoh's default (BLOCK) a client that stops reading
    would hold a controller's replier for up to 5 s; with DROP the reply is dropped
    instead. source_info: this session's id, so that the controller's rate limit
    counts this session alone (nothing where this zenoh lacks the API).
    """
    import zenoh

    from rig.zenoh_session import query_source_info

    options: dict[str, Any] = {
        "encoding": zenoh.Encoding.APPLICATION_JSON,
        "congestion_control": zenoh.CongestionControl.DROP,
    }
    info = query_source_info(session)
    if info is not None:
        options["source_info"] = info
    return options


def _no_reply(args: argparse.Namespace, key: str) -> str:
    return (
        f"no reply from {key} within {args.timeout:g} s (no controller running with rig id"
        f" {args.rig_id!r}, or this user may not command)"
    )


def _queryable_known(
    session: Any, key: str, deadline: float, give_up: Callable[[], bool] | None = None
) -> bool:
    """Wait until this session knows a queryable on key; False if none by the deadline,
    or as soon as give_up() says so.

    The controller's declarations arrive shortly after the connection: a query sent
    before finds nobody and ends at once with no reply.
    """
    declare = getattr(session, "declare_querier", None)
    if declare is None:  # zenoh < 1.1 has no matching status: query at once
        return True
    querier = declare(key)
    try:
        while not querier.matching_status.matching:
            if time.monotonic() >= deadline or (give_up is not None and give_up()):
                return False
            time.sleep(0.002)
        return True
    finally:
        with contextlib.suppress(Exception):
            querier.undeclare()


def _report(args: argparse.Namespace, name: str, ok_reply: bool, raw: bytes) -> int:
    """Print a controller's reply; EXIT_OK for {"ok": true} on an ok reply."""
    try:
        body = json.loads(raw)
    except (UnicodeDecodeError, ValueError):
        text = raw.decode("utf-8", "replace")
        if ok_reply:
            raise _Fail(EXIT_REFUSED, f"{name}: the reply is not JSON: {_clip(text)}") from None
        raise _Fail(EXIT_REFUSED, f"{name} refused: {_clip(text)}") from None
    if not isinstance(body, dict) or not isinstance(body.get("ok"), bool):
        text = raw.decode("utf-8", "replace")
        raise _Fail(EXIT_REFUSED, f"{name}: not a command reply: {_clip(text)}")
    ok = ok_reply and body["ok"]
    if args.json:
        print(raw.decode("utf-8", "replace"))
        return EXIT_OK if ok else EXIT_REFUSED
    if ok:
        extra = {k: v for k, v in body.items() if k not in ("v", "ok")}
        print(f"{name}: ok" + (f" ({_fields(extra)})" if extra else ""))
        return EXIT_OK
    error = str(body.get("error") or "no reason given")
    error = error.removeprefix(f"{name}: ")  # the service names the command too
    print(f"rigctl: {name} refused: {_with_field(error, body.get('field'))}", file=sys.stderr)
    return EXIT_REFUSED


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


# --- status -------------------------------------------------------------------------


def cmd_status(args: argparse.Namespace) -> int:
    import threading

    import zenoh

    k = _keys(args)
    with _connected(args) as session:
        # The callbacks (zenoh's threads) only record what arrived; this thread prints.
        # A liveliness subscriber with history learns of rig/<id>/alive as soon as the
        # controller's declarations arrive (a liveliness get sent right after connecting
        # may be too early), and later of its withdrawal.
        events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        alive = threading.Event()
        subscribed = threading.Event()  # a status came on the subscription
        put = zenoh.SampleKind.PUT

        def on_status(sample: Any) -> None:
            events.put(("status", sample.payload.to_bytes()))
            subscribed.set()

        def on_token(sample: Any) -> None:
            if sample.kind == put:
                alive.set()
            else:
                alive.clear()
            events.put(("alive", sample.kind == put))

        entities = [
            session.declare_subscriber(k.status, on_status),
            session.liveliness().declare_subscriber(k.alive, on_token, history=True),
        ]  # kept referenced: zenoh undeclares an entity whose Python object is freed
        try:
            deadline = time.monotonic() + args.timeout
            first = _ask_status(session, k, alive, subscribed, deadline)
            return _status(args, k, events, alive, first, deadline)
        finally:
            for entity in entities:
                with contextlib.suppress(Exception):
                    entity.undeclare()


def _ask_status(
    session: Any, k: telemetry.Keys, alive: Any, subscribed: Any, deadline: float
) -> bytes | None:
    """The status from the controller's queryable rig/<id>/status, or None: no such
    queryable (an older controller: none known OLDER_CONTROLLER_GRACE_S after its
    liveliness token, or a status came on the subscription first), no reply by the
    deadline, or an error reply ("no status yet")."""
    seen: list[float] = []

    def older_controller() -> bool:
        if subscribed.is_set():
            return True
        if not alive.is_set():
            return False
        if not seen:
            seen.append(time.monotonic())
        return time.monotonic() - seen[0] >= OLDER_CONTROLLER_GRACE_S

    if not _queryable_known(session, k.status, deadline, older_controller):
        return None
    replies = session.get(
        k.status,
        timeout=max(deadline - time.monotonic(), _POLL_S),
        **_query_options(session),
    )
    for reply in replies:
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        return None  # "no status yet", busy, or zenoh's own timeout: the subscription
    return None


def _status(
    args: argparse.Namespace,
    k: telemetry.Keys,
    events: Any,
    alive: Any,
    first: bytes | None = None,
    deadline: float | None = None,
) -> int:
    """Print the first status (`first`, the queryable's answer, or the next one
    subscribed before the deadline); with --watch, every later one too."""
    if deadline is None:
        deadline = time.monotonic() + args.timeout
    try:
        raw = first if first is not None else _next_status(events, deadline)
    except KeyboardInterrupt:
        if args.watch:
            return EXIT_OK
        raise
    if raw is None:
        if alive.is_set():
            raise _Fail(
                EXIT_NO_CONTROLLER,
                f"status: a controller holds {k.alive}, but no status came on {k.status}"
                f" within {args.timeout:g} s",
            )
        raise _Fail(
            EXIT_NO_CONTROLLER,
            f"status: no controller with rig id {args.rig_id!r} at {args.zenoh_connect}:"
            f" no liveliness token {k.alive} and no status within {args.timeout:g} s"
            " (is rigctl run going? wrong --rig-id?)",
        )
    reported = alive.wait(0.1)  # the token's declaration may trail the first status
    if not reported:
        print(f"rigctl: status: note: no liveliness token {k.alive} seen", file=sys.stderr)
    if not args.watch:
        return _show_status(args, raw)
    try:
        _show_status(args, raw)
        echo = first  # the queried status, published just then, may come subscribed too
        while True:
            try:
                kind, value = events.get(timeout=args.timeout)
            except queue.Empty:
                print(f"rigctl: status: none for {args.timeout:g} s", file=sys.stderr, flush=True)
                continue
            if kind == "status":
                if value != echo:
                    _show_status(args, value)
                echo = None
            elif value != reported:
                reported = value
                change = "is back" if value else "is gone (liveliness token withdrawn)"
                print(f"rigctl: status: the controller {change}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        return EXIT_OK


def _next_status(events: Any, deadline: float) -> bytes | None:
    """The next status payload queued before the deadline (token events skipped)."""
    while True:
        try:
            kind, value = events.get(timeout=max(deadline - time.monotonic(), _POLL_S))
        except queue.Empty:
            return None
        if kind == "status":
            return value
        if time.monotonic() >= deadline:
            return None


def _show_status(args: argparse.Namespace, raw: bytes) -> int:
    """Print one status message; EXIT_REFUSED (and a line on stderr) if it is not JSON."""
    if args.json:
        print(raw.decode("utf-8", "replace"), flush=True)
        return EXIT_OK
    try:
        body = json.loads(raw)
        if not isinstance(body, dict):
            raise ValueError("not an object")
    except (UnicodeDecodeError, ValueError):
        text = _clip(raw.decode("utf-8", "replace"))
        print(f"rigctl: status: not a JSON status message: {text}", file=sys.stderr, flush=True)
        return EXIT_REFUSED
    print(format_status(body, args.rig_id, clock=args.watch), flush=True)
    return EXIT_OK


def format_status(body: dict[str, Any], rig_id: str, clock: bool = False) -> str:
    """A status message (`rig.telemetry.status_payload`) as a few readable lines."""
    body = dict(body)
    body.pop("v", None)
    rig = body.pop("rig_id", rig_id)
    mode = body.pop("mode", "?")
    faults = body.pop("faults", [])
    timing = body.pop("timing", {})
    when = time.strftime("%H:%M:%S ") if clock else ""
    lines = [f"{when}rig {rig}: mode {mode}"]
    if isinstance(faults, list) and faults:
        lines.append(f"  latched faults ({len(faults)}):")
        lines += [f"    {f}" for f in faults]
    elif isinstance(faults, list):
        lines.append("  latched faults: none")
    else:
        lines.append(f"  latched faults: {_value(faults)}")
    if isinstance(timing, dict) and timing:
        lines.append(f"  timing: {_fields(timing)}")
    elif timing:
        lines.append(f"  timing: {_value(timing)}")
    if body:
        lines.append(f"  {_fields(body)}")
    return "\n".join(lines)
