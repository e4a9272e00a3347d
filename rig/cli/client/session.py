"""The shared Zenoh request code: the client's session (its defaults from the config and
the environment, credentials, TLS, `_connected`, `open_watching_session`) and the
query's plumbing (`query_options`, `queryable_known`, `no_reply_line`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

from rig import telemetry
from rig.cli.client.common import (
    CONNECT_ENV,
    EXIT_CONFIG,
    EXIT_NO_CONTROLLER,
    EXIT_REFUSED,
    PASSWORD_ENV,
    POLL_S,
    RIG_ID_ENV,
    TLS_ROOT_CA_ENV,
    USER_ENV,
    CommandFailed,
    _zenoh_message,
)
from rig.cli.usage import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
)
from rig.config import TLS_PROTOCOLS, endpoint_protocol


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
    # the settings come from one place, the config file (the shipped one unless
    # --config names another): no value of its is repeated in code
    path = args.config if args.config is not None else DEFAULT_CONFIG_PATH
    try:
        zenoh = load_config(path).zenoh
    except ConfigError as exc:  # as every command with --config says it
        return f"invalid configuration {exc}"
    args.config = path
    if args.rig_id is None:
        args.rig_id = environ.get(RIG_ID_ENV) or zenoh.rig_id
    if args.zenoh_connect is None:
        args.zenoh_connect = environ.get(CONNECT_ENV) or _client_endpoint(zenoh)
        if args.zenoh_connect is None:
            return (
                f"{path}: [zenoh] has no listen or connect endpoint to reach the controller"
                f" on: give --zenoh-connect ENDPOINT (or ${CONNECT_ENV})"
            )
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
        raise CommandFailed(EXIT_USAGE, f"{args.command}: a user needs a password: give {missing})")
    return user, password


def _tls_root_ca(args: argparse.Namespace) -> str | None:
    """--tls-root-ca, else $RIG_ZENOH_TLS_ROOT_CA, else None."""
    path = getattr(args, "tls_root_ca", None)
    return path if path is not None else os.environ.get(TLS_ROOT_CA_ENV) or None


def _keys(args: argparse.Namespace) -> telemetry.Keys:
    try:
        return telemetry.keys(args.rig_id)
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"{args.command}: --rig-id: {exc}") from None


WATCH_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How a watching session retries its endpoint: zenoh's default backs off to 4 s, so a
controller started after the monitor or recorder would be found up to 4 s late."""


def open_watching_session(
    endpoint: str,
    rig_id: str,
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
        raise CommandFailed(EXIT_USAGE, f"{args.command}: {exc}") from None
    deadline = time.monotonic() + args.timeout
    try:
        # ValueError: the --tls-root-ca file cannot be read; ZError: a malformed endpoint
        conf = session_config(cfg)
        # A peer's open() otherwise waits for scouting and the first declarations, up
        # to scouting/delay (500 ms) and often all of it; what a command needs, it waits
        # for itself: the connection here, the controller's queryable in queryable_known.
        for condition in ("connect_scouted", "declares"):
            with contextlib.suppress(zenoh.ZError):
                conf.insert_json5(f"open/return_conditions/{condition}", "false")
        session = zenoh.open(conf)
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"{args.command}: {exc}") from None
    except zenoh.ZError as exc:
        raise CommandFailed(
            EXIT_USAGE, f"cannot open a Zenoh session to {endpoint}: {_zenoh_message(exc)}"
        ) from None
    try:
        if not wait_connected(session, deadline - time.monotonic(), POLL_S):
            tls = (
                ", or the --tls-root-ca that signed its certificate?"
                if endpoint_protocol(endpoint) in TLS_PROTOCOLS
                else "?"
            )
            raise CommandFailed(
                EXIT_NO_CONTROLLER,
                f"no controller at {endpoint}: could not connect within {args.timeout:g} s"
                f" (is rigctl run going? wrong --zenoh-connect, or wrong user/password{tls})",
            )
        yield session
    finally:
        with contextlib.suppress(Exception):
            session.close()


def query_options(session: Any) -> dict[str, Any]:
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


def no_reply_line(args: argparse.Namespace, key: str) -> str:
    return (
        f"no reply from {key} within {args.timeout:g} s (no controller running with rig id"
        f" {args.rig_id!r}, or this user may not command)"
    )


def queryable_known(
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


def guard_failures(
    handler: Callable[[argparse.Namespace], int],
) -> Callable[[argparse.Namespace], int]:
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
        except CommandFailed as exc:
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
