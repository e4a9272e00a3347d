"""The simulator's bus as a stream of Linux `struct can_frame` records on a loopback TCP
port or a Unix socket, for `rig.canframe.CanframeBus` (`rigctl run --sim`'s
transport): `CanframeServer`.

It serves beside the socketcand server (`plant_sim.socketcand`), which third-party
clients keep using, and is built the same way, without its text: a non-blocking
listener and clients on one selector, served by `poll` from the plant's own loop (no
thread: two Python threads in one process hand the GIL to each other); the plant's
frames written straight into each client's socket by `send_many` (one write per
client for all of them), what the kernel does not take kept in a small bounded buffer
flushed when the socket is writable, whole records dropped and counted beyond it, so a
slow client never stalls the plant and its stream stays whole. A shared bus: what a
client sends reaches the plant and every other client of this server (never itself,
as on SocketCAN). The stream has no greeting and no times: a frame from a client is
stamped with the wall clock when it is read.

A client's record with a ``len`` over 8 is no classic frame: it is dropped and counted
(``records_rejected``), as socketcand drops a malformed ``< send >``.
"""

from __future__ import annotations

import collections
import contextlib
import os
import selectors
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import Final

import can

from plant_sim.socketcand import DEFAULT_CHANNEL, check_host
from rig.canframe import FRAME, Endpoint, decode_record, encode_record

__all__ = ["CanframeServer", "CanframeStats"]

_RECORD: Final = FRAME.size
_RECV_CHUNK: Final = 65536


@dataclass(frozen=True, slots=True)
class CanframeStats:
    """A snapshot of a server's counters since it started (copies: a frame sent to
    three clients adds three to ``frames_out``)."""

    clients_connected: int
    clients_accepted: int
    frames_in: int
    """Frames received from clients."""
    frames_out: int
    """Frame copies written to a client socket or buffered for it."""
    frames_dropped: int
    """Frame copies dropped because a client did not read fast enough."""
    records_rejected: int
    """Client records that are no classic frame (``len`` over 8)."""


class _Client:
    __slots__ = ("addr", "out", "rx", "sock")

    def __init__(self, sock: socket.socket, addr: object) -> None:
        self.sock = sock
        self.addr = addr
        self.rx = b""  # a record cut short by the last read
        self.out = bytearray()  # bytes the kernel did not take yet, whole records


class CanframeServer:
    """Serves the plant's bus as `struct can_frame` records on a loopback TCP port or a
    Unix socket.

    Binds in the constructor (:attr:`port` is valid with ``port=0``); the owner calls
    :meth:`poll` from its loop (it accepts, reads and flushes), :meth:`receive_pending`
    for the clients' frames and :meth:`send_many` for the plant's; none blocks.

    :param host: a loopback address (``allow_non_loopback`` to bind elsewhere).
    :param port: TCP port; 0 picks a free one.
    :param path: serve on this Unix socket instead (`rig.canframe.Endpoint`: a file's
        path, removed at close, or ``@NAME``, a Linux abstract name; ``@`` picks one).
    :param max_pending_bytes: per-client bytes kept when its kernel buffer is full.
    :param inbound_limit: frames :meth:`receive_pending` may have waiting; beyond,
        the oldest are dropped.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        path: str | None = None,
        allow_non_loopback: bool = False,
        max_pending_bytes: int = 16384,
        inbound_limit: int = 65536,
        backlog: int = 8,
    ) -> None:
        if path is not None:
            wanted = Endpoint(path=path)
            family, address = wanted.family, wanted.address
        else:
            family, host_address = check_host(host, allow_non_loopback)
            address = (host_address, port)
        self._max_pending = int(max_pending_bytes) - int(max_pending_bytes) % _RECORD
        self._inbound: collections.deque[can.Message] = collections.deque(maxlen=inbound_limit)
        self._listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind(address)
            self._listener.listen(backlog)
            self._listener.setblocking(False)
        except BaseException:
            self._listener.close()
            raise
        bound = self._listener.getsockname()
        self.endpoint: Endpoint = (
            Endpoint.from_socket_name(bound)
            if family == socket.AF_UNIX
            else Endpoint(host=str(bound[0]), port=int(bound[1]))
        )
        """Where it listens (what a channel string names after ``canframe://``)."""
        self.host: str = self.endpoint.host  # TCP: the bound address ("" on a Unix socket)
        self.port: int = self.endpoint.port  # TCP: the bound port (0 on a Unix socket)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._clients: dict[socket.socket, _Client] = {}
        self._accepted = 0
        self._frames_in = 0
        self._frames_out = 0
        self._frames_dropped = 0
        self._rejected = 0
        self._closed = False

    # ------------------------------------------------------------------ plant API

    @property
    def serving(self) -> bool:
        """Whether a client is connected (else `send_many` has nobody to write to)."""
        return bool(self._clients)

    def receive_pending(self) -> list[can.Message]:
        """Frames clients sent since the last call, oldest first; never blocks."""
        inbound = self._inbound
        return [inbound.popleft() for _ in range(len(inbound))]

    def send_many(self, msgs: Iterable[can.Message]) -> None:
        """The plant's frames to every client, in order, one write each; never blocks.
        All are encoded first: on ValueError (no classic frame) none is sent."""
        blob = b"".join([encode_record(msg) for msg in msgs])
        if blob and self._clients:
            self._broadcast(blob, exclude=None)

    def send(self, msg: can.Message) -> None:
        self.send_many((msg,))

    def poll(self, timeout_s: float) -> None:
        """Serve the sockets once: wait up to timeout_s for I/O, then handle it."""
        for key, mask in self._selector.select(timeout=max(timeout_s, 0.0)):
            sock = key.fileobj
            if sock is self._listener:
                self._accept()
                continue
            client = self._clients.get(sock)  # type: ignore[call-overload]
            if client is None:
                continue
            if mask & selectors.EVENT_WRITE:
                self._flush(client)
            if mask & selectors.EVENT_READ and client.sock in self._clients:
                self._read(client)

    def fileno(self) -> int:
        """A descriptor readable when `poll` has something to do (its selector's, on
        Linux), so that one wait can cover several servers."""
        return self._selector.fileno()

    def stats(self) -> CanframeStats:
        return CanframeStats(
            clients_connected=len(self._clients),
            clients_accepted=self._accepted,
            frames_in=self._frames_in,
            frames_out=self._frames_out,
            frames_dropped=self._frames_dropped,
            records_rejected=self._rejected,
        )

    def close(self) -> None:
        """Close every socket; idempotent."""
        if self._closed:
            return
        self._closed = True
        for client in list(self._clients.values()):
            self._drop(client)
        with contextlib.suppress(OSError):
            self._listener.close()
        if self.endpoint.is_unix and not self.endpoint.path.startswith("@"):
            with contextlib.suppress(OSError):
                os.unlink(self.endpoint.path)  # (an abstract name goes with its socket)
        with contextlib.suppress(OSError):
            self._selector.close()

    def __enter__(self) -> CanframeServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ the sockets

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. EMFILE: keep serving the clients there are
                return
            try:
                sock.setblocking(False)
                if not self.endpoint.is_unix:
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._selector.register(sock, selectors.EVENT_READ, None)
            except OSError:
                sock.close()
                continue
            self._clients[sock] = _Client(sock, addr)
            self._accepted += 1

    def _broadcast(self, blob: bytes, exclude: _Client | None) -> None:
        frames = len(blob) // _RECORD
        for client in list(self._clients.values()):
            if client is exclude:
                continue
            if client.out:  # behind already: after what waits, as far as it fits
                room = self._max_pending - len(client.out)
                taken = max(0, min(len(blob), room - room % _RECORD))
                client.out += blob[:taken]
                self._frames_out += taken // _RECORD
                self._frames_dropped += frames - taken // _RECORD
                continue
            try:
                sent = client.sock.send(blob)
            except BlockingIOError:
                sent = 0
            except OSError:
                self._drop(client)
                continue
            rest = len(blob) - sent
            if rest:
                # a record sent in part must be finished, whatever the limit: the
                # stream would be cut otherwise; whole ones beyond the limit dropped
                cut = rest % _RECORD
                whole = rest - cut
                room = max(0, self._max_pending - cut)
                kept = min(whole, room - room % _RECORD)
                client.out += blob[sent : sent + cut + kept]
                self._frames_dropped += (whole - kept) // _RECORD
                self._frames_out += frames - (whole - kept) // _RECORD
                self._selector.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE)
            else:
                self._frames_out += frames

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.out)
        except BlockingIOError:
            return
        except OSError:
            self._drop(client)
            return
        del client.out[:sent]
        if not client.out:
            self._selector.modify(client.sock, selectors.EVENT_READ)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(_RECV_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client)
            return
        if not data:
            self._drop(client)
            return
        if client.rx:
            data = client.rx + data
        whole = len(data) - len(data) % _RECORD
        client.rx = data[whole:]
        if not whole:
            return
        now = time.time()
        inbound = self._inbound
        relay = len(self._clients) > 1  # the shared bus: to the other clients too
        relayed = []
        for can_id, length, payload in FRAME.iter_unpack(memoryview(data)[:whole]):
            if length > 8:
                self._rejected += 1
                continue
            inbound.append(decode_record(can_id, length, payload, now, DEFAULT_CHANNEL))
            self._frames_in += 1
            if relay:
                relayed.append(FRAME.pack(can_id, length, payload))
        if relayed:
            self._broadcast(b"".join(relayed), exclude=client)

    def _drop(self, client: _Client) -> None:
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._selector.unregister(client.sock)
        with contextlib.suppress(OSError):
            client.sock.close()
        self._clients.pop(client.sock, None)
