"""How long a CAN frame is on the wire, in bits: classic frames (stuffing counted bit by
bit, with its nominal and worst-case bounds) and CAN FD frames (both phases). Pure;
`rig.busload` builds the rig's budget and its meter on these.

A classic data frame (ISO 11898-1, CAN 2.0) on the wire, in bits:

| field                                   | 11-bit id | 29-bit id  |
| --------------------------------------- | --------- | ---------- |
| SOF                                     | 1         | 1          |
| identifier (+ SRR, IDE, 18-bit ext. id) | 11        | 11 + 2 + 18|
| RTR, IDE or r1, r0                      | 3         | 3          |
| DLC                                     | 4         | 4          |
| data                                    | 8 n       | 8 n        |
| CRC-15                                  | 15        | 15         |
| CRC delimiter, ACK slot, ACK delimiter  | 3         | 3          |
| EOF                                     | 7         | 7          |
| intermission (the interframe space)     | 3         | 3          |
| **without stuff bits**                  | 47 + 8 n  | 67 + 8 n   |

Stuffing runs from SOF to the last CRC bit (g + 8 n bits, g = 34 or 54): after five
equal bits the sender inserts one of the other value, which counts in the next run (a
stuff bit may follow the CRC's last bit). How many depends on the bits, CRC included,
so `frame_bits` builds the frame bit by bit: SOF..DLC dominant where the standard says
so (RTR recessive in a remote frame; SRR and IDE recessive in an extended one), the
CRC-15 (x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, zero start, over SOF..data;
crccheck's CRC-15/CAN as a byte table), then counts. At worst a stuff bit every 4
bits after the first 5: floor((g + 8 n - 1) / 4), so 135 bits for 8 bytes with an
11-bit id, 160 with a 29-bit one (Davis, Burns, Bril, Lukkien, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35,
2007; can-utils' canbusload's "worst case" assumes one every 5 bits, 130 bits, which
real frames exceed). Error and overload frames, and CAN FD frames, are not data frames
of this bus: `rig.busload`'s meter counts them apart, without bits.

A CAN FD data frame (ISO 11898-1:2015, ISO CRC) is stuffed otherwise: dynamic stuffing
(as above) runs from SOF to the end of the data only; the CRC field (a 4-bit stuff count,
then a CRC-17 up to 16 data bytes or a CRC-21 above) has fixed stuff bits, one before it
and one after every 4 of its bits (6 or 7), whatever their values, so its length never
depends on the content. A dynamic stuff bit the last data bits would call for is not
sent: the first fixed stuff bit, of the opposite value, stands for it (CTU CAN FD's
bit_stuffing.vhd: "fixed bit-stuff should win"; the Linux kernel's can_frame_bits counts
it, one bit more for some extended frames). With the bit rate switch (BRS) the bits after
BRS up to the last CRC bit go at the data rate, the rest at the arbitration rate:

| field                                     | 11-bit id | 29-bit id | rate        |
| ----------------------------------------- | --------- | --------- | ----------- |
| SOF, identifier(s), SRR/IDE, RRS, FDF, res, BRS | 17  | 36        | arbitration |
| ESI, DLC                                  | 5         | 5         | data        |
| data (0..8, 12, 16, 20, 24, 32, 48, 64 bytes) | 8 n   | 8 n       | data        |
| stuff count, CRC-17/21, fixed stuff bits  | 27 / 32   | 27 / 32   | data        |
| CRC delimiter, ACK slot and delimiter, EOF, intermission | 13 | 13 | arbitration |

`fd_data_frame_bits` counts the two phases of a frame, dynamic stuff bits included;
`fd_worst_case_frame_bits` bounds them for any content (a stuff bit every 4 bits after the
first 5, at most floor((h - 2) / 4) of them in the h arbitration-phase bits before BRS,
the rest in the data phase). The two bits where the rate switches (BRS, CRC delimiter) are
counted whole at the arbitration rate: an upper bound, by less than a bit each.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import crccheck

__all__ = [
    "FD_DATA_LENGTHS",
    "INTERMISSION_BITS",
    "FdFrameBits",
    "crc15",
    "data_frame_bits",
    "fd_data_frame_bits",
    "fd_nominal_frame_bits",
    "fd_worst_case_frame_bits",
    "frame_bits",
    "nominal_frame_bits",
    "stuff_bits",
    "stuffed",
    "unstuffed_bits",
    "worst_case_frame_bits",
]

INTERMISSION_BITS = 3
"""The interframe space between two frames on a busy bus (no suspend, no overload)."""
_TRAILER_BITS = 3 + 7 + INTERMISSION_BITS  # CRC and ACK delimiters, ACK slot; EOF; IFS
_STUFFED_HEADER_BITS = {False: 34, True: 54}  # g: SOF..DLC plus CRC, without data
_UNSTUFFED_BITS = {False: 47, True: 67}  # the whole frame without data or stuff bits
# crccheck's CRC-15/CAN, as a byte table (its own calc costs ~7 us a frame): entry i is
# the register after shifting in byte i from a zero register
_CRC15_TABLE = tuple(crccheck.crc.Crc15Can.calc(bytes((i,))) for i in range(256))


def _data_length(dlc: int) -> int:
    """Data bytes a classic DLC announces (9..15 mean 8)."""
    return min(max(dlc, 0), 8)


def nominal_frame_bits(dlc: int, *, extended: bool = False, remote: bool = False) -> int:
    """Bits of a data (or remote) frame without stuff bits, intermission included."""
    data = 0 if remote else _data_length(dlc)
    return _UNSTUFFED_BITS[extended] + 8 * data


def worst_case_frame_bits(dlc: int, *, extended: bool = False, remote: bool = False) -> int:
    """Bits of a data (or remote) frame with the most stuff bits any content could need."""
    data = 0 if remote else _data_length(dlc)
    stuffed = _STUFFED_HEADER_BITS[extended] + 8 * data
    return _UNSTUFFED_BITS[extended] + 8 * data + (stuffed - 1) // 4


def crc15(bits: str) -> int:
    """CAN's CRC-15 of a bit string ('0' dominant, '1' recessive), as the standard
    computes it over SOF..data."""
    # SOF..data is 19 + 8 n bits (11-bit id) or 39 + 8 n: leading zeros make it whole
    # bytes for crccheck's byte-wise CRC, and leave a zero-start register as it is
    if not bits:
        return 0
    table = _CRC15_TABLE
    crc = 0
    for byte in int(bits, 2).to_bytes((len(bits) + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


def unstuffed_bits(
    arbitration_id: int,
    data: bytes | bytearray = b"",
    *,
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> str:
    """SOF through the CRC of a classic frame, before stuffing, as a bit string.

    dlc: the DLC field (default: the data's length); a remote frame carries no data.
    Raises ValueError for what no classic frame can be (an id too wide, a DLC outside
    0..15, more than 8 data bytes or fewer than the DLC announces).
    """
    width = 29 if extended else 11
    if not 0 <= arbitration_id < 1 << width:
        raise ValueError(f"arbitration id 0x{arbitration_id:x}: not a {width}-bit id")
    dlc = len(data) if dlc is None else dlc
    if not 0 <= dlc <= 15:
        raise ValueError(f"dlc {dlc}: a classic DLC is 0..15")
    payload = b"" if remote else bytes(data)
    if not remote and len(payload) != _data_length(dlc):
        raise ValueError(f"dlc {dlc} with {len(payload)} data bytes")
    rtr = "1" if remote else "0"
    if extended:
        header = (
            "0"
            + format(arbitration_id >> 18, "011b")
            + "11"  # SRR, IDE: recessive
            + format(arbitration_id & 0x3FFFF, "018b")
            + rtr
            + "00"  # r1, r0
        )
    else:
        header = "0" + format(arbitration_id, "011b") + rtr + "00"  # IDE, r0: dominant
    body = header + format(dlc, "04b")
    if payload:
        body += format(int.from_bytes(payload, "big"), f"0{8 * len(payload)}b")
    return body + format(crc15(body), "015b")


def stuff_bits(bits: str) -> int:
    """Stuff bits a sender inserts into `bits` (SOF..CRC): one after every five equal bits,
    itself the first of the next run."""
    count = 0
    run = 0
    last = ""
    for bit in bits:
        if bit == last:
            run += 1
            if run == 5:
                count += 1
                last = "1" if bit == "0" else "0"  # the stuff bit
                run = 1
        else:
            last, run = bit, 1
    return count


def stuffed(bits: str) -> str:
    """`bits` (SOF..CRC) as sent, stuff bits in place."""
    out = []
    run = 0
    last = ""
    for bit in bits:
        out.append(bit)
        if bit == last:
            run += 1
            if run == 5:
                last = "1" if bit == "0" else "0"
                out.append(last)
                run = 1
        else:
            last, run = bit, 1
    return "".join(out)


def data_frame_bits(
    arbitration_id: int,
    data: bytes | bytearray = b"",
    *,
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> int:
    """Exact length on the wire of a classic data (or remote) frame, stuff bits and
    intermission included. Raises ValueError as `unstuffed_bits` does."""
    bits = unstuffed_bits(arbitration_id, data, extended=extended, remote=remote, dlc=dlc)
    return len(bits) + stuff_bits(bits) + _TRAILER_BITS


def frame_bits(frame: can.Message) -> int | None:
    """`data_frame_bits` of a python-can frame; None for what is no classic data or
    remote frame (an error frame, a CAN FD frame, an impossible one)."""
    if frame.is_error_frame or frame.is_fd:
        return None
    data = bytes(frame.data or b"")
    try:
        return data_frame_bits(
            frame.arbitration_id,
            data[: _data_length(frame.dlc)],
            extended=frame.is_extended_id,
            remote=frame.is_remote_frame,
            dlc=frame.dlc,
        )
    except (ValueError, TypeError):
        return None


# --- CAN FD ------------------------------------------------------------------------

FD_DATA_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths a CAN FD DLC can announce (DLC 0..15)."""
_FD_ARBITRATION_HEADER_BITS = {False: 17, True: 36}  # SOF..BRS
_FD_DATA_HEADER_BITS = 5  # ESI, DLC
_FD_TRAILER_BITS = 1 + 1 + 1 + 7 + INTERMISSION_BITS  # CRC delim., ACK slot, delim.; EOF; IFS


def _fd_crc_field_bits(length: int) -> int:
    """Stuff count (4), CRC-17 or CRC-21, and their fixed stuff bits (6 or 7)."""
    return 4 + 17 + 6 if length <= 16 else 4 + 21 + 7


def _fd_length(length: int) -> int:
    if length not in FD_DATA_LENGTHS:
        raise ValueError(f"{length} data bytes: a CAN FD frame carries one of {FD_DATA_LENGTHS}")
    return length


@dataclass(frozen=True, slots=True)
class FdFrameBits:
    """A CAN FD frame's bits at each rate (without BRS, all at the arbitration rate)."""

    arbitration_bits: int
    data_bits: int

    def duration_s(self, arbitration_bit_s: float, data_bit_s: float) -> float:
        """Its time on the bus, s."""
        return self.arbitration_bits / arbitration_bit_s + self.data_bits / data_bit_s


def _stuffed_after(bits: str) -> list[int]:
    """Where a sender puts stuff bits in `bits`: the index of the bit each one follows."""
    after = []
    run = 0
    last = ""
    for i, bit in enumerate(bits):
        if bit == last:
            run += 1
            if run == 5:
                after.append(i)
                last = "1" if bit == "0" else "0"
                run = 1
        else:
            last, run = bit, 1
    return after


def fd_data_frame_bits(
    arbitration_id: int,
    data: bytes | bytearray = b"",
    *,
    extended: bool = False,
    bitrate_switch: bool = True,
    error_state: bool = False,
) -> FdFrameBits:
    """Exact bits of a CAN FD data frame on the wire (ISO CRC), dynamic and fixed stuff
    bits and intermission included, split by rate. error_state: the sender's ESI
    (recessive: error passive). Raises ValueError for an id too wide or a length no DLC
    announces."""
    width = 29 if extended else 11
    if not 0 <= arbitration_id < 1 << width:
        raise ValueError(f"arbitration id 0x{arbitration_id:x}: not a {width}-bit id")
    length = _fd_length(len(data))
    brs, esi = "1" if bitrate_switch else "0", "1" if error_state else "0"
    if extended:  # base id, SRR and IDE recessive, the extension, RRS dominant
        ident = (
            format(arbitration_id >> 18, "011b")
            + "11"
            + format(arbitration_id & 0x3FFFF, "018b")
            + "0"
        )
    else:
        ident = format(arbitration_id, "011b") + "00"  # RRS, IDE: dominant
    head = "0" + ident + "10" + brs  # SOF ... FDF recessive, res dominant, BRS
    dynamic = head + esi + format(FD_DATA_LENGTHS.index(length), "04b")
    if data:
        dynamic += format(int.from_bytes(bytes(data), "big"), f"0{8 * length}b")
    # a stuff bit due after the last data bit is the CRC field's first fixed one
    after = [i for i in _stuffed_after(dynamic) if i < len(dynamic) - 1]
    in_arbitration = sum(1 for i in after if i < len(head) - 1)
    arbitration = len(head) + in_arbitration + _FD_TRAILER_BITS
    data_phase = len(dynamic) - len(head) + len(after) - in_arbitration + _fd_crc_field_bits(length)
    if not bitrate_switch:
        return FdFrameBits(arbitration + data_phase, 0)
    return FdFrameBits(arbitration, data_phase)


def fd_nominal_frame_bits(
    length: int, *, extended: bool = False, bitrate_switch: bool = True
) -> FdFrameBits:
    """Bits of a CAN FD data frame without dynamic stuff bits (its fixed ones included)."""
    head = _FD_ARBITRATION_HEADER_BITS[extended]
    data = _FD_DATA_HEADER_BITS + 8 * _fd_length(length) + _fd_crc_field_bits(length)
    arbitration = head + _FD_TRAILER_BITS
    if not bitrate_switch:
        return FdFrameBits(arbitration + data, 0)
    return FdFrameBits(arbitration, data)


def fd_worst_case_frame_bits(
    length: int, *, extended: bool = False, bitrate_switch: bool = True
) -> FdFrameBits:
    """Bits of a CAN FD data frame with the most dynamic stuff bits any content could
    need, as many of them at the (slower) arbitration rate as can be there."""
    nominal = fd_nominal_frame_bits(length, extended=extended, bitrate_switch=bitrate_switch)
    head = _FD_ARBITRATION_HEADER_BITS[extended]
    dynamic = head + _FD_DATA_HEADER_BITS + 8 * _fd_length(length)
    # one after bit 5, 9, 13, ...: each followed by another bit of the stuffed region
    total = (dynamic - 2) // 4
    if not bitrate_switch:
        return FdFrameBits(nominal.arbitration_bits + total, 0)
    in_arbitration = (head - 2) // 4  # those following a bit before BRS
    return FdFrameBits(
        nominal.arbitration_bits + in_arbitration, nominal.data_bits + total - in_arbitration
    )
