"""The controller's Zenoh face: state and status publishers, liveliness, queryables.

Contract (docs/design.md; schema, keys and payloads in `rig.telemetry`): a peer that by
default listens on tcp/127.0.0.1:7447, multicast scouting off, publishes
`rig/<id>/state` every `state_decimation` cycles and `rig/<id>/status` on change and
every `status_period_s`, holds the liveliness token `rig/<id>/alive` while open,
answers queries on `rig/<id>/status` with the latest status it published, and serves
the command queryables `rig/<id>/cmd/{arm,disarm,estop,reset,target,program}`.

The loop's side, once per cycle, never blocking on the network and never raising:

    service.publish_state(record)                 # decimated; False when not sent
    service.publish_status(status_payload(...), key=(mode, faults))
    for command in service.take_commands(4):      # every e-stop, then <= 4 others
        refusal = act_on(command.command, command.parsed)
        command.reply_error(refusal) if refusal else command.reply_ok(mode="running")

Commands (`ServiceConfig.command_callbacks = True`, the real-time run): the queryable
callbacks, on zenoh's threads, do all the intake, so that what the loop does per
command is bounded and small. In this order, each refused at once with an error
reply (queued to the refusals' `Replier`: nothing moves, so nothing waits for the
loop, and no callback thread waits for the network):

| step | refused when (error reply) |
| --- | --- |
| e-stop | never: queued at once; a bad or oversized payload only adds a `note`; |
|        | a wildcard on the e-stop's key (`rig/tvc/cmd/**`) is dropped unanswered |
| rate | the session's token bucket is empty (`burst_per_session` at once, |
|      | `rate_per_session_hz` sustained): `busy: more than 20 commands/s ...` |
| key | a wildcard (`rig/tvc/cmd/**`): a command is named, never matched |
| inbox | `MAX_PENDING_COMMANDS` commands wait for the loop: `busy` |
| size | the payload has more than `max_payload_bytes`: refused unread |
| items | a program of more than `max_program_items` items, before any is checked |
| parse | `rig.telemetry.parse_*` refuses the payload: the field and the value |

What passes is queued as a `PendingCommand` (`target` parsed into a
`controller.trajectory.Target`, `program` into a list of `Target | ConeSweep`);
`take_commands(n)` hands the loop every pending e-stop, then at most n others,
oldest first; the rest wait for the next cycles. A session is whatever the querier
says in `Query.source_info` (zenoh's unstable API: our clients send
`query_source_info(session)`, their session's id); queries without one share one
"anonymous" bucket. The rate limit tames an operator's runaway script, not an
attacker: an operator could claim a new source id per query (the inbox and the size
limits still bound the loop's share).

With `command_callbacks = False` no Python callback runs at all (zenoh-python runs
every callback on a Python thread it starts, "pyo3-closure", which competes for the
GIL): the queryables keep zenoh's FIFO channels and `take_commands(n)` takes the
queries on the loop's thread: all e-stops at every call; at every
`POLL_SWEEP_CALLS`-th (and at each while the last found one) at most n other commands
(parsed there) and at most `STATUS_QUERIES_PER_POLL` status queries.

Publishing uses CongestionControl.DROP, so a slow or stalled subscriber costs samples,
not time; a full transmit queue makes put() wait at most `drop_wait_us` (zenoh's
`transport/link/tx/queue/congestion_control/drop/wait_before_drop`, 1000 us by
default, here 100 us) before dropping. A reply is a reply plus the query's explicit
`drop()`, which sends the final response at once (zenoh-python does not finalize a
query until the Query object is dropped). zenoh (1.10) sends both with the querier's
congestion control, BLOCK by default: to a session that does not read it waits up to
5 s (then closes that session). So no reply is sent on the loop's thread nor on a
queryable's callback thread; three `Replier` threads send them, so that none waits
behind another kind:

| replier (thread) | sends |
| --- | --- |
| e-stops (`zenoh-estop-replier`) | the loop's e-stop acks (`PendingCommand.reply_*`) |
| loop (`zenoh-replier`) | the loop's replies to the other commands |
| refusals (`zenoh-refusals`) | the intake's refusals, the status replies, the |
|  | finals of the dropped queries (at most `MAX_QUEUED_REFUSALS` wait) |

A stalled querier then delays only the replies queued behind its own on the same
replier (when `MAX_QUEUED_REFUSALS` wait, a further refused or dropped query is let go
where it was decided, and zenoh sends its final there). Our clients (`rig.cli.client`)
query with `CongestionControl.DROP`, so a reply to them never waits: a client that
does not read loses its reply instead.

Who may do what (`ZenohConfig.user`/`password`, `Access.dictionary_file`/`operators`):
`session_config()` sets zenoh's user-password authentication (the listening service
checks every connecting session against `dictionary_file`, lines `user:password`)
and the access control of `acl_config()` (its docstring has the table): only the
controller's own session publishes, declares queryables and liveliness tokens and
replies under `rig/<id>/**`; anyone logged in watches and asks for the status; only
operators (`operators` usernames, `operator_interfaces`; none named: anyone) command.
TLS (`tls_certificate`/`tls_private_key` for a `tls/` listener, `tls_root_ca` for a
client that verifies it) encrypts the link and with it the credentials. A working
setup (README):

    # credentials.txt (mode 0600):   operator:s3cret
    #                                viewer:look
    # [zenoh] dictionary_file = "credentials.txt", operators = ["operator"]
    service = ServiceConfig.from_rig(load_config(path))
    client  = ZenohConfig(rig_id="tvc", listen=(), connect=("tcp/127.0.0.1:7447",),
                          user="operator", password="s3cret", tls_root_ca=None)

A wrong password: the session never connects (zenoh logs "Received a close message
... in response to an OpenSyn"), so gets find no queryable and return no reply. A
viewer's query on cmd/** is dropped by the service's access control: no reply.

Its settings are `controller.zenoh_config.ServiceConfig`; the command intake's parts
(limits, rate limit, parsers, repliers, the pending command) `controller.zenoh_intake`.
One module at this size (~650 lines, a sixth of them this docstring): the session, its
declarations and their teardown are one lifecycle, which the loop's per-cycle calls
(publish, poll) share.
"""

from __future__ import annotations

import collections
import contextlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from controller.zenoh_config import ServiceConfig
from controller.zenoh_intake import (  # re-exported: tests and the node name them here
    ANONYMOUS,
    EMPTY_COMMAND_BYTES,
    JSON,
    MAX_PENDING_COMMANDS,
    MAX_QUEUED_REFUSALS,
    MOTION_COMMANDS,
    PARSERS,
    POLL_SWEEP_CALLS,
    STATUS_QUERIES_PER_POLL,
    PendingCommand,
    Replier,
    SessionRateLimiter,
    finish,
    payload_of,
    payload_size,
    source_of,
    submit,
)
from rig import telemetry
from rig.telemetry import CommandError, Keys, RawMotion
from rig.zenoh_session import session_config


@dataclass(slots=True)
class PutStats:
    """publish_state's put() cost, ns, and counts (for status and benchmarks)."""

    puts: int = 0
    errors: int = 0
    total_ns: int = 0
    max_ns: int = 0

    @property
    def mean_us(self) -> float:
        return self.total_ns / self.puts / 1e3 if self.puts else 0.0


# --- the service --------------------------------------------------------------------


class ZenohService:
    """One Zenoh session serving the rig's telemetry and commands (see the module doc).

    The loop calls publish_state, publish_status and take_commands; none raises nor
    waits on the network. open() and close() are for start and shutdown.
    """

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        cfg = config
        self.keys: Keys = telemetry.keys(cfg.rig_id)
        self.put_stats = PutStats()
        self.status_puts = 0
        self.refused_commands = 0  # answered with an error by the service itself
        self.status_replies = 0  # status queries answered with the status
        self.dropped_queries = 0  # finalized unanswered: wildcard e-stops, refusal overflow
        self._session: zenoh.Session | None = None
        self._state_pub: zenoh.Publisher | None = None
        self._status_pub: zenoh.Publisher | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._queryables: dict[str, zenoh.Queryable] = {}
        # command_callbacks=False, once open: the channels' try_recv, bound once; the
        # commands' as (name, key, try_recv), all but the e-stop's
        self._estop_recv: Callable[[], zenoh.Query | None] | None = None
        self._polled: tuple[tuple[str, str, Callable[[], zenoh.Query | None]], ...] = ()
        self._status_recv: Callable[[], zenoh.Query | None] | None = None
        self._polls = 0  # take_commands calls polled (the sweeps' count)
        self._busy = False  # the last sweep found a query: sweep at the next call too
        self._status_queryable: zenoh.Queryable | None = None
        # filled by zenoh's callback threads, emptied by the loop (deque's append and
        # popleft are atomic): e-stops apart, so that none waits behind the others
        self._estops: collections.deque[PendingCommand] = collections.deque()
        self._inbox: collections.deque[PendingCommand] = collections.deque()
        self._command_rate = SessionRateLimiter(cfg.rate_per_session_hz, cfg.burst_per_session)
        self._status_rate = SessionRateLimiter(cfg.rate_per_session_hz, cfg.burst_per_session)
        self._state_count = 0
        self._last_status: object = None
        self._last_status_s = -math.inf
        self._status_bytes: bytes | None = None  # what status queries are answered with
        # the module docstring's table: none of them waits behind another's querier
        self._estop_replier: Replier | None = None
        self._replier: Replier | None = None
        self._refusal_replier: Replier | None = None

    # --- lifecycle ----------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def session(self) -> zenoh.Session | None:
        return self._session

    def open(self) -> None:
        """Open the session and declare everything; raises zenoh.ZError on failure
        (ValueError for an unreadable TLS file)."""
        if self._session is not None:
            return
        cfg = self.config
        session = zenoh.open(session_config(cfg.session, cfg.access))
        try:
            self._session = session
            self._estop_replier = Replier("zenoh-estop-replier")
            self._replier = Replier("zenoh-replier")
            self._refusal_replier = Replier("zenoh-refusals", MAX_QUEUED_REFUSALS)
            drop = zenoh.CongestionControl.DROP
            self._state_pub = session.declare_publisher(
                self.keys.state, encoding=JSON, congestion_control=drop, express=cfg.express
            )
            # its own, higher-priority transmit queue: a status is not dropped because
            # the queue is full of state samples (zenoh keeps one queue per priority)
            self._status_pub = session.declare_publisher(
                self.keys.status,
                encoding=JSON,
                congestion_control=drop,
                priority=zenoh.Priority.DATA_HIGH,
            )
            for name, key in self.keys.commands.items():
                if cfg.command_callbacks:
                    handler = self._callback(name, key)
                    self._queryables[name] = session.declare_queryable(key, handler)
                else:
                    self._queryables[name] = session.declare_queryable(key)
            # declared before the token: a client that sees the token and no status
            # queryable talks to an older controller (rig.cli.client's status)
            if cfg.command_callbacks:
                self._status_queryable = session.declare_queryable(
                    self.keys.status, self._answer_status
                )
            else:
                self._status_queryable = session.declare_queryable(self.keys.status)
            self._token = session.liveliness().declare_token(self.keys.alive)
            if not cfg.command_callbacks:
                self._bind_polls()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop taking commands (pending ones get an error reply), undeclare, close."""
        for queryable in (*self._queryables.values(), self._status_queryable):
            if queryable is not None:
                _quietly(queryable.undeclare)
        self._queryables.clear()
        self._estop_recv = self._status_recv = None
        self._polled = ()
        self._status_queryable = None
        for inbox in (self._estops, self._inbox):
            while inbox:
                inbox.popleft().reply_error("controller shutting down")
        repliers = [r for r in (self._estop_replier, self._replier, self._refusal_replier) if r]
        self._estop_replier = self._replier = self._refusal_replier = None
        deadline = time.monotonic() + 2.0  # what is queued is sent, together, for 2 s at most
        for replier in repliers:
            replier.stop()
        for replier in repliers:
            replier.join(deadline - time.monotonic())
        for entity in (self._token, self._state_pub, self._status_pub):
            if entity is not None:
                _quietly(entity.undeclare)
        self._token = self._state_pub = self._status_pub = None
        session, self._session = self._session, None
        if session is not None:
            _quietly(session.close)

    def __enter__(self) -> ZenohService:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- telemetry ----------------------------------------------------------------

    def publish_state(
        self, record: Any, late_us: float = math.nan, compute_us: float = math.nan
    ) -> bool:
        """Publish every state_decimation-th record (the first one included), with the
        cycle's lateness and compute time (us, NaN when not measured).

        Returns True when a sample went to zenoh. Never raises: a failure is counted
        in put_stats.errors.
        """
        count = self._state_count
        self._state_count = count + 1
        if count % self.config.state_decimation:
            return False
        publisher = self._state_pub
        if publisher is None:
            return False
        stats = self.put_stats
        try:
            payload = telemetry.state_payload(record, late_us, compute_us)
            t0 = time.perf_counter_ns()
            publisher.put(payload)
            dt = time.perf_counter_ns() - t0
        except Exception:
            stats.errors += 1
            return False
        stats.puts += 1
        stats.total_ns += dt
        if dt > stats.max_ns:
            stats.max_ns = dt
        return True

    def status_due(self, now_s: float | None = None) -> bool:
        """True when the status period has run out: build a status payload then."""
        now = time.monotonic() if now_s is None else now_s
        return now - self._last_status_s >= self.config.status_period_s

    def status_wanted(self, key: object, now_s: float | None = None) -> bool:
        """True when a status with change-key `key` would be published now (it changed,
        or the period ran out): build the payload only then."""
        if key != self._last_status:
            return True
        # status_due inline: this runs every cycle
        now = time.monotonic() if now_s is None else now_s
        return now - self._last_status_s >= self.config.status_period_s

    def publish_status(
        self,
        payload: bytes,
        force: bool = False,
        *,
        key: object = None,
        now_s: float | None = None,
    ) -> bool:
        """Publish payload if it changed, if the period ran out, or if force.

        key: what "changed" means (e.g. (mode, faults)), so that timing figures that
        change every time do not count as a change; by default the payload itself.
        now_s: a monotonic time, s (default time.monotonic()). The payload published
        is also what status queries are answered with from then on. Never raises.
        """
        publisher = self._status_pub
        if publisher is None:
            return False
        now = time.monotonic() if now_s is None else now_s
        change = payload if key is None else key
        if not (
            force
            or change != self._last_status
            or now - self._last_status_s >= self.config.status_period_s
        ):
            return False
        # kept even if the put fails: a query then still gets the loop's latest word
        self._status_bytes = payload
        try:
            publisher.put(payload)
        except Exception:
            return False
        self._last_status = change
        self._last_status_s = now
        self.status_puts += 1
        return True

    def _answer_status(self, query: zenoh.Query) -> None:
        """A status query: the latest status published, decided on the caller's thread
        (a zenoh callback: nothing waits for the loop) and sent by the refusals'
        replier; "no status yet" before the first. Never raises."""
        try:
            if not self._status_rate.allow(source_of(query), time.monotonic()):
                rate = self.config.rate_per_session_hz
                error = f"status: busy: more than {rate:g} queries/s from this session"
                body = telemetry.reply_payload(False, error=error)
                self._send_refusal(query, self.keys.status, False, body)
                return
            payload = self._status_bytes
            if payload is None:
                body = telemetry.reply_payload(False, error="no status yet")
                self._send_refusal(query, self.keys.status, False, body)
            elif self._send_refusal(query, self.keys.status, True, payload):
                self.status_replies += 1
        except Exception:
            self._drop(query)

    # --- commands -----------------------------------------------------------------

    def take_commands(self, max_count: int) -> list[PendingCommand]:
        """Every pending e-stop, then at most max_count other commands, oldest first;
        the others stay queued for the next calls. Never raises, never waits."""
        return self._take(max_count, False)

    def _take(self, max_count: int, sweep: bool) -> list[PendingCommand]:
        budget = max_count if type(max_count) is int and max_count > 0 else 0
        if self._estop_recv is not None:  # open, command_callbacks=False: poll zenoh
            self._poll_queryables(budget, sweep)
        estops, inbox = self._estops, self._inbox
        if not estops and not inbox:  # almost every cycle
            return []
        out: list[PendingCommand] = []
        while estops:
            out.append(estops.popleft())
        while inbox and budget:
            out.append(inbox.popleft())
            budget -= 1
        return out

    @property
    def waiting(self) -> int:
        """Commands queued for the loop (e-stops included), not yet taken."""
        return len(self._estops) + len(self._inbox)

    @property
    def replies_sent(self) -> int:
        """Replies the loop made that zenoh has taken (the loop's and e-stop repliers')."""
        return sum(r.sent for r in (self._estop_replier, self._replier) if r is not None)

    def pending_commands(self) -> list[PendingCommand]:
        """Every command received and not yet taken: the e-stops first, then the
        others, oldest first (take_commands without a limit)."""
        return self._take(sys.maxsize, True)

    def _callback(self, name: str, key: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            self._admit(name, key, query)

        return on_query

    def _bind_polls(self) -> None:
        """Bind each queryable's channel's try_recv once, for _poll_queryables."""
        queryables = self._queryables
        self._polled = tuple(
            (name, self.keys.commands[name], q.handler.try_recv)
            for name, q in queryables.items()
            if name != "estop"
        )
        self._status_recv = self._status_queryable.handler.try_recv
        self._estop_recv = queryables["estop"].handler.try_recv

    def _poll_queryables(self, budget: int, sweep: bool = False) -> None:
        """command_callbacks=False: every e-stop query; at a sweep (every
        POLL_SWEEP_CALLS-th call, every call while the last sweep found one, or when
        asked), at most `budget` others (round robin over the commands) and a few
        status queries; the rest wait in zenoh.

        Runs every cycle, where nothing waits almost always: one `try_recv` then (a
        sweep: one per queryable; a failing one, closed under us, counts as empty),
        and nothing built."""
        recv = self._estop_recv
        if recv is not None:
            try:  # inline, not _try_recv: a Python call costs as much as the receive
                query = recv()
            except Exception:
                query = None
            while query is not None:
                self._admit("estop", self.keys.estop, query)
                query = _try_recv(recv)
        polls = self._polls + 1
        self._polls = polls
        if not (sweep or self._busy or polls % POLL_SWEEP_CALLS == 0):
            return
        found = False
        waiting: tuple | list | None = self._polled
        while budget > 0 and waiting:
            still: list | None = None  # the queryables that had one: asked again
            for entry in waiting:
                try:
                    query = entry[2]()
                except Exception:
                    continue
                if query is None:
                    continue
                self._admit(entry[0], entry[1], query)
                found = True
                budget -= 1
                if still is None:
                    still = []
                still.append(entry)
                if budget <= 0:
                    break
            waiting = still
        recv = self._status_recv
        if recv is not None:
            try:
                query = recv()
            except Exception:
                query = None
            answered = 0
            while query is not None:
                self._answer_status(query)
                found = True
                answered += 1
                if answered >= STATUS_QUERIES_PER_POLL:
                    break
                query = _try_recv(recv)
        self._busy = found

    def _admit(self, name: str, key: str, query: zenoh.Query) -> None:
        """Queue a valid command, refuse anything else with an error, drop a wildcard
        on the e-stop unanswered (the table of the module docstring). Runs on zenoh's
        threads (or the loop's, polled); never raises, never waits on the network."""
        try:
            source = source_of(query)
            asked = str(query.key_expr)
            if name == "estop":
                if asked == key:
                    self._estops.append(self._estop(query, key, source))
                else:
                    # the other command queryables refuse a wildcard; the e-stop's own
                    # thread does nothing for it but hand its final on
                    self._drop(query)
                return
            cfg = self.config
            if not self._command_rate.allow(source, time.monotonic()):
                rate = cfg.rate_per_session_hz
                self._refuse(
                    query, key, f"{name}: busy: more than {rate:g} commands/s from this session"
                )
                return
            if asked != key:
                self._refuse(
                    query, key, f"query on {asked!r} refused: name one command, e.g. {key!r}"
                )
                return
            if len(self._inbox) >= MAX_PENDING_COMMANDS:
                self._refuse(query, key, f"{name}: busy, {MAX_PENDING_COMMANDS} commands pending")
                return
            size = payload_size(query)
            if size > cfg.max_payload_bytes:
                self._refuse(
                    query,
                    key,
                    f"{name}: payload of {size} bytes, more than max_payload_bytes ="
                    f" {cfg.max_payload_bytes}",
                )
                return
            if name not in MOTION_COMMANDS and size > EMPTY_COMMAND_BYTES:
                self._refuse(
                    query, key, f"{name}: payload of {size} bytes; {name} takes {{}} or nothing"
                )
                return
            data = payload_of(query)
            limit = cfg.parse_motion_up_to_bytes
            if name in MOTION_COMMANDS and limit is not None and size > limit:
                parsed: Any = RawMotion(data)  # parsed by the checker's process
            else:
                parsed = PARSERS[name](data, cfg)
            if isinstance(parsed, CommandError):
                self._refuse(query, key, telemetry.named_reason(name, parsed.reason), parsed.field)
                return
            self._inbox.append(
                PendingCommand(
                    name,
                    parsed,
                    query,
                    key,
                    time.monotonic_ns(),
                    source=source,
                    send=self._send_for_loop,
                )
            )
        except Exception as exc:  # a callback must not raise into zenoh
            self._refuse(query, key, f"{name}: internal error {type(exc).__name__}: {exc}")

    def _estop(self, query: zenoh.Query, key: str, source: str) -> PendingCommand:
        """An e-stop, whatever its payload: stop first, say what was wrong after."""
        note = None
        try:
            size = payload_size(query)
            if size > EMPTY_COMMAND_BYTES:
                note = f"payload ignored: {size} bytes, an e-stop takes {{}} or nothing"
            else:
                error = telemetry.parse_empty(payload_of(query))
                if error is not None:
                    note = f"payload ignored: {error.reason}"
        except Exception as exc:
            note = f"payload ignored: {type(exc).__name__}: {exc}"
        return PendingCommand(
            "estop", None, query, key, time.monotonic_ns(), note=note, source=source,
            send=self._send_estop_ack,
        )  # fmt: skip

    def _refuse(self, query: zenoh.Query, key: str, reason: str, where: str | None = None):
        self.refused_commands += 1
        where_field = {"field": where} if where is not None else {}
        body = telemetry.reply_payload(False, error=reason, **where_field)
        self._send_refusal(query, key, False, body)

    def _send_for_loop(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """A reply the loop makes: queued to the loop's replier (sent here once closed)."""
        return submit(self._replier, query, key, ok, payload)

    def _send_estop_ack(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """The loop's e-stop ack: queued to the e-stop replier (sent here once closed)."""
        return submit(self._estop_replier, query, key, ok, payload)

    def _send_refusal(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """A refusal or status reply: queued to the refusals' replier. False when
        MAX_QUEUED_REFUSALS wait already: the query is then let go unanswered."""
        if submit(self._refusal_replier, query, key, ok, payload):
            return True
        self.dropped_queries += 1
        return False

    def _drop(self, query: zenoh.Query) -> None:
        """Finalize a query unanswered, on the refusals' replier (a final waits for the
        querier's transmit queue as a reply does)."""
        self.dropped_queries += 1
        replier = self._refusal_replier
        if replier is None:
            finish(query)
        else:
            replier.discard(query)  # if full, the query goes when its last reference does


def _try_recv(try_recv: Callable[[], zenoh.Query | None]) -> zenoh.Query | None:
    """The next query waiting in a channel (its bound try_recv), or None (never raises)."""
    try:
        return try_recv()
    except Exception:
        return None


def _quietly(call: Callable[[], object]) -> None:
    with contextlib.suppress(Exception):
        call()


__all__ = [
    "ANONYMOUS",
    "MAX_PENDING_COMMANDS",
    "PendingCommand",
    "PutStats",
    "ServiceConfig",
    "SessionRateLimiter",
    "ZenohService",
]
