"""The Zenoh service's command intake: what decides a query's fate and sends its reply.

The limits (`MAX_PENDING_COMMANDS`, the payload sizes), the per-session rate limit
(`SessionRateLimiter`), the payload parsers of each command (`PARSERS`), the replies
and the threads that send them (`Replier`), and the command the loop takes
(`PendingCommand`). How they are used, in order, is `controller.zenoh_service`'s
docstring; the service (`ZenohService`) is there.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from controller.trajectory import Target
from controller.zenoh_config import ServiceConfig
from rig import telemetry
from rig.ratelimit import Bucket, take_token
from rig.telemetry import CommandError

MAX_PENDING_COMMANDS = 64  # beyond this a command is refused "busy" (a flood costs nothing)
EMPTY_COMMAND_BYTES = 1024
"""arm, disarm, estop, reset take {} or nothing: a payload beyond this is not read (an
e-stop is taken all the same, and says so)."""
STATUS_QUERIES_PER_POLL = 8  # command_callbacks=False: status queries answered per cycle
POLL_SWEEP_CALLS = 4
"""command_callbacks=False: the e-stop's queryable is polled at every take_commands,
the others (and the status's) at every POLL_SWEEP_CALLS-th, and at every one while
the last such sweep found a query: a command waits for the loop up to 3 cycles more
(3 ms at 1 kHz), and a cycle where nothing waits makes one receive, not seven."""
MAX_RATE_BUCKETS = 1024  # sessions tracked by the rate limit; beyond: the anonymous bucket
MAX_QUEUED_REFUSALS = 1024
"""Refusals and status replies waiting for their replier (behind a stalled querier);
beyond, a query is let go unanswered (zenoh finalizes it), so a flood holds no memory."""
ANONYMOUS = "anonymous"


class SessionRateLimiter:
    """One token bucket per source (a session's id, or ANONYMOUS), thread-safe.

    At most MAX_RATE_BUCKETS sources are tracked: when full, the buckets that have
    refilled (the same as new) are forgotten; if none has, a new source shares the
    anonymous bucket (source ids are the querier's say, so ids made up per query must
    not grow the table).
    """

    def __init__(self, rate_hz: float, burst: int, max_buckets: int = MAX_RATE_BUCKETS) -> None:
        self.rate_hz = rate_hz
        self.burst = burst
        self.max_buckets = max_buckets
        self._buckets: dict[str, Bucket] = {}
        self._lock = threading.Lock()  # between zenoh's callback threads; not the loop's

    def allow(self, source: str, now_s: float) -> bool:
        with self._lock:
            buckets = self._buckets
            if source not in buckets and len(buckets) >= self.max_buckets:
                self._forget_full(now_s)
                if len(buckets) >= self.max_buckets:
                    source = ANONYMOUS
            allowed, buckets[source] = take_token(
                buckets.get(source), now_s, self.rate_hz, self.burst
            )
            return allowed

    def _forget_full(self, now_s: float) -> None:
        buckets = self._buckets
        full = [
            s
            for s, b in buckets.items()
            if s != ANONYMOUS and b.tokens + (now_s - b.at_s) * self.rate_hz >= self.burst
        ]
        for source in full:
            del buckets[source]


def source_of(query: zenoh.Query) -> str:
    """The querying session's id as the querier stated it, or ANONYMOUS."""
    try:
        info = query.source_info
        return ANONYMOUS if info is None else str(info.source_id.zid)
    except Exception:
        return ANONYMOUS


# --- commands ---------------------------------------------------------------------


def _parse_empty(payload: bytes, cfg: ServiceConfig) -> CommandError | None:
    return telemetry.parse_empty(payload, max_bytes=cfg.max_payload_bytes)


def _parse_target(payload: bytes, cfg: ServiceConfig) -> Target | CommandError:
    return telemetry.parse_target(payload, max_bytes=cfg.max_payload_bytes)


def _parse_program(payload: bytes, cfg: ServiceConfig) -> list | CommandError:
    # decoded an item at a time, the item count refused before any item is looked at
    return telemetry.parse_program(
        payload, max_items=cfg.max_program_items, max_bytes=cfg.max_payload_bytes
    )


MOTION_COMMANDS = frozenset({"target", "program"})
"""The commands whose payloads are worth parsing off the controller's process."""

PARSERS: dict[str, Callable[[bytes, ServiceConfig], Any]] = {
    "arm": _parse_empty,
    "disarm": _parse_empty,
    "estop": _parse_empty,
    "reset": _parse_empty,
    "target": _parse_target,
    "program": _parse_program,
}


JSON = zenoh.Encoding.APPLICATION_JSON


def _reply(query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
    """Reply and finalize the query now; False if zenoh refused (never raises)."""
    try:
        if ok:
            query.reply(key, payload, encoding=JSON)
        else:
            query.reply_err(payload, encoding=JSON)
        return True
    except Exception:
        return False
    finally:
        with contextlib.suppress(Exception):
            query.drop()


Send = Callable[[zenoh.Query, str, bool, bytes], bool]
"""How a reply goes out: (query, key, ok, payload) -> whether it went (or was queued)."""


def finish(query: zenoh.Query) -> None:
    """Finalize the query without a reply (the querier gets none; never raises)."""
    with contextlib.suppress(Exception):
        query.drop()


_Job = tuple[zenoh.Query, str, bool, bytes] | tuple[zenoh.Query]
"""A reply to send (query, key, ok, payload), or a query to finish unanswered."""


class Replier:
    """Sends replies on a thread of its own (`name`), so that the thread that decided
    the reply (the loop, a queryable's callback) never waits for the network.

    zenoh sends a reply with the *querier's* congestion control (the reply's own is
    ignored in zenoh 1.x), BLOCK unless the querier chose otherwise: to a session
    whose transmit queue is full (it does not read: a stalled subscriber callback, a
    dead link) `reply()` waits up to zenoh's `congestion_control/block/wait_before_close`,
    5 s, then closes that session. Measured: reply_ok from the loop took 5000 ms.
    Here the caller only queues the reply; a stalled querier delays the replies queued
    after its own on this replier, and nothing else.

    max_queued: at most this many jobs wait (0: no bound; the loop's repliers, whose
    jobs are bounded by the commands taken); beyond, submit() and discard() refuse.
    """

    def __init__(self, name: str = "zenoh-replier", max_queued: int = 0) -> None:
        self.name = name
        self.sent = 0
        self.failed = 0
        self.finished = 0  # queries finalized without a reply
        self.overflowed = 0  # jobs refused: max_queued were waiting
        self._jobs: queue.SimpleQueue[_Job | None] | queue.Queue[_Job | None] = (
            queue.Queue(max_queued) if max_queued > 0 else queue.SimpleQueue()
        )
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """Queue one reply, never waiting; False when max_queued are waiting already."""
        return self._queue((query, key, ok, payload))

    def discard(self, query: zenoh.Query) -> bool:
        """Queue the query's final, no reply (its querier's wait ends there); False
        when max_queued are waiting already."""
        return self._queue((query,))

    def _queue(self, job: _Job) -> bool:
        try:
            self._jobs.put_nowait(job)
        except queue.Full:
            self.overflowed += 1
            return False
        return True

    def _run(self) -> None:
        while True:
            try:
                # once stopping: what is queued, then out (the sentinel may not fit)
                job = self._jobs.get(timeout=0.05 if self._stopping.is_set() else None)
            except queue.Empty:
                return
            if job is None:
                return
            if len(job) == 1:
                finish(job[0])
                self.finished += 1
            elif _reply(*job):
                self.sent += 1
            else:
                self.failed += 1

    def stop(self) -> None:
        """Ask the thread to end once what is queued is sent; returns at once."""
        self._stopping.set()
        with contextlib.suppress(queue.Full):
            self._jobs.put_nowait(None)  # wakes the thread if it waits for a job

    def join(self, timeout_s: float) -> None:
        """Wait at most timeout_s (s) for the thread to end (after stop())."""
        self._thread.join(max(timeout_s, 0.0))

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is queued (for at most timeout_s), then stop."""
        self.stop()
        self.join(timeout_s)


def payload_size(query: zenoh.Query) -> int:
    zbytes = query.payload
    return len(zbytes) if zbytes is not None else 0


def payload_of(query: zenoh.Query) -> bytes:
    zbytes = query.payload
    return zbytes.to_bytes() if zbytes is not None else b""


@dataclass(slots=True, eq=False)
class PendingCommand:
    """A valid command waiting for the loop. parsed: None for arm/disarm/estop/reset,
    a `Target` for target, a list of `Target | ConeSweep` for program.

    Reply exactly once; later calls return False. Replying does not wait for the
    client nor for zenoh: the service's `Replier` thread sends it.
    """

    command: str
    parsed: Any
    query: zenoh.Query = field(repr=False)
    key: str
    received_ns: int
    replied: bool = False
    note: str | None = None
    """A warning for the reply (an e-stop taken despite a malformed payload)."""
    source: str = ANONYMOUS
    """The querying session's id as it stated it (`query_source_info`), or ANONYMOUS."""
    send: Send = field(default=_reply, repr=False)
    """The service's e-stop or loop `Replier` (the loop never waits on zenoh); `_reply`
    sends on the caller's thread."""

    def reply_ok(self, **fields: Any) -> bool:
        """{"v": 1, "ok": true, **fields}; True when sent or queued."""
        if self.replied:
            return False
        self.replied = True
        return self.send(self.query, self.key, True, telemetry.reply_payload(True, **fields))

    def reply_error(self, reason: object, **fields: Any) -> bool:
        """An error reply {"v": 1, "ok": false, "error": reason, **fields}."""
        if self.replied:
            return False
        self.replied = True
        body = telemetry.reply_payload(False, error=str(reason), **fields)
        return self.send(self.query, self.key, False, body)


def submit(replier: Replier | None, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
    """Queue the reply to replier; sent on this thread when there is none (closed)."""
    if replier is None:
        return _reply(query, key, ok, payload)
    return replier.submit(query, key, ok, payload)
