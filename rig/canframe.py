"""A python-can bus of Linux `struct can_frame` records on a local stream socket: what
the simulator's CAN costs per frame when SocketCAN hardware is not there.

`rigctl run --sim` talks to its simulator process over this, on a Unix socket with an
abstract name the kernel picked (`canframe://@NAME`: a write costs less there than on
loopback TCP); `--hw canframe://ADDRESS` opens one by hand (`HOST:PORT` on loopback,
`@NAME`, or a Unix socket's `/PATH`: `Endpoint`), and it is registered as the
python-can interface ``rig_canframe`` (entry point in pyproject.toml), so that any
program opens one with::

    can.Bus(interface="rig_canframe", channel="127.0.0.1:PORT")  # or "@NAME"

The stream is nothing but 16-byte records both ways, in SocketCAN's own layout
(``<linux/can.h>``: ``can_id`` with the EFF/RTR/ERR flags, ``len``, three bytes of
padding, eight data bytes; native byte order, as a ``CAN_RAW`` socket gives them):
no greeting, no text, no per-frame formatting. What it costs per frame is what a
SocketCAN socket costs: a read takes everything the kernel holds into one buffer made
beforehand (`recv_into`, many frames per system call, `struct.iter_unpack` on them),
and a cycle's frames go out in one write (`send_many`). `drain` hands every frame that
is waiting at once (the controller's one read per cycle), `drain_records` the same as
plain ``(can_id with flags, data)`` pairs, with no `can.Message` built; `send_records`
writes such pairs (the controller's SYNC and commands), and a write with nothing
waiting before it goes straight to the kernel (no copy into the send backlog).

A record whose ``len`` is over 8 cannot be a classic frame: it is handed on as one CAN
form-error frame in its place (`rig.socketcand_lines.form_error_frame`, as the
socketcand client does with a malformed line) and counted. A record cut across two
reads is kept until its rest comes. Frames carry the time of the read that brought
them (`time.time()`, the clock sent frames are logged with); the stream has no times.

The link: when the server closes the connection, or a read or write fails, or 16 KiB
of written frames stay unsent (the server stopped reading), the link is lost for good
(no reconnection: the simulator that served it is gone): the frames already read are
still returned, then every `recv` and `send` raises ``can.CanOperationError("link lost:
canframe ADDRESS: CAUSE")``, the same text each time (python-can's contract for a
failed bus; the controller names it with `rig.protocol.link_error_text`). Nothing is
logged, ever. Not thread-safe: one thread reads and sends (the controller's loop).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import select
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Final, NoReturn

import can

# one wording of a socket's failure for both clients (the socketcand client's)
from rig.protocol.fast import CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG, as_record
from rig.protocol.raw import RECORD
from rig.socketcand import _os_reason
from rig.socketcand_lines import form_error_frame

__all__ = [
    "CAN_EFF_FLAG",
    "CAN_ERR_FLAG",
    "CAN_RTR_FLAG",
    "FRAME",
    "CanframeBus",
    "Endpoint",
    "decode_record",
    "encode_record",
    "parse_channel",
]

FRAME: Final = RECORD
"""One `struct can_frame` (CAN_MTU, 16 bytes): can_id with flags, len, pad, data[8]
(`rig.protocol.raw.RECORD`, what the bus I/O reads and writes raw)."""
CAN_EFF_MASK: Final = 0x1FFFFFFF
CAN_SFF_MASK: Final = 0x000007FF

_RECV_BYTES: Final = 65536  # 4096 records: everything one cycle can bring, and more
MAX_PENDING_SEND_BYTES: Final = 16384
"""Unsent bytes beyond this mean the server stopped reading: the link is declared lost."""
_SEND_FLAGS: Final = getattr(socket, "MSG_NOSIGNAL", 0)  # EPIPE, never SIGPIPE


@dataclass(frozen=True, slots=True)
class Endpoint:
    """Where a stream of records is served: a TCP port (on loopback, the house rule)
    or a Unix socket, a file's path or a Linux abstract name (``@NAME``; ``@`` alone,
    to listen on, lets the kernel pick a free name). A Unix socket's write costs less
    than loopback TCP's (no TCP stack on the way), which `rigctl run --sim` uses."""

    host: str = ""
    port: int = 0
    path: str = ""  # a Unix socket's: "/file" or "@name"

    @property
    def is_unix(self) -> bool:
        return bool(self.path)

    @property
    def text(self) -> str:
        """As a channel string writes it, after ``canframe://``."""
        if self.path:
            return self.path
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"

    @property
    def family(self) -> socket.AddressFamily:
        if self.path:
            return socket.AF_UNIX
        return socket.AF_INET6 if ":" in self.host else socket.AF_INET

    @property
    def address(self) -> str | tuple[str, int]:
        """The socket's address: "\\0name" for an abstract name ("" for ``@``: autobind)."""
        if self.path == "@":
            return ""  # Linux's autobind: a free abstract name
        if self.path:
            return "\0" + self.path[1:] if self.path.startswith("@") else self.path
        return self.host, self.port

    @classmethod
    def from_socket_name(cls, name: object) -> Endpoint:
        """A bound Unix socket's name (`getsockname`) as an Endpoint."""
        text = name.decode() if isinstance(name, bytes) else str(name)
        return cls(path="@" + text[1:] if text.startswith("\0") else text)


def parse_channel(channel: str, *, listening: bool = False) -> Endpoint:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6), ``@NAME`` or ``/PATH`` (a Unix socket),
    ``canframe://`` in front allowed, as an Endpoint; ValueError naming what was
    expected. listening: port 0 and a bare ``@`` (pick one) allowed."""
    text = channel.removeprefix("canframe://")
    if text.startswith(("/", "@")):
        if (text == "@" and not listening) or "\0" in text or any(c.isspace() for c in text):
            raise ValueError(f"expected canframe://@NAME or canframe:///PATH, got {channel!r}")
        return Endpoint(path=text)
    host, sep, port = text.rstrip("/").rpartition(":")
    lowest = 0 if listening else 1
    if not sep or not host or not port.isdigit() or not lowest <= int(port) < 65536:
        raise ValueError(
            f"expected canframe://HOST:PORT, canframe://@NAME or canframe:///PATH, got {channel!r}"
        )
    host = host.strip("[]")
    return Endpoint(host="127.0.0.1" if host == "localhost" else host, port=int(port))


def encode_record(msg: can.Message) -> bytes:
    """`msg` as one `struct can_frame`: the id, flags, length and data python-can's
    socketcan interface writes (`build_can_frame`) for a classic frame, the padding
    zero (python-can copies the DLC into ``len8_dlc``, which only a length of 8 with a
    DLC of 9..15 gives a meaning); ValueError for a frame a classic `can_frame` cannot
    carry (CAN FD, more than 8 bytes, an id out of range)."""
    if msg.is_fd:
        raise ValueError("canframe: CAN FD frames are not supported")
    arbitration_id = msg.arbitration_id
    if arbitration_id < 0 or arbitration_id > (
        CAN_EFF_MASK if msg.is_extended_id or msg.is_error_frame else CAN_SFF_MASK
    ):
        raise ValueError(f"canframe: id 0x{arbitration_id:X} out of range")
    can_id, data = as_record(msg)  # the id with its flags, as a record's
    dlc = msg.dlc
    if not 0 <= dlc <= 8 or len(data) > 8:
        raise ValueError(f"canframe: a classic frame has 0..8 bytes, got dlc {dlc}")
    return FRAME.pack(can_id, dlc, data)


def decode_record(
    can_id: int, length: int, data: bytes, timestamp: float, channel: Any = None
) -> can.Message:
    """One record's fields (`FRAME.unpack`) as the `can.Message` python-can's socketcan
    interface makes of it; a ``len`` over 8 as one form-error frame instead."""
    if length > 8:
        frame = form_error_frame(channel)
        frame.timestamp = timestamp
        return frame
    extended = bool(can_id & CAN_EFF_FLAG)
    remote = bool(can_id & CAN_RTR_FLAG)
    error = bool(can_id & CAN_ERR_FLAG)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & (CAN_EFF_MASK if extended or error else CAN_SFF_MASK),
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        dlc=length,
        data=None if remote else data[:length],
        is_rx=True,
        channel=channel,
        check=False,  # the fields are a record's: in range by construction
    )


class CanframeBus(can.BusABC):
    """A python-can bus on a stream of `struct can_frame` records (a simulator's).

    :param channel: ``HOST:PORT``, ``@NAME`` or ``/PATH`` (a Unix socket), with or
        without ``canframe://`` in front (python-can's channel string); or None with
        ``host`` and ``port``, or ``path``.
    :param host: the server's address, when ``channel`` does not give it.
    :param port: the server's TCP port, likewise.
    :param path: the server's Unix socket (``@NAME`` for an abstract one), likewise.
    :param connect_timeout_s: bound on connecting.
    :param kwargs: passed to `can.BusABC` (``can_filters``).
    :raises can.CanInitializationError: one line naming the address and the reason,
        when nothing can be reached there; nothing is logged.
    :raises ValueError: for a channel or port that is not one.
    """

    def __init__(
        self,
        channel: str | None = None,
        host: str | None = None,
        port: int | None = None,
        *,
        path: str | None = None,
        connect_timeout_s: float = 2.0,
        **kwargs: Any,
    ) -> None:
        if channel is not None:
            endpoint = parse_channel(str(channel))
        elif path is not None:
            endpoint = parse_channel(path)
        elif host is not None and port is not None:
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
                raise ValueError(f"CanframeBus: port must be an integer 1..65535, got {port!r}")
            endpoint = parse_channel(f"[{host}]:{port}")
        else:
            raise ValueError("CanframeBus: give channel='HOST:PORT' (or '@NAME'), or host and port")
        self.endpoint = endpoint
        self._where = endpoint.text
        self.channel = f"canframe://{self._where}"
        self.channel_info = f"can_frame records on {self._where}"
        self.link_error: str | None = None
        """Why the link is down (``"canframe HOST:PORT: CAUSE"``), None while up."""
        self.frames_received = 0
        self.malformed_records = 0
        """Records with a ``len`` over 8 (each handed on as one form-error frame)."""
        self._lost_text = ""
        self._queue: collections.deque[can.Message] = collections.deque()
        self._buffer = bytearray(_RECV_BYTES)
        self._view = memoryview(self._buffer)
        self._fill = 0  # bytes of a record cut short, at the buffer's start
        self._tx = bytearray()
        try:
            if endpoint.is_unix:
                family, address = endpoint.family, endpoint.address
            else:  # (a name resolved once, here)
                family, _, _, _, address = socket.getaddrinfo(
                    endpoint.host, endpoint.port, type=socket.SOCK_STREAM
                )[0]
            sock = socket.socket(family, socket.SOCK_STREAM)
        except (OSError, UnicodeError) as exc:
            raise can.CanInitializationError(f"canframe {self._where}: {exc}") from None
        try:
            sock.settimeout(float(connect_timeout_s))
            sock.connect(address)
            sock.setblocking(False)
            if not endpoint.is_unix:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            sock.close()
            if isinstance(exc, TimeoutError):
                text = f"no connection within {connect_timeout_s:g} s"
            elif exc.errno == errno.ENOENT:
                text = "no such socket (connection refused)"
            else:
                text = _os_reason(exc.errno, exc)
            raise can.CanInitializationError(f"canframe {self._where}: {text}") from None
        self._sock: socket.socket | None = sock
        self._poller = select.poll()
        self._poller.register(sock, select.POLLIN)
        super().__init__(channel=self.channel, **kwargs)

    # ------------------------------------------------------------ python-can API

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue
        if not queue:
            if self._sock is None:
                raise can.CanOperationError(self._lost_text)
            self._read()
            if (
                not queue
                and (timeout is None or timeout > 0)
                and self._poller.poll(None if timeout is None else timeout * 1000.0)
            ):
                self._read()
            if not queue:
                return None, False  # BusABC.recv calls again with the time left
        return queue.popleft(), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` on the connection; never blocks (``timeout`` is ignored).

        ValueError for a frame a classic `can_frame` cannot carry;
        ``can.CanOperationError("link lost: ...")`` once the link is lost.
        """
        record = encode_record(msg)
        if self._sock is None:
            raise can.CanOperationError(self._lost_text)
        self._write(record)

    def send_many(self, msgs: Iterable[can.Message]) -> int:
        """Every frame of ``msgs`` in one write, in order; the number sent. All are
        encoded first: on ValueError none is sent. Raises as `send` once the link is
        lost."""
        records = [encode_record(msg) for msg in msgs]
        if self._sock is None:
            raise can.CanOperationError(self._lost_text)
        if records:
            self._write(b"".join(records))
        return len(records)

    def send_records(self, records: Iterable[tuple[int, bytes]]) -> int:
        """`send_many` of frames given as `drain_records` gives them, ``(can_id with
        its EFF/RTR/ERR flags, data)``, no `can.Message` built: each one `struct
        can_frame` (``len`` the data's length), in one write; the number sent. All are
        checked first: ValueError for data over 8 bytes or an id out of range, and none
        is sent. Raises as `send` once the link is lost."""
        pack = FRAME.pack
        out = []
        for can_id, data in records:
            n = len(data)
            if (
                n > 8
                or not 0 <= can_id <= 0xFFFFFFFF
                or (not can_id & _LONG_ID_FLAGS and can_id & _ABOVE_SFF)
            ):
                raise ValueError(f"canframe: no classic frame has can_id 0x{can_id:X}, {n} bytes")
            out.append(pack(can_id, n, data))
        if self._sock is None:
            raise can.CanOperationError(self._lost_text)
        if out:
            self._write(out[0] if len(out) == 1 else b"".join(out))
        return len(out)

    def drain(self) -> list[can.Message]:
        """Every frame waiting, at once, oldest first (one read of what the kernel
        holds; python-can's filters applied); empty when none. Raises
        ``can.CanOperationError`` when the link is lost and no frame is left."""
        if self._sock is not None:
            self._read_safely()
        queue = self._queue
        if not queue and self._sock is None:
            raise can.CanOperationError(self._lost_text)
        frames = list(queue)
        queue.clear()
        if self._filters is not None:
            frames = [frame for frame in frames if self._matches_filters(frame)]
        return frames

    def drain_records(self) -> list[tuple[int, bytes]]:
        """As `drain`, as ``(can_id with its EFF/RTR/ERR flags, data)`` pairs and no
        `can.Message` built (python-can's filters do not apply). A record with a
        ``len`` over 8 comes as ``(CAN_ERR_FLAG | CAN_ERR_PROT, form-error data)``."""
        queue = self._queue
        if queue:  # read by `recv` before, not yet taken
            records = [as_record(frame) for frame in queue]
            queue.clear()
        else:
            records = []
        if self._sock is not None:
            try:
                self._read(records)
            except can.CanOperationError:
                if not records:
                    raise
        elif not records:
            raise can.CanOperationError(self._lost_text)
        return records

    def drain_raw(self) -> bytes:
        """As `drain_records`, as the records themselves: every whole `struct can_frame`
        waiting, oldest first, in one bytes object (16 bytes each, `FRAME`'s layout; a
        record with a ``len`` over 8 replaced by the form-error frame's record), no
        tuple and no `can.Message` made (python-can's filters do not apply): the
        controller's read, one copy of what one `recv_into` brought. Raises as
        `drain_records`."""
        queue = self._queue
        head = b""
        if queue:  # read by `recv` before, not yet taken
            head = b"".join(FRAME.pack(i, len(d), d) for i, d in map(as_record, queue))
            queue.clear()
        blob = b""
        if self._sock is not None:
            try:
                blob = self._read_raw()
            except can.CanOperationError:
                if not head:
                    raise
        elif not head:
            raise can.CanOperationError(self._lost_text)
        return head + blob if head else blob

    def send_raw(self, records: bytes) -> None:
        """Frames already packed as `struct can_frame` records (`FRAME`'s layout, whole
        ones: ValueError otherwise, and nothing sent), in one write: the controller's
        SYNC and commands (`rig.protocol.fast.encode_sync_raw`, `encode_commands_raw`),
        which make classic frames only. Raises as `send` once the link is lost."""
        if len(records) % 16:
            raise ValueError(f"canframe: {len(records)} bytes are no whole records")
        sock = self._sock
        if sock is None:
            raise can.CanOperationError(self._lost_text)
        if self._tx:
            self._write(records)
            return
        # `_write` written out for the usual case, nothing waiting (a call saved a send)
        try:
            sent = sock.send(records, _SEND_FLAGS)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._lose(_os_reason(exc.errno, exc))
        if sent < len(records):
            self._tx += records[sent:]
            if len(self._tx) > MAX_PENDING_SEND_BYTES:
                self._lose(f"server not reading ({len(self._tx)} bytes unsent)")

    def fileno(self) -> int:
        """The socket's descriptor (for select; python-can's Notifier uses it)."""
        return self._sock.fileno() if self._sock is not None else -1

    @property
    def send_backlog_bytes(self) -> int:
        """Bytes of sent frames the kernel has not taken yet (flushed on the next call)."""
        return len(self._tx)

    def shutdown(self) -> None:
        """Close the connection; later calls raise ``CanOperationError``."""
        super().shutdown()
        self._close()
        self.link_error = f"canframe {self._where}: bus shut down"
        self._lost_text = f"link lost: {self.link_error}"

    # ------------------------------------------------------------ the stream

    def _read_safely(self) -> None:
        """`_read`, its lost link kept for the call after the frames already read."""
        with contextlib.suppress(can.CanOperationError):
            self._read()

    def _receive(self) -> tuple[int, int]:
        """One recv_into of whatever the kernel holds, after the cut record kept: the
        bytes of whole records at the buffer's start, and the end of what it holds
        (`_keep_cut` once they are read)."""
        fill = self._fill
        try:
            got = self._sock.recv_into(self._view[fill:])  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            return 0, fill
        except OSError as exc:
            self._lose(_os_reason(exc.errno, exc))
        if not got:
            self._lose("connection closed by the server")
        end = fill + got
        whole = end - end % 16
        self.frames_received += whole // 16
        return whole, end

    def _keep_cut(self, whole: int, end: int) -> None:
        """The record cut short by the last read to the buffer's front."""
        self._fill = end - whole
        if self._fill:
            self._view[: self._fill] = self._view[whole:end]

    def _read_raw(self) -> bytes:
        """`_read`, its whole records as they are (those over 8 bytes replaced)."""
        whole, end = self._receive()
        if not whole:
            self._fill = end
            return b""
        blob = bytes(self._view[:whole])
        if max(blob[4::16]) > 8:  # (each record's len; the usual case: none over 8)
            out = []
            for can_id, length, data in _ITER_UNPACK(blob):
                if length > 8:
                    self.malformed_records += 1
                    out.append(_FORM_ERROR_RECORD)
                else:
                    out.append(FRAME.pack(can_id, length, data))
            blob = b"".join(out)
        self._keep_cut(whole, end)
        return blob

    def _read(self, records: list[tuple[int, bytes]] | None = None) -> None:
        """One recv_into of whatever the kernel holds, its whole records decoded into
        the queue (or, given `records`, appended there as pairs)."""
        view = self._view
        iter_unpack = _ITER_UNPACK
        whole, end = self._receive()
        if whole:
            now = time.time()
            if records is None:
                queue, channel = self._queue, self.channel
                for can_id, length, data in iter_unpack(view[:whole]):
                    if length > 8:
                        self.malformed_records += 1
                    queue.append(decode_record(can_id, length, data, now, channel))
            elif max(self._buffer[4:whole:16]) <= 8:  # (each record's len; the usual case)
                records += [
                    (can_id, data[:length]) for can_id, length, data in iter_unpack(view[:whole])
                ]
            else:
                for can_id, length, data in iter_unpack(view[:whole]):
                    if length > 8:
                        self.malformed_records += 1
                        records.append((_FORM_ERROR_ID, _FORM_ERROR_DATA))
                    else:
                        records.append((can_id, data[:length]))
        self._keep_cut(whole, end)

    def _write(self, payload: bytes) -> None:
        """`payload` onto the connection: straight to the kernel when nothing waits
        before it (the usual case: no copy kept), else after what waits."""
        if self._tx:
            self._tx += payload
            self._flush()
            return
        try:
            sent = self._sock.send(payload, _SEND_FLAGS)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._lose(_os_reason(exc.errno, exc))
        if sent < len(payload):
            self._tx += payload[sent:]
            if len(self._tx) > MAX_PENDING_SEND_BYTES:
                self._lose(f"server not reading ({len(self._tx)} bytes unsent)")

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
        self._close()
        self.link_error = f"canframe {self._where}: {reason}"
        self._lost_text = f"link lost: {self.link_error}"
        raise can.CanOperationError(self._lost_text)

    def _close(self) -> None:
        sock, self._sock = self._sock, None
        self._tx.clear()
        self._fill = 0
        if sock is not None:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._poller.unregister(sock)
            sock.close()


_FORM_ERROR_ID, _FORM_ERROR_DATA = as_record(form_error_frame())
_FORM_ERROR_RECORD = FRAME.pack(_FORM_ERROR_ID, len(_FORM_ERROR_DATA), _FORM_ERROR_DATA)
_ITER_UNPACK = FRAME.iter_unpack
_LONG_ID_FLAGS = CAN_EFF_FLAG | CAN_ERR_FLAG  # ids of 29 bits
_ABOVE_SFF = CAN_EFF_MASK & ~CAN_SFF_MASK
