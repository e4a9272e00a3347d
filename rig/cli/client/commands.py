"""The command group that asks the controller to act: `arm`, `disarm`, `estop`, `reset`,
`target`, `program` (a program file read and checked here first), each one query, its
reply printed (`_report`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

from rig import telemetry
from rig.cli.client.common import (
    EXIT_NO_CONTROLLER,
    EXIT_REFUSED,
    POLL_S,
    CommandFailed,
    _clip,
    _fields,
    _with_field,
)
from rig.cli.client.session import (
    _connected,
    _keys,
    no_reply_line,
    query_options,
    queryable_known,
)
from rig.cli.usage import (
    EXIT_OK,
    EXIT_USAGE,
)
from rig.program import ProgramItem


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
        raise CommandFailed(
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
    """A program file as `rig.program` Target / ConeSweep / Sine items (for `rigctl run
    --program`), or the reason it is refused, naming the file and the field."""
    try:
        return read_program_file(Path(path))[1]
    except ValueError as exc:
        return str(exc)


def cmd_program(args: argparse.Namespace) -> int:
    try:
        payload, _ = read_program_file(args.file)
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"program not sent: {exc}") from None
    return _command(args, "program", payload)


def _command(args: argparse.Namespace, name: str, payload: bytes) -> int:
    """Send one command query; print its reply; the exit status."""
    key = _keys(args).commands[name]
    with _connected(args) as session:
        deadline = time.monotonic() + args.timeout
        if not queryable_known(session, key, deadline):
            raise CommandFailed(EXIT_NO_CONTROLLER, no_reply_line(args, key))
        replies = session.get(
            key,
            payload=payload,
            timeout=max(deadline - time.monotonic(), POLL_S),
            **query_options(session),
        )
        for reply in replies:
            if reply.ok is not None:
                return _report(args, name, True, reply.ok.payload.to_bytes())
            raw = reply.err.payload.to_bytes()
            if raw == b"Timeout" and str(reply.err.encoding) != "application/json":
                break  # zenoh's own error reply on a timeout, not the controller's
            return _report(args, name, False, raw)
    raise CommandFailed(EXIT_NO_CONTROLLER, no_reply_line(args, key))


def _report(args: argparse.Namespace, name: str, ok_reply: bool, raw: bytes) -> int:
    """Print a controller's reply; EXIT_OK for {"ok": true} on an ok reply."""
    try:
        body = json.loads(raw)
    except (UnicodeDecodeError, ValueError):
        text = raw.decode("utf-8", "replace")
        if ok_reply:
            raise CommandFailed(
                EXIT_REFUSED, f"{name}: the reply is not JSON: {_clip(text)}"
            ) from None
        raise CommandFailed(EXIT_REFUSED, f"{name} refused: {_clip(text)}") from None
    if not isinstance(body, dict) or not isinstance(body.get("ok"), bool):
        text = raw.decode("utf-8", "replace")
        raise CommandFailed(EXIT_REFUSED, f"{name}: not a command reply: {_clip(text)}")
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
