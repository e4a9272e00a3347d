"""An in-process python-can bus for lockstep: controller and simulator in one process,
one thread, on simulated time, handing each other frames as `struct can_frame` records.

Registered as the python-can interface ``rig_lockstep`` (entry point in pyproject.toml);
every bus opened on the same channel name in this process is on the same bus::

    can.Bus(interface="rig_lockstep", channel="lockstep-1")

What it is for: python-can's ``virtual`` bus deep-copies every `can.Message` it sends
(~13 us a frame), and both ends build and read `can.Message` objects. Here a frame
crosses as its 16-byte record (`rig.protocol.raw.RECORD`, SocketCAN's layout, as
`rig.canframe` carries it) appended to each other bus's buffer, with its time stamp
beside it: no object made or copied. A `can.Message` is built only when one is asked
for (`recv`), as `rig.canframe.decode_record` builds it from a record; one sent with
`send` is packed as `rig.canframe.encode_record` packs it. So the batch calls the
controller's bus I/O looks for find raw records (`drain_raw`, `send_raw`: no
`can.Message` either way) and the lockstep plant uses the same (`send_raw` with the
simulated time stamps of the plant's frames). It has no `drain` or `send_many` (the
`can.Message` batches): `rig.canlog.LoggedBus` would forward those, and a logged run
reads and sends through python-can's `recv` and `send` frame by frame, as on the
virtual bus, each frame logged as it passes (the raw calls it does not forward).

Semantics, as the virtual bus with ``preserve_timestamps=True`` (what lockstep used):
a frame goes to every other bus on the channel, not back to its sender (unless
``receive_own_messages``), in the order sent; it keeps the time stamp it was sent with
(a `can.Message`'s, or the ones `send_raw` is given; 0.0 when none is); received frames
carry the channel name. Classic CAN only (a record's reach): a CAN FD frame, more than 8
bytes or an id out of range is a ValueError on `send`, as on `rig.canframe`'s bus.

Single-threaded, as lockstep is: nothing can arrive while a `recv` waits (a `recv` with
a timeout on an empty bus returns None when python-can's loop has used the timeout up).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import can

from rig.canframe import decode_record, encode_record
from rig.protocol.raw import RECORD

INTERFACE: Final = "rig_lockstep"
"""Its python-can interface name (`can.Bus(interface=INTERFACE, ...)`)."""

_CHANNELS: dict[str, list[LockstepBus]] = {}
"""Channel name -> the buses open on it, in the order they were opened."""
_UNPACK_FROM = RECORD.unpack_from
_SIZE: Final = RECORD.size
_SHIFT: Final = _SIZE.bit_length() - 1  # a count of records is the length >> this
_PART: Final = _SIZE - 1  # a length with any of these bits set is a part record
if 1 << _SHIFT != _SIZE:
    raise ValueError("rig_lockstep counts records by a shift: a record is 2**n bytes")
_ZERO_STAMPS: Final = tuple((0.0,) * n for n in range(9))
"""The time stamps of n records sent without any (0.0 each), made once (n < 9)."""


def _retarget(peers: list[LockstepBus]) -> None:
    """Each bus's `_targets`, whom its sends go to: the other buses on its channel (in
    the order they were opened), itself too if it receives its own; again whenever a
    bus opens on the channel or leaves it."""
    for bus in peers:
        bus._targets = [peer for peer in peers if peer is not bus or bus._own]


class LockstepBus(can.BusABC):
    """A python-can bus in this process (see the module docstring).

    :param channel: the bus's name: every `LockstepBus` open on it shares it.
    :param receive_own_messages: also hand a bus the frames it sent (python-can's).
    :param kwargs: passed to `can.BusABC` (``can_filters``); python-can's other
        options (``preserve_timestamps``: frames keep the sender's stamp here anyway)
        are taken and ignored.
    """

    def __init__(
        self, channel: Any = "lockstep", receive_own_messages: bool = False, **kwargs: Any
    ) -> None:
        kwargs.pop("preserve_timestamps", None)
        self.channel_id = str(channel)
        self.channel_info = f"in-process lockstep bus {self.channel_id!r}"
        self._own = bool(receive_own_messages)
        self._rx = bytearray()  # the records waiting here, oldest first
        self._stamps: list[float] = []  # their time stamps, in the same order
        self._next = 0  # the first record `recv` has not handed out yet
        self._open = True
        self._peers = _CHANNELS.setdefault(self.channel_id, [])
        self._peers.append(self)
        self._targets: list[LockstepBus] = []  # whom a send goes to (`_retarget`)
        _retarget(self._peers)
        super().__init__(channel=self.channel_id, **kwargs)

    # ------------------------------------------------------------ python-can API

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        i = self._next
        stamps = self._stamps
        if i >= len(stamps):
            return None, False
        can_id, length, data = _UNPACK_FROM(self._rx, i * _SIZE)
        stamp = stamps[i]
        if i + 1 == len(stamps):
            self._clear()
        else:
            self._next = i + 1
        return decode_record(can_id, length, data, stamp, self.channel_id), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Hand ``msg`` to the other buses on the channel (``timeout`` is ignored: it
        never blocks). ValueError for a frame a classic `can_frame` cannot carry."""
        self._check_open()
        self._deliver(encode_record(msg), (msg.timestamp,))

    def send_raw(self, records: bytes, timestamps: Sequence[float] | None = None) -> None:
        """Frames already packed as whole `struct can_frame` records (`RECORD`), in
        order, with their time stamps (one each; None: 0.0 each, as a `can.Message`
        made without one has). ValueError for a part record or a count of stamps not
        the records'; nothing goes then."""
        # (the checks and the delivery written out: three sends a lockstep cycle)
        if not self._open:
            self._check_open()
        size = len(records)
        if size & _PART:
            raise ValueError(f"rig_lockstep: {size} bytes are no whole records")
        count = size >> _SHIFT
        if timestamps is None:
            timestamps = _ZERO_STAMPS[count] if count < len(_ZERO_STAMPS) else [0.0] * count
        elif len(timestamps) != count:
            raise ValueError(f"rig_lockstep: {count} records, {len(timestamps)} time stamps")
        if count:
            for peer in self._targets:
                peer._rx += records
                peer._stamps += timestamps

    def drain_raw(self) -> bytes:
        """Every record waiting, oldest first, as one bytes object (16 bytes each); empty
        when none (python-can's filters do not apply)."""
        if not self._open:
            self._check_open()
        stamps = self._stamps
        if not stamps:
            return b""
        rx = self._rx
        start = self._next
        blob = bytes(rx[start * _SIZE :]) if start else bytes(rx)
        # `_clear` written out (twice a lockstep cycle)
        rx.clear()
        stamps.clear()
        self._next = 0
        return blob

    @property
    def pending(self) -> int:
        """Frames waiting to be read."""
        return len(self._stamps) - self._next

    def shutdown(self) -> None:
        """Leave the channel; later calls raise ``can.CanOperationError``."""
        if self._open:
            self._open = False
            self._peers.remove(self)
            _retarget(self._peers)
            self._targets = []
            if not self._peers and _CHANNELS.get(self.channel_id) is self._peers:
                del _CHANNELS[self.channel_id]
            self._clear()
        super().shutdown()

    # ------------------------------------------------------------ the channel

    def _deliver(self, records: bytes, stamps: Sequence[float]) -> None:
        for peer in self._targets:
            peer._rx += records
            peer._stamps += stamps

    def _clear(self) -> None:
        self._rx.clear()
        self._stamps.clear()
        self._next = 0

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError(f"rig_lockstep {self.channel_id}: bus shut down")
