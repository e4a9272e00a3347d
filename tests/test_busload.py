"""rig.frame_bits and rig.busload: classic CAN frames' lengths on the wire against hand-worked frames, the
published worst case and the standard's rules (CRC, stuffing, destuffing), and the meter's
report."""

from __future__ import annotations

import random
import re
from dataclasses import replace

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig import protocol
from rig.busload import (
    BusLoadMeter,
    bitrate_text,
    budget,
    budget_table,
    cycle_path,
    main,
    rig_schedule,
)
from rig.config import RigConfig, SamplingMode
from rig.frame_bits import (
    FD_DATA_LENGTHS,
    FdFrameBits,
    crc15,
    data_frame_bits,
    fd_data_frame_bits,
    fd_nominal_frame_bits,
    fd_worst_case_frame_bits,
    frame_bits,
    nominal_frame_bits,
    stuff_bits,
    stuffed,
    unstuffed_bits,
    worst_case_frame_bits,
)

SETTINGS = settings(deadline=None, max_examples=200)
TRAILER = "1" + "11" + "1111111"  # CRC delimiter, ACK slot (as sent) and delimiter, EOF
IFS_BITS = 3


def reference_crc15(bits: str) -> int:
    """The standard's shift-register description of the CRC, bit by bit (Bosch CAN 2.0,
    part A, 3.1.1): independent of the module's byte table."""
    crc = 0
    for bit in bits:
        feedback = int(bit) ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def destuff(wire: str) -> str:
    """What a receiver does: after five equal bits the next one must differ and is dropped."""
    out = []
    run, last, i = 0, "", 0
    while i < len(wire):
        bit = wire[i]
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        i += 1
        if run == 5 and i < len(wire):
            assert wire[i] != bit, f"stuff error at bit {i}"
            last, run = wire[i], 1
            i += 1
    return "".join(out)


# --- the CRC ---------------------------------------------------------------------------


def test_crc15_check_value_of_the_catalogue():
    """CRC-15/CAN's check value (the CRC catalogue): 0x059E for b'123456789'."""
    bits = "".join(format(b, "08b") for b in b"123456789")
    assert crc15(bits) == 0x059E == reference_crc15(bits)


@SETTINGS
@given(bits=st.text(alphabet="01", min_size=1, max_size=140))
def test_crc15_is_the_shift_register_crc_for_any_length(bits):
    assert crc15(bits) == reference_crc15(bits)
    # a receiver that runs the register over the CRC too ends at zero
    assert reference_crc15(bits + format(crc15(bits), "015b")) == 0


# --- hand-worked frames ----------------------------------------------------------------


def test_all_zero_frame():
    """Id 0, no data: SOF, id, RTR, IDE, r0 and DLC are 19 dominant bits, and the CRC of
    zeros from a zero register is zero: 34 zeros, so a stuff bit after zeros 5, 10, 15,
    20, 25, 30 (each a one that starts a run of its own): 6, and 47 + 6 = 53 bits."""
    bits = unstuffed_bits(0x000, b"")
    assert bits == "0" * 34
    assert stuffed(bits) == "000001" * 6 + "0000"
    assert stuff_bits(bits) == 6
    assert data_frame_bits(0x000, b"") == 53


def test_highest_standard_id_no_data():
    """Id 0x7FF, no data. SOF 0, eleven ones, RTR IDE r0 DLC seven zeros; CRC 0x272F
    (010011100101111, from the shift register). Stuffing: 0 11111[0] 11111[0] 1
    0000000 0 -> [1] after five of those eight zeros; the CRC's tail 1111 stops at
    four: 3 stuff bits, 47 + 3 = 50."""
    bits = unstuffed_bits(0x7FF, b"")
    assert bits[:19] == "0" + "1" * 11 + "0" * 7
    assert int(bits[19:], 2) == 0x272F == reference_crc15(bits[:19])
    assert stuffed(bits) == "0" + "11111" + "0" + "11111" + "0" + "1" + "00000" + "1" + (
        "000" + "10011100101111"
    )
    assert data_frame_bits(0x7FF, b"") == 50


def test_a_rig_sync_frame():
    """SYNC (0x080) with counter 42: 0 00010000000 000 0001 00101010, CRC 0x221A
    (010001000011010). The SOF and the id's first three zeros make four; after the id's
    one come thirteen zeros (the id's last seven, RTR, IDE, r0, the DLC's first three):
    [1] after five and after ten; no other run reaches five. 2 stuff bits: 47 + 8 + 2."""
    bits = unstuffed_bits(protocol.SYNC_ID, b"\x2a")
    assert bits == "0" + "00010000000" + "000" + "0001" + "00101010" + "010001000011010"
    assert reference_crc15(bits[:-15]) == 0x221A
    wire = stuffed(bits)
    assert wire == "00001" + "00000" + "1" + "00000" + "1" + "000100101010010001000011010"
    assert stuff_bits(bits) == 2
    assert data_frame_bits(protocol.SYNC_ID, b"\x2a") == 57


def test_the_frame_on_the_wire_is_what_a_receiver_takes_back():
    """A remote frame and an extended one: the fields where the standard puts them (RTR
    recessive; SRR and IDE recessive, r1 r0 dominant), destuffed to the same bits."""
    remote = unstuffed_bits(0x123, extended=False, remote=True, dlc=8)
    assert remote[:19] == "0" + format(0x123, "011b") + "1" + "00" + "1000"
    assert len(remote) == 34  # no data bits in a remote frame
    ext = unstuffed_bits(0x1234567, b"\xde\xad", extended=True)
    ident = format(0x1234567, "029b")
    assert ext[:39] == "0" + ident[:11] + "11" + ident[11:] + "0" + "00" + "0010"
    assert ext[39:55] == format(0xDEAD, "016b")
    for bits in (remote, ext):
        assert destuff(stuffed(bits)) == bits
    assert data_frame_bits(0x123, remote=True, dlc=8) == 47 + stuff_bits(remote)


# --- nominal and worst case --------------------------------------------------------------


def test_nominal_and_worst_case_lengths():
    """Without stuffing 47 + 8 n (11-bit) and 67 + 8 n (29-bit); at worst
    floor((g + 8 n - 1) / 4) stuff bits more, g = 34 or 54: 135 and 160 bits for 8 bytes
    (Davis et al. 2007), 55 and 80 for none."""
    assert [nominal_frame_bits(n) for n in (0, 1, 8)] == [47, 55, 111]
    assert [nominal_frame_bits(n, extended=True) for n in (0, 8)] == [67, 131]
    assert worst_case_frame_bits(8) == 135
    assert worst_case_frame_bits(8, extended=True) == 160
    assert worst_case_frame_bits(0) == 55 and worst_case_frame_bits(0, extended=True) == 80
    assert worst_case_frame_bits(7) == 47 + 56 + (34 + 56 - 1) // 4 == 125
    # a remote frame carries no data whatever its DLC
    assert nominal_frame_bits(8, remote=True) == 47
    assert worst_case_frame_bits(8, remote=True) == 55


def test_the_worst_case_formula_is_what_the_stuffing_rule_gives_at_worst():
    """Five equal bits then runs of four that each merge with the stuff bit before them:
    a stuff bit every 4 bits, floor((n - 1) / 4) in n bits; no string does worse."""
    rng = random.Random(7)
    for n in range(1, 140):
        worst = ("0" * 5 + "".join(("1111", "0000")[i % 2] for i in range(n // 4 + 1)))[:n]
        assert stuff_bits(worst) == max(0, (n - 1) // 4), n
        for _ in range(20):
            bits = "".join(rng.choice("01") for _ in range(n))
            assert stuff_bits(bits) <= max(0, (n - 1) // 4)


frames = st.builds(
    lambda ext, remote, ident, data, dlc: (
        ident if ext else ident & 0x7FF,
        b"" if remote else data,
        ext,
        remote,
        dlc if remote else len(data),
    ),
    st.booleans(),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.integers(0, 8),
)


@SETTINGS
@given(frame=frames)
def test_any_frame_between_no_and_worst_case_stuffing(frame):
    ident, data, ext, remote, dlc = frame
    bits = unstuffed_bits(ident, data, extended=ext, remote=remote, dlc=dlc)
    wire = stuffed(bits)
    assert destuff(wire) == bits
    assert not re.search("0{6}|1{6}", wire)  # what a receiver would call a stuff error
    assert reference_crc15(bits) == 0  # the CRC closes the frame
    exact = data_frame_bits(ident, data, extended=ext, remote=remote, dlc=dlc)
    nominal = nominal_frame_bits(dlc, extended=ext, remote=remote)
    assert exact == len(wire + TRAILER) + IFS_BITS == nominal + stuff_bits(bits)
    assert nominal <= exact <= worst_case_frame_bits(dlc, extended=ext, remote=remote)


def test_python_can_frames():
    sample = protocol.encode(
        protocol.ValvePressure(1, protocol.TransducerStatus.OK, 3.6e6, 3.5e6, 7, 9)
    )
    assert frame_bits(sample) == data_frame_bits(sample.arbitration_id, bytes(sample.data))
    assert 47 + 56 <= frame_bits(sample) <= 125
    ext = can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=b"\x01\x02")
    assert frame_bits(ext) == data_frame_bits(0x18FF0001, b"\x01\x02", extended=True)
    remote = can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True, dlc=8)
    assert frame_bits(remote) == data_frame_bits(0x181, remote=True, dlc=8)
    # not data frames of a classic bus: no length
    assert frame_bits(can.Message(is_error_frame=True, arbitration_id=0x20000004)) is None
    assert frame_bits(can.Message(arbitration_id=0x181, is_fd=True, data=bytes(12))) is None
    lying = can.Message(arbitration_id=0x181, is_extended_id=False, dlc=8, data=bytes(3))
    assert frame_bits(lying) is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"arbitration_id": 0x800}, "not a 11-bit id"),
        ({"arbitration_id": 1 << 29, "extended": True}, "not a 29-bit id"),
        ({"arbitration_id": 1, "data": bytes(9)}, "dlc 9 with 9 data bytes"),
        ({"arbitration_id": 1, "data": bytes(2), "dlc": 3}, "dlc 3 with 2 data bytes"),
        ({"arbitration_id": 1, "dlc": 16, "remote": True}, "dlc 16"),
    ],
)
def test_impossible_frames_are_refused_naming_why(kwargs, match):
    with pytest.raises(ValueError, match=match):
        data_frame_bits(**kwargs)


# --- CAN FD --------------------------------------------------------------------------


def ends_in_a_stuff_bit(bits: str) -> bool:
    """Whether the sender would put a stuff bit after the last of `bits`."""
    return len(stuffed(bits)) > len(stuffed(bits[:-1])) + 1


def fd_wire(
    ident: int, data: bytes, extended: bool, brs: bool, esi: bool, rng: random.Random
) -> tuple[str, int]:
    """A CAN FD frame SOF..CRC as sent, laid out from ISO 11898-1:2015's field list with
    the classic stuffing rule for the dynamic part (the stuff bit the last data bit would
    call for left to the fixed one), and the number of its bits up to BRS."""
    if extended:  # SOF, base id, SRR, IDE, extension, RRS, FDF, res, BRS
        head = "0" + format(ident >> 18, "011b") + "11" + format(ident & 0x3FFFF, "018b") + "0"
    else:  # SOF, id, RRS, IDE, FDF, res, BRS
        head = "0" + format(ident, "011b") + "00"
    head += "10" + ("1" if brs else "0")
    dlc = FD_DATA_LENGTHS.index(len(data))
    dynamic = head + ("1" if esi else "0") + format(dlc, "04b")
    dynamic += "".join(format(byte, "08b") for byte in data)
    wire = stuffed(dynamic)
    if ends_in_a_stuff_bit(dynamic):
        wire = wire[:-1]
    up_to_brs = len(stuffed(head)) - (1 if ends_in_a_stuff_bit(head) else 0)
    crc_bits = 4 + (17 if len(data) <= 16 else 21)  # stuff count and CRC: any values
    field = ""
    for i in range(crc_bits):
        if i % 4 == 0:  # a fixed stuff bit before every 4
            field += "1" if (wire + field)[-1] == "0" else "0"
        field += rng.choice("01")
    return wire + field, up_to_brs


def test_a_hand_worked_fd_frame():
    """Id 0, no data, BRS: 14 dominant bits from SOF (stuff bits after the 5th and the
    10th), FDF, res, BRS, then ESI and DLC 0000: five dominant bits ending the stuffed
    part, whose stuff bit is the CRC field's first fixed one. 17 + 2 bits to BRS, then
    5 + 27 (stuff count, CRC-17, 6 fixed stuff bits) at the data rate, 13 after."""
    assert fd_data_frame_bits(0) == FdFrameBits(17 + 2 + 13, 5 + 27)
    # without BRS, res, BRS, ESI and the first two DLC bits are five dominant bits inside
    # the dynamic part: their stuff bit is sent, one more
    assert fd_data_frame_bits(0, bitrate_switch=False) == FdFrameBits(17 + 3 + 5 + 27 + 13, 0)
    assert FdFrameBits(32, 32).duration_s(1e6, 2e6) == pytest.approx(48e-6)


def test_fd_lengths_against_the_linux_kernel():
    """include/linux/can/length.h (can_frame_bits): 64 bytes take 579 bits (11-bit id)
    and 598 (29-bit) without dynamic stuffing, 712 at worst with an 11-bit id; the
    kernel's 736 for a 29-bit one counts the stuff bit the first fixed one stands for."""
    total = lambda b: b.arbitration_bits + b.data_bits  # noqa: E731
    assert total(fd_nominal_frame_bits(64)) == 579
    assert total(fd_nominal_frame_bits(64, extended=True)) == 598
    assert total(fd_worst_case_frame_bits(64)) == 712
    assert total(fd_worst_case_frame_bits(64, extended=True)) == 736 - 1
    # the CRC-21 from 20 bytes on: 5 bits more than 16 bytes' CRC-17, beyond the data
    assert total(fd_nominal_frame_bits(20)) - total(fd_nominal_frame_bits(16)) == 32 + 5
    assert fd_nominal_frame_bits(8) == FdFrameBits(17 + 13, 5 + 64 + 27)
    # at worst 3 stuff bits before BRS (after bits 5, 9, 13 of its 17), 18 after it
    assert fd_worst_case_frame_bits(8) == FdFrameBits(33, 96 + 18)
    assert fd_worst_case_frame_bits(8, bitrate_switch=False) == FdFrameBits(126 + 21, 0)


fd_frames = st.builds(
    lambda ext, ident, length, seed, brs, esi: (
        ident if ext else ident & 0x7FF,
        random.Random(seed).randbytes(length),
        ext,
        brs,
        esi,
    ),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.sampled_from(FD_DATA_LENGTHS),
    st.integers(0, 2**32),
    st.booleans(),
    st.booleans(),
)


@SETTINGS
@given(frame=fd_frames)
def test_any_fd_frame_is_its_wire_and_within_no_and_worst_case_stuffing(frame):
    ident, data, ext, brs, esi = frame
    wire, up_to_brs = fd_wire(ident, data, ext, brs, esi, random.Random(ident))
    assert not re.search("0{6}|1{6}", wire)  # no stuff error anywhere, CRC field included
    bits = fd_data_frame_bits(ident, data, extended=ext, bitrate_switch=brs, error_state=esi)
    trailer = len(TRAILER) + IFS_BITS
    if brs:
        assert bits == FdFrameBits(up_to_brs + trailer, len(wire) - up_to_brs)
    else:
        assert bits == FdFrameBits(len(wire) + trailer, 0)
    nominal = fd_nominal_frame_bits(len(data), extended=ext, bitrate_switch=brs)
    worst = fd_worst_case_frame_bits(len(data), extended=ext, bitrate_switch=brs)
    assert nominal.arbitration_bits <= bits.arbitration_bits <= worst.arbitration_bits
    for rates in ((1e6, 1e6), (1e6, 2e6), (5e5, 8e6)):
        assert nominal.duration_s(*rates) <= bits.duration_s(*rates) <= worst.duration_s(*rates)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"arbitration_id": 0x800}, "not a 11-bit id"),
        ({"arbitration_id": 1 << 29, "extended": True}, "not a 29-bit id"),
        ({"arbitration_id": 1, "data": bytes(9)}, "9 data bytes: a CAN FD frame carries one"),
    ],
)
def test_impossible_fd_frames_are_refused_naming_why(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fd_data_frame_bits(**kwargs)
    if "data" in kwargs:
        with pytest.raises(ValueError, match=match):
            fd_worst_case_frame_bits(len(kwargs["data"]))


# --- the budget ------------------------------------------------------------------------


def test_the_rig_schedule_follows_the_configuration(config: RigConfig):
    schedule = dict(rig_schedule(config))
    assert set(schedule) == set(protocol.LAYOUTS)  # every message of the DBC, once
    assert schedule["SYNC"] == schedule["VALVE_CMD_1"] == config.controller.rate_hz
    assert schedule["VALVE_PRESSURE_2"] == config.controller.rate_hz  # sampled on SYNC
    assert schedule["VALVE_STATUS_1"] == pytest.approx(1 / config.valve_nodes.status_period_s)
    assert schedule["HPU_STATUS"] == pytest.approx(1 / config.hpu.status_period_s)
    free = replace(
        config,
        transducers=replace(
            config.transducers, sampling=SamplingMode.FREE_RUNNING, free_running_rate_hz=750.0
        ),
    )
    free_schedule = dict(rig_schedule(free))
    # the pressures are sampled when the angles are
    assert free_schedule["TRANSDUCER_ALPHA"] == free_schedule["VALVE_PRESSURE_1"] == 750.0
    assert free_schedule["SYNC"] == config.controller.rate_hz


def test_the_budget_table(config: RigConfig):
    rows = {r.name: r for r in budget(config)}
    pressure = rows["VALVE_PRESSURE_1"]
    assert (pressure.arbitration_id, pressure.dlc, pressure.classic_bits) == (0x183, 7, 125)
    assert rows["SYNC"].classic_bits == worst_case_frame_bits(1)
    assert pressure.fd_bits == fd_worst_case_frame_bits(7)
    assert pressure.classic_share(1e6) == pytest.approx(0.125)
    text = budget_table(tuple(rows.values()), 1e6, (2e6, 5e6)).splitlines()
    assert "| VALVE_PRESSURE_1 | 0x183 | 7 | 125 | 1 | 12.5 % |" in text
    total = sum(r.classic_share(1e6) for r in rows.values())
    assert text[12] == f"| all | | | | 7.3 | {100 * total:.1f} % |"
    fd_pressure = (
        f"| VALVE_PRESSURE_1 | 7 | {pressure.fd_bits.arbitration_bits} /"
        f" {pressure.fd_bits.data_bits} | 1 | {100 * pressure.fd_share(1e6, 2e6):.1f} % |"
        f" {100 * pressure.fd_share(1e6, 5e6):.1f} % |"
    )
    assert fd_pressure in text
    assert text[-1].startswith("| all | | | 7.3 | ")


def test_one_cycle_on_the_bus(config: RigConfig):
    """SYNC (1 byte), two angles (8) and two pressure frames (7) before the law, the two
    commands (8) after: 65 + 2 * 135 + 2 * 125 and 2 * 135 bits at worst; heartbeats are
    not in it."""
    rows = budget(config)
    lines = cycle_path(rows, 1e-3, 1e6, (2e6,)).splitlines()
    assert lines[0] == (
        "one cycle at worst, classic 1 Mbit/s: 585 us before the law, 270 us after it:"
        " 86 % of the 1000 us period"
    )
    fd = {r.name: r.fd_bits.duration_s(1e6, 2e6) for r in rows}
    before = fd["SYNC"] + 2 * fd["TRANSDUCER_ALPHA"] + 2 * fd["VALVE_PRESSURE_1"]
    assert lines[1].startswith(
        f"one cycle at worst, CAN FD 1 Mbit/s / 2 Mbit/s: {1e6 * before:.0f} us before the law,"
        f" {2e6 * fd['VALVE_CMD_1']:.0f} us after it"
    )
    assert len(lines) == 2


def test_python_m_rig_busload_prints_the_budget(capsys, tmp_path):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "| VALVE_PRESSURE_2 | 0x184 | 7 | 125 | 1 | 12.5 % |" in out
    assert "share at 1 Mbit/s / 5 Mbit/s" in out
    assert "one cycle at worst, classic 1 Mbit/s: 585 us before the law" in out
    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err


# --- the meter -------------------------------------------------------------------------


def test_the_meter_counts_every_frame_and_measures_a_sample():
    """Every 4th frame of an id measured, the first included: the mean of frames 0, 4, 8."""
    meter = BusLoadMeter(sample_every=4)
    payloads = [bytes([0xFF if k in (0, 4, 8) else 0x00] * 8) for k in range(10)]
    for data in payloads:
        meter.add(can.Message(arbitration_id=0x181, is_extended_id=False, data=data))
    for _ in range(3):  # the same number as an extended id: another stream
        meter.add(can.Message(arbitration_id=0x181, is_extended_id=True, data=b""))
    meter.add(can.Message(is_error_frame=True, arbitration_id=0x20000004))
    assert meter.frames == 14
    load = meter.report(0.01, 500e3, protocol.message_name)
    std, ext = load.messages
    measured = data_frame_bits(0x181, b"\xff" * 8)  # frames 0, 4 and 8 carried 0xff
    assert measured != data_frame_bits(0x181, bytes(8))  # the others would count otherwise
    assert (std.name, std.frames, std.bits_each) == ("TRANSDUCER_ALPHA", 10, measured)
    assert (std.nominal_bits_each, std.worst_bits_each) == (111, 135)
    assert std.frames_per_ms == pytest.approx(1.0)
    assert std.share == pytest.approx(10 * measured / (0.01 * 500e3))
    assert (ext.name, ext.extended, ext.frames) == ("0x00000181", True, 3)
    assert ext.bits_each == data_frame_bits(0x181, b"", extended=True)
    assert load.other_frames == 1
    assert load.frames_per_ms == pytest.approx(1.3)
    assert load.share == pytest.approx(std.share + ext.share)
    assert load.share_nominal == pytest.approx((10 * 111 + 3 * 67) / 5000)
    assert load.share_worst == pytest.approx((10 * 135 + 3 * 80) / 5000)


def test_the_meter_measures_when_it_reports_and_samples_less_as_a_run_grows(monkeypatch):
    """Adding a frame never measures it (frame_bits is not called in a cycle); the
    report does, for the frames kept; past 4096 kept frames the sampling halves its
    rate, so a long run keeps a bounded number, the counts exact all along."""
    import rig.busload as busload

    calls = []
    real = busload.frame_bits
    monkeypatch.setattr(busload, "frame_bits", lambda f: calls.append(f) or real(f))
    meter = BusLoadMeter(sample_every=1)
    record = b"\x01" * 8
    for _ in range(4096 + 100):
        meter.add_raw(protocol.RECORD.pack(0x181, 8, record))
    assert calls == [] and meter.frames == 4196
    # 4096 kept at stride 1, then every 2nd of the next 100
    load = meter.report(1.0, 1e6, protocol.message_name)
    assert len(calls) == 4096 + 50
    (alpha,) = load.messages
    assert (alpha.frames, alpha.bits_each) == (4196, data_frame_bits(0x181, record))


def test_summary_line_and_breakdown():
    meter = BusLoadMeter()
    for _ in range(2000):  # 1 s: 2 frames/ms of 53 bits (id 0, no data)
        meter.add(can.Message(arbitration_id=0x000, is_extended_id=False, data=b""))
    load = meter.report(1.0, 1e6)
    # 2000 * 53 = 10.6 %; without stuffing 2000 * 47 = 9.4 %, at worst 2000 * 55 = 11 %
    assert load.summary_line() == (
        "bus: 2.0 frames/ms, 11 % of 1 Mbit/s (stuffing as measured; 9-11 % with none and"
        " with worst-case stuffing)"
    )
    rows = load.breakdown().splitlines()
    assert rows[2] == "| 0x000 | 0x000 | 2.000 | 47 / 53.0 / 55 | 10.6 % |"
    assert rows[-1] == "| all | | 2.000 | | 10.6 % (9.4-11.0 %) |"


def test_bitrate_text():
    assert [bitrate_text(r) for r in (1e6, 500e3, 125e3, 83333.0, 2e6, 50.0)] == [
        "1 Mbit/s",
        "500 kbit/s",
        "125 kbit/s",
        "83.33 kbit/s",
        "2 Mbit/s",
        "50 bit/s",
    ]


def test_meter_refuses_a_sampling_below_one():
    with pytest.raises(ValueError, match="sample_every = 0"):
        BusLoadMeter(0)
