"""`rigctl monitor`'s holder: what came from the controller, kept for the view.

`MonitorFeed` is thread-safe: Zenoh's callbacks (its threads, rig/cli/monitor_link.py)
hand it each state sample, status message and liveliness change; it keeps only the
latest of each plus a few running counts (seq gaps, restarts, the last second's receive
times). `snapshot()` returns an immutable `MonitorView`, which the main thread renders
(rig/cli/monitor_render.py).
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from rig import telemetry

RATE_WINDOW_S = 1.0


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
        rig_id: str,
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


# --- parsing helpers ------------------------------------------------------------------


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
