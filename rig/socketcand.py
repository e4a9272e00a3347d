"""A socketcand client for python-can that survives what the network and the server do.

`rigctl run --hw socketcand://HOST:PORT/CHANNEL` constructs a :class:`SocketcandBus`
directly; it is also registered as the python-can interface ``rig_socketcand`` (entry
point in pyproject.toml), so that any program opens one with::

    can.Bus(interface="rig_socketcand", host="127.0.0.1", port=PORT, channel="can0")
 It speaks the raw mode of linux-can/socketcand
(``doc/protocol.md``), as python-can 4.6's ``socketcand`` interface does, and replaces
that client in the controller because it:

- drops a malformed line and reports it as one CAN form-error frame in its place (the
  controller counts it as a bus error, a CAN log keeps it), where python-can keeps the
  line in its buffer and raises from every later ``recv()``;
- does no ``select`` when data is waiting, no logging and no string formatting per
  frame: ``recv(timeout=0)`` is one ``recv`` system call for all the kernel holds;
- fails at once and in one line when nothing listens (python-can retries for 10 s
  and logs each try), and logs nothing while connecting;
- reconnects by itself after the link is lost (server restarted, connection reset),
  without a thread and without ever blocking the caller.

The lines themselves (what the server sends, what is malformed) are
`rig.socketcand_lines`'s; this module is the link that carries them.

The link
--------

================ ======================================= ===================================
state            a ``recv``/``send`` call                goes to
================ ======================================= ===================================
up               reads / writes without blocking         down, on EOF or any socket error,
                                                         or 16 KiB of unsent bytes
down             raises ``CanOperationError("link lost:  connecting, when the backoff
                 CAUSE")``, same text every call         delay has passed (never if
                                                         ``reconnect=False``)
connecting       checks the socket with a zero-timeout   handshake when connected; down
                 poll, raises as *down*                  (delay doubled) when refused
handshake        one step per ready socket: ``< hi >``,  up (``reconnects`` + 1); down when
                 ``< open CH >`` -> ``< ok >``,          a reply is wrong or the attempt
                 ``< rawmode >`` -> ``< ok >``           outlasts ``connect_timeout_s``
================ ======================================= ===================================

Frames already decoded are still returned after the link is lost; a partial line is
dropped with the connection. One INFO log line when the link goes down, one when it is
back, nothing per attempt. Not thread-safe: one thread reads and sends (the
controller's loop does both).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import select
import socket
import time
from enum import Enum
from typing import Any, Final, NoReturn

import can

from rig.socketcand_lines import (
    CAN_ERR_PROT,
    CAN_ERR_PROT_FORM,
    MAX_LINE_BYTES,
    Line,
    LineStream,
    decode_line,
    encode_send,
    form_error_frame,
)

__all__ = [
    "CAN_ERR_PROT",
    "CAN_ERR_PROT_FORM",
    "Line",
    "LineStream",
    "SocketcandBus",
    "decode_line",
    "encode_send",
    "form_error_frame",
]

log = logging.getLogger(__name__)

# Unsent bytes beyond this mean the server stopped reading: the link is declared lost.
MAX_PENDING_SEND_BYTES: Final = 16384
_RECV_BYTES: Final = 65536
# Python ignores SIGPIPE, an embedding program may not: a send to a closed peer must
# raise EPIPE, never kill the process.
_SEND_FLAGS: Final = getattr(socket, "MSG_NOSIGNAL", 0)
_CONNECT_PENDING: Final = frozenset({errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY})


# ----------------------------------------------------------------------------- the link


class _Phase(Enum):
    UP = "up"
    DOWN = "down"
    CONNECTING = "connecting"
    HANDSHAKE = "handshake"


class _AttemptFailed(Exception):
    """One connection attempt failed; the text is the reason."""


def _os_reason(code: int | None, exc: OSError | None = None) -> str:
    if code == errno.ECONNREFUSED:
        return "connection refused"
    if code == errno.ECONNRESET:
        return "connection reset by the server"
    if code == errno.EPIPE:
        return "connection broken (the server closed it)"
    text = os.strerror(code) if code else str(exc or "socket error")
    return text[:1].lower() + text[1:]


def _positive(name: str, value: float) -> float:
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"SocketcandBus: {name} must be a finite number > 0, got {value!r}")
    return number


class SocketcandBus(can.BusABC):
    """A python-can bus on a socketcand server, robust to bad lines and lost links.

    :param channel: the CAN interface the server is to open (``< open CHANNEL >``).
    :param host: the server's address (IPv4 or IPv6; resolved once, here).
    :param port: the server's TCP port.
    :param connect_timeout_s: bound on connecting plus the handshake, here and for
        each reconnection attempt.
    :param reconnect: reconnect by itself after the link is lost.
    :param reconnect_initial_s: delay after the first failed reconnection attempt,
        doubled after each further one ...
    :param reconnect_max_s: ... up to this.
    :param kwargs: passed to `can.BusABC` (``can_filters``); python-can's
        ``tcp_tune`` is accepted and ignored (TCP_NODELAY is always set).
    :raises can.CanInitializationError: one line naming host, port and the reason,
        when the server cannot be reached or the handshake fails; nothing is logged.
    :raises ValueError: for an argument out of range, named.
    """

    def __init__(
        self,
        channel: str = "can0",
        host: str = "127.0.0.1",
        port: int = 29536,
        *,
        connect_timeout_s: float = 2.0,
        reconnect: bool = True,
        reconnect_initial_s: float = 0.05,
        reconnect_max_s: float = 1.0,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("tcp_tune", None)
        if (
            not isinstance(channel, str)
            or not channel
            or any(c in channel for c in " <>\t\r\n")
            or not channel.isascii()
        ):
            raise ValueError(
                f"SocketcandBus: channel must be an interface name such as 'can0', got {channel!r}"
            )
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise ValueError(f"SocketcandBus: port must be an integer 1..65535, got {port!r}")
        self._connect_timeout_s = _positive("connect_timeout_s", connect_timeout_s)
        self._reconnect_initial_s = _positive("reconnect_initial_s", reconnect_initial_s)
        self._reconnect_max_s = _positive("reconnect_max_s", reconnect_max_s)
        if self._reconnect_max_s < self._reconnect_initial_s:
            raise ValueError(
                f"SocketcandBus: reconnect_max_s ({reconnect_max_s!r}) must not be less "
                f"than reconnect_initial_s ({reconnect_initial_s!r})"
            )
        self._reconnect = bool(reconnect)
        self.channel = channel
        self._where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        self.channel_info = f"socketcand {self._where} channel {channel}"

        self.link_error: str | None = None
        """Why the link is down (``"socketcand HOST:PORT: CAUSE"``), None while up."""
        self.last_attempt_error: str | None = None
        """Why the last reconnection attempt failed, None once the link is back."""
        self.reconnects = 0
        """Times the link came back after being lost."""
        self.bytes_received = 0
        """Bytes read from the server after the handshakes."""

        self._stream = LineStream(channel)
        self._queue = self._stream.queue
        self._tx = bytearray()  # bytes of lines the kernel did not take yet
        self._sock: socket.socket | None = None
        self._poller = select.poll()
        self._phase = _Phase.DOWN
        self._up = False
        self._lost_text = ""
        self._lost_at = 0.0
        self._backoff_s = self._reconnect_initial_s
        self._next_attempt_at = 0.0
        self._attempt_deadline = 0.0
        self._handshake_rx = b""
        self._handshake_step = 0
        open_line = f"< open {channel} >".encode("ascii")
        # (expected line, what it is called in an error, line sent once it came)
        self._handshake = (
            (b"< hi >", "greeting", open_line),
            (b"< ok >", f"reply to {open_line.decode()}", b"< rawmode >"),
            (b"< ok >", "reply to < rawmode >", None),
        )

        try:
            self._address = self._resolve(host, port)
            self._begin_attempt()
            while not self._progress(self._connect_timeout_s):  # bounded by the attempt's
                pass
        except _AttemptFailed as exc:
            self._close_socket()
            raise can.CanInitializationError(f"socketcand {self._where}: {exc}") from None
        self._went_up()
        super().__init__(channel=channel, **kwargs)

    # ------------------------------------------------------------------ status

    @property
    def malformed_lines(self) -> int:
        """Malformed lines and runs of junk dropped (each was one error frame)."""
        return self._stream.malformed_lines

    @property
    def recent_malformed(self) -> tuple[str, ...]:
        """The last few malformed lines, oldest first, truncated to 80 characters."""
        return tuple(self._stream.recent_malformed)

    @property
    def frames_received(self) -> int:
        """Frames decoded from the server (malformed lines not counted)."""
        return self._stream.frames_received

    @property
    def send_backlog_bytes(self) -> int:
        """Bytes of sent lines the kernel has not taken yet (flushed on the next call)."""
        return len(self._tx)

    # ------------------------------------------------------------ python-can API

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue
        if queue:
            return queue.popleft(), False
        if not self._up:
            self._advance_reconnection()  # raises while the link is still down
            if queue:  # frames that came with the handshake's last reply
                return queue.popleft(), False
        if self._tx:
            self._flush()
        self._read()
        if queue:
            return queue.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        if self._poller.poll(None if timeout is None else timeout * 1000.0):
            self._read()
            if queue:
                return queue.popleft(), False
        # A partial line, or nothing: BusABC.recv calls again with the time left.
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` on the connection; never blocks (``timeout`` is ignored).

        Raises ValueError for a frame socketcand cannot carry, and
        ``can.CanOperationError("link lost: ...")`` while the link is down.
        """
        line = encode_send(msg)
        if not self._up:
            self._advance_reconnection()
        self._tx += line
        self._flush()

    def shutdown(self) -> None:
        """Close the connection; later calls raise ``CanOperationError``."""
        super().shutdown()
        self._reconnect = False
        self._close_socket()
        self._up = False
        self._phase = _Phase.DOWN
        self._stream.reset()
        self._tx.clear()
        self.link_error = f"socketcand {self._where}: bus shut down"
        self._lost_text = f"link lost: {self.link_error}"

    # ------------------------------------------------------------ while up

    def _read(self) -> None:
        """One recv of whatever the kernel holds, decoded into the queue."""
        try:
            data = self._sock.recv(_RECV_BYTES)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lose(_os_reason(exc.errno, exc))
        if not data:
            self._lose("connection closed by the server")
        self.bytes_received += len(data)
        self._stream.feed(data)

    def _flush(self) -> None:
        tx = self._tx
        try:
            sent = self._sock.send(tx, _SEND_FLAGS)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._lose(_os_reason(exc.errno, exc))
        if sent:
            del tx[:sent]
        if len(tx) > MAX_PENDING_SEND_BYTES:
            self._lose(f"server not reading ({len(tx)} bytes unsent)")

    def _lose(self, reason: str) -> NoReturn:
        """Declare the link down and raise the error every call gives while it is."""
        self._close_socket()
        self._up = False
        self._phase = _Phase.DOWN
        self._stream.reset()
        self._tx.clear()
        self.link_error = f"socketcand {self._where}: {reason}"
        self._lost_text = f"link lost: {self.link_error}"
        self._lost_at = time.monotonic()
        self._next_attempt_at = self._lost_at  # the first attempt at once
        self._backoff_s = self._reconnect_initial_s
        if self._reconnect:
            log.info("%s; reconnecting", self._lost_text)
        else:
            log.info("%s; not reconnecting (reconnect=False)", self._lost_text)
        raise can.CanOperationError(self._lost_text)

    # ------------------------------------------------------------ reconnection

    def _advance_reconnection(self) -> None:
        """One non-blocking step towards a new connection; raises unless it is up."""
        if self._phase is _Phase.DOWN:
            if not self._reconnect or time.monotonic() < self._next_attempt_at:
                raise can.CanOperationError(self._lost_text)
            try:
                self._begin_attempt()
            except _AttemptFailed as exc:
                self._attempt_failed(str(exc))
        try:
            up = self._progress(0.0)
        except _AttemptFailed as exc:
            self._attempt_failed(str(exc))
        if not up:
            raise can.CanOperationError(self._lost_text)
        self.reconnects += 1
        self.last_attempt_error = None
        log.info(
            "socketcand %s: link back after %.1f s",
            self._where,
            time.monotonic() - self._lost_at,
        )
        self._went_up()

    def _attempt_failed(self, reason: str) -> NoReturn:
        self._close_socket()
        self._phase = _Phase.DOWN
        self.last_attempt_error = reason
        self._next_attempt_at = time.monotonic() + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2.0, self._reconnect_max_s)
        raise can.CanOperationError(self._lost_text)

    @staticmethod
    def _resolve(host: str, port: int) -> tuple[socket.AddressFamily, tuple[Any, ...]]:
        # Once, here: a name lookup can block, which reconnecting must never do.
        # "localhost" may resolve to ::1 first while servers bind 127.0.0.1.
        name = "127.0.0.1" if host == "localhost" else host
        try:
            family, _, _, _, address = socket.getaddrinfo(name, port, type=socket.SOCK_STREAM)[0]
        except (OSError, UnicodeError) as exc:
            raise _AttemptFailed(f"cannot resolve the host: {exc}") from None
        return family, address

    def _begin_attempt(self) -> None:
        """Start a non-blocking connect; the handshake follows in `_progress`."""
        family, address = self._address
        try:
            sock = socket.socket(family, socket.SOCK_STREAM)
        except OSError as exc:
            raise _AttemptFailed(f"cannot create a socket: {_os_reason(exc.errno, exc)}") from None
        self._sock = sock
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            code = sock.connect_ex(address)
        except OSError as exc:
            raise _AttemptFailed(_os_reason(exc.errno, exc)) from None
        self._poller = select.poll()
        self._poller.register(sock, select.POLLOUT)
        self._stream.reset()
        self._tx.clear()
        self._handshake_rx = b""
        self._handshake_step = 0
        self._attempt_deadline = time.monotonic() + self._connect_timeout_s
        if code == 0:
            self._phase = _Phase.HANDSHAKE
        elif code in _CONNECT_PENDING:
            self._phase = _Phase.CONNECTING
        else:
            raise _AttemptFailed(_os_reason(code))

    def _ready(self, wait_s: float, what: str) -> bool:
        """Whether the socket is ready for the registered events within wait_s;
        _AttemptFailed once the attempt has outlasted its bound."""
        wait_s = min(wait_s, max(self._attempt_deadline - time.monotonic(), 0.0))
        if self._poller.poll(wait_s * 1000.0):
            return True
        if time.monotonic() >= self._attempt_deadline:
            raise _AttemptFailed(f"no {what} within {self._connect_timeout_s:g} s")
        return False

    def _progress(self, wait_s: float) -> bool:
        """Advance connect and handshake as far as the socket allows, waiting at most
        wait_s for each step; True when the handshake is complete."""
        sock = self._sock
        assert sock is not None
        if self._phase is _Phase.CONNECTING:
            if not self._ready(wait_s, "connection"):
                return False
            code = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if code:
                raise _AttemptFailed(_os_reason(code))
            self._phase = _Phase.HANDSHAKE
        handshake = self._handshake
        while True:
            what = handshake[self._handshake_step][1]
            if self._tx:
                self._handshake_send(b"")
            self._poller.modify(sock, select.POLLIN | (select.POLLOUT if self._tx else 0))
            if not self._ready(wait_s, what):
                return False
            if self._tx:
                self._handshake_send(b"")
            try:
                data = sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                raise _AttemptFailed(_os_reason(exc.errno, exc)) from None
            if not data:
                raise _AttemptFailed("connection closed by the server during the handshake")
            rx = self._handshake_rx + data
            while True:
                expected, what, then_send = handshake[self._handshake_step]
                end = rx.find(b">")
                if end < 0:
                    if len(rx) > MAX_LINE_BYTES:
                        shown = rx[:80].decode("ascii", "backslashreplace")
                        raise _AttemptFailed(f"no {what} within {MAX_LINE_BYTES} bytes: {shown!r}")
                    break
                line, rx = rx[: end + 1], rx[end + 1 :]
                if line != expected:
                    shown = line[:80].decode("ascii", "backslashreplace")
                    raise _AttemptFailed(f"expected {expected.decode()} as {what}, got {shown!r}")
                self._handshake_step += 1
                if then_send is None:
                    # Frames may follow the last < ok > in the same read: keep them.
                    self._handshake_rx = b""
                    self._phase = _Phase.UP
                    if rx:
                        self.bytes_received += len(rx)
                        self._stream.feed(rx)
                    return True
                self._handshake_send(then_send)
            self._handshake_rx = rx

    def _handshake_send(self, line: bytes) -> None:
        tx = self._tx
        tx += line
        try:
            sent = self._sock.send(tx, _SEND_FLAGS)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            raise _AttemptFailed(_os_reason(exc.errno, exc)) from None
        del tx[:sent]

    def _went_up(self) -> None:
        self._phase = _Phase.UP
        self._up = True
        self.link_error = None
        self._lost_text = ""
        self._backoff_s = self._reconnect_initial_s
        self._poller.modify(self._sock, select.POLLIN)  # type: ignore[arg-type]

    def _close_socket(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._poller.unregister(sock)
            sock.close()
