"""`rigctl monitor`'s view: `render(view, now_s, limits)`, pure.

An immutable `MonitorView` snapshot (rig/cli/monitor_feed.py) to a rich renderable,
against the `Limits` from the rig's config; `view_json` is the same snapshot as one JSON
line for --json. The main thread takes a snapshot and renders it ~10 times a second.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any

from rig import telemetry
from rig.cli.monitor_feed import MonitorView, _float
from rig.config import RigConfig
from rig.modes import Mode

STALE_AFTER_S = 0.5  # a state sample older than this is dimmed and marked stale
STATUS_STALE_PERIODS = 2.5  # status comes every status_period_s: stale after 2.5 periods
NOTE_FOR_S = 10.0  # "back", "restarted" notes stay in the header this long

_MODE_STYLES = {
    Mode.FAULT.value: "bold white on red",
    Mode.ESTOP.value: "bold white on red",
    Mode.RUNNING.value: "bold black on green",
    Mode.ARMED.value: "bold black on cyan",
    Mode.IDLE.value: "dim",
    Mode.INIT.value: "dim",
}


# --- limits -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Limits:
    """What the view compares against, from the rig's config (m, s): `from_config`; the
    config file is the one source of these values (no defaults of their own)."""

    stroke_min_m: float  # [actuators]
    stroke_max_m: float
    stroke_margin_m: float  # [safety]: a fault within this of either end
    workspace_margin_m: float  # [controller]: targets keep this far inside
    stale_after_s: float = STALE_AFTER_S
    status_stale_after_s: float = STATUS_STALE_PERIODS * 1.0

    @classmethod
    def from_config(cls, config: RigConfig) -> Limits:
        return cls(
            stroke_min_m=config.actuators.stroke_min_m,
            stroke_max_m=config.actuators.stroke_max_m,
            stroke_margin_m=config.safety.stroke_margin_m,
            workspace_margin_m=config.controller.workspace_margin_m,
            status_stale_after_s=STATUS_STALE_PERIODS * config.zenoh.status_period_s,
        )


# --- rendering ----------------------------------------------------------------------


def render(view: MonitorView, now_s: float, limits: Limits) -> Any:
    """The whole frame for `view` as seen at now_s (time.monotonic() s): a rich Group."""
    from rich.console import Group

    state_age = _age(view.state_at_s, now_s)
    state_stale = state_age is None or state_age > limits.stale_after_s or view.alive is False
    return Group(
        _header(view, now_s, limits),
        _attitude(view, state_age, state_stale),
        _actuators(view, state_age, state_stale, limits),
        _bottom(view, now_s, limits, state_age),
    )


def _header(view: MonitorView, now_s: float, limits: Limits) -> Any:
    from rich.console import Group
    from rich.markup import escape
    from rich.panel import Panel
    from rich.text import Text

    state, status = view.state, view.status
    state_age = _age(view.state_at_s, now_s)
    status_age = _age(view.status_at_s, now_s)
    # the mode, faults and stop of whichever arrived last: state every cycle, status
    # on change and at its period (the only one left when state samples are dropped)
    use_status = status is not None and (
        state is None
        or (status_age is not None and state_age is not None and status_age < state_age)
    )
    mode = status.mode if use_status else state.mode if state else None
    faults = status.faults if use_status else state.faults if state else ()
    stopping = status is not None and status.stopping
    newest = min(a for a in (state_age, status_age, math.inf) if a is not None)
    fresh = view.alive is not False and newest <= limits.status_stale_after_s
    lines = []
    line = Text()
    if mode is None:
        line.append(" no data ", style="bold black on yellow")
    else:
        line.append(f" {mode.upper()} ", style=_MODE_STYLES.get(mode, "bold") if fresh else "dim")
        if not fresh:
            line.append(" (last known)", style="dim")
    if state is not None:
        line.append(f"   segment {state.segment or '-'}", style="" if fresh else "dim")
        line.append(f"   t {_num(state.t, '.3f')} s   seq {state.seq}", style="dim")
    if stopping:
        line.append("   STOPPING", style="bold yellow")
    lines.append(line)
    if faults:
        for fault in faults:
            lines.append(Text(f"fault {fault}", style="bold red" if fresh else "red dim"))
    elif mode is not None:
        lines.append(Text("faults: none latched", style="green" if fresh else "dim"))
    if status is not None and status.faults_since_start:
        lines[-1].append(f"   ({status.faults_since_start} since start)", style="dim")
    if status is not None and status.flight_records:
        lines.append(Text(f"flight record {status.flight_records[-1]}", style="dim"))
    for note, style in _notes(view, now_s):
        lines.append(Text(note, style=style))
    clock = time.strftime("%H:%M:%S", time.localtime(view.taken_wall))
    return Panel(
        Group(*lines),
        title=f"[bold]rigctl monitor[/] rig [bold]{escape(view.rig_id)}[/] at"
        f" {escape(view.endpoint)}",
        title_align="left",
        subtitle=clock,
        subtitle_align="right",
        border_style="red" if (faults and fresh) or view.alive is False else "blue",
    )


def _notes(view: MonitorView, now_s: float) -> list[tuple[str, str]]:
    """Lines about the link itself: waiting, gone, back, restarted."""
    alive_key = telemetry.keys(view.rig_id).alive if _valid_id(view.rig_id) else "?"
    notes: list[tuple[str, str]] = []
    if view.alive is False:
        since = _clock(view.alive_changed_wall)
        notes.append(
            (
                f"controller gone since {since}: {alive_key} withdrawn; waiting for it at"
                f" {view.endpoint}",
                "bold red",
            )
        )
    elif not view.seen:
        notes.append((f"waiting for a controller at {view.endpoint} ({alive_key})", "bold yellow"))
        if view.connected:
            why = f"connected to a Zenoh peer there, but no {alive_key} token (another --rig-id?)"
        else:
            why = "not connected yet: nothing listening there (or a wrong user/password)"
        notes.append(("  " + why, "yellow"))
    elif view.alive is None and view.samples:
        notes.append((f"data arrives, but no liveliness token {alive_key} seen", "yellow"))
    if (
        view.alive
        and view.back_note
        and view.alive_changed_s is not None
        and now_s - view.alive_changed_s < NOTE_FOR_S
    ):
        notes.append(
            (f"controller back since {_clock(view.alive_changed_wall)}: {view.back_note}", "cyan")
        )
    elif view.restarted_wall is not None and view.taken_wall - view.restarted_wall < NOTE_FOR_S:
        notes.append((f"controller restarted at {_clock(view.restarted_wall)}", "cyan"))
    if view.connected is False and view.seen and view.alive is not False:
        notes.append(("no Zenoh peer connected: the link is down, reconnecting", "bold red"))
    return notes


def _stale_title(title: str, age: float | None, stale: bool) -> str:
    if age is None:
        return f"{title} [dim](no state sample yet)[/]"
    if stale:
        return f"{title} [bold yellow]stale: last sample {_seconds(age)} ago[/]"
    return title


def _cells(line: Any, *cells: tuple[Any, int]) -> Any:
    """Append each (text or Text, width) right-aligned in its width; returns line."""
    for cell, width in cells:
        n = cell.cell_len if hasattr(cell, "cell_len") else len(cell)
        line.append(" " * max(1, width - n))
        line.append(cell)
    return line


_ATTITUDE_COLUMNS = (
    ("measured °", 13), ("estimated °", 13), ("reference °", 13),
    ("error mrad", 12), ("rate °/s", 11), ("ref °/s", 10),
)  # fmt: skip


def _attitude(view: MonitorView, age: float | None, stale: bool) -> Any:
    from rich.panel import Panel
    from rich.text import Text

    text = Text(f"{'':6}", style="bold")
    _cells(text, *_ATTITUDE_COLUMNS)
    s = view.state
    for i, axis in enumerate(("alpha", "beta")):
        line = Text("\n")
        line.append(f"{axis:<6}", style="bold")
        if s is None:
            _cells(line, *(("-", w) for _, w in _ATTITUDE_COLUMNS))
            text.append_text(line)
            continue
        meas, est, ref = s.q_meas[i], s.q_est[i], s.q_ref[i]
        error = (ref - est) * 1e3 if ref is not None and est is not None else None
        values = (
            _deg(meas) if meas is not None else Text("no sample", style="yellow"),
            _deg(est),
            _deg(ref),
            _num(error, "+.3f"),
            _deg(s.qd_est[i], "+.2f"),
            _deg(s.qd_ref[i], "+.2f"),
        )
        _cells(line, *zip(values, (w for _, w in _ATTITUDE_COLUMNS), strict=True))
        text.append_text(line)
    return Panel(
        text,
        title=_stale_title("attitude [dim](error = reference − estimate)[/]", age, stale),
        title_align="left",
        style="dim" if stale else "",
        border_style="yellow" if stale and s is not None else "blue",
    )


def _actuators(view: MonitorView, age: float | None, stale: bool, limits: Limits) -> Any:
    from rich.panel import Panel
    from rich.text import Text

    lo, hi = limits.stroke_min_m * 1e3, limits.stroke_max_m * 1e3
    text = Text(
        f"{'':4}{'force N':>9}   {'spool (−1 … +1)':^21}{'':7}{'length mm':>10}{'to end mm':>11}"
        f"   {f'stroke {lo:.0f} … {hi:.0f} mm':^28}",
        style="bold",
    )
    s = view.state
    for i in range(2):
        line = Text("\n")
        line.append(f"d{i + 1:<3}", style="bold")
        if s is None:
            _cells(line, ("-", 9), ("-", 16), ("-", 22), ("-", 11), ("-", 17))
            text.append_text(line)
            continue
        d = s.d[i]
        style = _stroke_style(d, limits)
        to_end = min(d - limits.stroke_min_m, limits.stroke_max_m - d) if d is not None else None
        _cells(line, (_num(s.force[i], "+.1f"), 9))
        line.append("   ")
        line.append_text(_spool_bar(s.spool[i]))
        _cells(
            line,
            (_num(d * 1e3 if d is not None else None, ".2f"), 10),
            (Text(_num(to_end * 1e3 if to_end is not None else None, ".1f"), style=style), 11),
        )
        line.append("   ")
        line.append_text(_stroke_bar(d, limits, style))
        text.append_text(line)
    return Panel(
        text,
        title=_stale_title("actuators", age, stale),
        title_align="left",
        style="dim" if stale else "",
        border_style="yellow" if stale and s is not None else "blue",
    )


def _spool_bar(value: float | None, half: int = 10) -> Any:
    """A bar from the centre (null) towards -1 or +1, and the value."""
    from rich.text import Text

    if value is None:
        return Text("-")
    v = max(-1.0, min(1.0, value))
    n = round(abs(v) * half)
    style = "bold red" if abs(value) >= 1.0 else "yellow" if abs(value) > 0.8 else "green"
    text = Text()
    text.append("·" * (half - n if v < 0 else half), style="dim")
    text.append("█" * (n if v < 0 else 0), style=style)
    text.append("│")
    text.append("█" * (n if v > 0 else 0), style=style)
    text.append("·" * (half - n if v > 0 else half), style="dim")
    text.append(f" {value:+.3f}", style=style if abs(value) > 0.8 else "")
    return text


def _stroke_style(d_m: float | None, limits: Limits) -> str:
    """Red within the safety margin of a stroke end (a fault there), yellow within the
    targets' workspace margin, green inside."""
    if d_m is None:
        return "dim"
    to_end = min(d_m - limits.stroke_min_m, limits.stroke_max_m - d_m)
    if to_end <= limits.stroke_margin_m:
        return "bold red"
    return "yellow" if to_end <= limits.workspace_margin_m else "green"


def _stroke_bar(d_m: float | None, limits: Limits, style: str, width: int = 26) -> Any:
    """The length as a marker between the stroke ends; the margins hatched."""
    from rich.text import Text

    if d_m is None:
        return Text("-")
    lo, span = limits.stroke_min_m, limits.stroke_max_m - limits.stroke_min_m
    if span <= 0:
        return Text("?")
    fraction = (d_m - lo) / span
    if not math.isfinite(fraction):  # an absurd length must not take the view down
        return Text("?")
    where = round(max(0.0, min(1.0, fraction)) * (width - 1))
    margin = max(1, round(limits.stroke_margin_m / span * width))
    text = Text("▕")
    for cell in range(width):
        if cell == where:
            text.append("●", style=style)
        elif cell < margin or cell >= width - margin:
            text.append("░", style="red")
        else:
            text.append("─", style="dim")
    text.append("▏")
    return text


def _bottom(view: MonitorView, now_s: float, limits: Limits, state_age: float | None) -> Any:
    from rich.table import Table

    grid = Table.grid(expand=True, padding=(0, 1))
    grid.add_column(ratio=1)
    grid.add_column(ratio=1)
    grid.add_row(_timing(view, now_s, limits), _link(view, now_s, limits, state_age))
    return grid


def _kv(text: Any, label: str, value: Any) -> None:
    """One "label  value" line of a small panel; value: markup str or Text."""
    from rich.text import Text

    if text.plain:
        text.append("\n")
    text.append(f"{label:<11}", style="bold")
    text.append_text(Text.from_markup(value) if isinstance(value, str) else value)


def _timing(view: MonitorView, now_s: float, limits: Limits) -> Any:
    from rich.panel import Panel
    from rich.text import Text

    text = Text()
    status = view.status
    age = _age(view.status_at_s, now_s)
    stale = age is None or age > limits.status_stale_after_s or view.alive is False
    if status is None:
        _kv(text, "loop", "[dim]no status yet[/]")
    elif not status.timing:
        _kv(text, "loop", "[dim]no timing in the status (lockstep or replay)[/]")
    else:
        t = status.timing_value
        missed = t("missed")
        _kv(
            text,
            "cycles",
            f"{_int_text(t('cycles'))}  missed [{'red' if missed else 'green'}]"
            f"{_int_text(missed)}[/] (longest run {_int_text(t('longest_miss_run'))})",
        )
        _kv(
            text, "lateness", f"p50 {_us(t('lateness_p50_us'))}  p99 {_us(t('lateness_p99_us'))} µs"
        )
        _kv(
            text,
            "compute",
            f"p50 {_us(t('compute_p50_us'))}  p99 {_us(t('compute_p99_us'))}"
            f"  max {_us(t('compute_max_us'))} µs",
        )
    s = view.state
    if s is not None and s.late_us is None and s.compute_us is None:
        _kv(text, "per cycle", "[dim]not measured (lockstep or replay)[/]")
    elif s is not None:
        _kv(text, "this cycle", f"late {_us(s.late_us)}  compute {_us(s.compute_us)} µs")
        _kv(
            text,
            "last 1 s",
            f"late ≤ {_us(view.late_max_us)}  compute ≤ {_us(view.compute_max_us)} µs",
        )
    title = "timing"
    if status is not None and stale and age is not None:
        title += f" [bold yellow]stale: status {_seconds(age)} ago[/]"
    return Panel(
        text,
        title=title,
        title_align="left",
        style="dim" if stale and status is not None else "",
        border_style="yellow" if stale and status is not None else "blue",
    )


def _link(view: MonitorView, now_s: float, limits: Limits, state_age: float | None) -> Any:
    from rich.panel import Panel
    from rich.text import Text

    text = Text()
    if not view.samples:
        rate = "none yet"
    else:
        rate = "measuring" if view.rate_hz is None else f"{view.rate_hz:.0f}/s"
    _kv(text, "state", f"{rate}, last {_age_text(state_age, limits.stale_after_s)}")
    style = "yellow" if view.seq_gaps else "green"
    _kv(
        text,
        "seq gaps",
        f"[{style}]{view.gap_events}[/] ({view.seq_gaps} samples missing)",
    )
    status = view.status
    status_age = _age_text(_age(view.status_at_s, now_s), limits.status_stale_after_s)
    _kv(text, "status", f"last {status_age}")
    if view.alive is None:
        alive = "[yellow]not seen[/]"
    elif view.alive:
        alive = f"[green]present[/] since {_clock(view.alive_changed_wall)}"
    else:
        alive = f"[bold red]withdrawn[/] at {_clock(view.alive_changed_wall)}"
    _kv(text, "alive", alive + f"; restarts {view.restarts}")
    if status is not None and status.counters:
        for i, line in enumerate(_counters(status.counters)):
            _kv(text, "" if i else "counts", line)
    if view.bad_payloads:
        _kv(text, "bad", Text(f"{view.bad_payloads} payloads, last: {view.last_bad}", "red"))
    return Panel(text, title="link", title_align="left", border_style="blue")


# counters that count trouble: highlighted when not zero
_TROUBLE = {"outliers_rejected", "bad_frames", "frames_rejected", "frames_lost", "e2e_errors"}


def _counters(counters: tuple[tuple[str, Any], ...], width: int = 34) -> list[Any]:
    """The status counters as lines of "name value" pairs, at most width wide."""
    from rich.text import Text

    lines = [Text()]
    for name, value in counters:
        shown = _int_text(value)
        line = lines[-1]
        if line.plain and line.cell_len + 2 + len(name) + 1 + len(shown) > width:
            line = Text()
            lines.append(line)
        if line.plain:
            line.append("  ")
        line.append(f"{name} ", style="dim")
        line.append(shown, style="yellow" if name in _TROUBLE and value else "")
    return lines


# --- formatting helpers ---------------------------------------------------------------


def _age(at_s: float | None, now_s: float) -> float | None:
    return None if at_s is None else max(0.0, now_s - at_s)


def _age_text(age: float | None, stale_after_s: float) -> str:
    if age is None:
        return "[dim]never[/]"
    text = f"{_seconds(age)} ago"
    return f"[bold yellow]{text} (stale)[/]" if age > stale_after_s else text


def _seconds(s: float) -> str:
    return f"{s:.2f} s" if s < 10 else f"{s:.0f} s"


def _clock(wall: float | None) -> str:
    return "-" if wall is None else time.strftime("%H:%M:%S", time.localtime(wall))


def _deg(rad: float | None, spec: str = "+.3f") -> str:
    return "-" if rad is None else format(math.degrees(rad), spec)


def _num(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _us(x: Any) -> str:
    """Microseconds, without the unit (the row says it once)."""
    x = _float(x)
    return "-" if x is None else f"{x:.0f}" if x >= 10 else f"{x:.1f}"


def _int_text(x: Any) -> str:
    return "-" if x is None else str(x)


def _valid_id(rig_id: str) -> bool:
    try:
        telemetry.keys(rig_id)
    except ValueError:
        return False
    return True


# --- --json ---------------------------------------------------------------------------


def view_json(view: MonitorView, now_s: float) -> str:
    """One JSON line for --json: the latest state and status as sent, and the link."""

    def raw(payload: bytes) -> Any:
        try:
            return json.loads(payload) if payload else None
        except ValueError:
            return None

    link = {
        "connected": view.connected,
        "alive": view.alive,
        "alive_changed": _clock(view.alive_changed_wall) if view.alive_changed_wall else None,
        "state_age_s": _age(view.state_at_s, now_s),
        "status_age_s": _age(view.status_at_s, now_s),
        "state_rate_hz": view.rate_hz,
        "samples": view.samples,
        "seq_gaps": view.seq_gaps,
        "restarts": view.restarts,
        "bad_payloads": view.bad_payloads,
    }
    body = {"rig_id": view.rig_id, "state": raw(view.state_raw), "status": raw(view.status_raw)}
    body["link"] = link
    return json.dumps(body, separators=(",", ":"))
