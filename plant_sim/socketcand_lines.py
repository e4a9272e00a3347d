"""socketcand's raw-mode lines, as the plant's server reads and writes them: a frame to
a client's line (``< frame >``, ``< error >``, ``< rtr >``) and a client's ``< send >`` /
``< sendrtr >`` to a frame, both pure. `plant_sim.socketcand.SocketcandServer` serves
them; the rules for malformed input are in its module's docstring.
"""

from __future__ import annotations

import time

import can

from rig.socketcand_lines import id_field

__all__ = ["encode_line", "is_hex", "parse_send", "timestamp_text"]

_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


def is_hex(text: str) -> bool:
    # int(x, 16) alone also accepts "0x", "_", "+" and surrounding whitespace.
    return bool(text) and _HEX_DIGITS.issuperset(text)


def timestamp_text(time_ns: int) -> str:
    # socketcand prints struct timeval as %ld.%06ld; integer arithmetic avoids a
    # rounded-up "1000000" microsecond field.
    sec, usec = divmod(time_ns // 1000, 1_000_000)
    return f"{sec}.{usec:06d}"


def encode_line(msg: can.Message, stamp: str) -> bytes:
    """One outbound socketcand raw-mode line for ``msg``; ValueError if not representable."""
    if msg.is_error_frame:
        return f"< error {msg.arbitration_id & 0x1FFFFFFF:03X} {stamp} >".encode("ascii")
    if msg.is_fd:
        raise ValueError("CAN FD frames are not supported by this socketcand server")
    id_text = id_field(msg)  # the client's rule, one definition
    if msg.is_remote_frame:
        if not 0 <= msg.dlc <= 8:
            raise ValueError(f"classic CAN DLC out of range: {msg.dlc}")
        return f"< rtr {id_text} {stamp} {msg.dlc} >".encode("ascii")
    data = msg.data
    if len(data) > 8:
        raise ValueError(f"classic CAN frames carry at most 8 bytes, got {len(data)}")
    # The space before ">" is always there, also without data: python-can's parser
    # splits on it and fails on "< frame 123 1.000000 >".
    return f"< frame {id_text} {stamp} {bytes(data).hex().upper()} >".encode("ascii")


def parse_send(tokens: list[str], channel: str) -> can.Message | None:
    """``< send ID DLC B.. >`` or ``< sendrtr ID DLC >`` as a Message, None if malformed."""
    if len(tokens) < 3:
        return None
    id_text, dlc_text = tokens[1], tokens[2]
    # DLC as socketcand reads it (%hhu); python-can writes it in hex, same for 0..8.
    if not (is_hex(id_text) and len(id_text) <= 8):
        return None
    if len(dlc_text) != 1 or dlc_text not in "012345678":
        return None
    can_id, dlc = int(id_text, 16), int(dlc_text)
    extended = len(id_text) == 8  # socketcand's rule, which python-can relies on
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        return None
    now = time.time()
    if tokens[0] == "sendrtr":
        if len(tokens) != 3:
            return None
        return can.Message(
            timestamp=now,
            arbitration_id=can_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=dlc,
            channel=channel,
            is_rx=True,
        )
    byte_texts = tokens[3:]
    if len(byte_texts) != dlc or not all(len(b) <= 2 and is_hex(b) for b in byte_texts):
        return None
    return can.Message(
        timestamp=now,
        arbitration_id=can_id,
        is_extended_id=extended,
        dlc=dlc,
        data=bytes(int(b, 16) for b in byte_texts),
        channel=channel,
        is_rx=True,
    )
