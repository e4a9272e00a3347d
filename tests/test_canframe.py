"""rig.canframe.CanframeBus, the `struct can_frame` transport of `rigctl run --sim`, and
its server (plant_sim.canframe_server) beside the simulator's socketcand server.

- a record is the can_frame python-can's socketcan interface writes for the frame,
  and reads back as the frame it was (every kind a classic frame can be);
- through python-can's own `can.Bus(interface="rig_canframe", ...)`: frames both ways,
  a cycle's frames in one write, the shared bus (one client's frames reach the other),
  a drain that takes everything waiting at once;
- a record cut across two reads comes whole with the second; a record no classic frame
  can be (len over 8) is one form-error frame, and the records after it are whole;
- the link dropping: what was read still comes, then every read and send raises
  python-can's CanOperationError with the same text, which the controller's bus I/O
  names (rig.protocol.link_error_text) as a lost link;
- one bus served twice: a socketcand client sees a canframe client's frames, and the
  other way round;
- `--hw canframe://HOST:PORT` and `--hw rig_canframe:HOST:PORT` open it, and the same
  over a Unix socket (`@NAME`, `/PATH`); an address where nothing listens is one line;
- python-can's log records during a run never reach the run's log at WARNING;
- `rigctl run --sim --duration 2` runs over it (its CAN log's journal names the channel).

Socket tests run on the wall clock (marked realtime) with 2 s bounds on every wait; no
timing is asserted.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame

from controller.bus_io import BusIO
from plant_sim.canframe_server import CanframeServer
from plant_sim.served_bus import ServedBus
from plant_sim.socketcand import SocketcandServer
from rig import protocol
from rig.canframe import (
    CAN_EFF_FLAG,
    FRAME,
    CanframeBus,
    Endpoint,
    decode_record,
    encode_record,
    parse_channel,
)
from rig.cli.bus_open import open_hardware_bus, python_can_log_during_run
from rig.socketcand_lines import CAN_ERR_PROT, form_error_frame
from rig.zenoh_session import free_loopback_endpoint
from tests.host_tolerant import tolerant_config

WAIT_S = 2.0

FRAMES = [
    can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x01\x02\x03"),
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(range(8))),
    can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\xff" * 8),
    can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
    can.Message(arbitration_id=0x00000004, is_extended_id=True, is_error_frame=True, dlc=8,
                data=b"\x00\x00\x10\x00\x00\x00\x00\x00"),
]  # fmt: skip


def same(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.is_error_frame == b.is_error_frame
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


# --- the record (no socket) ---------------------------------------------------------


@pytest.mark.parametrize("frame", FRAMES, ids=lambda f: f"{f.arbitration_id:x}")
def test_a_record_is_what_python_cans_socketcan_writes_and_reads_back(frame):
    record = encode_record(frame)
    # as the kernel reads it: python-can also copies the DLC into len8_dlc (byte 7),
    # which a classic frame's reader ignores (it counts only for len 8 with DLC 9..15)
    assert FRAME.unpack(record) == FRAME.unpack(build_can_frame(frame))
    assert len(record) == FRAME.size == 16
    back = decode_record(*FRAME.unpack(record), 1.5, "canframe://x:1")
    assert same(back, frame), (back, frame)
    assert back.timestamp == 1.5 and back.is_rx and back.channel == "canframe://x:1"


def test_frames_no_classic_can_frame_carries_are_refused():
    with pytest.raises(ValueError, match="CAN FD"):
        encode_record(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
    with pytest.raises(ValueError, match="out of range"):
        encode_record(can.Message(arbitration_id=0x800, is_extended_id=False))


def test_a_record_with_more_than_8_bytes_is_a_form_error_frame():
    frame = decode_record(0x181, 9, bytes(8), 2.0)
    assert frame.is_error_frame and frame.arbitration_id == CAN_ERR_PROT
    assert frame.timestamp == 2.0


def test_channel_strings():
    assert parse_channel("canframe://127.0.0.1:29537") == Endpoint("127.0.0.1", 29537)
    assert parse_channel("127.0.0.1:29537").address == ("127.0.0.1", 29537)
    assert parse_channel("[::1]:5").text == "[::1]:5"
    assert parse_channel("localhost:5").host == "127.0.0.1"
    abstract = parse_channel("canframe://@rig-sim")
    assert abstract.is_unix and abstract.address == "\0rig-sim" and abstract.text == "@rig-sim"
    assert parse_channel("/run/rig.sock").address == "/run/rig.sock"
    assert parse_channel("h:0", listening=True).port == 0
    assert parse_channel("@", listening=True).address == ""  # the kernel picks a name
    for bad in ("127.0.0.1", "canframe://:5", "h:0", "h:x", "@", "@a b"):
        with pytest.raises(ValueError, match="expected canframe://"):
            parse_channel(bad)


def test_python_cans_records_during_a_run_are_counted_and_never_at_warning():
    seen: list[logging.LogRecord] = []

    class Seen(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record)

    root = logging.getLogger()
    handler = Seen(logging.DEBUG)
    root.addHandler(handler)
    saved_level = root.level
    root.setLevel(logging.DEBUG)
    try:
        with python_can_log_during_run() as kept:
            noisy = logging.getLogger("can.socketcand")
            for _ in range(300):
                noisy.warning("Got incomplete message => waiting for more data")
            logging.getLogger("can.interfaces.x").error("socket failed")
    finally:
        root.removeHandler(handler)
        root.setLevel(saved_level)
    python_can = [r for r in seen if r.name.startswith("can")]
    assert len(python_can) == 301
    assert {r.levelno for r in python_can} == {logging.DEBUG, logging.INFO}
    assert not [r for r in python_can if r.levelno >= logging.WARNING]
    line = kept.summary_line()
    assert line is not None and line.startswith("python-can logged 301 records during the run")
    assert "300 x WARNING can.socketcand: 'Got incomplete message" in line
    assert logging.getLogger("can").propagate  # restored
    with python_can_log_during_run() as quiet:
        pass
    assert quiet.summary_line() is None


# --- over a socket ------------------------------------------------------------------


def until(condition, server=None, timeout_s: float = WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server is not None:
            server.poll(0.005)
        got = condition()
        if got:
            return got
        if server is None:
            time.sleep(0.002)
    raise AssertionError("not within the bound")


def drain_until(bus: CanframeBus, count: int, server=None) -> list[can.Message]:
    frames: list[can.Message] = []

    def enough() -> bool:
        frames.extend(bus.drain())
        return len(frames) >= count

    until(enough, server)
    return frames


@pytest.fixture
def server():
    with CanframeServer() as served:
        yield served


@pytest.fixture
def buses():
    opened: list[can.BusABC] = []

    def factory(port: int, **kwargs) -> can.BusABC:
        bus = can.Bus(interface="rig_canframe", channel=f"127.0.0.1:{port}", **kwargs)
        opened.append(bus)
        return bus

    yield factory
    for bus in opened:
        bus.shutdown()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_frames_both_ways_through_python_cans_bus(server, buses):
    bus = buses(server.port)
    assert isinstance(bus, CanframeBus)
    until(lambda: server.serving, server)
    bus.send_many(FRAMES[:3])  # one write
    bus.send(FRAMES[3])
    got = until(server.receive_pending, server)
    got += until(lambda: server.receive_pending() or (len(got) >= 4 and [None]), server)
    got = [frame for frame in got if frame is not None]
    assert len(got) == 4 and all(same(a, b) for a, b in zip(got, FRAMES[:4], strict=True))
    server.send_many(FRAMES)
    first = bus.recv(timeout=WAIT_S)  # python-can's recv: one frame
    assert first is not None and same(first, FRAMES[0])
    rest = drain_until(bus, len(FRAMES) - 1)
    assert all(same(a, b) for a, b in zip(rest, FRAMES[1:], strict=True))
    assert bus.recv(timeout=0.0) is None  # nothing more: at once
    assert server.stats().frames_in == 4 and server.stats().frames_out == len(FRAMES)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_drain_takes_everything_waiting_and_records_without_messages(server, buses):
    bus = buses(server.port)
    until(lambda: server.serving, server)
    many = [can.Message(arbitration_id=0x180 + i % 8, is_extended_id=False, data=bytes([i % 256]))
            for i in range(500)]  # fmt: skip
    server.send_many(many)
    frames = drain_until(bus, 500)
    assert [bytes(f.data) for f in frames] == [bytes(m.data) for m in many]
    server.send_many(many[:2])
    records = until(bus.drain_records)
    assert records == [(0x180, b"\x00"), (0x181, b"\x01")]
    extended = can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x07")
    server.send_many([extended])
    assert until(bus.drain_records) == [(0x1ABCDEF0 | CAN_EFF_FLAG, b"\x07")]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_one_clients_frames_reach_the_other_not_itself(server, buses):
    a, b = buses(server.port), buses(server.port)
    until(lambda: server.stats().clients_connected == 2, server)
    a.send(FRAMES[1])
    got = drain_until(b, 1, server)
    assert same(got[0], FRAMES[1])
    assert a.drain() == []
    assert [same(f, FRAMES[1]) for f in server.receive_pending()] == [True]


@pytest.fixture
def raw_server():
    """A listening socket whose accepted connection the test writes bytes to."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        yield listener


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_record_cut_across_two_reads_comes_whole_with_the_second(raw_server, buses):
    bus = buses(raw_server.getsockname()[1])
    peer, _ = raw_server.accept()
    with peer:
        one, two = encode_record(FRAMES[1]), encode_record(FRAMES[3])
        peer.sendall(one + two[:7])
        got = drain_until(bus, 1)
        assert len(got) == 1 and same(got[0], FRAMES[1])
        time.sleep(0.05)
        assert bus.drain() == []  # 7 bytes: no frame yet
        peer.sendall(two[7:] + FRAME.pack(0x181, 12, bytes(8)) + one)
        got = drain_until(bus, 3)
        assert same(got[0], FRAMES[3])
        assert got[1].is_error_frame and got[1].arbitration_id == CAN_ERR_PROT
        assert same(got[2], FRAMES[1])  # after the bad record, in step
        assert bus.malformed_records == 1


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_lost_link_raises_python_cans_error_which_the_bus_io_names(raw_server, buses):
    bus = buses(raw_server.getsockname()[1])
    peer, _ = raw_server.accept()
    peer.sendall(encode_record(FRAMES[2]))
    time.sleep(0.05)
    peer.close()
    time.sleep(0.05)
    first = bus.recv(timeout=WAIT_S)  # what came before the close comes first
    assert first is not None and same(first, FRAMES[2])
    texts = []
    for _ in range(2):
        with pytest.raises(can.CanOperationError) as info:
            bus.recv(timeout=0.0)
        texts.append(protocol.link_error_text(info.value))
    port = raw_server.getsockname()[1]
    assert texts == [f"link lost: canframe 127.0.0.1:{port}: connection closed by the server"] * 2
    with pytest.raises(can.CanOperationError, match="link lost"):
        bus.send(FRAMES[1])
    with pytest.raises(can.CanOperationError, match="link lost"):
        bus.drain()
    bus_io = BusIO(bus)
    inbox = bus_io.read()
    assert inbox.link_error == texts[0] and bus_io.link_errors == 1


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_server_that_stops_reading_loses_the_link_not_the_loop(raw_server, buses):
    bus = buses(raw_server.getsockname()[1])
    peer, _ = raw_server.accept()
    with peer:
        frame = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
        started = time.monotonic()
        with pytest.raises(can.CanOperationError, match="server not reading"):
            for _ in range(1_000_000):
                bus.send_many([frame] * 16)
        assert time.monotonic() - started < WAIT_S  # never blocked


@pytest.mark.realtime
@pytest.mark.loop_free
def test_nothing_listening_is_one_line():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(can.CanInitializationError) as info:
        CanframeBus(host="127.0.0.1", port=port)
    assert str(info.value) == f"canframe 127.0.0.1:{port}: connection refused"


@pytest.mark.realtime
@pytest.mark.loop_free
def test_hw_channel_strings_open_it(server):
    for channel in (f"canframe://127.0.0.1:{server.port}", f"rig_canframe:127.0.0.1:{server.port}"):
        bus = open_hardware_bus(channel)
        try:
            assert isinstance(bus, CanframeBus)
            assert bus.channel == f"canframe://127.0.0.1:{server.port}"
        finally:
            bus.shutdown()


@pytest.mark.realtime
@pytest.mark.loop_free
@pytest.mark.parametrize("where", ["@", "file"])
def test_over_a_unix_socket_abstract_or_a_file(where, tmp_path):
    path = "@" if where == "@" else str(tmp_path / "bus.sock")
    with CanframeServer(path=path) as unix_server:
        name = unix_server.endpoint.text
        assert name.startswith("@") and len(name) > 1 if where == "@" else name == path
        for channel in (f"canframe://{name}", f"rig_canframe:{name}"):
            bus = open_hardware_bus(channel)
            try:
                assert bus.channel == f"canframe://{name}"
                until(lambda: unix_server.serving, unix_server)
                bus.send_many(FRAMES[1:3])
                got = until(unix_server.receive_pending, unix_server)
                assert same(got[0], FRAMES[1])
                unix_server.send_many([FRAMES[3]])
                assert same(drain_until(bus, 1)[0], FRAMES[3])
            finally:
                bus.shutdown()
            until(lambda: not unix_server.serving, unix_server)
    if where == "file":
        assert not Path(path).exists()  # removed at close
    with pytest.raises(can.CanInitializationError, match="connection refused"):
        CanframeBus(f"canframe://{name}")


@pytest.mark.realtime
@pytest.mark.loop_free
def test_one_bus_served_to_socketcand_and_canframe_clients(server, buses):
    with SocketcandServer(threaded=False, join_delay=0.0) as text_server:
        served = ServedBus((text_server, server))
        framed = buses(server.port)
        # a raw socketcand client: its handshake needs the server polled meanwhile
        sock = socket.create_connection(("127.0.0.1", text_server.port), timeout=WAIT_S)
        try:
            sock.sendall(b"< open can0 >< rawmode >")
            until(lambda: text_server.serving and server.serving, served)
            framed.send(FRAMES[1])
            until(lambda: served.receive_pending(), served)
            plant = can.Message(arbitration_id=0x281, is_extended_id=False, data=b"\x09")
            served.send_many([plant])
            seen = drain_until(framed, 1, served)
            assert same(seen[0], plant)
            text = b""
            deadline = time.monotonic() + WAIT_S
            while b"< frame 281 " not in text and time.monotonic() < deadline:
                served.poll(0.005)
                sock.settimeout(0.05)
                with contextlib.suppress(TimeoutError):
                    text += sock.recv(4096)
            assert b"< frame 181 " in text  # the canframe client's frame
            assert b"< frame 281 " in text  # the plant's
            sock.sendall(b"< send 123 1 7 >")
            got = until(served.receive_pending, served)
            assert [f.arbitration_id for f in got] == [0x123]
            relayed = drain_until(framed, 1, served)
            assert relayed[0].arbitration_id == 0x123
        finally:
            sock.close()
            served.close()


@pytest.mark.realtime
def test_rigctl_run_sim_runs_over_it(tmp_path: Path):
    """Two seconds of `rigctl run --sim` (1 ms cycles on the wall clock, host-tolerant
    configuration): it ends by itself, its bus never lost, its journal naming the
    canframe:// channel (the simulator's Unix socket), and nothing of python-can's
    log on its output."""
    log = tmp_path / "run.log"
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--sim", "--duration", "2",
         "--zenoh-listen", free_loopback_endpoint(), "--flight-dir", str(tmp_path / "flight"),
         "--config", str(tolerant_config(tmp_path)), "--can-log", str(log)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    output = done.stdout + done.stderr
    assert done.returncode == 0, output[-3000:]
    assert "can_frame records on @" in output  # a Unix socket's abstract name
    header = json.loads(Path(f"{log}.journal.jsonl").read_text().splitlines()[0])
    assert str(header.get("channel", "")).startswith("canframe://@"), header
    assert "link_errors 0" in output, output[-3000:]
    assert "python-can logged" not in output
    assert "WARNING" not in output and "incomplete message" not in output


@pytest.mark.realtime
@pytest.mark.loop_free
def test_records_sent_are_the_frames_send_many_writes(raw_server, buses):
    """`send_records` writes, byte for byte, what `send_many` writes of the same frames
    (the rig's, a 29-bit id, an error frame), in one write; a record no classic frame
    is refuses them all; the bus I/O writes its SYNC and commands as records, counted
    for the bus load as frames, and a lost link's sends as failed."""
    from rig.protocol import ValveMode

    bus = buses(raw_server.getsockname()[1])
    peer, _ = raw_server.accept()
    with peer:
        frames = [FRAMES[0], FRAMES[1], FRAMES[2], FRAMES[3], FRAMES[5]]
        bus.send_many(frames)
        expected = b"".join(encode_record(f) for f in frames)
        got = b""
        while len(got) < len(expected):
            got += peer.recv(4096)
        records = [protocol.as_record(f) for f in frames]
        assert bus.send_records(records) == len(frames)
        again = b""
        while len(again) < len(expected):
            again += peer.recv(4096)
        assert got == again == expected
        for bad in ([(0x100, bytes(9))], [(0x800, b"")], [(-1, b"")], [(1 << 32, b"")]):
            with pytest.raises(ValueError):
                bus.send_records([(0x080, b"\x01"), *bad])
        io = BusIO(bus)
        io.send_sync()
        io.send_commands(ValveMode.ACTIVE, (0.25, -0.5))
        wire = b""
        while len(wire) < 3 * FRAME.size:
            wire += peer.recv(4096)
        sent = [protocol.decode(decode_record(i, n, d, 0.0)) for i, n, d in FRAME.iter_unpack(wire)]
        assert sent[0] == protocol.Sync(1)
        assert [(c.valve, c.mode, c.counter, c.sync_counter) for c in sent[1:]] == [
            (1, ValveMode.ACTIVE, 1, 1), (2, ValveMode.ACTIVE, 1, 1),
        ]  # fmt: skip
        assert io.bus_load.frames == 3 and io.send_errors == 0
    bus.shutdown()
    io.send_sync()
    io.send_commands(ValveMode.NULL, (0.0, 0.0))
    assert io.send_errors == 3 and io.bus_load.frames == 3


@pytest.mark.realtime
@pytest.mark.loop_free
def test_records_drained_with_a_bad_one_among_them(raw_server, buses):
    """A record with a len over 8 among good ones, read as records: a form error in its
    place, the others whole and in order."""
    bus = buses(raw_server.getsockname()[1])
    peer, _ = raw_server.accept()
    with peer:
        one = encode_record(FRAMES[1])
        peer.sendall(one + FRAME.pack(0x181, 12, bytes(8)) + one)
        records = []
        until(lambda: records.extend(bus.drain_records()) or len(records) >= 3)
        assert records[0] == records[2] == (0x181, b"\x01\x02\x03")
        assert records[1] == protocol.as_record(form_error_frame())
        assert bus.malformed_records == 1
