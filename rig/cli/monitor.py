"""`rigctl monitor`: a live terminal view of a running controller, over Zenoh.

Three parts, so that each can be tested alone:

- `MonitorFeed`, the thread-safe holder. Zenoh's callbacks (its threads) hand it each
  state sample, status message and liveliness change; it keeps only the latest of each
  plus a few running counts (seq gaps, restarts, the last second's receive times).
- `open_link()`, the Zenoh side: a peer that listens nowhere, multicast scouting off,
  connects to --zenoh-connect and keeps retrying in the background, so the monitor can
  start before the controller and survive its restart on the same port.
- `render(view, now_s, limits)`, pure: an immutable `MonitorView` snapshot to a rich
  renderable. The main thread takes a snapshot and renders it ~10 times a second.

Exit status: 0 on q / Ctrl-C (--once: once a frame was printed), 1 for an invalid
--config, 2 for a bad option or endpoint, 3 for --once when no controller sent
anything within --timeout, 130 for Ctrl-C before --once printed its frame.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any

from rig import telemetry
from rig.cli import with_config
from rig.cli.client import (
    CREDENTIALS,
    EXIT_CONFIG,
    EXIT_NO_CONTROLLER,
    EXIT_OK,
    EXIT_USAGE,
    STATUS_TIMEOUT_S,
    _add_common,
    _credentials,
    _Fail,
    _guarded,
    _keys,
    _tls_root_ca,
    _zenoh_message,
)
from rig.cli.usage import EXIT_INTERRUPTED, ExitStatus, Number, add_command
from rig.config import RigConfig

REFRESH_HZ = 10.0
STALE_AFTER_S = 0.5  # a state sample older than this is dimmed and marked stale
STATUS_STALE_PERIODS = 2.5  # status comes every status_period_s: stale after 2.5 periods
RATE_WINDOW_S = 1.0
NOTE_FOR_S = 10.0  # "back", "restarted" notes stay in the header this long

EXIT_STATUS = ExitStatus(
    (
        (EXIT_OK, "q or Ctrl-C (--once: a frame was printed)"),
        (EXIT_CONFIG, "--config is invalid, or the output could not be written"),
        (EXIT_USAGE, "bad option, endpoint or rig id"),
        (
            EXIT_NO_CONTROLLER,
            "--once: no state or status from a controller within --timeout; or zenoh failed",
        ),
        (EXIT_INTERRUPTED, "--once: interrupted (Ctrl-C) before a frame"),
    )
)

NOTES = f"""\
Without a terminal (a pipe, a file) the monitor prints a plain frame every
--interval seconds instead of redrawing one; --json prints one JSON object per
frame (state, status, link) instead.

{CREDENTIALS}"""

_MODE_STYLES = {
    "fault": "bold white on red",
    "estop": "bold white on red",
    "running": "bold black on green",
    "armed": "bold black on cyan",
    "idle": "dim",
    "init": "dim",
}


# --- snapshots ----------------------------------------------------------------------

Pair = tuple[float | None, float | None]


@dataclass(frozen=True, slots=True)
class StateSample:
    """One `rig/<id>/state` sample, typed (README "Telemetry"); None where absent/null."""

    seq: int
    t: float | None
    mode: str
    segment: str
    q_meas: Pair
    q_est: Pair
    qd_est: Pair
    q_ref: Pair
    qd_ref: Pair
    force: Pair
    spool: Pair
    d: Pair
    faults: tuple[str, ...]
    late_us: float | None
    compute_us: float | None

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> StateSample:
        return cls(
            seq=_int(body.get("seq")) or 0,
            t=_float(body.get("t")),
            mode=str(body.get("mode", "?")),
            segment=str(body.get("segment", "")),
            **{name: _pair(body.get(name)) for name in telemetry.PAIR_FIELDS},
            faults=_strings(body.get("faults")),
            late_us=_float(body.get("late_us")),
            compute_us=_float(body.get("compute_us")),
        )


@dataclass(frozen=True, slots=True)
class StatusInfo:
    """One `rig/<id>/status` message, typed; mappings as (name, value) tuples."""

    mode: str
    faults: tuple[str, ...]
    stopping: bool
    timing: tuple[tuple[str, Any], ...]
    counters: tuple[tuple[str, Any], ...]
    flight_records: tuple[str, ...]
    faults_since_start: int
    seq: int | None
    t: float | None

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> StatusInfo:
        history = body.get("faults_since_start")
        return cls(
            mode=str(body.get("mode", "?")),
            faults=_strings(body.get("faults")),
            stopping=body.get("stopping") is True,
            timing=_items(body.get("timing")),
            counters=_items(body.get("counters")),
            flight_records=_strings(body.get("flight_records")),
            faults_since_start=len(history) if isinstance(history, list) else 0,
            seq=_int(body.get("seq")),
            t=_float(body.get("t")),
        )

    def timing_value(self, name: str) -> Any:
        return dict(self.timing).get(name)


@dataclass(frozen=True, slots=True)
class MonitorView:
    """What the monitor knows at one instant. Times ending in _s are time.monotonic()
    seconds, in _wall time.time() seconds (shown as HH:MM:SS); None: never happened."""

    rig_id: str
    endpoint: str
    taken_s: float
    taken_wall: float
    started_s: float
    connected: bool | None = None  # a Zenoh peer is connected (None: not polled yet)
    state: StateSample | None = None
    state_at_s: float | None = None
    state_raw: bytes = b""
    status: StatusInfo | None = None
    status_at_s: float | None = None
    status_raw: bytes = b""
    alive: bool | None = None  # the liveliness token: present, withdrawn, never seen
    alive_changed_wall: float | None = None
    alive_changed_s: float | None = None
    back_note: str = ""  # how the controller came back: restarted, or kept running
    samples: int = 0
    seq_gaps: int = 0  # missing seqs between consecutive samples, since start
    gap_events: int = 0
    restarts: int = 0
    restarted_wall: float | None = None
    rate_hz: float | None = None  # state samples per second over the last second
    late_max_us: float | None = None  # over the last second (None: not measured)
    compute_max_us: float | None = None
    bad_payloads: int = 0
    last_bad: str = ""

    @property
    def seen(self) -> bool:
        """Whether anything at all came from a controller."""
        return self.state is not None or self.status is not None or self.alive is not None


# --- the holder ---------------------------------------------------------------------


class MonitorFeed:
    """The latest state, status and liveliness, fed from Zenoh's threads.

    on_state / on_status take the raw payload, on_alive the token's presence, on_peers
    the Zenoh ids of the connected peers (polled by the main thread); snapshot()
    returns a `MonitorView`. Everything happens under one lock, briefly: a callback
    parses its JSON and updates counts, nothing more. Clocks are injectable for tests.

    When the token goes and comes back, the controller either restarted or only the
    link was down. A restart is told by its cycle counter starting again (seq not above
    the last one seen) or by a new Zenoh session (the peer's id changed): each run of
    `rigctl run` opens its own. One outage counts at most one restart.
    """

    def __init__(
        self,
        rig_id: str = telemetry.DEFAULT_RIG_ID,
        endpoint: str = "",
        *,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.rig_id = rig_id
        self.endpoint = endpoint
        self._monotonic = monotonic
        self._wall = wall
        self._lock = threading.Lock()
        self._started_s = monotonic()
        self._connected: bool | None = None
        self._state: dict[str, Any] | None = None
        self._state_raw = b""
        self._state_at_s: float | None = None
        self._status: StatusInfo | None = None
        self._status_raw = b""
        self._status_at_s: float | None = None
        self._alive: bool | None = None
        self._alive_changed_wall: float | None = None
        self._alive_changed_s: float | None = None
        self._back_note = ""
        self._last_seq: int | None = None
        self._after_outage = False  # the token went away: no sample since
        self._outage_restart = False  # this outage's restart is counted already
        self._peers: frozenset[str] = frozenset()  # while the token was there
        self._peers_before: frozenset[str] | None = None  # at the last withdrawal
        self._samples = 0
        self._seq_gaps = 0
        self._gap_events = 0
        self._restarts = 0
        self._restarted_wall: float | None = None
        self._first_sample_s: float | None = None
        # (receive time, late_us, compute_us) of the last second's samples
        self._recent: collections.deque[tuple[float, float | None, float | None]] = (
            collections.deque()
        )
        self._bad = 0
        self._last_bad = ""

    # --- from zenoh's threads -----------------------------------------------------

    def on_state(self, payload: bytes) -> None:
        now = self._monotonic()
        try:
            body = json.loads(payload)
            if not isinstance(body, dict) or type(body.get("seq")) is not int:
                raise ValueError("not a JSON object with an integer seq")
        except ValueError as exc:  # UnicodeDecodeError and JSONDecodeError included
            self._bad_payload("state", payload, exc)
            return
        seq = body["seq"]
        late, compute = _float(body.get("late_us")), _float(body.get("compute_us"))
        with self._lock:
            last = self._last_seq
            if last is not None and seq <= last:
                self._restart(f"seq went back from {last} to {seq}")
            elif last is not None and self._after_outage and not self._outage_restart:
                # until the peer's id says otherwise (a new session: restarted)
                self._back_note = (
                    f"reconnected, the controller kept running ({seq - last - 1} samples"
                    " missed while away)"
                )
            elif last is not None and seq > last + 1 and not self._after_outage:
                self._seq_gaps += seq - last - 1
                self._gap_events += 1
            self._after_outage = False
            self._last_seq = seq
            self._state, self._state_raw, self._state_at_s = body, bytes(payload), now
            self._samples += 1
            if self._first_sample_s is None:
                self._first_sample_s = now
            recent = self._recent
            recent.append((now, late, compute))
            while recent and recent[0][0] < now - RATE_WINDOW_S:
                recent.popleft()

    def on_status(self, payload: bytes) -> None:
        now = self._monotonic()
        try:
            body = json.loads(payload)
            if not isinstance(body, dict):
                raise ValueError("not a JSON object")
            status = StatusInfo.from_json(body)
        except (ValueError, TypeError) as exc:
            self._bad_payload("status", payload, exc)
            return
        with self._lock:
            self._status, self._status_raw, self._status_at_s = status, bytes(payload), now

    def on_alive(self, present: bool) -> None:
        now, wall = self._monotonic(), self._wall()
        with self._lock:
            if present == self._alive:
                return
            if present and self._alive is False and self._after_outage:
                # no sample since it went: the first one tells whether it restarted
                self._back_note = "no state sample yet"
            elif not present:
                self._after_outage = True
                self._outage_restart = False
                self._peers_before = self._peers
                self._back_note = ""
            self._alive = present
            self._alive_changed_wall, self._alive_changed_s = wall, now

    # --- from the main thread -----------------------------------------------------

    def on_peers(self, zids: frozenset[str]) -> None:
        """The Zenoh ids of the peers connected now (the controller's among them)."""
        with self._lock:
            self._connected = bool(zids)
            if not (zids and self._alive):
                return
            before = self._peers_before
            if before is not None:  # back after an outage: the same session or a new one?
                if before and zids.isdisjoint(before) and not self._outage_restart:
                    self._restart("a new Zenoh session")
                self._peers_before = None
            self._peers = zids

    def _restart(self, why: str) -> None:
        """Count a restart (the lock held)."""
        if self._outage_restart and self._after_outage:
            return  # this outage's restart, told again by the other sign
        self._restarts += 1
        self._restarted_wall = self._wall()
        self._back_note = f"restarted ({why})"
        self._outage_restart = True
        self._peers_before = None  # decided: no comparison of session ids left to make

    def _bad_payload(self, what: str, payload: bytes, exc: Exception) -> None:
        text = bytes(payload[:80]).decode("utf-8", "replace")
        with self._lock:
            self._bad += 1
            self._last_bad = f"{what}: {exc} in {text!r}"

    def snapshot(self) -> MonitorView:
        now, wall = self._monotonic(), self._wall()
        with self._lock:
            state_body, recent = self._state, list(self._recent)
            view = MonitorView(
                rig_id=self.rig_id,
                endpoint=self.endpoint,
                taken_s=now,
                taken_wall=wall,
                started_s=self._started_s,
                connected=self._connected,
                state_at_s=self._state_at_s,
                state_raw=self._state_raw,
                status=self._status,
                status_at_s=self._status_at_s,
                status_raw=self._status_raw,
                alive=self._alive,
                alive_changed_wall=self._alive_changed_wall,
                alive_changed_s=self._alive_changed_s,
                back_note=self._back_note,
                samples=self._samples,
                seq_gaps=self._seq_gaps,
                gap_events=self._gap_events,
                restarts=self._restarts,
                restarted_wall=self._restarted_wall,
                bad_payloads=self._bad,
                last_bad=self._last_bad,
            )
            first = self._first_sample_s
        # the rest is the main thread's work, outside the lock
        recent = [r for r in recent if r[0] >= now - RATE_WINDOW_S]
        rate = None
        if first is not None:
            window = min(RATE_WINDOW_S, now - first)
            rate = len(recent) / window if window >= 0.2 else None
        late = [r[1] for r in recent if r[1] is not None]
        compute = [r[2] for r in recent if r[2] is not None]
        state = StateSample.from_json(state_body) if state_body is not None else None
        return replace(
            view,
            state=state,
            rate_hz=rate,
            late_max_us=max(late) if late else None,
            compute_max_us=max(compute) if compute else None,
        )


# --- limits -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Limits:
    """What the view compares against, from the rig's config (m, s)."""

    stroke_min_m: float = 0.198
    stroke_max_m: float = 0.298
    stroke_margin_m: float = 2.0e-3  # [safety]: a fault within this of either end
    workspace_margin_m: float = 5.0e-3  # [controller]: targets keep this far inside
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


# The panels are lines of rich Text laid out here, in fixed-width columns: a rich
# Table measures every cell on every frame, which made a frame cost ~20 ms of CPU on
# the rig's host (beside the controller), ten times a second.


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


def _float(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _int(x: Any) -> int | None:
    return x if type(x) is int else None


def _pair(x: Any) -> Pair:
    if isinstance(x, list) and len(x) == 2:
        return (_float(x[0]), _float(x[1]))
    return (None, None)


def _strings(x: Any) -> tuple[str, ...]:
    return tuple(str(v) for v in x) if isinstance(x, list) else ()


def _items(x: Any) -> tuple[tuple[str, Any], ...]:
    return tuple((str(k), v) for k, v in x.items()) if isinstance(x, dict) else ()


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


# --- the Zenoh side -------------------------------------------------------------------


class Link:
    """An open monitoring session: subscribers feeding a `MonitorFeed`. close() it."""

    def __init__(self, session: Any, entities: list[Any], feed: MonitorFeed) -> None:
        self.session = session
        self.feed = feed
        self._entities = entities  # kept referenced: zenoh undeclares a freed entity

    def poll_connected(self) -> bool:
        """Whether a peer is connected now; tells the feed which ones."""
        info = self.session.info
        zids = frozenset(str(z) for z in (*info.peers_zid(), *info.routers_zid()))
        self.feed.on_peers(zids)
        return bool(zids)

    def close(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_link(
    endpoint: str,
    feed: MonitorFeed,
    *,
    rig_id: str = telemetry.DEFAULT_RIG_ID,
    user: str | None = None,
    password: str | None = None,
    tls_root_ca: str | None = None,
) -> Link:
    """Open a Zenoh peer connected to endpoint and subscribe the feed to rig/<id>/state,
    status and alive. Returns at once, connected or not: zenoh keeps retrying the
    endpoint in the background (and again after the controller went away). tls_root_ca:
    the CA certificate (PEM path) a tls/ endpoint is verified against. Raises
    ValueError for a malformed endpoint or rig id or an unreadable CA file,
    zenoh.ZError if zenoh refuses."""
    import zenoh

    from rig.cli.client import open_watching_session

    keys = telemetry.keys(rig_id)
    session = open_watching_session(endpoint, rig_id, user, password, tls_root_ca=tls_root_ca)
    put = zenoh.SampleKind.PUT
    try:
        entities = [
            session.declare_subscriber(keys.state, lambda s: feed.on_state(s.payload.to_bytes())),
            session.declare_subscriber(keys.status, lambda s: feed.on_status(s.payload.to_bytes())),
            session.liveliness().declare_subscriber(
                keys.alive, lambda s: feed.on_alive(s.kind == put), history=True
            ),
        ]
    except BaseException:
        session.close()
        raise
    return Link(session, entities, feed)


# --- the command ----------------------------------------------------------------------


def register(sub: argparse._SubParsersAction) -> None:
    """Add `monitor` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "monitor",
        help="live view of a running controller: mode, angles, actuators, timing, link",
        description=(
            "A live terminal view of a running controller (rig/<id>/state, status and"
            " alive): mode and latched faults; alpha and beta measured, estimated and"
            " referenced, the tracking error; actuator forces, spools and lengths against"
            " the stroke limits (from --config); loop timing; the link's sample rate, seq"
            " gaps, ages and liveliness. Needs a controller (rigctl run) on Zenoh at"
            " --zenoh-connect: waits for one when none is there yet and follows it"
            " through a restart. q or Ctrl-C quits."
        ),
        exits=EXIT_STATUS,
        notes=NOTES,
    )
    _add_common(
        parser,
        STATUS_TIMEOUT_S,
        timeout_help="with --once: wait at most S s for a state and a status",
        json_help="print JSON lines (state, status, link) instead of the view",
    )
    parser.add_argument(
        "--once", action="store_true", help="print one frame once a controller sent data; exit"
    )
    parser.add_argument(
        "--interval",
        type=FRAME_INTERVAL,
        default=1.0,
        metavar="S",
        help="without a terminal, or with --json: a frame every S s (default: %(default)s)",
    )
    parser.add_argument(
        "--refresh",
        type=REFRESH_RATE,
        default=REFRESH_HZ,
        metavar="HZ",
        help="redraws per second in a terminal (default: %(default)g; each costs a few ms of CPU)",
    )
    parser.set_defaults(handler=_guarded(with_config(cmd_monitor)))


REFRESH_RATE = Number("a rate in Hz", at_least=0.1, at_most=50.0)
FRAME_INTERVAL = Number("a number of seconds", at_least=0.05)


def cmd_monitor(args: argparse.Namespace, config: RigConfig) -> int:
    import zenoh

    keys = _keys(args)
    user, password = _credentials(args)
    limits = Limits.from_config(config)
    feed = MonitorFeed(keys.rig_id, args.zenoh_connect)
    try:
        link = open_link(
            args.zenoh_connect,
            feed,
            rig_id=keys.rig_id,
            user=user,
            password=password,
            tls_root_ca=_tls_root_ca(args),
        )
    except (ValueError, zenoh.ZError) as exc:
        message = _zenoh_message(exc) if isinstance(exc, zenoh.ZError) else str(exc)
        raise _Fail(
            EXIT_USAGE, f"monitor: cannot open a Zenoh session to {args.zenoh_connect}: {message}"
        ) from None
    with link:
        try:
            if args.once:
                return _once(args, link, limits)
            try:
                if args.json or not sys.stdout.isatty():
                    return _plain(args, link, limits)
                return _live(link, limits, args.refresh)
            except KeyboardInterrupt:
                return EXIT_OK
        except BrokenPipeError:
            # the reader went away (| head): done, and no second error when Python
            # flushes stdout at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_OK


def _once(args: argparse.Namespace, link: Link, limits: Limits) -> int:
    """Wait for a state and a status (or the deadline), print one frame."""
    deadline = time.monotonic() + args.timeout
    while True:
        link.poll_connected()
        view = link.feed.snapshot()
        if view.state is not None and view.status is not None:
            break
        if time.monotonic() >= deadline:
            if view.state is not None or view.status is not None:
                break  # what came, rather than nothing (e.g. a status with samples dropped)
            raise _Fail(EXIT_NO_CONTROLLER, _nothing_came(view, args.timeout))
        time.sleep(0.02)
    now = time.monotonic()
    if args.json:
        print(view_json(view, now), flush=True)
    else:
        _console().print(render(view, now, limits))
    return EXIT_OK


def _nothing_came(view: MonitorView, timeout_s: float) -> str:
    """Why --once saw nothing: not connected, no such rig id, or a silent controller."""
    alive = telemetry.keys(view.rig_id).alive
    if not view.connected:
        return (
            f"monitor: no controller at {view.endpoint}: could not connect within"
            f" {timeout_s:g} s (is rigctl run going? wrong --zenoh-connect, or wrong"
            " user/password?)"
        )
    if not view.alive:
        return (
            f"monitor: connected to {view.endpoint}, but no controller with rig id"
            f" {view.rig_id!r} there within {timeout_s:g} s (no {alive} token; wrong --rig-id?)"
        )
    return (
        f"monitor: a controller holds {alive}, but sent no state or status within {timeout_s:g} s"
    )


def _console() -> Any:
    from rich.console import Console

    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            # rich exits with status 1 here; the monitor ends as for Ctrl-C (cmd_monitor)
            self.quiet = True
            raise BrokenPipeError

    # rich assumes 80 columns without a terminal; the view is laid out for 100-120
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 120
    return PipeConsole(width=width)


def _plain(args: argparse.Namespace, link: Link, limits: Limits) -> int:
    """No terminal (or --json): a frame every --interval s, never escape codes."""
    console = None if args.json else _console()
    while True:
        link.poll_connected()
        now = time.monotonic()
        view = link.feed.snapshot()
        if console is None:
            print(view_json(view, now), flush=True)
        else:
            console.print(render(view, now, limits))
            console.print()
            sys.stdout.flush()
        time.sleep(args.interval)


def _live(link: Link, limits: Limits, refresh_hz: float) -> int:
    """The terminal view, redrawn refresh_hz times a second until q or Ctrl-C."""
    import signal

    from rich.live import Live

    console = _console()
    # SIGTERM as Ctrl-C, so the terminal is restored (cbreak mode, cursor) on the way out
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    period = 1.0 / refresh_hz
    next_poll = 0.0
    with (
        _keys_pressed() as key,
        Live(console=console, auto_refresh=False, transient=False, redirect_stderr=False) as live,
    ):
        while True:
            now = time.monotonic()
            if now >= next_poll:  # a call into zenoh: twice a second is plenty
                link.poll_connected()
                next_poll = now + 0.5
            view = link.feed.snapshot()
            live.update(render(view, view.taken_s, limits), refresh=True)
            if "q" in key(max(0.0, period - (time.monotonic() - now))).lower():
                return EXIT_OK


@contextlib.contextmanager
def _keys_pressed() -> Iterator[Callable[[float], str]]:
    """A function waiting up to S s for key presses (what was typed, or ""); stdin in
    cbreak mode meanwhile (Ctrl-C still interrupts). Without a terminal on stdin: a
    sleep."""
    import select

    stdin = sys.stdin
    try:
        import termios
        import tty

        fd = stdin.fileno()
        saved = termios.tcgetattr(fd) if stdin.isatty() else None
    except (ImportError, OSError, ValueError, AttributeError):
        saved = None
    if saved is None:

        def sleep(timeout_s: float) -> str:
            time.sleep(timeout_s)
            return ""

        yield sleep
        return

    def wait(timeout_s: float) -> str:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        return os.read(fd, 64).decode("utf-8", "replace") if ready else ""

    tty.setcbreak(fd)
    try:
        yield wait
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
