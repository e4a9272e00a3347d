"""`rigctl can-info`: what each node on the rig's CAN bus sends and accepts, from the DBC.

Two Markdown tables, the README's "Hardware bring-up" shows them as printed:

- the messages: id, length, sender and receivers, when each is sent, its E2E data ids,
  and the watchdog its receiver keeps (the controller's, or a valve node's command
  timeout);
- their payload signals: where in the frame, the type, scale and unit, the range a
  receiver accepts, the named values, and the DBC's comment.

Ids, lengths, senders, receivers, signals, comments and data ids come from
config/rig.dbc (`rig.protocol.DATABASE` and `LAYOUTS`, which the codec uses); how
often each message goes from `rig.busload.rig_schedule` (the schedule of the bus
budget, from the configuration's rates); the timeouts from --config's [safety] and
[valve_nodes]. A protected message's crc and alive counter are left out of the signal
table: they sit in the same place in every one (byte 0; byte 1, bits 0-3), which
`rig.protocol` checks when it loads the DBC.

Exit status: 0 printed; 1 an invalid --config.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.cli.usage import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, ExitStatus, add_command
from rig.config import DEFAULT_CONFIG_PATH, ConfigError, RigConfig, SamplingMode, load_config

EXIT_CONFIG = EXIT_FAILURE
EXIT_STATUS = ExitStatus(
    (
        (EXIT_OK, "the tables were printed (also when their reader went away: a closed pipe)"),
        (EXIT_CONFIG, "the --config file is invalid"),
        (EXIT_USAGE, "bad usage"),
    )
)

WATCHDOGS: Mapping[str, tuple[str, str]] = {
    "TRANSDUCER_ALPHA": ("transducer_timeout_s", "SENSOR_TIMEOUT"),
    "TRANSDUCER_BETA": ("transducer_timeout_s", "SENSOR_TIMEOUT"),
    "VALVE_PRESSURE_1": ("pressure_timeout_s", "PRESSURE_TIMEOUT"),
    "VALVE_PRESSURE_2": ("pressure_timeout_s", "PRESSURE_TIMEOUT"),
    "VALVE_STATUS_1": ("valve_status_timeout_s", "VALVE_HEARTBEAT_LOST"),
    "VALVE_STATUS_2": ("valve_status_timeout_s", "VALVE_HEARTBEAT_LOST"),
    "HPU_STATUS": ("hpu_status_timeout_s", "HPU_HEARTBEAT_LOST"),
}
"""The controller's watchdog on each stream it supervises: the [safety] key of its
timeout and the fault a silence latches, as `controller.safety` checks them
(tests/test_can_info.py silences each stream in the safety layer and holds the two
equal)."""

_CONTROLLER = "CONTROLLER"
_PRESSURES = ("VALVE_PRESSURE_1", "VALVE_PRESSURE_2")
_PROTECTION = ("crc", "counter")  # E2E profile 2: byte 0, and byte 1's low nibble


@dataclass(frozen=True, slots=True)
class MessageRow:
    """One message of the bus as a node must see it."""

    name: str
    frame_id: int
    length: int
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    sent: str
    data_ids: tuple[int, ...] | None
    watchdog: str


@dataclass(frozen=True, slots=True)
class SignalRow:
    """One payload signal, for every message that carries it alike."""

    messages: tuple[str, ...]
    name: str
    where: str
    kind: str
    scale: str
    accepted: str
    values: str
    comment: str


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:g} ms"


def _rate(per_s: float) -> str:
    return f"{per_s:g} Hz"


def _sent(name: str, per_s: float, config: RigConfig) -> str:
    """When `name` goes on the bus, in words."""
    cycle_hz = config.controller.rate_hz
    if name == "SYNC" or name.startswith("VALVE_CMD_"):
        return f"every control cycle ({_rate(cycle_hz)})"
    if name.startswith("TRANSDUCER_") or name in _PRESSURES:
        if config.transducers.sampling is SamplingMode.SYNC:
            return f"on each SYNC ({_rate(per_s)}), answering it"
        return f"free-running at {_rate(per_s)}"
    return f"every {_ms(1.0 / per_s)}"


def _watchdog(name: str, config: RigConfig) -> str:
    """The watchdog the receiver of `name` keeps on it, in words."""
    if name == "SYNC" or name.startswith("VALVE_CMD_"):
        own = "the controller's own: one it did not send is FOREIGN_COMMANDER"
        if name == "SYNC":
            return own
        valve = config.valve_nodes
        return (
            f"the node's: none valid for {_ms(valve.command_timeout_s)} while ACTIVE"
            f" (`[valve_nodes] command_timeout_s`): spool to `fail_safe_spool`"
            f" ({valve.fail_safe_spool:g}), state FAILSAFE; {own}"
        )
    key, fault = WATCHDOGS[name]
    timeout_s = getattr(config.safety, key)
    when = ' while the law uses them (`law = "robust"`)' if name in _PRESSURES else ""
    return f"none valid for {_ms(timeout_s)} (`[safety] {key}`){when}: {fault}"


def message_rows(config: RigConfig) -> tuple[MessageRow, ...]:
    """The bus's messages in the schedule's order (`rig.busload.rig_schedule`)."""
    from rig.busload import rig_schedule
    from rig.protocol import DATABASE, LAYOUTS

    rows = []
    for name, per_s in rig_schedule(config):
        message = DATABASE.get_message_by_name(name)
        receivers = sorted({r for s in message.signals for r in s.receivers})
        rows.append(
            MessageRow(
                name=name,
                frame_id=message.frame_id,
                length=message.length,
                senders=tuple(message.senders),
                receivers=tuple(receivers),
                sent=_sent(name, per_s, config),
                data_ids=LAYOUTS[name].data_ids,
                watchdog=_watchdog(name, config),
            )
        )
    return tuple(rows)


def _where(start: int, length: int) -> str:
    if start % 8 == 0 and length % 8 == 0:
        first, last = start // 8, (start + length) // 8 - 1
        return f"byte {first}" if first == last else f"bytes {first}-{last}"
    byte = start // 8
    low = start - 8 * byte
    return f"byte {byte}, bits {low}-{low + length - 1}"


def _number(value: float) -> str:
    if value == int(value) and abs(value) < 1e12:
        return str(int(value))
    return f"{value:.6g}"


def _signal_row(message: str, signal: Any) -> SignalRow:
    kind = f"{'int' if signal.is_signed else 'uint'}{signal.length}"
    unit = f" {signal.unit}" if signal.unit else ""
    scale = _number(signal.scale) + unit
    if signal.offset:
        scale += f", offset {_number(signal.offset)}"
    low = "" if signal.minimum is None else _number(signal.minimum)
    high = "" if signal.maximum is None else _number(signal.maximum)
    choices = signal.choices or {}
    values = ", ".join(f"{raw} {name}" for raw, name in choices.items())
    return SignalRow(
        messages=(message,),
        name=signal.name,
        where=_where(signal.start, signal.length),
        kind=kind,
        scale=scale,
        accepted=f"[{low}, {high}]{unit}",
        values=values,
        comment=signal.comment or "",
    )


def _family(name: str) -> str:
    """TRANSDUCER_ALPHA -> TRANSDUCER, VALVE_CMD_1 -> VALVE_CMD: messages of one layout."""
    for suffix in ("_ALPHA", "_BETA", "_1", "_2"):
        if name.endswith(suffix):
            return name.removesuffix(suffix)
    return name


def signal_rows() -> tuple[SignalRow, ...]:
    """Every payload signal, message family by family in the DBC's order (the
    transducers, the valves' frames of one kind); within a family a signal that
    several messages carry alike (place, type, scale, range, values and comment) is
    one row naming them all."""
    from rig.protocol import DATABASE, LAYOUTS

    families: dict[str, list[Any]] = {}
    for message in DATABASE.messages:
        families.setdefault(_family(message.name), []).append(message)
    rows: list[SignalRow] = []
    for messages in families.values():
        for signal_name in (s.name for s in messages[0].signals):
            merged: list[SignalRow] = []
            for message in messages:
                protected = LAYOUTS[message.name].data_ids is not None
                if protected and signal_name in _PROTECTION:
                    continue
                row = _signal_row(message.name, message.get_signal_by_name(signal_name))
                for i, other in enumerate(merged):
                    if _same(row, other):
                        merged[i] = dataclasses.replace(
                            other, messages=(*other.messages, message.name)
                        )
                        break
                else:
                    merged.append(row)
            rows += merged
    return tuple(rows)


def _same(a: SignalRow, b: SignalRow) -> bool:
    return all(getattr(a, f) == getattr(b, f) for f in _SIGNAL_FIELDS)


_SIGNAL_FIELDS = ("name", "where", "kind", "scale", "accepted", "values", "comment")


def node_rows() -> tuple[tuple[str, str, tuple[str, ...], tuple[str, ...]], ...]:
    """(node, the DBC's comment on it, the messages it sends, those it receives)."""
    from rig.protocol import DATABASE

    rows = []
    for node in DATABASE.nodes:
        sends = tuple(m.name for m in DATABASE.messages if node.name in m.senders)
        receives = tuple(
            m.name for m in DATABASE.messages if any(node.name in s.receivers for s in m.signals)
        )
        rows.append((node.name, node.comment or "", sends, receives))
    return tuple(rows)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown(config: RigConfig) -> str:
    """The two tables, Markdown."""
    lines = ["| node | is | sends | receives |", "| --- | --- | --- | --- |"]
    for node, comment, sends, receives in node_rows():
        lines.append(f"| {node} | {_cell(comment)} | {', '.join(sends)} | {', '.join(receives)} |")
    lines += [
        "",
        "| message | id | DLC | sender → receivers | sent | E2E data ids | watchdog |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m in message_rows(config):
        ids = "none" if m.data_ids is None else f"{m.data_ids[0]}-{m.data_ids[-1]}"
        route = f"{', '.join(m.senders)} → {', '.join(m.receivers)}"
        lines.append(
            f"| {m.name} | 0x{m.frame_id:03x} | {m.length} | {route} | {m.sent} | {ids} |"
            f" {_cell(m.watchdog)} |"
        )
    lines += [
        "",
        "| message | signal | where | type | scale | accepted | values | meaning |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in signal_rows():
        cells = (
            " / ".join(s.messages), s.name, s.where, s.kind, s.scale, s.accepted, s.values,
            s.comment,
        )  # fmt: skip
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines)


def open_hint(channel: str, bitrate_bit_s: float, error: BaseException | None = None) -> str:
    """What to check when `rigctl run --hw CHANNEL` cannot open its bus: the second half
    of its one-line error. A SocketCAN interface named vcan* is a virtual one, which is
    created and has no bit rate (`ip link set vcan0 type can bitrate ...` fails on it);
    a real one is given the bus's bit rate ([bus] bitrate_bit_s) and brought up. An
    `error` (or its cause) with errno EAFNOSUPPORT: the kernel has no SocketCAN at all."""
    import errno

    if channel.startswith("socketcand://"):
        return "check that a socketcand server listens there, and the channel"
    if channel.startswith("canframe://"):
        return (
            "check that a simulator serves can_frame records there (rigctl sim --listen-canframe)"
        )
    if ":" in channel:  # a python-can interface spec
        return "check the interface name, its driver and the channel"
    causes = [error, getattr(error, "__cause__", None)]
    if any(getattr(c, "errno", None) == errno.EAFNOSUPPORT for c in causes):
        # then the interface's own set-up, which is still needed once the module loads
        return "this kernel has no SocketCAN: modprobe can_raw, then " + open_hint(
            channel, bitrate_bit_s
        )
    if channel.startswith("vcan"):
        return (
            f"check that the virtual interface exists and is up: ip -details link show"
            f" {channel}; modprobe vcan; ip link add dev {channel} type vcan;"
            f" ip link set up {channel}"
        )
    return (
        f"check that the SocketCAN interface exists and is up: ip -details link show"
        f" {channel}; ip link set {channel} up type can bitrate {bitrate_bit_s:.0f}"
    )


def cmd_can_info(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"rigctl: invalid configuration {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(markdown(config))
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    """Add `can-info` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "can-info",
        help="what each CAN node must send and accept (from config/rig.dbc), as Markdown",
        description=(
            "Print the rig's CAN messages as two Markdown tables: each message's id, length,"
            " sender and receivers, how often it is sent, its E2E data ids and the watchdog"
            " its receiver keeps; then every payload signal's place, type, scale, accepted"
            " range and named values. From config/rig.dbc, with the rates and timeouts of"
            " --config. Runs offline: needs no bus and no controller."
        ),
        exits=EXIT_STATUS,
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help="rates and timeouts from this rig config (default: %(default)s)",
    )
    parser.set_defaults(handler=cmd_can_info)
