"""`rigctl monitor`: a live terminal view of a running controller, over Zenoh.

Three parts, so that each can be tested alone, each in a module of its own:

- `MonitorFeed` (rig/cli/monitor_feed.py), the thread-safe holder. Zenoh's callbacks
  (its threads) hand it each state sample, status message and liveliness change; it
  keeps only the latest of each plus a few running counts (seq gaps, restarts, the last
  second's receive times).
- `open_link()` (rig/cli/monitor_link.py), the Zenoh side: a peer that listens nowhere,
  multicast scouting off, connects to --zenoh-connect and keeps retrying in the
  background, so the monitor can start before the controller and survive its restart
  on the same port.
- `render(view, now_s, limits)` (rig/cli/monitor_render.py), pure: an immutable
  `MonitorView` snapshot to a rich renderable. The main thread takes a snapshot and
  renders it ~10 times a second.

This module is the command that puts them together.

Exit status: 0 on q / Ctrl-C (--once: once a frame was printed), 1 for an invalid
--config, 2 for a bad option or endpoint, 3 for --once when no controller sent
anything within --timeout, 130 for Ctrl-C before --once printed its frame.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

from rig import telemetry
from rig.cli.client import (
    CREDENTIALS,
    EXIT_CONFIG,
    EXIT_NO_CONTROLLER,
    EXIT_OK,
    EXIT_USAGE,
    STATUS_TIMEOUT_S,
    CommandFailed,
    _credentials,
    _keys,
    _tls_root_ca,
    _zenoh_message,
    add_client_options,
    guard_failures,
)
from rig.cli.common import with_config
from rig.cli.monitor_feed import MonitorFeed, MonitorView
from rig.cli.monitor_link import Link, open_link
from rig.cli.monitor_render import Limits, render, view_json
from rig.cli.usage import EXIT_INTERRUPTED, ExitStatus, Number, add_command
from rig.config import RigConfig

REFRESH_HZ = 10.0

EXIT_STATUS = ExitStatus(
    (
        (EXIT_OK, "q or Ctrl-C (--once: a frame was printed)"),
        (EXIT_CONFIG, "--config is invalid, or the output could not be written"),
        (EXIT_USAGE, "bad option, endpoint or rig id"),
        (
            EXIT_NO_CONTROLLER,
            "--once: no state or status from a controller within --timeout; or zenoh failed",
        ),
        (EXIT_INTERRUPTED, "--once: interrupted (Ctrl-C) before a frame"),
    )
)

NOTES = f"""\
Without a terminal (a pipe, a file) the monitor prints a plain frame every
--interval seconds instead of redrawing one; --json prints one JSON object per
frame (state, status, link) instead.

{CREDENTIALS}"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `monitor` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "monitor",
        help="live view of a running controller: mode, angles, actuators, timing, link",
        description=(
            "A live terminal view of a running controller (rig/<id>/state, status and"
            " alive): mode and latched faults; alpha and beta measured, estimated and"
            " referenced, the tracking error; actuator forces, spools and lengths against"
            " the stroke limits (from --config); loop timing; the link's sample rate, seq"
            " gaps, ages and liveliness. Needs a controller (rigctl run) on Zenoh at"
            " --zenoh-connect: waits for one when none is there yet and follows it"
            " through a restart. q or Ctrl-C quits."
        ),
        exits=EXIT_STATUS,
        notes=NOTES,
    )
    add_client_options(
        parser,
        STATUS_TIMEOUT_S,
        timeout_help="with --once: wait at most S s for a state and a status",
        json_help="print JSON lines (state, status, link) instead of the view",
    )
    parser.add_argument(
        "--once", action="store_true", help="print one frame once a controller sent data; exit"
    )
    parser.add_argument(
        "--interval",
        type=FRAME_INTERVAL,
        default=1.0,
        metavar="S",
        help="without a terminal, or with --json: a frame every S s (default: %(default)s)",
    )
    parser.add_argument(
        "--refresh",
        type=REFRESH_RATE,
        default=REFRESH_HZ,
        metavar="HZ",
        help="redraws per second in a terminal (default: %(default)g; each costs a few ms of CPU)",
    )
    parser.set_defaults(handler=guard_failures(with_config(cmd_monitor)))


REFRESH_RATE = Number("a rate in Hz", at_least=0.1, at_most=50.0)
FRAME_INTERVAL = Number("a number of seconds", at_least=0.05)


def cmd_monitor(args: argparse.Namespace, config: RigConfig) -> int:
    import zenoh

    keys = _keys(args)
    user, password = _credentials(args)
    limits = Limits.from_config(config)
    feed = MonitorFeed(keys.rig_id, args.zenoh_connect)
    try:
        link = open_link(
            args.zenoh_connect,
            feed,
            rig_id=keys.rig_id,
            user=user,
            password=password,
            tls_root_ca=_tls_root_ca(args),
        )
    except (ValueError, zenoh.ZError) as exc:
        message = _zenoh_message(exc) if isinstance(exc, zenoh.ZError) else str(exc)
        raise CommandFailed(
            EXIT_USAGE, f"monitor: cannot open a Zenoh session to {args.zenoh_connect}: {message}"
        ) from None
    with link:
        try:
            if args.once:
                return _once(args, link, limits)
            try:
                if args.json or not sys.stdout.isatty():
                    return _plain(args, link, limits)
                return _live(link, limits, args.refresh)
            except KeyboardInterrupt:
                return EXIT_OK
        except BrokenPipeError:
            # the reader went away (| head): done, and no second error when Python
            # flushes stdout at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_OK


def _once(args: argparse.Namespace, link: Link, limits: Limits) -> int:
    """Wait for a state and a status (or the deadline), print one frame."""
    deadline = time.monotonic() + args.timeout
    while True:
        link.poll_connected()
        view = link.feed.snapshot()
        if view.state is not None and view.status is not None:
            break
        if time.monotonic() >= deadline:
            if view.state is not None or view.status is not None:
                break  # what came, rather than nothing (e.g. a status with samples dropped)
            raise CommandFailed(EXIT_NO_CONTROLLER, _nothing_came(view, args.timeout))
        time.sleep(0.02)
    now = time.monotonic()
    if args.json:
        print(view_json(view, now), flush=True)
    else:
        _console().print(render(view, now, limits))
    return EXIT_OK


def _nothing_came(view: MonitorView, timeout_s: float) -> str:
    """Why --once saw nothing: not connected, no such rig id, or a silent controller."""
    alive = telemetry.keys(view.rig_id).alive
    if not view.connected:
        return (
            f"monitor: no controller at {view.endpoint}: could not connect within"
            f" {timeout_s:g} s (is rigctl run going? wrong --zenoh-connect, or wrong"
            " user/password?)"
        )
    if not view.alive:
        return (
            f"monitor: connected to {view.endpoint}, but no controller with rig id"
            f" {view.rig_id!r} there within {timeout_s:g} s (no {alive} token; wrong --rig-id?)"
        )
    return (
        f"monitor: a controller holds {alive}, but sent no state or status within {timeout_s:g} s"
    )


def _console() -> Any:
    from rich.console import Console

    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            # rich exits with status 1 here; the monitor ends as for Ctrl-C (cmd_monitor)
            self.quiet = True
            raise BrokenPipeError

    # rich assumes 80 columns without a terminal; the view is laid out for 100-120
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 120
    return PipeConsole(width=width)


def _plain(args: argparse.Namespace, link: Link, limits: Limits) -> int:
    """No terminal (or --json): a frame every --interval s, never escape codes."""
    console = None if args.json else _console()
    while True:
        link.poll_connected()
        now = time.monotonic()
        view = link.feed.snapshot()
        if console is None:
            print(view_json(view, now), flush=True)
        else:
            console.print(render(view, now, limits))
            console.print()
            sys.stdout.flush()
        time.sleep(args.interval)


def _live(link: Link, limits: Limits, refresh_hz: float) -> int:
    """The terminal view, redrawn refresh_hz times a second until q or Ctrl-C."""
    import signal

    from rich.live import Live

    console = _console()
    # SIGTERM as Ctrl-C, so the terminal is restored (cbreak mode, cursor) on the way out
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    period = 1.0 / refresh_hz
    next_poll = 0.0
    with (
        _keys_pressed() as key,
        Live(console=console, auto_refresh=False, transient=False, redirect_stderr=False) as live,
    ):
        while True:
            now = time.monotonic()
            if now >= next_poll:  # a call into zenoh: twice a second is plenty
                link.poll_connected()
                next_poll = now + 0.5
            view = link.feed.snapshot()
            live.update(render(view, view.taken_s, limits), refresh=True)
            if "q" in key(max(0.0, period - (time.monotonic() - now))).lower():
                return EXIT_OK


@contextlib.contextmanager
def _keys_pressed() -> Iterator[Callable[[float], str]]:
    """A function waiting up to S s for key presses (what was typed, or ""); stdin in
    cbreak mode meanwhile (Ctrl-C still interrupts). Without a terminal on stdin: a
    sleep."""
    import select

    stdin = sys.stdin
    try:
        import termios
        import tty

        fd = stdin.fileno()
        saved = termios.tcgetattr(fd) if stdin.isatty() else None
    except (ImportError, OSError, ValueError, AttributeError):
        saved = None
    if saved is None:

        def sleep(timeout_s: float) -> str:
            time.sleep(timeout_s)
            return ""

        yield sleep
        return

    def wait(timeout_s: float) -> str:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        return os.read(fd, 64).decode("utf-8", "replace") if ready else ""

    tty.setcbreak(fd)
    try:
        yield wait
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
