"""Test doubles for socketcand clients: a scripted server and an injecting proxy.

`FakeSocketcand` does the handshake the way the test asks, then writes whatever bytes
the test hands it, so a client can be fed lines no real server would send.
`InjectingProxy` sits between a client and a real server, forwards both directions
byte for byte and can slip extra bytes to the client between two of the server's
lines. Both listen on 127.0.0.1 with an OS-picked port and run one daemon thread; they
are for tests, not real time.

``python -m tests.fake_socketcand`` prints what decoding N frames costs in
`rig.socketcand.SocketcandBus` and in python-can 4.6's socketcand client.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import struct
import threading
import time
from types import TracebackType

HOST = "127.0.0.1"


def read_until(sock: socket.socket, token: bytes, timeout: float = 2.0) -> bytes:
    """Read from a blocking socket until ``token`` was seen; b"" on EOF first."""
    sock.settimeout(timeout)
    data = b""
    while token not in data:
        chunk = sock.recv(4096)
        if not chunk:
            return b""
        data += chunk
    return data


class FakeSocketcand:
    """A socketcand server that follows a script, one client connection at a time.

    On each connection it sends ``greeting`` (None: nothing, the client waits), answers
    ``< open NAME >`` with ``open_reply`` and ``< rawmode >`` with ``rawmode_reply``
    followed, in the same write, by ``after_rawmode``. From then on the test writes
    bytes with `write` and reads what the client sent with `received`;
    `pause_reading` makes it a server that stopped reading (``rcvbuf`` shrinks its
    receive buffer so that this shows soon).
    """

    def __init__(
        self,
        *,
        port: int = 0,
        greeting: bytes | None = b"< hi >",
        open_reply: bytes = b"< ok >",
        rawmode_reply: bytes = b"< ok >",
        after_rawmode: bytes = b"",
        rcvbuf: int | None = None,
    ) -> None:
        self._greeting = greeting
        self._open_reply = open_reply
        self._rawmode_reply = rawmode_reply
        self._after_rawmode = after_rawmode
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if rcvbuf is not None:  # set before listen(): accepted sockets inherit it
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self._listener.bind((HOST, port))
        self._listener.listen(4)
        self._listener.settimeout(0.05)
        self.port: int = self._listener.getsockname()[1]
        self.connections = 0
        """Connections that completed the handshake."""
        self._lock = threading.Lock()
        self._conn: socket.socket | None = None
        self._received = bytearray()
        self._ready = threading.Event()
        self._reading = threading.Event()
        self._reading.set()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"fake-socketcand:{self.port}", daemon=True
        )
        self._thread.start()

    def wait_ready(self, timeout: float = 2.0) -> None:
        """Wait until a client has completed the handshake (AssertionError if not)."""
        assert self._ready.wait(timeout), "no client completed the handshake"

    def write(self, data: bytes) -> None:
        """Send ``data`` to the connected client, as one write."""
        self.wait_ready()
        with self._lock:
            assert self._conn is not None
            self._conn.sendall(data)

    def received(self) -> bytes:
        """What the client sent after its handshake, on the current connection."""
        with self._lock:
            return bytes(self._received)

    def wait_received(self, token: bytes, timeout: float = 2.0) -> bytes:
        deadline = time.monotonic() + timeout
        while token not in self.received():
            assert time.monotonic() < deadline, f"{token!r} not received: {self.received()!r}"
            time.sleep(0.002)
        return self.received()

    def pause_reading(self) -> None:
        """Stop reading from the client (its sends pile up in the kernel buffers)."""
        self._reading.clear()

    def resume_reading(self) -> None:
        self._reading.set()

    def drop_client(self, *, reset: bool = False) -> None:
        """Close the current connection: the client sees EOF, or ECONNRESET if ``reset``."""
        with self._lock:
            conn, self._conn = self._conn, None
            self._ready.clear()
        if conn is not None:
            if reset:  # linger 0: close() sends RST instead of FIN
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.drop_client()
        self._listener.close()

    def __enter__(self) -> FakeSocketcand:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with contextlib.suppress(OSError):
                self._serve(conn)
            conn.close()

    def _serve(self, conn: socket.socket) -> None:
        if self._greeting is None:
            while not self._stop.is_set() and conn.fileno() >= 0:
                time.sleep(0.01)
            return
        conn.sendall(self._greeting)
        if not read_until(conn, b">").startswith(b"< open "):
            return
        conn.sendall(self._open_reply)
        if read_until(conn, b">") != b"< rawmode >":
            return
        with self._lock:
            self._conn = conn
            self._received.clear()
            conn.sendall(self._rawmode_reply + self._after_rawmode)
            self.connections += 1
        self._ready.set()
        conn.settimeout(0.05)
        while not self._stop.is_set():
            if not self._reading.wait(0.05):
                continue
            try:
                chunk = conn.recv(65536)
            except TimeoutError:
                continue
            if not chunk:
                return
            with self._lock:
                if self._conn is not conn:
                    return
                self._received += chunk


class InjectingProxy:
    """A TCP proxy from a socketcand client to a server that can inject bytes.

    Listens on 127.0.0.1 (`port`), connects each accepted client to
    ``upstream_host:upstream_port`` and forwards both directions byte for byte.
    `inject` writes extra bytes to the client side between two complete server lines,
    never inside one: if a server line is half forwarded, the injection waits for its
    ``>``. Inject only once the client's handshake is done (an injection is held
    while no client is connected). `drop_connections` cuts every connection (clients
    see EOF) and keeps listening.
    """

    def __init__(self, upstream_host: str, upstream_port: int) -> None:
        self._upstream = (upstream_host, upstream_port)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind((HOST, 0))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self.injected = 0
        """Injections written to a client so far."""
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._lock = threading.Lock()
        self._injections: list[bytes] = []
        self._drop = False
        self._stop = threading.Event()
        # client socket -> upstream socket and back; inside_line: a server line has been
        # forwarded up to its '<' but not its '>' yet, per client
        self._peer: dict[socket.socket, socket.socket] = {}
        self._inside_line: dict[socket.socket, bool] = {}
        self._clients: list[socket.socket] = []
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)
        self._selector.register(self._wake_r, selectors.EVENT_READ)
        self._thread = threading.Thread(
            target=self._run, name=f"injecting-proxy:{self.port}", daemon=True
        )
        self._thread.start()

    def inject(self, line: bytes) -> None:
        """Write ``line`` to the client(s) at the next boundary between server lines."""
        with self._lock:
            self._injections.append(line)
        self._wake_w.send(b"\0")

    def wait_injected(self, count: int, timeout: float = 2.0) -> None:
        deadline = time.monotonic() + timeout
        while self.injected < count:
            assert time.monotonic() < deadline, f"only {self.injected} of {count} injected"
            time.sleep(0.002)

    def drop_connections(self) -> None:
        with self._lock:
            self._drop = True
        self._wake_w.send(b"\0")

    def close(self) -> None:
        self._stop.set()
        self._wake_w.send(b"\0")
        self._thread.join(2.0)
        for sock in list(self._peer):
            sock.close()
        self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        self._selector.close()

    def __enter__(self) -> InjectingProxy:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._selector.select(timeout=0.05):
                sock = key.fileobj
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    with contextlib.suppress(OSError):
                        self._wake_r.recv(4096)
                elif sock in self._peer:
                    self._forward(sock)  # type: ignore[arg-type]
            with self._lock:
                drop, self._drop = self._drop, False
            if drop:
                for client in list(self._clients):
                    self._close_pair(client)
            self._deliver_injections()

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except OSError:
            return
        try:
            upstream = socket.create_connection(self._upstream, timeout=2.0)
        except OSError:
            client.close()
            return
        for sock in (client, upstream):
            sock.setblocking(True)
            sock.settimeout(2.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._selector.register(sock, selectors.EVENT_READ)
        self._peer[client] = upstream
        self._peer[upstream] = client
        self._inside_line[client] = False
        self._clients.append(client)

    def _close_pair(self, sock: socket.socket) -> None:
        other = self._peer.pop(sock, None)
        for each in (sock, other):
            if each is None:
                continue
            self._peer.pop(each, None)
            self._inside_line.pop(each, None)
            if each in self._clients:
                self._clients.remove(each)
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(each)
            each.close()

    def _forward(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(65536)
        except OSError:
            data = b""
        if not data:
            self._close_pair(sock)
            return
        other = self._peer[sock]
        try:
            if sock in self._clients:  # client -> server: nothing to watch
                other.sendall(data)
                return
            client = other
            with self._lock:
                waiting = bool(self._injections)
            if waiting and self._inside_line[client]:
                # Finish the half-forwarded line first, then inject, then the rest.
                end = data.find(b">")
                if end >= 0:
                    client.sendall(data[: end + 1])
                    self._inside_line[client] = False
                    self._deliver_injections()
                    data = data[end + 1 :]
            client.sendall(data)
            opened, closed = data.rfind(b"<"), data.rfind(b">")
            if opened != closed:  # at least one of them is in data
                self._inside_line[client] = opened > closed
        except OSError:
            self._close_pair(sock)

    def _deliver_injections(self) -> None:
        with self._lock:
            # Held until a client is there and no server line is half forwarded.
            if not self._injections or not self._clients or any(self._inside_line.values()):
                return
            pending, self._injections = self._injections, []
        for line in pending:
            for client in list(self._clients):
                try:
                    client.sendall(line)
                except OSError:
                    self._close_pair(client)
            self.injected += 1


def _benchmark(frames: int = 20000) -> None:
    """Decode `frames` lines from a fake server with both clients; prints the costs."""
    import logging

    import can

    from rig.socketcand import SocketcandBus
    from rig.socketcand_lines import decode_line

    # As rigctl runs it: python-can's client warns on every partial TCP read.
    logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)

    lines = [
        b"< frame %03X 1700000000.%06d %s >" % (0x181 + i % 3, i % 1000000, b"0011223344556677")
        for i in range(frames)
    ]
    blob = b"".join(lines)

    def drain(bus: can.BusABC) -> float:
        got = 0
        started = time.perf_counter()
        while got < frames:
            if bus.recv(timeout=0.0) is not None:
                got += 1
        return time.perf_counter() - started

    results = {}
    for name, make in (
        (
            "python-can 4.6 socketcand",
            lambda port: can.Bus(
                interface="socketcand", host=HOST, port=port, channel="can0", tcp_tune=True
            ),
        ),
        ("rig_socketcand", lambda port: SocketcandBus("can0", HOST, port)),
    ):
        best = float("inf")
        for _ in range(3):
            with FakeSocketcand() as server:
                bus = make(server.port)
                server.wait_ready()
                # In chunks the socket buffer holds, written while the client drains.
                writer = threading.Thread(
                    target=lambda s=server: [
                        s.write(blob[i : i + 32768]) for i in range(0, len(blob), 32768)
                    ],
                    daemon=True,
                )
                writer.start()
                best = min(best, drain(bus))
                writer.join()
                bus.shutdown()
        results[name] = best
        print(f"{name:28s} recv(timeout=0) x {frames}: {best / frames * 1e6:6.2f} us a frame")

    import can.interfaces.socketcand.socketcand as pc

    from rig.socketcand_lines import LineStream

    # Parsing alone: python-can's per-line function (its buffer loop not counted)
    # against our stream parser fed the same bytes in 64 KiB reads.
    text = [line.decode() for line in lines]
    reference = ours = single = float("inf")
    for _ in range(5):
        started = time.perf_counter()
        for line in text:
            pc.convert_ascii_message_to_can_message(line)
        reference = min(reference, (time.perf_counter() - started) / frames)
        stream = LineStream("can0")
        started = time.perf_counter()
        for i in range(0, len(blob), 65536):
            stream.feed(blob[i : i + 65536])
        ours = min(ours, (time.perf_counter() - started) / frames)
        assert stream.frames_received == frames and stream.malformed_lines == 0
        started = time.perf_counter()
        for line in lines:
            decode_line(line, "can0")
        single = min(single, (time.perf_counter() - started) / frames)
    print(
        f"parsing a line: python-can {reference * 1e6:.2f} us, rig LineStream "
        f"{ours * 1e6:.2f} us (rig decode_line alone {single * 1e6:.2f} us)"
    )


if __name__ == "__main__":
    _benchmark()
