"""`rigctl can-info` (rig/cli/can_info.py): the bus's contract as the DBC, the
configuration and the safety layer have it, and the README's tables as it prints them."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from controller.safety import STREAMS, FaultKind, SafetyConfig
from rig import protocol
from rig.busload import rig_schedule
from rig.cli import can_info
from rig.config import load_config
from tests.safety_bench import armed

ROOT = Path(__file__).resolve().parent.parent
CONFIG = load_config()

# how a silent stream looks in the safety layer's inputs (tests/safety_bench.py's Bench)
_SILENT = {
    "TRANSDUCER_ALPHA": {"alpha_sample": False},
    "TRANSDUCER_BETA": {"beta_sample": False},
    "VALVE_STATUS_1": {"valve_1": None},
    "VALVE_STATUS_2": {"valve_2": None},
    "HPU_STATUS": {"hpu_state": None},
    "VALVE_PRESSURE_1": {"pressure_samples": (False, True)},
    "VALVE_PRESSURE_2": {"pressure_samples": (True, False)},
}


def _rigctl(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="rigctl")
    can_info.register(parser.add_subparsers())
    args = parser.parse_args(["can-info", *argv])
    return args.handler(args)


def test_every_message_of_the_dbc_once_with_its_id_length_and_data_ids():
    rows = can_info.message_rows(CONFIG)
    assert [r.name for r in rows] == [name for name, _ in rig_schedule(CONFIG)]
    assert sorted(r.name for r in rows) == sorted(protocol.LAYOUTS)
    for r in rows:
        layout = protocol.LAYOUTS[r.name]
        assert (r.frame_id, r.length, r.data_ids) == (
            layout.frame_id, layout.length, layout.data_ids
        )  # fmt: skip
        assert r.senders and r.receivers
    by_name = {r.name: r for r in rows}
    assert by_name["SYNC"].senders == ("CONTROLLER",) and by_name["SYNC"].data_ids is None
    assert by_name["VALVE_CMD_1"].receivers == ("VALVE_1",)


def test_the_rates_and_timeouts_are_the_configurations():
    """A configuration with other periods and timeouts prints those."""
    config = dataclasses.replace(
        CONFIG,
        valve_nodes=dataclasses.replace(
            CONFIG.valve_nodes, status_period_s=0.02, command_timeout_s=0.03
        ),
        safety=dataclasses.replace(CONFIG.safety, transducer_timeout_s=0.007),
    )
    rows = {r.name: r for r in can_info.message_rows(config)}
    assert rows["VALVE_STATUS_2"].sent == "every 20 ms"
    assert rows["VALVE_CMD_2"].watchdog.startswith("the node's: none valid for 30 ms while ACTIVE")
    assert rows["TRANSDUCER_BETA"].watchdog.startswith("none valid for 7 ms ")
    assert rows["SYNC"].sent == "every control cycle (1000 Hz)"


def test_the_watchdogs_are_the_safety_layers():
    """Each supervised stream, silenced in the safety layer, latches the fault the table
    names after the [safety] timeout the table names; and the table watches exactly
    the streams the safety layer does."""
    assert set(can_info.WATCHDOGS) == set(STREAMS) == set(_SILENT)
    config = SafetyConfig.from_rig(CONFIG)
    for name, (key, fault) in can_info.WATCHDOGS.items():
        bench = armed(config)
        bench.run(20, pressure_samples=(True, True))
        _, decision = bench.run_until_fault(
            200, **{"pressure_samples": (True, True)} | _SILENT[name]
        )
        (latched,) = decision.new_faults
        assert latched.kind is FaultKind[fault], name
        timeout_ms = getattr(CONFIG.safety, key) * 1e3
        assert latched.cause.startswith(f"{name}: no valid frame for "), latched.cause
        assert latched.cause.endswith(f"(timeout {timeout_ms:.1f} ms)"), latched.cause


def test_signals_leave_out_only_the_e2e_fields_and_merge_equal_ones():
    rows = can_info.signal_rows()
    shown = {(m, r.name) for r in rows for m in r.messages}
    for name, layout in protocol.LAYOUTS.items():
        e2e = {"crc", "counter"} if layout.data_ids is not None else set()
        assert {s for m, s in shown if m == name} == set(layout.signals) - e2e, name
    assert len(shown) == sum(len(r.messages) for r in rows)  # each (message, signal) once
    angle = [r for r in rows if r.name == "angle"]
    assert [r.messages for r in angle] == [("TRANSDUCER_ALPHA",), ("TRANSDUCER_BETA",)]
    (spool,) = [r for r in rows if r.name == "spool"]
    assert spool.messages == ("VALVE_CMD_1", "VALVE_CMD_2") and spool.accepted == "[-1, 1]"
    (temperature,) = [r for r in rows if r.name == "oil_temperature"]
    assert (temperature.where, temperature.scale) == ("byte 6", "1 degC, offset -40")


def test_the_readme_shows_the_tables_as_printed(capsys: pytest.CaptureFixture[str]):
    assert _rigctl() == can_info.EXIT_OK
    printed = capsys.readouterr().out
    assert printed.strip() == can_info.markdown(CONFIG)
    assert printed.strip() in (ROOT / "README.md").read_text()


def test_an_invalid_config_is_one_line_and_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nbitrate_bit_s = 1e6\n")
    assert _rigctl("--config", str(bad)) == can_info.EXIT_CONFIG
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"rigctl: invalid configuration {bad}")


def test_the_hint_for_a_bus_that_does_not_open_fits_the_channel():
    """A virtual SocketCAN interface is created, with no bit rate; a real one is brought
    up at the bus's configured bit rate; socketcand and python-can specs get their own."""
    vcan = can_info.open_hint("vcan0", 1e6)
    assert "bitrate" not in vcan
    assert "ip link add dev vcan0 type vcan; ip link set up vcan0" in vcan
    assert can_info.open_hint("can1", 5e5).endswith("ip link set can1 up type can bitrate 500000")
    assert can_info.open_hint("can0", CONFIG.bus.bitrate_bit_s).endswith("bitrate 1000000")
    assert "socketcand server" in can_info.open_hint("socketcand://127.0.0.1:29536/can0", 1e6)
    assert "rigctl sim --listen-canframe" in can_info.open_hint("canframe://@sim", 1e6)
    assert can_info.open_hint("pcan:PCAN_USBBUS1", 1e6) == (
        "check the interface name, its driver and the channel"
    )
