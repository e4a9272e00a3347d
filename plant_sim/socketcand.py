"""A socketcand-protocol server, so the plant simulator looks like a remote CAN bus.

One thing at this size: `SocketcandServer`, whose command handling, direct writes from
the plant's thread and selector loop share each client's lock, buffers and state; the
lines it reads and writes are `plant_sim.socketcand_lines`', the benchmark
`rig.cli.bench_socketcand`.

``rigctl sim --listen 127.0.0.1:PORT`` runs the plant in its own process and serves
the ASCII protocol of linux-can/socketcand (``doc/protocol.md``) on loopback. Any
socketcand client, in particular python-can's ``socketcand`` interface::

    can.Bus(interface="socketcand", host="127.0.0.1", port=PORT, channel="can0",
            tcp_tune=True)

connects to it exactly as to a socketcand daemon in front of a real ``can0``. The
plant side is a shared bus: what the plant sends reaches every client in raw mode,
what a client sends reaches the plant and every *other* client in raw mode (as on
SocketCAN, where a ``CAN_RAW`` socket does not receive its own frames).

Supported
---------
- Greeting ``< hi >`` on connect.
- ``< open NAME >`` with any channel name (``can0`` is what ``rigctl`` advertises);
  the name becomes the ``channel`` of the frames that client sends. Re-opening
  another bus in the same connection is not supported (socketcand does not allow
  it either).
- Bus configuration in the NO_BUS state (``< can0 B ... >`` bit timing,
  ``< can0 C ... >`` control modes) is answered ``< ok >`` and ignored: the bus is
  simulated and has no bit timing.
- ``< rawmode >`` and back with ``< bcmmode >``; ``< ok >`` replies as socketcand.
- ``< send ID DLC B0 .. Bn >`` (classic CAN, DLC 0..8, bytes as 1-2 hex digits), in
  raw and in BCM mode. As in socketcand, an ID written with exactly 8 hex digits is
  an extended (29-bit) ID, anything shorter a standard (11-bit) one.
- ``< sendrtr ID DLC >`` (remote request frames), delivered to the plant.
- ``< echo >`` in every state, answered with ``< echo >``.
- Frames to clients in socketcand's raw-mode format ``< frame ID SEC.USEC DATA >``
  (ID as ``%03X`` or ``%08X``, data as contiguous uppercase hex, the timestamp is
  the wall clock when the frame was put on the bus).
- Error frames from the plant (``can.Message(is_error_frame=True)``, e.g. fault
  injection) as socketcand's ``< error CLASS SEC.USEC >``, with CLASS the error
  class bits of the ID; python-can turns this back into an error frame.
- Remote frames from the plant as ``< rtr ID SEC.USEC DLC >`` (``protocol.md``);
  note that python-can 4.6 cannot parse these and discards them with a warning.

Not supported
-------------
- BCM mode's own commands (``add``, ``update``, ``delete``, ``filter``,
  ``muxfilter``, ``subscribe``, ``unsubscribe``): answered
  ``< error bcm commands not supported >``. After ``< open >`` a client is in BCM
  mode as in socketcand, may ``send``, but receives no frames until ``< rawmode >``.
- CONTROL mode (``< controlmode >``, ``< statistics ... >``) and ISO-TP mode
  (``< isotpmode >``, ``isotpconf``, ``sendpdu``): answered with ``< error ... >``.
  Statistics are available to the plant process through :meth:`SocketcandServer.stats`.
- CAN FD: ``< fdsend >`` is answered ``< error CAN FD not supported >``; the plant
  cannot send FD frames (:meth:`SocketcandServer.send` raises ``ValueError``), so
  ``< fdframe >`` is never emitted.
- The UDP discovery beacon (port 42000 broadcast): never sent, because the house rule
  is loopback only; clients are given host and port explicitly.
- Authentication or access control: none, which is why binding to anything but a
  loopback address needs ``allow_non_loopback=True``.
- IPv6 for python-can: the server binds ``::1`` if asked, but python-can's client
  opens an ``AF_INET`` socket only, so it needs ``127.0.0.1``.

Malformed input, decided to match socketcand (``state_raw.c``, ``state_nobus.c``)
-------------------------------------------------------------------------------
- A ``< send >`` / ``< sendrtr >`` with bad syntax (non-hex ID or byte, DLC > 8, byte
  count different from DLC, ID out of range) is *ignored silently*, as socketcand
  does, and counted in ``commands_rejected``. This matters for python-can: its
  client (4.6) raises ``CanError`` from ``recv()`` on any ``< error ... >`` that is
  not an error frame, and keeps raising on every later ``recv()`` because the line
  stays in its receive buffer, so a reply here would break the client for good.
- An unknown command gets ``< error unknown command >``, as in socketcand.
- Bytes outside ``< ... >`` are discarded; a ``<`` without ``>`` within 4096 bytes is
  discarded; non-ASCII commands count as unknown. None of this affects other clients.

Timing and flow control
-----------------------
:meth:`SocketcandServer.send` runs on the plant's thread and writes straight into
the client sockets, which are non-blocking, so a frame is on the wire without a
thread hand-off. When a client's kernel buffer is full the rest goes to a small
bounded per-client buffer flushed by the server thread; what does not fit is dropped
and counted, whole frames only, so a slow client never stalls the plant and the byte
stream stays well formed. ``TCP_NODELAY`` is set on every accepted socket and, on
Linux, ``TCP_QUICKACK`` is re-armed after each read, as socketcand does.

A client joins the bus ``join_delay`` seconds after its ``< rawmode >`` is answered.
python-can's handshake reads the ``< ok >`` with a single ``recv(256)`` and requires
the result to equal ``"< ok >"``; a frame arriving in the same read makes the
constructor fail. Real socketcand has this race on a busy bus; the delay removes it
in practice.

``python -m rig.cli.bench_socketcand`` measures the round trip against a python-can
client in a separate process (benchmarks live beside the others, in rig/cli/).
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from types import TracebackType

import can

from plant_sim.socketcand_lines import encode_line, parse_send, timestamp_text

__all__ = ["DEFAULT_CHANNEL", "SocketcandServer", "SocketcandStats", "check_host"]

log = logging.getLogger(__name__)

DEFAULT_CHANNEL = "can0"

# socketcand's command buffer is of this order; the longest valid command is ~60 bytes.
_MAX_COMMAND_BYTES = 4096
_RECV_CHUNK = 65536

_HI = b"< hi >"
_OK = b"< ok >"
_ERR_UNKNOWN = b"< error unknown command >"
_ERR_BCM = b"< error bcm commands not supported >"
_ERR_FD = b"< error CAN FD not supported >"
_ERR_MODE = b"< error mode not supported >"

_BCM_COMMANDS = frozenset(
    {"add", "update", "delete", "filter", "muxfilter", "subscribe", "unsubscribe"}
)
_OTHER_MODES = frozenset({"controlmode", "isotpmode", "statistics", "isotpconf", "sendpdu"})

# Client states, named as in socketcand.
_NO_BUS = 0
_BCM = 1
_RAW = 2

_TCP_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)


@dataclass(frozen=True, slots=True)
class SocketcandStats:
    """A snapshot of a server's counters since it started.

    Frame counters count copies: a frame sent by the plant to three clients adds
    three to ``frames_out``.
    """

    clients_connected: int
    """TCP connections open now, whatever their state."""
    clients_on_bus: int
    """Connections in raw mode that receive frames now."""
    clients_accepted: int
    """Connections accepted since start."""
    frames_in: int
    """Valid frames received from clients."""
    frames_in_dropped: int
    """Received frames lost because the plant did not drain the inbound queue."""
    frames_out: int
    """Frame copies written to a client socket or buffered for it."""
    frames_dropped: int
    """Frame copies dropped because a client did not read fast enough."""
    commands_rejected: int
    """Malformed, unknown or unsupported client commands."""


def check_host(host: str, allow_non_loopback: bool) -> tuple[socket.AddressFamily, str]:
    """Resolve ``host`` to (family, address), refusing non-loopback unless allowed."""
    literal = "127.0.0.1" if host == "localhost" else host
    try:
        ip = ipaddress.ip_address(literal)
    except ValueError:
        if not allow_non_loopback:
            # Refuse before any name lookup: resolving a name may itself leave loopback.
            raise ValueError(
                f"socketcand server host {host!r} is not a loopback IP address; the house "
                "rule is loopback only (use 127.0.0.1 or ::1), pass allow_non_loopback=True "
                "to bind elsewhere"
            ) from None
        family, _, _, _, sockaddr = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0]
        return family, str(sockaddr[0])
    if not ip.is_loopback and not allow_non_loopback:
        raise ValueError(
            f"socketcand server host {host!r} is not a loopback address; the house rule is "
            "loopback only (use 127.0.0.1 or ::1), pass allow_non_loopback=True to bind "
            "elsewhere"
        )
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    return family, str(ip)


class _Client:
    """One TCP connection. ``lock`` guards the socket's writes, ``out`` and the counters,
    because the plant thread writes to the socket directly."""

    __slots__ = (
        "addr",
        "broken",
        "channel",
        "closed",
        "events",
        "frames_dropped",
        "frames_out",
        "joined_at",
        "lock",
        "out",
        "rx",
        "sock",
        "state",
        "want_write",
    )

    def __init__(self, sock: socket.socket, addr: object) -> None:
        self.sock = sock
        self.addr = addr
        self.lock = threading.Lock()
        self.rx = bytearray()
        self.out = bytearray()  # bytes the kernel did not take yet, oldest first
        self.state = _NO_BUS
        self.channel = ""
        self.joined_at = math.inf  # time.monotonic() from which bus frames are delivered
        self.closed = False
        self.broken = False  # a write failed on the plant thread; the server thread reaps
        self.want_write = False  # ``out`` is non-empty and needs EVENT_WRITE
        self.events = selectors.EVENT_READ  # registered events, server thread only
        self.frames_out = 0
        self.frames_dropped = 0


class SocketcandServer:
    """Serves the socketcand raw-mode protocol on a loopback TCP port for the plant.

    The server binds and starts its daemon I/O thread in the constructor, so
    :attr:`port` is valid (also with ``port=0``) and clients may connect as soon as it
    returns. The plant thread calls :meth:`receive_pending` once per step and
    :meth:`send` / :meth:`send_many` for its own frames; neither ever blocks on the
    network. :meth:`close` (or leaving a ``with`` block) stops everything.

    :param host: address to bind; must be loopback (``127.0.0.1``, ``::1``,
        ``localhost``) unless ``allow_non_loopback`` is true.
    :param port: TCP port; 0 picks a free one, see :attr:`port`.
    :param allow_non_loopback: permit binding a non-loopback address.
    :param join_delay: seconds between answering ``< rawmode >`` and delivering bus
        frames to that client (see the module docstring for why).
    :param max_pending_bytes: per-client bytes buffered in user space when the kernel
        socket buffer is full; beyond this, frames for that client are dropped.
    :param inbound_limit: capacity of the queue :meth:`receive_pending` drains; when
        the plant does not drain it, the oldest frames are dropped and counted.
    :param backlog: ``listen()`` backlog.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        allow_non_loopback: bool = False,
        join_delay: float = 0.05,
        max_pending_bytes: int = 16384,
        inbound_limit: int = 65536,
        backlog: int = 8,
        threaded: bool = True,
    ) -> None:
        family, address = check_host(host, allow_non_loopback)
        self._join_delay = float(join_delay)
        self._max_pending = int(max_pending_bytes)
        self._inbound: collections.deque[can.Message] = collections.deque(maxlen=inbound_limit)

        self._listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            # A restarted simulator must be able to take its port back at once.
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((address, port))
            self._listener.listen(backlog)
            self._listener.setblocking(False)
        except BaseException:
            self._listener.close()
            raise
        bound = self._listener.getsockname()
        self.host: str = str(bound[0])
        """The bound address."""
        self.port: int = int(bound[1])
        """The bound TCP port (the one picked by the OS when ``port=0``)."""

        # The plant thread wakes the server thread through this pair when a client's
        # socket needs EVENT_WRITE: selector registrations belong to the server thread.
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)

        self._clients: dict[socket.socket, _Client] = {}
        # Copy-on-write tuple of raw-mode clients: the plant thread iterates it without
        # a lock while the server thread replaces it.
        self._bus: tuple[_Client, ...] = ()
        self._stats_lock = threading.Lock()
        self._cond = threading.Condition()
        self._accepted = 0
        self._frames_in = 0
        self._frames_in_dropped = 0
        self._rejected = 0
        self._retired_out = 0
        self._retired_dropped = 0

        self._arrived = threading.Event()  # set when a client's frame is queued for the plant
        self._stop = threading.Event()
        self._closed = False
        # threaded=False: no thread of its own; the owner calls poll() from its loop. A
        # real-time plant wants that: two Python threads in one process hand the GIL to
        # each other, and one descheduled while holding it stalls the other.
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(
                target=self._run, name=f"socketcand-server:{self.port}", daemon=True
            )
            self._thread.start()

    # ------------------------------------------------------------------ plant API

    def receive_pending(self) -> list[can.Message]:
        """Frames clients sent since the last call, oldest first; never blocks.

        Each has ``timestamp`` (``time.time()`` at receipt), ``channel`` (the name the
        client opened) and ``is_rx=True``.
        """
        inbound = self._inbound
        self._arrived.clear()  # before draining: a frame arriving meanwhile sets it again
        # Bounded by the length now, so a flooding client cannot keep the plant here.
        return [inbound.popleft() for _ in range(len(inbound))]

    def wait_for_frames(self, timeout_s: float) -> bool:
        """Block until a client's frame is waiting (True) or timeout_s passes (False).

        Lets a real-time plant react to a SYNC at once instead of at its next tick.
        """
        return self._arrived.wait(timeout_s)

    def send(self, msg: can.Message) -> None:
        """Put one frame from the plant on the bus: to every client in raw mode.

        Never blocks; frames for a client that does not keep up are dropped and
        counted. Raises ``ValueError`` for frames the protocol cannot carry here
        (CAN FD, more than 8 bytes, IDs out of range).
        """
        line = encode_line(msg, timestamp_text(time.time_ns()))
        self._broadcast((line,), exclude=None)

    def send_many(self, msgs: Iterable[can.Message]) -> None:
        """Like :meth:`send` for several frames, in order, with one write per client.

        All frames are validated first; on ``ValueError`` none is sent.
        """
        stamp = timestamp_text(time.time_ns())
        lines = tuple(encode_line(m, stamp) for m in msgs)
        if lines:
            self._broadcast(lines, exclude=None)

    def stats(self) -> SocketcandStats:
        """A consistent snapshot of the counters (see :class:`SocketcandStats`)."""
        now = time.monotonic()
        with self._stats_lock:
            clients = list(self._clients.values())
            out = self._retired_out + sum(c.frames_out for c in clients)
            dropped = self._retired_dropped + sum(c.frames_dropped for c in clients)
            return SocketcandStats(
                clients_connected=len(clients),
                clients_on_bus=sum(1 for c in self._bus if c.joined_at <= now),
                clients_accepted=self._accepted,
                frames_in=self._frames_in,
                frames_in_dropped=self._frames_in_dropped,
                frames_out=out,
                frames_dropped=dropped,
                commands_rejected=self._rejected,
            )

    def wait_for_clients(self, count: int = 1, timeout: float | None = None) -> bool:
        """Block until at least ``count`` clients receive bus frames; False on timeout.

        For start-up code and tests, not for the real-time loop.
        """
        deadline = math.inf if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                now = time.monotonic()
                joined = [c.joined_at for c in self._bus]
                if sum(1 for t in joined if t <= now) >= count:
                    return True
                if now >= deadline or self._closed:
                    return False
                # Wake when the next pending client's join delay ends, or on any change.
                wake_at = min([deadline, *(t for t in joined if t > now)])
                self._cond.wait(min(max(wake_at - now, 0.001), 1.0))

    @property
    def serving(self) -> bool:
        """Whether a client is in raw mode (else `send_many` has nobody to write to)."""
        return bool(self._bus)

    def fileno(self) -> int:
        """A descriptor readable when `poll` has something to do (its selector's, on
        Linux), so that one wait can cover several servers (threaded=False)."""
        return self._selector.fileno()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` as bound."""
        return self.host, self.port

    def close(self, timeout: float = 2.0) -> None:
        """Stop the server thread and close every socket; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is None:
            self._shutdown()
        else:
            self._wake()
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("socketcand server thread did not stop within %.1f s", timeout)
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> SocketcandServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<SocketcandServer {self.host}:{self.port} {state}>"

    # ---------------------------------------------------------- delivery (both threads)

    def _broadcast(self, lines: Sequence[bytes], exclude: _Client | None) -> None:
        now = time.monotonic()
        for client in self._bus:
            if client is not exclude and client.joined_at <= now:
                self._push(client, lines, frames=True)

    def _push(self, client: _Client, lines: Sequence[bytes], *, frames: bool) -> None:
        """Write ``lines`` to one client without blocking; buffer or drop what does not fit.

        ``frames`` says whether the lines count as frames in the statistics (replies
        such as ``< ok >`` do not).
        """
        with client.lock:
            if client.closed or client.broken:
                return
            first = 0
            if not client.out:
                # Fast path: straight into the kernel buffer, from the calling thread.
                blob = lines[0] if len(lines) == 1 else b"".join(lines)
                try:
                    sent = client.sock.send(blob)
                except BlockingIOError:
                    sent = 0
                except OSError:
                    # Peer gone. Reaping needs the selector, which is the server
                    # thread's, and that thread will see the EOF/reset anyway.
                    client.broken = True
                    self._wake()
                    return
                if sent == len(blob):
                    if frames:
                        client.frames_out += len(lines)
                    return
                done = 0
                while done + len(lines[first]) <= sent:
                    done += len(lines[first])
                    first += 1
                if done < sent:
                    # A line went out in part: its tail must follow, or the stream is
                    # corrupt for the client, so it is kept whatever the limit.
                    client.out += lines[first][sent - done :]
                    first += 1
                if frames:
                    client.frames_out += first
            for index in range(first, len(lines)):
                line = lines[index]
                if len(client.out) + len(line) > self._max_pending:
                    if frames:
                        client.frames_dropped += len(lines) - index
                    break
                client.out += line
                if frames:
                    client.frames_out += 1
            if client.out and not client.want_write:
                client.want_write = True
                self._wake()

    def _wake(self) -> None:
        # A full wake-up pipe already means a wake-up is pending: never block here.
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    # ----------------------------------------------------------------- server thread

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.poll(1.0)
        except Exception:
            log.exception("socketcand server thread failed")
        finally:
            self._shutdown()

    def poll(self, timeout_s: float) -> None:
        """Serve the sockets once: wait up to timeout_s for I/O, then handle it.

        The server thread calls this in a loop; with ``threaded=False`` the owner does.
        """
        for key, mask in self._selector.select(timeout=max(timeout_s, 0.0)):
            sock = key.fileobj
            try:
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    self._drain_wake()
                else:
                    client = self._clients.get(sock)
                    if client is None:
                        continue
                    if mask & selectors.EVENT_WRITE:
                        self._flush(client)
                    if mask & selectors.EVENT_READ and not client.closed:
                        self._read(client)
            except Exception:
                # One bad connection must never take the bus down for the others.
                log.exception("socketcand server: error handling %r", sock)
                client = self._clients.get(sock)
                if client is not None:
                    self._drop(client)
        self._sync_clients()

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. EMFILE; keep serving the clients we have
                log.warning("socketcand server: accept failed: %s", exc)
                return
            try:
                sock.setblocking(False)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                client = _Client(sock, addr)
                self._selector.register(sock, selectors.EVENT_READ, None)
            except OSError as exc:
                log.warning("socketcand server: cannot set up %s: %s", addr, exc)
                sock.close()
                continue
            with self._stats_lock:
                self._clients[sock] = client
                self._accepted += 1
            log.debug("socketcand server: client %s connected", addr)
            self._push(client, (_HI,), frames=False)
            self._notify()

    def _drain_wake(self) -> None:
        with contextlib.suppress(OSError):
            while self._wake_r.recv(4096):
                pass

    def _sync_clients(self) -> None:
        """Apply what the plant thread asked for: write interest, reaping broken peers."""
        for client in list(self._clients.values()):
            if client.broken:
                self._drop(client)
            elif client.want_write and not client.events & selectors.EVENT_WRITE:
                self._set_events(client, selectors.EVENT_READ | selectors.EVENT_WRITE)

    def _set_events(self, client: _Client, events: int) -> None:
        client.events = events
        self._selector.modify(client.sock, events, None)

    def _flush(self, client: _Client) -> None:
        with client.lock:
            if client.out:
                try:
                    sent = client.sock.send(client.out)
                except BlockingIOError:
                    return
                except OSError:
                    client.broken = True
                    sent = 0
                else:
                    del client.out[:sent]
            if client.out and not client.broken:
                return
            client.want_write = False
        if client.broken:
            self._drop(client)
        else:
            self._set_events(client, selectors.EVENT_READ)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(_RECV_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.debug("socketcand server: client %s: %s", client.addr, exc)
            self._drop(client)
            return
        if not data:
            log.debug("socketcand server: client %s disconnected", client.addr)
            self._drop(client)
            return
        if _TCP_QUICKACK is not None:
            # Linux clears quick-ack mode after a while; socketcand re-arms it the same way.
            with contextlib.suppress(OSError):
                client.sock.setsockopt(socket.IPPROTO_TCP, _TCP_QUICKACK, 1)
        buf = client.rx
        buf += data
        pos = 0
        while not client.closed:
            start = buf.find(b"<", pos)
            if start < 0:
                # As socketcand: without a '<' nothing here can become a command.
                pos = len(buf)
                break
            end = buf.find(b">", start + 1)
            if end < 0:
                pos = start
                if len(buf) - start > _MAX_COMMAND_BYTES:
                    self._rejected += 1
                    pos = len(buf)
                break
            self._command(client, bytes(buf[start : end + 1]))
            pos = end + 1
        del buf[:pos]

    def _command(self, client: _Client, raw: bytes) -> None:
        try:
            tokens = raw[1:-1].decode("ascii").split()
        except UnicodeDecodeError:
            tokens = []
        verb = tokens[0] if tokens else ""

        if verb == "echo" and len(tokens) == 1:
            self._push(client, (b"< echo >",), frames=False)
            return

        if client.state == _NO_BUS:
            if verb == "open" and len(tokens) == 2:
                client.channel = tokens[1]
                client.state = _BCM
                self._reply(client, _OK)
            elif len(tokens) >= 2 and tokens[1] in ("B", "C"):
                # Bit timing / control modes of a simulated bus: nothing to set.
                self._reply(client, _OK)
            else:
                self._reject(client, _ERR_UNKNOWN)
            return

        if verb in ("send", "sendrtr"):
            msg = parse_send(tokens, client.channel)
            if msg is None:
                # socketcand drops a malformed send without reply; see module docstring.
                self._rejected += 1
                log.debug("socketcand server: ignoring malformed %r", raw)
                return
            self._deliver(client, msg)
        elif verb == "rawmode" and len(tokens) == 1:
            # State first, reply after: a client acting on "< ok >" sees the new state.
            if client.state != _RAW:
                client.state = _RAW
                client.joined_at = time.monotonic() + self._join_delay
                self._rebuild_bus()
            self._reply(client, _OK)
        elif verb == "bcmmode" and len(tokens) == 1:
            if client.state != _BCM:
                client.state = _BCM
                client.joined_at = math.inf
                self._rebuild_bus()
            self._reply(client, _OK)
        elif verb == "fdsend":
            self._reject(client, _ERR_FD)
        elif verb in _BCM_COMMANDS:
            self._reject(client, _ERR_BCM)
        elif verb in _OTHER_MODES:
            self._reject(client, _ERR_MODE)
        else:
            self._reject(client, _ERR_UNKNOWN)

    def _deliver(self, sender: _Client, msg: can.Message) -> None:
        inbound = self._inbound
        if len(inbound) == inbound.maxlen:
            self._frames_in_dropped += 1  # the deque discards the oldest on append
        inbound.append(msg)
        self._frames_in += 1
        self._arrived.set()
        # Shared bus: the other raw-mode clients see the frame too, stamped at receipt.
        stamp = timestamp_text(int(msg.timestamp * 1e9))
        self._broadcast((encode_line(msg, stamp),), exclude=sender)

    def _reply(self, client: _Client, line: bytes) -> None:
        self._push(client, (line,), frames=False)

    def _reject(self, client: _Client, line: bytes) -> None:
        self._rejected += 1
        self._push(client, (line,), frames=False)

    def _rebuild_bus(self) -> None:
        self._bus = tuple(c for c in self._clients.values() if c.state == _RAW and not c.closed)
        self._notify()

    def _notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _drop(self, client: _Client) -> None:
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._selector.unregister(client.sock)
        with client.lock:
            client.closed = True
            with contextlib.suppress(OSError):
                client.sock.close()
        with self._stats_lock:
            if self._clients.pop(client.sock, None) is not None:
                self._retired_out += client.frames_out
                self._retired_dropped += client.frames_dropped
        self._rebuild_bus()

    def _shutdown(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client)
        for sock in (self._listener, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                sock.close()
        with contextlib.suppress(OSError):
            self._selector.close()
        self._closed = True
        self._notify()
