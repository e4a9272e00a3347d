"""Opening the CAN bus of `rigctl run --hw` (and of the benchmarks): a python-can bus
from a config string, python-can's own log lines kept while it opens and said once in
the project's words (`open_hardware_bus`)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    # for the checker only: rigctl's start-up (--help, the client commands) must not
    # import python-can, which this module imports where it opens the bus
    import logging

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
    import logging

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
