"""Opening the CAN bus of `rigctl run --hw`: python-can's own log lines never reach the
operator's terminal raw; what matters comes once, in the project's words.

- an interface whose driver is missing logs why at WARNING and then fails with another
  reason (python-can's kvaser: "Kvaser canlib is unavailable.", then a NameError): the
  one error line carries both;
- an interface that opens after logging a note (python-can's pcan: "uptime library not
  available ...") says the note once, prefixed `python-can:`, however often it was logged;
- nothing of it is printed by python-can's logger itself (the root logger sees nothing);
- the hint after a SocketCAN failure names the kernel module when the kernel has no
  SocketCAN (the rest of the hint: tests/test_can_info.py).

The interfaces here are stand-ins registered in python-can's BACKENDS table: the
mechanism is python-can's own (an interface name in a config string).
"""

from __future__ import annotations

import errno
import logging
from typing import Any

import can
import pytest

from rig.cli.bus_open import BusOpenError, open_hardware_bus
from rig.cli.can_info import open_hint

LOG = logging.getLogger("can.standin")


class _StandIn(can.BusABC):
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


class DriverMissingBus(_StandIn):
    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        LOG.warning("Stand-in canlib is unavailable.")
        raise NameError("name 'canGetNumberOfChannels' is not defined")


class NotingBus(_StandIn):
    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        for _ in range(3):
            LOG.warning("uptime library not available, timestamps are relative to boot time")
        LOG.info("an info line nobody needs")
        super().__init__(channel=channel)


@pytest.fixture
def standins(monkeypatch):
    backends = dict(can.interfaces.BACKENDS)
    backends["standin_missing"] = (__name__, "DriverMissingBus")
    backends["standin_noting"] = (__name__, "NotingBus")
    monkeypatch.setattr(can.interfaces, "BACKENDS", backends)
    monkeypatch.setattr(can.interface, "BACKENDS", backends)
    # python-can checks the name against the table's keys as it was at import
    monkeypatch.setattr(can.util, "VALID_INTERFACES", frozenset(backends))


class _Seen(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture
def root_sees():
    seen = _Seen()
    root = logging.getLogger()
    root.addHandler(seen)
    try:
        yield seen.records
    finally:
        root.removeHandler(seen)


def test_a_missing_driver_is_one_error_naming_what_python_can_logged(standins, root_sees):
    with pytest.raises(BusOpenError) as info:
        open_hardware_bus("standin_missing:0")
    assert str(info.value) == (
        "name 'canGetNumberOfChannels' is not defined"
        " (python-can said: Stand-in canlib is unavailable.)"
    )
    assert [r for r in root_sees if r.name.startswith("can")] == []


def test_a_note_while_opening_is_said_once_in_the_projects_words(standins, root_sees):
    said: list[str] = []
    bus = open_hardware_bus("standin_noting:0", say=said.append)
    try:
        assert said == [
            "python-can: uptime library not available, timestamps are relative to boot time"
        ]
    finally:
        bus.shutdown()
    assert [r for r in root_sees if r.name.startswith("can")] == []
    # after the open, python-can's logger propagates again as before
    LOG.warning("later")
    assert [r.getMessage() for r in root_sees if r.name.startswith("can")] == ["later"]


def test_without_say_the_notes_go_nowhere(standins, root_sees):
    open_hardware_bus("standin_noting:0").shutdown()
    assert [r for r in root_sees if r.name.startswith("can")] == []


def test_an_unknown_interface_and_udp_multicast_are_refused_by_name():
    with pytest.raises(BusOpenError, match="nosuch"):
        open_hardware_bus("nosuch:0")
    with pytest.raises(BusOpenError, match="udp_multicast interface is not allowed"):
        open_hardware_bus("udp_multicast:239.0.0.1")


def _failure(code: int) -> BusOpenError:
    error = BusOpenError("boom")
    error.__cause__ = OSError(code, "x")
    return error


def test_a_kernel_without_socketcan_is_named_in_the_hint():
    """python-can's socketcan bus fails with EAFNOSUPPORT (errno 97) where the kernel has
    no CAN at all: no interface set-up can help then, and the hint says so."""
    missing = open_hint("can0", 1.0e6, _failure(errno.EAFNOSUPPORT))
    assert missing.startswith("this kernel has no SocketCAN: modprobe can_raw, then check")
    assert missing.endswith(open_hint("can0", 1.0e6))  # the interface's set-up follows
    assert "type vcan" in open_hint("vcan0", 1.0e6, _failure(errno.EAFNOSUPPORT))
    assert "bitrate" in open_hint("can0", 1.0e6, _failure(errno.ENODEV))
