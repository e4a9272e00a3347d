"""Opening the CAN bus of `rigctl run --hw` (and of the benchmarks): a python-can bus
from a config string, python-can's own log lines kept while it opens and said once in
the project's words (`open_hardware_bus`); and while the bus runs, kept off the
operator's terminal (`python_can_log_during_run`)."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    # for the checker only: rigctl's start-up (--help, the client commands) must not
    # import python-can, which this module imports where it opens the bus
    import can


class BusOpenError(Exception):
    """The CAN bus did not open: the interface's reason, then what python-can logged
    while it tried (often the real reason: "Kvaser canlib is unavailable." before a
    NameError), on one line."""


@contextlib.contextmanager
def _python_can_records() -> Iterator[list[logging.LogRecord]]:
    """python-can's log records (logger `can` and below) while the block runs, kept
    instead of printed: an interface's driver probe logs at WARNING as it is imported
    (`can.pcan: uptime library not available ...`), which is the operator's business
    only in the project's own words, once."""
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    logger = logging.getLogger("can")
    keep = Keep(logging.WARNING)
    saved = logger.propagate
    logger.addHandler(keep)
    logger.propagate = False
    try:
        yield records
    finally:
        logger.removeHandler(keep)
        logger.propagate = saved


MAX_KINDS_KEPT = 32
"""Distinct python-can messages a run counts one by one; more are counted together."""


class PythonCanLog(logging.Handler):
    """python-can's log records while a run's bus runs (`python_can_log_during_run`).

    python-can's interfaces log per frame (its socketcand client warns "Got
    incomplete message => waiting for more data" whenever a TCP read ends inside a
    line, which is ordinary; others note each send at DEBUG): noise on a 1 kHz loop,
    and written where the status line is drawn. Each record goes to the run's log
    (the root logger's handlers: `rig.console`'s, at WARNING) at the level a
    library's note on the bus fits there: WARNING and below as DEBUG, ERROR and above
    as INFO (a failed bus is the controller's to say, once, as BUS_LINK_LOST), so
    none reaches the terminal at the run's level; and it is counted by kind (logger,
    level, message template), which the run's summary says once (`summary_line`).
    """

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.kinds: dict[tuple[str, str, str], int] = {}
        self.others = 0  # records of kinds beyond MAX_KINDS_KEPT
        self.total = 0

    def handle(self, record: logging.LogRecord) -> bool:  # type: ignore[override]
        # no lock: counting is one thread's at a time in practice (the loop's), and a
        # count lost to a race is harmless; the console's handler has its own rule
        self.emit(record)
        return True

    def emit(self, record: logging.LogRecord) -> None:
        self.total += 1
        kind = (record.name, record.levelname, str(record.msg)[:120])
        kinds = self.kinds
        if kind in kinds:
            kinds[kind] += 1
        elif len(kinds) < MAX_KINDS_KEPT:
            kinds[kind] = 1
        else:
            self.others += 1
        level = logging.INFO if record.levelno >= logging.ERROR else logging.DEBUG
        root = logging.getLogger()
        if root.isEnabledFor(level):  # else no handler of the run's would take it
            demoted = logging.makeLogRecord(record.__dict__)
            demoted.levelno, demoted.levelname = level, logging.getLevelName(level)
            root.handle(demoted)

    def summary_line(self) -> str | None:
        """What python-can logged during the run, one line (None if nothing)."""
        if not self.total:
            return None
        most = sorted(self.kinds.items(), key=lambda item: -item[1])
        parts = [f"{count} x {level} {name}: {text!r}" for (name, level, text), count in most[:3]]
        if len(most) > 3:
            parts.append(f"{len(most) - 3} more kinds")
        if self.others:
            parts.append(f"{self.others} records of further kinds")
        return (
            f"python-can logged {self.total} records during the run (not shown on the"
            f" terminal): {'; '.join(parts)}"
        )


@contextlib.contextmanager
def python_can_log_during_run() -> Iterator[PythonCanLog]:
    """Within the block, python-can's loggers (`can` and below) write through one
    `PythonCanLog` and nowhere else (not propagated: the console's handler never sees
    them at their own level); restored at the end."""
    logger = logging.getLogger("can")
    handler = PythonCanLog()
    saved_propagate, saved_handlers = logger.propagate, list(logger.handlers)
    logger.handlers = [handler]
    logger.propagate = False
    try:
        yield handler
    finally:
        logger.handlers = saved_handlers
        logger.propagate = saved_propagate


def _distinct_messages(records: list[logging.LogRecord]) -> list[str]:
    said: dict[str, None] = {}
    for record in records:
        with contextlib.suppress(Exception):
            said[record.getMessage().strip()] = None
    return [text for text in said if text]


def open_hardware_bus(channel: str, say: Callable[[str], None] | None = None) -> can.BusABC:
    """A python-can bus from `can0`, `socketcand://HOST:PORT/CHANNEL`,
    `canframe://ADDRESS` (the simulator's `struct can_frame` records on HOST:PORT,
    @NAME or /PATH: `rig.canframe.CanframeBus`) or `INTERFACE:CHANNEL`.

    socketcand:// URLs open the project's own client, `rig.socketcand.SocketcandBus`,
    constructed directly (not by its python-can entry point, which an old install may
    lack): python-can's own `socketcand` client is never used, since one malformed line
    poisons its receive buffer for good (issue 11). Raises BusOpenError with the
    interface's own reason and what python-can logged meanwhile if it cannot; when it
    opens, each distinct message python-can logged meanwhile goes to `say` once
    (`python-can: ...`), or nowhere without `say`.
    """
    with _python_can_records() as records:
        try:
            bus = _open_bus(channel)
        except Exception as exc:  # python-can raises many kinds; one line for the operator
            reason = str(exc).strip() or type(exc).__name__
            logged = _distinct_messages(records)
            if logged:
                reason += f" (python-can said: {'; '.join(logged)})"
            raise BusOpenError(reason) from exc
    if say is not None:
        for text in _distinct_messages(records):
            say(f"python-can: {text}")
    return bus


def _open_bus(channel: str) -> can.BusABC:
    import can

    if channel.startswith("socketcand://"):
        rest = channel.removeprefix("socketcand://")
        hostport, _, name = rest.partition("/")
        host, _, port = hostport.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"expected socketcand://HOST:PORT/CHANNEL, got {channel!r}")
        from rig.socketcand import SocketcandBus

        return SocketcandBus(channel=name or "can0", host=host.strip("[]"), port=int(port))
    if channel.startswith("canframe://"):
        from rig.canframe import CanframeBus

        return CanframeBus(channel)
    interface, sep, name = channel.partition(":")
    if not sep:
        interface, name = "socketcan", channel
    if interface == "udp_multicast":
        raise ValueError("the udp_multicast interface is not allowed (loopback-only rule)")
    return can.Bus(interface=interface, channel=name)
