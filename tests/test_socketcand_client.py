"""rig.socketcand.SocketcandBus: decoding held to python-can's, malformed input from a
scripted server, the link lost and back against the plant's real server, the proxy.

Every server runs in the test on 127.0.0.1 with an OS-picked port. Timing is asserted
only as "does not block" (loose bounds); figures: ``python -m tests.fake_socketcand``.
No control loop runs here, so the wall-clock tests are `loop_free`: they may run beside
a real-time run (tests/conftest.py).
"""

from __future__ import annotations

import inspect
import logging
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator

import can
import can.interfaces.socketcand.socketcand as python_can_socketcand
import pytest

from plant_sim.socketcand import SocketcandServer
from rig.socketcand import MAX_PENDING_SEND_BYTES, SocketcandBus
from rig.socketcand_lines import (
    CAN_ERR_PROT,
    CAN_ERR_PROT_FORM,
    Line,
    LineStream,
    decode_line,
    encode_send,
)
from tests.fake_socketcand import HOST, FakeSocketcand, InjectingProxy

GOOD = b"< frame 123 1.500000 0011223344556677 >"
FIELDS = ("arbitration_id", "is_extended_id", "dlc", "data", "timestamp", "is_error_frame")
PROMPT_S = 0.2  # "returns at once": generous, only catches a call that blocks


def fields(msg: can.Message) -> tuple:
    return tuple(getattr(msg, name) for name in FIELDS)


def is_form_error(msg: can.Message | None, channel: str = "can0") -> bool:
    return (
        msg is not None
        and msg.is_error_frame
        and msg.arbitration_id == CAN_ERR_PROT == 0x008
        and msg.is_extended_id
        and msg.dlc == 8
        and bytes(msg.data) == bytes([0, 0, CAN_ERR_PROT_FORM, 0, 0, 0, 0, 0])
        and msg.is_rx
        and not msg.is_remote_frame
        and msg.channel == channel
        and abs(msg.timestamp - time.time()) < 60
    )


def is_good(msg: can.Message | None) -> bool:
    return (
        msg is not None
        and not msg.is_error_frame
        and (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (0x123, False, 8)
        and bytes(msg.data) == bytes.fromhex("0011223344556677")
        and msg.timestamp == 1.5
        and msg.channel == "can0"
        and msg.is_rx
    )


def collect(bus: can.BusABC, count: int, timeout: float = 2.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.02)
        if msg is not None:
            got.append(msg)
    return got


def read_bytes(bus: SocketcandBus, total: int, timeout: float = 2.0) -> list[can.Message]:
    """recv(timeout=0) until the bus has read ``total`` bytes; the frames it returned."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while bus.bytes_received < total:
        assert time.monotonic() < deadline, f"read {bus.bytes_received} of {total} bytes"
        msg = bus.recv(timeout=0.0)
        if msg is not None:
            got.append(msg)
    return got


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


def until_up(bus: SocketcandBus, timeout: float = 5.0) -> list[str]:
    """recv(timeout=0) while the link is down, each call prompt; the errors it raised."""
    errors: list[str] = []
    deadline = time.monotonic() + timeout
    while True:
        assert time.monotonic() < deadline, f"link not back: {bus.last_attempt_error}"
        started = time.monotonic()
        try:
            bus.recv(timeout=0.0)
        except can.CanOperationError as exc:
            errors.append(str(exc))
        else:
            return errors
        finally:
            assert time.monotonic() - started < PROMPT_S
        time.sleep(0.005)


def until_down(bus: SocketcandBus, timeout: float = 2.0) -> tuple[list[can.Message], str]:
    """recv(timeout=0) until it raises; the frames before, and the error."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            msg = bus.recv(timeout=0.0)
        except can.CanOperationError as exc:
            return got, str(exc)
        if msg is not None:
            got.append(msg)
        time.sleep(0.002)
    raise AssertionError("the link was not seen lost")


@pytest.fixture
def fake() -> Iterator[FakeSocketcand]:
    with FakeSocketcand() as server:
        yield server


@pytest.fixture
def make_bus() -> Iterator[Callable[..., SocketcandBus]]:
    buses: list[SocketcandBus] = []

    def factory(port: int, **kwargs: object) -> SocketcandBus:
        bus = SocketcandBus("can0", HOST, port, **kwargs)  # type: ignore[arg-type]
        buses.append(bus)
        return bus

    yield factory
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def plant() -> Iterator[SocketcandServer]:
    with SocketcandServer(HOST, 0, join_delay=0.01) as server:
        yield server


# ------------------------------------------------------------------- decoding


def generated_lines(count: int, seed: int) -> list[bytes]:
    """Valid socketcand raw-mode lines: frames (both id kinds, 0..8 bytes) and errors."""
    rng = random.Random(seed)
    lines = []
    for _ in range(count):
        stamp = f"{rng.randrange(2**32)}.{rng.randrange(10**6):06d}"
        if rng.random() < 0.1:
            lines.append(f"< error {rng.randrange(0x20000000):03X} {stamp} >".encode())
            continue
        if rng.random() < 0.5:
            id_text = f"{rng.randrange(0x20000000):08X}"
        else:
            id_text = f"{rng.randrange(0x800):03X}"
        hex_text = rng.randbytes(rng.randint(0, 8)).hex()
        if rng.random() < 0.2:
            id_text, hex_text = id_text.lower(), hex_text.lower()
        else:
            hex_text = hex_text.upper()
        lines.append(f"< frame {id_text} {stamp} {hex_text} >".encode())
    return lines


def test_decoding_equals_python_cans_on_generated_lines() -> None:
    lines = generated_lines(4000, seed=11)
    reference = [
        python_can_socketcand.convert_ascii_message_to_can_message(line.decode()) for line in lines
    ]
    assert sum(m.is_error_frame for m in reference) > 300
    assert {m.is_extended_id for m in reference if not m.is_error_frame} == {False, True}
    assert {m.dlc for m in reference if not m.is_error_frame} == set(range(9))
    for line, want in zip(lines, reference, strict=True):
        got = decode_line(line, "can0")
        assert isinstance(got, can.Message), line
        assert fields(got) == fields(want), line
        assert got.is_rx and got.channel == "can0" and not got.is_remote_frame

    # The same lines as one stream cut into random reads: the same frames, in order.
    rng = random.Random(12)
    blob = b"".join(lines)
    stream = LineStream("can0")
    pos = 0
    while pos < len(blob):
        step = rng.randint(1, 300)
        stream.feed(blob[pos : pos + step])
        pos += step
    assert [fields(m) for m in stream.queue] == [fields(m) for m in reference]
    assert (stream.frames_received, stream.malformed_lines) == (len(lines), 0)


def test_message_parameter_order_the_decoder_relies_on() -> None:
    # rig.socketcand_lines builds frames with positional arguments (keywords cost twice as
    # much); a python-can that reorders them must fail here, not mislabel frames.
    names = list(inspect.signature(can.Message).parameters)
    assert names[:10] == [
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "channel",
        "dlc",
        "data",
        "is_fd",
        "is_rx",
    ]


def test_decode_line_kinds_python_can_does_not_handle() -> None:
    remote = decode_line(b"< rtr 1ABCDEF0 2.000001 4 >", "vcan1")
    assert isinstance(remote, can.Message)
    assert remote.is_remote_frame and remote.is_extended_id and remote.dlc == 4
    assert (remote.arbitration_id, remote.timestamp, remote.channel) == (
        0x1ABCDEF0,
        2.000001,
        "vcan1",
    )
    assert bytes(remote.data) == b""
    # A standard id written with 4..7 digits is still a standard id (8 digits: extended).
    short = decode_line(b"< frame 0123 0.5  >")
    assert isinstance(short, can.Message)
    assert (short.arbitration_id, short.is_extended_id, short.dlc) == (0x123, False, 0)
    assert decode_line(b"< ok >") is Line.REPLY
    assert decode_line(b"< echo >") is Line.REPLY
    for line in (b"< hi >", b"< ok", b"ok >", b"< ok >>", b"<< ok >", b"", b"< frame 1 1 00"):
        assert decode_line(line) is Line.MALFORMED, line


def test_encode_send_lines_and_refusals() -> None:
    std = can.Message(arbitration_id=0x12, data=[0x01, 0xF1, 0x0A], is_extended_id=False)
    assert encode_send(std) == b"< send 012 3 01 F1 0A >"
    ext = can.Message(arbitration_id=0x1AAAAAAA, data=b"", is_extended_id=True)
    assert encode_send(ext) == b"< send 1AAAAAAA 0 >"
    rtr = can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False)
    assert encode_send(rtr) == b"< sendrtr 7FF 4 >"
    refused = {
        "CAN FD": can.Message(arbitration_id=1, data=bytes(12), is_fd=True),
        "error frame": can.Message(arbitration_id=4, is_error_frame=True),
        "0x800": can.Message(arbitration_id=0x800, is_extended_id=False),
        "0x20000000": can.Message(arbitration_id=0x20000000, is_extended_id=True),
        "9 bytes": can.Message(arbitration_id=1, data=bytes(9)),
        "dlc 5 and 2 bytes": can.Message(arbitration_id=1, data=bytes(2), dlc=5),
    }
    for text, msg in refused.items():
        with pytest.raises(ValueError, match=text):
            encode_send(msg)


# ------------------------------------------------- against a scripted server

MALFORMED = {
    "non-hex id": b"< frame 18G 1.000000 0011223344556677 >",
    "hex-prefixed id": b"< frame 0x1 1.000000 00 >",
    "id too long": b"< frame 123456789 1.000000 00 >",
    "standard id out of range": b"< frame 800 1.000000 00 >",
    "extended id out of range": b"< frame 20000000 1.000000 00 >",
    "empty id": b"< frame  1.000000 00 >",
    "non-hex data": b"< frame 123 1.000000 00GG >",
    "odd data": b"< frame 123 1.000000 001 >",
    "data with a tab": b"< frame 123 1.000000 00\t11 >",
    "nine bytes": b"< frame 123 1.000000 001122334455667788 >",
    "no data field": b"< frame 123 1.000000 >",
    "extra field": b"< frame 123 1.000000 00 11 >",
    "unknown kind": b"< fdframe 123 1.000000 00 >",
    "text error reply": b"< error unknown command >",
    "non-hex error class": b"< error 1G 1.000000 >",
    "rtr dlc 9": b"< rtr 123 1.000000 9 >",
    "greeting after the handshake": b"< hi >",
    "non-ascii": b"< frame 123 1.000000 00\xe9 >",
    "nan timestamp": b"< frame 123 nan 00 >",
    "inf timestamp": b"< frame 123 inf 00 >",
    "negative timestamp": b"< frame 123 -1.000000 00 >",
    "timestamp not a number": b"< frame 123 1.0.0 00 >",
    "timestamp overflowing to inf": b"< frame 123 " + b"9" * 400 + b".0 00 >",
    "empty line": b"<>",
    "blank line": b"<  >",
    "two spaces": b"<  frame 123 1.000000 00 >",
    "unterminated line": b"< frame 123 1.000000 " + b"0" * 300,
    "junk": b"garbage\x00\xff\r\n",
    "stray >": b">",
}


@pytest.mark.parametrize("writes", ["one write", "two writes"])
@pytest.mark.parametrize("bad", MALFORMED.values(), ids=MALFORMED.keys())
@pytest.mark.realtime
@pytest.mark.loop_free
def test_malformed_line_is_one_error_frame_then_the_next_line_reads(
    fake: FakeSocketcand, make_bus, bad: bytes, writes: str
) -> None:
    bus = make_bus(fake.port)
    fake.wait_ready()
    if writes == "one write":
        fake.write(bad + GOOD)
        got = collect(bus, 2)
    else:  # the client has read the bad bytes alone before the good line comes
        fake.write(bad)
        got = read_bytes(bus, len(bad))
        fake.write(GOOD)
        got += collect(bus, 2 - len(got))
    assert len(got) == 2, got
    assert is_form_error(got[0]), got[0]
    assert is_good(got[1]), got[1]
    assert bus.recv(timeout=0.0) is None
    assert bus.malformed_lines == 1
    assert bus.recent_malformed == (bad[:80].decode("ascii", "backslashreplace")[:80],)
    assert bus.frames_received == 1
    assert bus.link_error is None


@pytest.mark.realtime
@pytest.mark.loop_free
def test_garbage_between_lines_counts_each_run_once(fake: FakeSocketcand, make_bus) -> None:
    bus = make_bus(fake.port)
    fake.wait_ready()
    frame = b"< frame %03X 1.000000 %02X >"
    fake.write(
        frame % (1, 1)
        + b"junk\x00\xff"
        + frame % (2, 2)
        + b">>>"  # one run of stray '>'
        + frame % (3, 3)
        + b"  \r\n< ok >< echo >"  # whitespace (no line), then replies consumed silently
        + frame % (4, 4)
        + b"< frame 5 <"  # a line cut short by the next one: junk
        + frame % (5, 5)
    )
    got = collect(bus, 8)
    kinds = ["E" if m.is_error_frame else m.arbitration_id for m in got]
    assert kinds == [1, "E", 2, "E", 3, 4, "E", 5]
    assert all(is_form_error(m) for m in got if m.is_error_frame)
    assert [bytes(m.data) for m in got if not m.is_error_frame] == [bytes([i]) for i in range(1, 6)]
    assert bus.malformed_lines == 3 and bus.frames_received == 5
    assert bus.recent_malformed == ("junk\x00\\xff", ">", "< frame 5 <")
    # A run of junk that spans reads is still one run.
    fake.write(b"more junk ")
    (error,) = read_bytes(bus, bus.bytes_received + 10)  # reported at once
    fake.write(b"and more" + frame % (6, 6))
    got = collect(bus, 1)
    assert is_form_error(error) and got[0].arbitration_id == 6
    assert bus.recv(timeout=0.0) is None
    assert bus.malformed_lines == 4


@pytest.mark.realtime
@pytest.mark.loop_free
def test_line_split_across_writes_at_every_position(fake: FakeSocketcand, make_bus) -> None:
    bus = make_bus(fake.port)
    fake.wait_ready()
    for cut in range(1, len(GOOD)):
        fake.write(GOOD[:cut])
        assert read_bytes(bus, bus.bytes_received + cut) == []
        fake.write(GOOD[cut:])
        (msg,) = collect(bus, 1)
        assert is_good(msg), (cut, msg)
    assert bus.frames_received == len(GOOD) - 1
    assert bus.malformed_lines == 0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_in_the_same_read_as_the_last_ok_are_kept(make_bus) -> None:
    with FakeSocketcand(after_rawmode=GOOD + GOOD) as server:
        bus = make_bus(server.port)
        assert is_good(bus.recv(timeout=0.0))  # already read with the handshake
        assert is_good(bus.recv(timeout=0.0))
        assert bus.frames_received == 2


@pytest.mark.realtime
@pytest.mark.loop_free
def test_recv_timeout_zero_reads_without_poll_or_logging(
    fake: FakeSocketcand, make_bus, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="rig.socketcand")

    class NoPoll:
        def poll(self, *args: object) -> list:
            raise AssertionError("recv(timeout=0) waited on the socket")

        def unregister(self, fd: object) -> None:
            pass

    bus = make_bus(fake.port)
    fake.wait_ready()
    bus._poller = NoPoll()  # type: ignore[assignment]  # the contract: no poll at timeout 0
    count = 3000  # about 120 KiB: more than one read
    fake.write(GOOD * count)
    got = []
    deadline = time.monotonic() + 5.0
    while len(got) < count and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.0)
        if msg is not None:
            got.append(msg)
    assert len(got) == count and all(map(is_good, got))
    assert caplog.records == []


@pytest.mark.realtime
@pytest.mark.loop_free
def test_recv_with_timeout_waits_for_data(fake: FakeSocketcand, make_bus) -> None:
    bus = make_bus(fake.port)
    fake.wait_ready()
    assert bus.recv(timeout=0.05) is None
    timer = threading.Timer(0.05, fake.write, args=(GOOD,))
    timer.start()
    assert is_good(bus.recv(timeout=5.0))
    timer.join()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_sends_reach_the_server_in_order(fake: FakeSocketcand, make_bus) -> None:
    bus = make_bus(fake.port)
    fake.wait_ready()
    bus.send(can.Message(arbitration_id=0x12, data=[0x01, 0xF1], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x1AAAAAAA, data=b"", is_extended_id=True))
    bus.send(can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=2, is_extended_id=False))
    want = b"< send 012 2 01 F1 >< send 1AAAAAAA 0 >< sendrtr 7FF 2 >"
    assert fake.wait_received(want) == want
    with pytest.raises(ValueError, match="standard CAN id"):
        bus.send(can.Message(arbitration_id=0x800, is_extended_id=False))


@pytest.mark.realtime
@pytest.mark.loop_free
def test_partial_writes_keep_the_stream_well_formed(make_bus) -> None:
    with FakeSocketcand(rcvbuf=4096) as server:
        bus = make_bus(server.port)
        server.wait_ready()
        server.pause_reading()
        lines = []
        for i in range(1_000_000):
            msg = can.Message(
                arbitration_id=i & 0x7FF, data=i.to_bytes(4, "big"), is_extended_id=False
            )
            bus.send(msg)
            lines.append(encode_send(msg))
            if bus.send_backlog_bytes:
                break
        assert bus.send_backlog_bytes, "the kernel took a million frames"
        assert bus.send_backlog_bytes <= MAX_PENDING_SEND_BYTES
        # A few more while the backlog stands: they queue behind it, in order.
        for i in range(10):
            msg = can.Message(arbitration_id=0x100 + i, data=b"\xaa", is_extended_id=False)
            bus.send(msg)
            lines.append(encode_send(msg))
        server.resume_reading()
        deadline = time.monotonic() + 10.0
        while bus.send_backlog_bytes:
            assert time.monotonic() < deadline
            assert bus.recv(timeout=0.01) is None  # each call flushes what it can
        want = b"".join(lines)
        assert server.wait_received(want[-40:], timeout=10.0) == want


@pytest.mark.realtime
@pytest.mark.loop_free
def test_server_not_reading_is_a_lost_link_then_back(make_bus) -> None:
    with FakeSocketcand(rcvbuf=4096) as server:
        bus = make_bus(server.port, reconnect_initial_s=0.01)
        server.wait_ready()
        server.pause_reading()
        msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
        with pytest.raises(can.CanOperationError) as info:
            for _ in range(1_000_000):
                started = time.monotonic()
                bus.send(msg)
                assert time.monotonic() - started < PROMPT_S  # send never blocks
        text = f"link lost: socketcand 127.0.0.1:{server.port}: server not reading"
        assert str(info.value).startswith(text)
        assert bus.link_error is not None and str(info.value) == f"link lost: {bus.link_error}"
        with pytest.raises(can.CanOperationError, match="server not reading"):
            bus.send(msg)  # same cause while down
        server.resume_reading()
        until_up(bus)
        assert (bus.reconnects, bus.link_error, bus.send_backlog_bytes) == (1, None, 0)
        server.wait_ready()
        bus.send(msg)
        assert server.wait_received(b"< send 123 8 00 00 00 00 00 00 00 00 >")


@pytest.mark.parametrize(
    ("reset", "cause"),
    [(False, "connection closed by the server"), (True, "connection reset by the server")],
)
@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_read_before_a_lost_link_are_returned_first(
    fake: FakeSocketcand, make_bus, reset: bool, cause: str
) -> None:
    bus = make_bus(fake.port, reconnect=False)
    fake.wait_ready()
    fake.write(GOOD + GOOD)  # one write, one read: one frame returned, one queued
    (first,) = read_bytes(bus, 2 * len(GOOD))
    fake.drop_client(reset=reset)
    queued, error = until_down(bus)
    assert is_good(first) and len(queued) == 1 and is_good(queued[0])
    assert error == f"link lost: socketcand 127.0.0.1:{fake.port}: {cause}"
    assert bus.link_error == f"socketcand 127.0.0.1:{fake.port}: {cause}"
    for _ in range(3):  # reconnect=False: stays down, the same text every call
        with pytest.raises(can.CanOperationError) as info:
            bus.recv(timeout=0.0)
        assert str(info.value) == error
    with pytest.raises(can.CanOperationError) as info:
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
    assert str(info.value) == error
    assert fake.connections == 1 and bus.reconnects == 0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_reconnection_attempts_are_bounded_and_back_off(make_bus) -> None:
    with FakeSocketcand() as server:
        port = server.port
        bus = make_bus(port, connect_timeout_s=0.2, reconnect_initial_s=0.01)
        server.wait_ready()
    # A server that accepts and never greets: each attempt ends after connect_timeout_s.
    with FakeSocketcand(port=port, greeting=None):
        _, error = until_down(bus)
        deadline = time.monotonic() + 0.8
        while time.monotonic() < deadline:
            with pytest.raises(can.CanOperationError) as info:
                started = time.monotonic()
                bus.recv(timeout=0.0)
            assert time.monotonic() - started < PROMPT_S
            assert str(info.value) == error
            time.sleep(0.005)
        assert bus.last_attempt_error == "no greeting within 0.2 s"
        assert bus.reconnects == 0
    with FakeSocketcand(port=port):
        until_up(bus)
        assert (bus.reconnects, bus.link_error, bus.last_attempt_error) == (1, None, None)


# ------------------------------------------------------------ constructor


@pytest.mark.realtime
@pytest.mark.loop_free
def test_nothing_listening_fails_at_once_in_one_line(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    port = free_port()
    started = time.monotonic()
    with pytest.raises(can.CanInitializationError) as info:
        SocketcandBus("can0", HOST, port, connect_timeout_s=1.0)
    assert time.monotonic() - started < 1.0 + 1.0
    assert str(info.value) == f"socketcand 127.0.0.1:{port}: connection refused"
    assert caplog.records == []
    with pytest.raises(can.CanInitializationError, match="connection refused"):
        can.Bus(interface="rig_socketcand", host=HOST, port=port, channel="can0")
    assert [r for r in caplog.records if r.name.startswith("rig")] == []


@pytest.mark.realtime
@pytest.mark.loop_free
def test_silent_server_times_out_within_connect_timeout(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.DEBUG)
    with socket.socket() as listener:  # the kernel accepts; nobody ever writes
        listener.bind((HOST, 0))
        listener.listen(1)
        port = listener.getsockname()[1]
        started = time.monotonic()
        with pytest.raises(can.CanInitializationError) as info:
            SocketcandBus("can0", HOST, port, connect_timeout_s=0.3)
        assert time.monotonic() - started < 0.3 + 1.0
    assert str(info.value) == f"socketcand 127.0.0.1:{port}: no greeting within 0.3 s"
    assert caplog.records == []


@pytest.mark.parametrize(
    ("script", "reason"),
    [
        (
            {"open_reply": b"< error no such device >"},
            "expected < ok > as reply to < open vcan3 >, got '< error no such device >'",
        ),
        (
            {"rawmode_reply": b"< error mode not supported >"},
            "expected < ok > as reply to < rawmode >, got '< error mode not supported >'",
        ),
        ({"greeting": b"< hello >"}, "expected < hi > as greeting, got '< hello >'"),
        ({"greeting": b"x" * 300}, "no greeting within 256 bytes: '" + "x" * 80 + "'"),
    ],
)
@pytest.mark.realtime
@pytest.mark.loop_free
def test_handshake_failures_name_the_reply(
    script: dict, reason: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    with FakeSocketcand(**script) as server:
        with pytest.raises(can.CanInitializationError) as info:
            SocketcandBus("vcan3", HOST, server.port)
        assert str(info.value) == f"socketcand 127.0.0.1:{server.port}: {reason}"
    assert [r for r in caplog.records if r.name.startswith("rig")] == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"channel": "can 0"}, "channel must be an interface name"),
        ({"channel": ""}, "channel must be an interface name"),
        ({"port": 0}, "port must be an integer 1..65535"),
        ({"port": "29536"}, "port must be an integer"),
        ({"connect_timeout_s": 0}, "connect_timeout_s must be a finite number > 0"),
        ({"reconnect_initial_s": float("nan")}, "reconnect_initial_s must be"),
        ({"reconnect_max_s": 0.01}, r"reconnect_max_s \(0.01\) must not be less"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SocketcandBus(**{"host": HOST, "port": 9, **kwargs})


@pytest.mark.realtime
@pytest.mark.loop_free
def test_python_can_resolves_the_interface_name(plant: SocketcandServer) -> None:
    bus = can.Bus(interface="rig_socketcand", host=HOST, port=plant.port, channel="can0")
    try:
        assert type(bus) is SocketcandBus
        assert bus.channel_info == f"socketcand 127.0.0.1:{plant.port} channel can0"
    finally:
        bus.shutdown()
    with pytest.raises(can.CanOperationError, match="bus shut down"):
        bus.recv(timeout=0.0)


# --------------------------------------------------- against the plant's server


@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_both_ways_with_the_plant_server(plant: SocketcandServer, make_bus) -> None:
    bus = make_bus(plant.port)
    assert plant.wait_for_clients(1, timeout=2.0)
    sent = [
        can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1FFFFFFF, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0x004, is_error_frame=True, is_extended_id=True),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=3, is_extended_id=False),
    ]
    plant.send_many(sent)
    got = collect(bus, len(sent))
    assert [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in got] == [
        (0x181, False, 8, bytes(range(8))),
        (0x1FFFFFFF, True, 0, b""),
        (0x004, True, 1, b"\x00"),  # socketcand carries the class only
        (0x7FF, False, 3, b""),
    ]
    assert [(m.is_error_frame, m.is_remote_frame) for m in got] == [
        (False, False),
        (False, False),
        (True, False),
        (False, True),
    ]
    assert all(abs(m.timestamp - time.time()) < 5 and m.channel == "can0" for m in got)
    assert bus.malformed_lines == 0

    bus.send(can.Message(arbitration_id=0x201, data=b"\x01\x02", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x0ABCDEF0, data=b"\x99", is_extended_id=True))
    deadline = time.monotonic() + 2.0
    at_plant: list[can.Message] = []
    while len(at_plant) < 2 and time.monotonic() < deadline:
        at_plant += plant.receive_pending()
        time.sleep(0.002)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in at_plant] == [
        (0x201, False, b"\x01\x02"),
        (0x0ABCDEF0, True, b"\x99"),
    ]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_server_restart_link_lost_then_back_by_itself(
    make_bus, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="rig.socketcand")
    first = SocketcandServer(HOST, 0, join_delay=0.01)
    port = first.port
    bus = make_bus(port, reconnect_initial_s=0.02, reconnect_max_s=0.2)
    assert first.wait_for_clients(1, timeout=2.0)
    first.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
    assert collect(bus, 1)[0].arbitration_id == 0x100
    first.close()

    _, error = until_down(bus)
    assert error == f"link lost: socketcand 127.0.0.1:{port}: connection closed by the server"
    deadline = time.monotonic() + 0.3  # nothing listens: refused attempts, same error
    while time.monotonic() < deadline:
        with pytest.raises(can.CanOperationError) as info:
            started = time.monotonic()
            bus.recv(timeout=0.0)
        assert time.monotonic() - started < PROMPT_S
        assert str(info.value) == error
        time.sleep(0.005)
    assert bus.last_attempt_error == "connection refused"

    with SocketcandServer(HOST, port, join_delay=0.01) as second:
        errors = until_up(bus)
        assert set(errors) <= {error}
        assert (bus.reconnects, bus.link_error) == (1, None)
        assert second.wait_for_clients(1, timeout=2.0)
        second.send(can.Message(arbitration_id=0x101, data=b"\x02", is_extended_id=False))
        (msg,) = collect(bus, 1)
        assert (msg.arbitration_id, bytes(msg.data)) == (0x101, b"\x02")
        bus.send(can.Message(arbitration_id=0x202, data=b"\x03", is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while not (at_plant := second.receive_pending()) and time.monotonic() < deadline:
            time.sleep(0.002)
        assert [m.arbitration_id for m in at_plant] == [0x202]
    # One line when the link went down, one when it came back; nothing per attempt.
    assert [r.levelname for r in caplog.records] == ["INFO", "INFO"]
    down, back = (r.getMessage() for r in caplog.records)
    assert down == f"{error}; reconnecting"
    assert back.startswith(f"socketcand 127.0.0.1:{port}: link back after ")


@pytest.mark.realtime
@pytest.mark.loop_free
def test_reconnect_false_stays_down(make_bus) -> None:
    first = SocketcandServer(HOST, 0, join_delay=0.01)
    port = first.port
    bus = make_bus(port, reconnect=False)
    first.close()
    _, error = until_down(bus)
    with SocketcandServer(HOST, port, join_delay=0.01) as second:
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            with pytest.raises(can.CanOperationError) as info:
                bus.recv(timeout=0.0)
            assert str(info.value) == error
            time.sleep(0.01)
        assert second.stats().clients_accepted == 0 and bus.reconnects == 0


# --------------------------------------------------------------- the proxy


@pytest.mark.realtime
@pytest.mark.loop_free
def test_proxy_injects_between_frames(plant: SocketcandServer, make_bus) -> None:
    with InjectingProxy(HOST, plant.port) as proxy:
        bus = make_bus(proxy.port)
        assert plant.wait_for_clients(1, timeout=2.0)
        plant.send(can.Message(arbitration_id=0x1, data=b"\x01", is_extended_id=False))
        assert collect(bus, 1)[0].arbitration_id == 0x1
        proxy.inject(MALFORMED["non-hex id"])
        proxy.wait_injected(1)
        plant.send(can.Message(arbitration_id=0x2, data=b"\x02", is_extended_id=False))
        first, second = collect(bus, 2)
        assert is_form_error(first) and second.arbitration_id == 0x2
        assert bus.recent_malformed == (MALFORMED["non-hex id"].decode(),)

        # Injections racing a stream of frames never land inside a line.
        frames, injections = 3000, 30

        def stream() -> None:
            for i in range(0, frames, 10):
                plant.send_many(
                    [
                        can.Message(arbitration_id=0x100, data=n.to_bytes(2, "big"))
                        for n in range(i, i + 10)
                    ]
                )
                time.sleep(0.0005)

        def inject() -> None:
            for _ in range(injections):
                proxy.inject(b"< frame 12 1.0 0 >")
                time.sleep(0.003)

        workers = [threading.Thread(target=stream), threading.Thread(target=inject)]
        for worker in workers:
            worker.start()
        got = collect(bus, frames + injections, timeout=20.0)
        for worker in workers:
            worker.join()
        good = [int.from_bytes(m.data, "big") for m in got if not m.is_error_frame]
        assert good == list(range(frames))
        assert sum(map(is_form_error, got)) == injections
        assert bus.malformed_lines == 1 + injections
        assert proxy.injected == 1 + injections


@pytest.mark.realtime
@pytest.mark.loop_free
def test_proxy_drop_connections_is_a_lost_link(plant: SocketcandServer, make_bus) -> None:
    with InjectingProxy(HOST, plant.port) as proxy:
        bus = make_bus(proxy.port, reconnect_initial_s=0.01)
        assert plant.wait_for_clients(1, timeout=2.0)
        proxy.drop_connections()
        _, error = until_down(bus)
        assert (
            error
            == f"link lost: socketcand 127.0.0.1:{proxy.port}: connection closed by the server"
        )
        until_up(bus)
        assert bus.reconnects == 1
        assert plant.wait_for_clients(1, timeout=2.0)
        plant.send(can.Message(arbitration_id=0x3, data=b"\x03", is_extended_id=False))
        assert collect(bus, 1)[0].arbitration_id == 0x3


def test_whitespace_between_lines_is_not_a_malformed_line() -> None:
    """A server or a proxy that ends its lines with a newline: nothing malformed."""
    from rig.socketcand_lines import LineStream

    stream = LineStream("can0")
    stream.feed(b"< frame 181 1.000000 0011 >\n< frame 182 1.000000 2233 >\r\n  ")
    stream.feed(b"\n< frame 183 1.000000 44 >")
    assert stream.malformed_lines == 0
    assert [m.arbitration_id for m in stream.queue] == [0x181, 0x182, 0x183]
    stream.feed(b"\n junk < frame 184 1.000000 55 >")
    assert stream.malformed_lines == 1 and stream.queue[-1].arbitration_id == 0x184
