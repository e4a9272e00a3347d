"""`rigctl status`: the controller's status asked of its queryable, else waited for on
its subscription (`--watch`: every one), printed as a few lines (`format_status`) or
as JSON."""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import sys
import time
from typing import Any

from rig import telemetry
from rig.cli.client.common import (
    EXIT_NO_CONTROLLER,
    EXIT_REFUSED,
    OLDER_CONTROLLER_GRACE_S,
    POLL_S,
    CommandFailed,
    _clip,
    _fields,
    _value,
)
from rig.cli.client.session import (
    _connected,
    _keys,
    query_options,
    queryable_known,
)
from rig.cli.usage import (
    EXIT_OK,
)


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

    if not queryable_known(session, k.status, deadline, older_controller):
        return None
    replies = session.get(
        k.status,
        timeout=max(deadline - time.monotonic(), POLL_S),
        **query_options(session),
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
            raise CommandFailed(
                EXIT_NO_CONTROLLER,
                f"status: a controller holds {k.alive}, but no status came on {k.status}"
                f" within {args.timeout:g} s",
            )
        raise CommandFailed(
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
            kind, value = events.get(timeout=max(deadline - time.monotonic(), POLL_S))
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
