"""The plant's socketcand server against python-can's socketcand client and raw sockets.

Every test runs its own server on 127.0.0.1 with an OS-picked port. Timing is not
asserted beyond "does not hang": see ``python -m rig.cli.bench_socketcand`` for figures.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Iterator

import can
import pytest

from plant_sim.socketcand import SocketcandServer

HOST = "127.0.0.1"
JOIN_DELAY = 0.01  # short, to keep tests fast; the default guards busy real-time buses


@pytest.fixture
def server() -> Iterator[SocketcandServer]:
    with SocketcandServer(HOST, 0, join_delay=JOIN_DELAY) as srv:
        yield srv


@pytest.fixture
def make_bus(server: SocketcandServer) -> Iterator:
    buses: list[can.BusABC] = []

    def factory(channel: str = "can0") -> can.BusABC:
        bus = can.Bus(
            interface="socketcand", host=HOST, port=server.port, channel=channel, tcp_tune=True
        )
        buses.append(bus)
        return bus

    yield factory
    for bus in buses:
        bus.shutdown()


def poll_plant(server: SocketcandServer, count: int, timeout: float = 2.0) -> list[can.Message]:
    """Drain receive_pending() until ``count`` frames arrived or ``timeout`` passed."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        got += server.receive_pending()
        time.sleep(0.001)
    return got


def recv_until(sock: socket.socket, token: bytes, timeout: float = 2.0) -> bytes:
    """Read from a raw socket until ``token`` was seen; returns everything read."""
    sock.settimeout(timeout)
    data = b""
    while token not in data:
        chunk = sock.recv(4096)
        if not chunk:
            break
        data += chunk
    return data


def raw_client(server: SocketcandServer, rawmode: bool = True) -> socket.socket:
    """A hand-driven socketcand client, through the handshake."""
    sock = socket.create_connection((HOST, server.port), timeout=2.0)
    assert recv_until(sock, b"< hi >") == b"< hi >"
    sock.sendall(b"< open can0 >")
    assert recv_until(sock, b"< ok >") == b"< ok >"
    if rawmode:
        sock.sendall(b"< rawmode >")
        assert recv_until(sock, b"< ok >") == b"< ok >"
    return sock


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


@pytest.mark.realtime
@pytest.mark.loop_free
def test_python_can_client_frame_reaches_plant(server: SocketcandServer, make_bus) -> None:
    bus = make_bus()
    before = time.time()
    bus.send(can.Message(arbitration_id=0x123, data=[0x01, 0xF1, 0x0A], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x1AAAAAAA, data=b"", is_extended_id=True))
    got = poll_plant(server, 2)
    assert len(got) == 2
    first, second = got
    assert (first.arbitration_id, first.is_extended_id, first.dlc) == (0x123, False, 3)
    assert bytes(first.data) == b"\x01\xf1\x0a"
    assert first.channel == "can0" and first.is_rx
    assert before - 0.01 <= first.timestamp <= time.time() + 0.01
    assert (second.arbitration_id, second.is_extended_id, second.dlc) == (0x1AAAAAAA, True, 0)
    assert server.receive_pending() == []
    assert server.stats().frames_in == 2


@pytest.mark.realtime
@pytest.mark.loop_free
def test_plant_frames_reach_python_can_client_exactly_in_order(
    server: SocketcandServer, make_bus
) -> None:
    bus = make_bus()
    assert server.wait_for_clients(1, timeout=2.0)
    sent = []
    for dlc in range(9):
        data = bytes((0x11 * (i + 1) + dlc) & 0xFF for i in range(dlc))
        sent.append(can.Message(arbitration_id=0x700 + dlc, data=data, is_extended_id=False))
        sent.append(can.Message(arbitration_id=0x1FFFFF00 + dlc, data=data, is_extended_id=True))
    sent.append(can.Message(arbitration_id=0x000, data=b"\x00", is_extended_id=False))
    sent.append(can.Message(arbitration_id=0x7FF, data=b"\xff" * 8, is_extended_id=False))
    sent.append(can.Message(arbitration_id=0x00000001, data=b"\x80", is_extended_id=True))
    for msg in sent[:10]:
        server.send(msg)
    server.send_many(sent[10:])

    received = []
    for _ in sent:
        msg = bus.recv(timeout=2.0)
        assert msg is not None
        received.append(msg)
    assert bus.recv(timeout=0.05) is None
    for want, got in zip(sent, received, strict=True):
        assert same_frame(want, got), (want, got)
        assert got.channel == "can0"
        assert not got.is_error_frame
    stamps = [m.timestamp for m in received]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 5
    assert server.stats().frames_out == len(sent)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_error_frame_reaches_client_as_error_frame(server: SocketcandServer, make_bus) -> None:
    bus = make_bus()
    assert server.wait_for_clients(1, timeout=2.0)
    server.send(can.Message(arbitration_id=0x004, is_error_frame=True, is_extended_id=True))
    msg = bus.recv(timeout=2.0)
    assert msg is not None and msg.is_error_frame and msg.arbitration_id == 0x004


@pytest.mark.realtime
@pytest.mark.loop_free
def test_two_clients_share_the_bus(server: SocketcandServer, make_bus) -> None:
    bus_a, bus_b = make_bus(), make_bus("vcan1")
    assert server.wait_for_clients(2, timeout=2.0)
    bus_a.send(can.Message(arbitration_id=0x321, data=[1, 2, 3, 4], is_extended_id=False))
    at_b = bus_b.recv(timeout=2.0)
    assert at_b is not None
    assert (at_b.arbitration_id, bytes(at_b.data)) == (0x321, b"\x01\x02\x03\x04")
    (at_plant,) = poll_plant(server, 1)
    assert at_plant.arbitration_id == 0x321 and at_plant.channel == "can0"
    # Like a CAN_RAW socket, a client does not get its own frames back.
    assert bus_a.recv(timeout=0.05) is None

    bus_b.send(can.Message(arbitration_id=0x0ABCDEF0, data=b"\x99", is_extended_id=True))
    at_a = bus_a.recv(timeout=2.0)
    assert at_a is not None and at_a.is_extended_id and at_a.arbitration_id == 0x0ABCDEF0
    (from_b,) = poll_plant(server, 1)
    assert from_b.channel == "vcan1"  # the name that client opened


@pytest.mark.realtime
@pytest.mark.loop_free
def test_garbage_and_abrupt_disconnects_do_not_hurt_other_clients(
    server: SocketcandServer, make_bus
) -> None:
    good = make_bus()
    assert server.wait_for_clients(1, timeout=2.0)

    # Garbage before the handshake, unknown and malformed commands after it.
    bad = socket.create_connection((HOST, server.port), timeout=2.0)
    assert recv_until(bad, b"< hi >") == b"< hi >"
    bad.sendall(b"\xff\xfe no brackets here < bogus \xe9 >< send 123 1 01 >")
    assert b"< error unknown command >" in recv_until(bad, b"< error unknown command >")
    bad.sendall(b"< open can0 >< rawmode >")
    recv_until(bad, b"< ok >< ok >")
    bad.sendall(
        b"< send XYZ 1 01 >< send 123 9 1 2 3 4 5 6 7 8 9 >< send 123 2 01 >"
        b"< send 800 0 >< send 123 1 0x1 >< send 123 1 100 >< send >< sendrtr 12 1 2 >"
        b"<><<<>>>< frobnicate >< add 1 0 123 1 11 >< fdsend 123 0 1 11 >< controlmode >"
        b"< echo >"
    )
    replies = recv_until(bad, b"< echo >")
    assert b"< error bcm commands not supported >" in replies
    assert b"< error CAN FD not supported >" in replies
    assert b"< error mode not supported >" in replies
    assert b"< error unknown command >" in replies

    # Disconnects at every stage: before the greeting is read, mid-command, with a reset.
    socket.create_connection((HOST, server.port)).close()
    half = raw_client(server, rawmode=False)
    half.sendall(b"< send 123 8 01 02")
    half.close()
    reset = raw_client(server)
    reset.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    reset.sendall(b"< send 1")
    reset.close()  # RST instead of FIN
    bad.close()

    # The well-behaved client still works both ways, and the plant saw no bogus frame.
    server.send(can.Message(arbitration_id=0x42, data=b"ok", is_extended_id=False))
    msg = good.recv(timeout=2.0)
    assert msg is not None and msg.arbitration_id == 0x42 and bytes(msg.data) == b"ok"
    good.send(can.Message(arbitration_id=0x43, data=b"\x01", is_extended_id=False))
    got = poll_plant(server, 1)
    assert [m.arbitration_id for m in got] == [0x43]
    time.sleep(0.05)
    assert server.receive_pending() == []
    deadline = time.monotonic() + 2.0
    while server.stats().clients_connected != 1 and time.monotonic() < deadline:
        time.sleep(0.005)
    stats = server.stats()
    assert stats.clients_connected == 1 and stats.clients_accepted == 5
    assert stats.commands_rejected >= 15


@pytest.mark.realtime
@pytest.mark.loop_free
def test_stalled_client_does_not_block_send(server: SocketcandServer, make_bus) -> None:
    stalled = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fill up quickly
    stalled.connect((HOST, server.port))
    stalled.settimeout(2.0)
    assert recv_until(stalled, b"< hi >") == b"< hi >"
    stalled.sendall(b"< open can0 >< rawmode >")
    recv_until(stalled, b"< ok >< ok >")
    assert server.wait_for_clients(1, timeout=2.0)
    # ... and from here on it never reads.

    batch = [can.Message(arbitration_id=0x100, data=bytes(range(8)), is_extended_id=False)] * 500
    batches = 200  # 100k frames, ~4 MB of text: far beyond any socket buffer
    done = threading.Event()

    def burst() -> None:
        for _ in range(batches):
            server.send_many(batch)
        server.send(batch[0])
        done.set()

    worker = threading.Thread(target=burst, daemon=True)
    started = time.monotonic()
    worker.start()
    # A blocking send would hang here for good; the bound only has to catch that.
    assert done.wait(timeout=20.0), "send() blocked on a client that does not read"
    elapsed = time.monotonic() - started
    stats = server.stats()
    total = batches * len(batch) + 1
    assert stats.frames_dropped > 0
    assert stats.frames_out + stats.frames_dropped == total
    print(f"\n{total} frames to a stalled client in {elapsed:.2f} s: {stats}")

    # The server still serves newcomers while the stalled client stays connected.
    bus = make_bus()
    assert server.wait_for_clients(2, timeout=2.0)
    server.send(can.Message(arbitration_id=0x200, data=b"\x01", is_extended_id=False))
    msg = bus.recv(timeout=2.0)
    assert msg is not None and msg.arbitration_id == 0x200
    stalled.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_handshake_echo_other_channel_and_bcm_mode(server: SocketcandServer) -> None:
    sock = socket.create_connection((HOST, server.port), timeout=2.0)
    assert recv_until(sock, b"< hi >") == b"< hi >"
    sock.sendall(b"< echo >")
    assert recv_until(sock, b"< echo >") == b"< echo >"
    sock.sendall(b"< vcan7 B 500000 875 0 0 0 0 1 0 >")  # bit timing: accepted, ignored
    assert recv_until(sock, b"< ok >") == b"< ok >"
    sock.sendall(b"< open vcan7 >")
    assert recv_until(sock, b"< ok >") == b"< ok >"
    # BCM mode: may send, receives nothing.
    sock.sendall(b"< send 1AAAAAAA 2 1 F1 >< sendrtr 123 4 >")
    got = poll_plant(server, 2)
    assert [(m.arbitration_id, m.is_extended_id, m.channel) for m in got] == [
        (0x1AAAAAAA, True, "vcan7"),
        (0x123, False, "vcan7"),
    ]
    assert bytes(got[0].data) == b"\x01\xf1"
    assert got[1].is_remote_frame and got[1].dlc == 4
    server.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
    sock.sendall(b"< rawmode >")
    assert recv_until(sock, b"< ok >") == b"< ok >"  # the 0x10 frame was not delivered
    assert server.wait_for_clients(1, timeout=2.0)
    server.send(can.Message(arbitration_id=0x11, data=b"", is_extended_id=False))
    frame = recv_until(sock, b">")
    assert frame.startswith(b"< frame 011 ") and frame.endswith(b"  >")  # no data, 2 spaces
    sock.sendall(b"< bcmmode >")
    assert recv_until(sock, b"< ok >") == b"< ok >"
    assert server.stats().clients_on_bus == 0
    sock.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_close_disconnects_clients_and_is_idempotent() -> None:
    srv = SocketcandServer(HOST, 0, join_delay=JOIN_DELAY)
    sock = raw_client(srv)
    assert srv.wait_for_clients(1, timeout=2.0)
    srv.close()
    sock.settimeout(2.0)
    assert sock.recv(100) == b""  # server side closed the connection
    srv.close()
    with pytest.raises(OSError):
        socket.create_connection((HOST, srv.port), timeout=0.5)
    sock.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_inbound_queue_is_bounded() -> None:
    with SocketcandServer(HOST, 0, inbound_limit=10) as srv:
        sock = raw_client(srv, rawmode=False)
        sock.sendall(b"".join(b"< send %03X 1 %02X >" % (i, i) for i in range(25)))
        sock.sendall(b"< echo >")
        recv_until(sock, b"< echo >")  # all 25 sends were processed before the echo
        got = srv.receive_pending()
        assert [m.arbitration_id for m in got] == list(range(15, 25))
        assert (srv.stats().frames_in, srv.stats().frames_in_dropped) == (25, 15)
        sock.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_the_protocol_cannot_carry_are_refused(server: SocketcandServer) -> None:
    with pytest.raises(ValueError, match="FD"):
        server.send(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))
    with pytest.raises(ValueError, match="standard CAN id"):
        server.send(can.Message(arbitration_id=0x800, is_extended_id=False))
    with pytest.raises(ValueError):
        server.send_many(
            [can.Message(arbitration_id=1), can.Message(arbitration_id=1, data=bytes(9))]
        )
    assert server.stats().frames_out == 0


@pytest.mark.parametrize("host", ["0.0.0.0", "", "192.0.2.1", "::", "example.com"])
def test_non_loopback_bind_refused(host: str) -> None:
    with pytest.raises(ValueError, match="loopback"):
        SocketcandServer(host, 0)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_loopback_names_accepted() -> None:
    with SocketcandServer("localhost", 0) as srv:
        assert srv.host == "127.0.0.1" and srv.port > 0
    if socket.has_ipv6:
        try:
            srv6 = SocketcandServer("::1", 0)
        except OSError:
            pytest.skip("no IPv6 loopback here")
        with srv6:
            assert srv6.host == "::1"
