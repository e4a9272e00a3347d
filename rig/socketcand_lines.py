"""socketcand's raw-mode lines, as the client reads and writes them: decoding a
server line into a python-can frame (pure), encoding a send, and `LineStream`, which
cuts the server's byte stream into lines. `rig.socketcand.SocketcandBus` drives these
over its link; nothing here holds a socket, and the only clock read is the wall-clock
stamp of a form-error frame.

Lines from the server
---------------------

===================================== ===============================================
line                                  result
===================================== ===============================================
``< frame ID SEC.USEC HEX >``         data frame as python-can builds it: ID of exactly
                                      8 hex digits extended, 1..7 standard (<= 0x7FF);
                                      HEX contiguous, 0..8 bytes; ``is_rx`` and
                                      ``channel`` set
``< error CLASS SEC.USEC >``          error frame as python-can builds it: id CLASS &
                                      0x1FFFFFFF, extended, ``data=[0]``
``< rtr ID SEC.USEC DLC >``           remote frame, DLC 0..8 (python-can 4.6 drops it)
``< ok >``, ``< echo >``              consumed, nothing returned
anything else                         malformed: dropped, counted, one form-error frame
===================================== ===============================================

Malformed are: a bad ID (not hex, too long, out of range), data that is not hex, of odd
length or longer than 8 bytes, a missing data field, an unknown kind, a text error
reply (``< error unknown command >``), non-ASCII bytes, a timestamp that is not a
finite number >= 0 (NaN, inf, negative, not a number as ``float()`` reads one), a
``<`` without ``>`` within 256 bytes, and bytes outside ``< >`` (a run of them counts
once, however many reads it spans). Fields are separated by exactly one space, as
socketcand writes them.
"""

from __future__ import annotations

import collections
import math
import time
from enum import Enum
from typing import Any, Final

import can

__all__ = [
    "CAN_ERR_PROT",
    "CAN_ERR_PROT_FORM",
    "MAX_LINE_BYTES",
    "Line",
    "LineStream",
    "decode_line",
    "encode_send",
    "form_error_frame",
    "id_field",
]

# Error frames as SocketCAN defines them (linux/can/error.h): the class bits are in the
# id, the details in the 8 data bytes. A malformed line is reported as a protocol
# violation of type "frame format error", location unspecified: what a CAN controller
# reports for a frame it could not read.
CAN_ERR_PROT: Final = 0x00000008
"""Error class: protocol violations, details in data[2] (type) and data[3] (location)."""
CAN_ERR_PROT_FORM: Final = 0x02
"""data[2] of a CAN_ERR_PROT error frame: frame format error."""
CAN_ERR_DLC: Final = 8
"""Error frames always carry 8 data bytes."""
_FORM_ERROR_DATA: Final = bytes([0, 0, CAN_ERR_PROT_FORM, 0, 0, 0, 0, 0])

# socketcand's own lines are < 60 bytes; a '<' that stays open longer is not a line.
MAX_LINE_BYTES: Final = 256
_RECENT_MALFORMED: Final = 5
_RECENT_MALFORMED_CHARS: Final = 80

_HEX_DIGITS: Final = "0123456789abcdefABCDEF"
_DLC_BY_TEXT: Final = {str(n): n for n in range(9)}
_REPLIES: Final = frozenset({"ok", "echo"})
_INF: Final = math.inf


class Line(Enum):
    """What a line that is not a frame is."""

    REPLY = "reply"
    """A server reply (``< ok >``, ``< echo >``): consumed silently."""
    MALFORMED = "malformed"
    """Not a line of the protocol."""


_REPLY: Final = Line.REPLY
_MALFORMED: Final = Line.MALFORMED


# ----------------------------------------------------------------------- decoding (pure)


def _can_id(text: str) -> tuple[int, bool] | None:
    """(id, extended) from socketcand's ID field, or None if it is not one."""
    size = len(text)
    # int(text, 16) alone would also take "0x1", "1_0", "+1" and surrounding whitespace.
    if not 0 < size <= 8 or text.strip(_HEX_DIGITS):
        return None
    value = int(text, 16)
    if size == 8:
        return (value, True) if value <= 0x1FFFFFFF else None
    return (value, False) if value <= 0x7FF else None


def _stamp(text: str) -> float | None:
    """Seconds from a SEC.USEC field, or None unless it is a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if 0.0 <= value < _INF else None  # NaN compares false


# The ids socketcand writes (%03X) and their lower-case spelling, looked up instead of
# validated and converted: the cheapest check on the path every frame takes.
_STANDARD_IDS: Final = {
    **{f"{n:03x}": n for n in range(0x800)},
    **{f"{n:03X}": n for n in range(0x800)},
}
# can.Message(timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame,
# channel, dlc, data, is_fd, is_rx): positional, because keyword arguments make the
# constructor about twice as slow (~0.5 us more a frame, a third of the decoding);
# tests/test_socketcand_client.py holds python-can's parameter order to this.
_Message: Final = can.Message


def _decode_text(body: str, channel: Any) -> can.Message | Line:
    """`decode_line` for a line without its closing '>', as text decoded with
    surrogateescape (non-ASCII bytes become surrogates, which `isascii` sees)."""
    fields = body.split(" ")
    count = len(fields)
    # "< frame 123 1.000000 00 " splits into ["<", "frame", ..., "00", ""]; with no data
    # the data field is "" between two spaces, and a missing field makes one fewer.
    if count < 3 or fields[0] != "<" or fields[-1] or not body.isascii():
        return _MALFORMED
    kind = fields[1]
    if kind == "frame":
        if count != 6:
            return _MALFORMED
        id_text = fields[2]
        can_id = _STANDARD_IDS.get(id_text)
        if can_id is None:
            parsed = _can_id(id_text)
            if parsed is None:
                return _MALFORMED
            can_id, extended = parsed
        else:
            extended = False
        try:
            stamp = float(fields[3])
        except ValueError:
            return _MALFORMED
        hex_text = fields[4]
        if not 0.0 <= stamp < _INF or len(hex_text) > 16:
            return _MALFORMED
        try:
            data = bytearray.fromhex(hex_text)
        except ValueError:
            return _MALFORMED
        dlc = len(data)
        if dlc + dlc != len(hex_text):  # fromhex skips whitespace such as tabs
            return _MALFORMED
        return _Message(stamp, can_id, extended, False, False, channel, dlc, data, False, True)
    if kind == "error":
        if count != 5:  # also "< error unknown command >": a text reply, not a frame
            return _MALFORMED
        class_text = fields[2]
        stamp = _stamp(fields[3])
        if not 0 < len(class_text) <= 8 or class_text.strip(_HEX_DIGITS) or stamp is None:
            return _MALFORMED
        # As python-can: socketcand sends no error details, so one zero data byte.
        return can.Message(
            timestamp=stamp,
            arbitration_id=int(class_text, 16) & 0x1FFFFFFF,
            is_extended_id=True,
            is_error_frame=True,
            dlc=1,
            data=bytearray(1),
            is_rx=True,
            channel=channel,
        )
    if kind == "rtr":
        if count != 6:
            return _MALFORMED
        parsed = _can_id(fields[2])
        stamp = _stamp(fields[3])
        dlc = _DLC_BY_TEXT.get(fields[4])
        if parsed is None or stamp is None or dlc is None:
            return _MALFORMED
        return can.Message(
            timestamp=stamp,
            arbitration_id=parsed[0],
            is_extended_id=parsed[1],
            is_remote_frame=True,
            dlc=dlc,
            is_rx=True,
            channel=channel,
        )
    if count == 3 and kind in _REPLIES:
        return _REPLY
    return _MALFORMED


def decode_line(line: bytes, channel: Any = None) -> can.Message | Line:
    """The frame one complete line ``< ... >`` carries, `Line.REPLY` or `Line.MALFORMED`.

    Pure and total: never raises, whatever the bytes (see the module docstring's table).
    """
    if not line.endswith(b">") or line.count(b"<") != 1 or line.count(b">") != 1:
        return _MALFORMED
    return _decode_text(line[:-1].decode("ascii", "surrogateescape"), channel)


def form_error_frame(channel: Any = None) -> can.Message:
    """The error frame that stands for one malformed line: a CAN frame format error,
    stamped with the wall clock (the server gave no time we could trust)."""
    return can.Message(
        timestamp=time.time(),
        arbitration_id=CAN_ERR_PROT,
        is_extended_id=True,
        is_error_frame=True,
        dlc=CAN_ERR_DLC,
        data=bytearray(_FORM_ERROR_DATA),
        is_rx=True,
        channel=channel,
    )


def id_field(msg: can.Message) -> str:
    """The frame's id as socketcand writes it: 8 hex digits for an extended (29-bit)
    id, 3 for a standard (11-bit) one (socketcand's own rule, which readers rely on).
    Raises ValueError for an id out of its range."""
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        if not 0 <= can_id <= 0x1FFFFFFF:
            raise ValueError(f"extended CAN id out of range 0..0x1FFFFFFF: {can_id:#x}")
        return f"{can_id:08X}"
    if not 0 <= can_id <= 0x7FF:
        raise ValueError(f"standard CAN id out of range 0..0x7FF: {can_id:#x}")
    return f"{can_id:03X}"


def encode_send(msg: can.Message) -> bytes:
    """The ``< send ID DLC B0 .. >`` (or ``< sendrtr ID DLC >``) line for ``msg``.

    Raises ValueError, naming what is wrong, for frames socketcand's raw mode cannot
    carry: CAN FD, error frames, ids out of range, more than 8 bytes, a dlc that
    disagrees with the data.
    """
    if msg.is_fd:
        raise ValueError("socketcand raw mode carries classic CAN only, not CAN FD frames")
    if msg.is_error_frame:
        raise ValueError("an error frame cannot be sent (socketcand has no command for it)")
    ident = id_field(msg).encode("ascii")
    dlc = msg.dlc
    if msg.is_remote_frame:
        if not 0 <= dlc <= 8:
            raise ValueError(f"classic CAN DLC out of range 0..8: {dlc}")
        return b"< sendrtr %s %d >" % (ident, dlc)
    data = msg.data
    if len(data) > 8 or dlc != len(data):
        raise ValueError(
            f"classic CAN frames carry 0..8 bytes with dlc equal to their length, "
            f"got dlc {dlc} and {len(data)} bytes"
        )
    if not data:
        return b"< send %s 0 >" % ident
    return b"< send %s %d %s >" % (ident, dlc, data.hex(" ").upper().encode("ascii"))


# ------------------------------------------------------------------------ the byte stream


class LineStream:
    """Cuts the server's byte stream into lines and decodes them into `queue`, in order.

    Holds at most `MAX_LINE_BYTES` of an incomplete line between reads. Every malformed
    line, and every run of bytes outside ``< >``, becomes one `form_error_frame` in the
    queue, is counted in `malformed_lines` and kept (truncated) in `recent_malformed`.
    """

    def __init__(self, channel: Any = None) -> None:
        self.channel = channel
        self.queue: collections.deque[can.Message] = collections.deque()
        self.frames_received = 0
        """Frames decoded (data, remote and error frames), not counting malformed lines."""
        self.malformed_lines = 0
        self.recent_malformed: collections.deque[str] = collections.deque(maxlen=_RECENT_MALFORMED)
        self._tail = ""  # an incomplete line (decoded), always starting with "<"
        self._in_junk = False  # the last bytes consumed were junk, already counted

    def feed(self, data: bytes) -> None:
        """Decode every complete line of what was buffered plus ``data``."""
        # One decode for the whole read; a non-ASCII byte becomes a lone surrogate, so
        # that only the line holding it is malformed (str.isascii is O(1)).
        text = data.decode("ascii", "surrogateescape")
        if self._tail:
            text = self._tail + text
        bodies = text.split(">")
        tail = bodies.pop()
        append = self.queue.append
        channel = self.channel
        frames = 0
        for body in bodies:
            start = body.rfind("<")
            if start:  # -1: no line at all; > 0: junk before the line
                if start < 0:
                    self._junk(body + ">")
                    continue
                self._junk(body[:start])
                body = body[start:]
            self._in_junk = False
            item = _decode_text(body, channel)
            if item is _REPLY:
                continue
            if item is _MALFORMED:
                self._malformed(body + ">")
                continue
            append(item)
            frames += 1
        if tail:
            start = tail.rfind("<")
            if start < 0:
                # Without a '<' nothing here can become a line: junk now, not later.
                self._junk(tail)
                tail = ""
            else:
                if start:
                    self._junk(tail[:start])
                    tail = tail[start:]
                self._in_junk = False
                if len(tail) > MAX_LINE_BYTES:
                    self._malformed(tail)
                    self._in_junk = True  # the rest of it, up to its '>', is the same line
                    tail = ""
        self._tail = tail
        self.frames_received += frames

    def reset(self) -> None:
        """Forget the incomplete line (the connection it came from is gone)."""
        self._tail = ""
        self._in_junk = False

    def _junk(self, raw: str) -> None:
        # whitespace between lines is no line at all (a server or a proxy that ends
        # its lines with a newline): only what is more than that is malformed
        if not self._in_junk and not raw.isspace():
            self._in_junk = True
            self._malformed(raw)

    def _malformed(self, raw: str) -> None:
        self.malformed_lines += 1
        head = raw[:_RECENT_MALFORMED_CHARS].encode("ascii", "surrogateescape")
        self.recent_malformed.append(
            head.decode("ascii", "backslashreplace")[:_RECENT_MALFORMED_CHARS]
        )
        self.queue.append(form_error_frame(self.channel))
