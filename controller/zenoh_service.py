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

Commands (`ZenohConfig.command_callbacks = True`, the real-time run): the queryable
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
queries on the loop's thread: all e-stops, at most n other commands (parsed there),
at most `STATUS_QUERIES_PER_POLL` status queries.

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

Who may do what (`ZenohConfig.user`/`password`/`dictionary_file`/`operators`):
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
    service = ZenohConfig(dictionary_file="credentials.txt", operators=("operator",))
    client  = ZenohConfig(mode="peer", listen=(), connect=("tcp/127.0.0.1:7447",),
                          user="operator", password="s3cret")

A wrong password: the session never connects (zenoh logs "Received a close message
... in response to an OpenSyn"), so gets find no queryable and return no reply. A
viewer's query on cmd/** is dropped by the service's access control: no reply.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import queue
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from controller.trajectory import ConeSweep, Target
from rig import telemetry
from rig.config import TLS_PROTOCOLS, endpoint_protocol, file_problem
from rig.ratelimit import Bucket, take_token
from rig.telemetry import CommandError, Keys, RawMotion

ACL_WATCH_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
"""What anyone logged in may send the controller under rig/<id>/**: subscribe, and learn
of the liveliness token (a liveliness subscriber, a liveliness get)."""
ACL_CONTROLLER_MESSAGES = ("put", "liveliness_token", "declare_queryable", "reply")
"""What the controller's session sends under rig/<id>/**, and only it: no other
session's put, token, queryable or reply is let in, so none is passed on either."""
MAX_PENDING_COMMANDS = 64  # beyond this a command is refused "busy" (a flood costs nothing)
EMPTY_COMMAND_BYTES = 1024
"""arm, disarm, estop, reset take {} or nothing: a payload beyond this is not read (an
e-stop is taken all the same, and says so)."""
STATUS_QUERIES_PER_POLL = 8  # command_callbacks=False: status queries answered per cycle
MAX_RATE_BUCKETS = 1024  # sessions tracked by the rate limit; beyond: the anonymous bucket
MAX_QUEUED_REFUSALS = 1024
"""Refusals and status replies waiting for their replier (behind a stalled querier);
beyond, a query is let go unanswered (zenoh finalizes it), so a flood holds no memory."""
ANONYMOUS = "anonymous"


def _path_or_none(name: str, value: object) -> str | None:
    if value is None:
        return None
    if isinstance(value, str | os.PathLike) and str(value):
        return str(value)
    raise ValueError(f"{name} = {value!r}: expected a path (str) or None")


def _int_at_least(name: str, value: object, least: int, unit: str) -> None:
    if type(value) is not int or value < least:
        raise ValueError(f"{name} = {value!r}: expected an int >= {least} ({unit})")


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How the service (or a client) joins Zenoh. Endpoints are zenoh locators.

    rig_id: key chunk under rig/; mode: "peer" (default), "client" or "router";
    listen / connect: endpoints (listen () for a client: nothing is opened); every
    shipped endpoint is loopback. state_decimation: publish every n-th state sample
    (>= 1); status_period_s: status at least this often (s). express: publish state
    without batching. drop_wait_us: longest put() wait on a full transmit queue before
    the sample is dropped (us, >= 0; None keeps zenoh's 1000). tx_queue_batches: batches
    the transmit queue of the data priority holds (zenoh's default is 2; with express
    state samples a batch is one sample, so 2 drop everything beyond a 2 ms hiccup of
    zenoh's transmit thread; None keeps zenoh's). command_callbacks: take commands on
    zenoh's callback threads (True) or on the loop's, in take_commands() (False).

    user / password: this session's credentials (sent when it connects);
    dictionary_file: accepted credentials, lines `user:password`, checked on every
    session that connects to this one. operators / operator_interfaces: only sessions
    authenticated as one of these usernames (or arriving on one of these network
    interfaces) may query rig/<id>/cmd/** (neither given: anyone who may connect).
    The service's session always has the access control of `acl_config`: no other
    session publishes, holds tokens, declares queryables or replies under rig/<id>/**.

    tls_certificate / tls_private_key: PEM files (paths) a `tls/` listener presents
    and proves its certificate with (both or neither). tls_root_ca: the PEM file of
    the CA a connecting session verifies the listener's certificate against (None: the
    system's web PKI roots, which do not know a private CA); the certificate must name
    the address connected to (subjectAltName 127.0.0.1, a host name).

    parse_motion_up_to_bytes: target and program payloads up to this size are parsed
    where the service takes them (zenoh's callback thread; the loop's, in
    take_commands, with command_callbacks off), a malformed one refused at once;
    larger ones are handed on unread as `RawMotion`, for the checker's process to
    parse, off the controller's process and its lock (`rigctl run`: 4096). None: all
    parsed here.

    Command intake (module docstring): max_payload_bytes: a larger payload is refused
    unread (an e-stop is taken anyway); max_program_items: a longer program is refused
    before its items are checked; rate_per_session_hz / burst_per_session: a token
    bucket per querying session, the excess refused "busy" (e-stops never).
    """

    rig_id: str = telemetry.DEFAULT_RIG_ID
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    state_decimation: int = 1
    status_period_s: float = 1.0
    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None
    operators: tuple[str, ...] = ()
    operator_interfaces: tuple[str, ...] = ()
    express: bool = True
    drop_wait_us: int | None = 100
    tx_queue_batches: int | None = 16
    command_callbacks: bool = True
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    tls_root_ca: str | None = None
    max_program_items: int = 10000
    max_payload_bytes: int = 1 << 20
    parse_motion_up_to_bytes: int | None = None
    rate_per_session_hz: float = 20.0
    burst_per_session: int = 20

    def __post_init__(self) -> None:
        telemetry.keys(self.rig_id)  # raises with the reason
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode {self.mode!r}: expected peer, client or router")
        for name in ("listen", "connect", "operators", "operator_interfaces"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(x, str) and x for x in value):
                raise ValueError(f"{name} = {value!r}: expected a sequence of strings")
            object.__setattr__(self, name, tuple(value))
        if type(self.state_decimation) is not int or self.state_decimation < 1:
            raise ValueError(f"state_decimation = {self.state_decimation!r}: expected int >= 1")
        if not (math.isfinite(self.status_period_s) and self.status_period_s > 0.0):
            raise ValueError(f"status_period_s = {self.status_period_s!r}: expected > 0 s")
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password: give both or neither")
        if self.tx_queue_batches is not None and (
            type(self.tx_queue_batches) is not int or not 1 <= self.tx_queue_batches <= 64
        ):
            raise ValueError(
                f"tx_queue_batches = {self.tx_queue_batches!r}: expected an int in 1..64"
            )
        if self.drop_wait_us is not None and (
            type(self.drop_wait_us) is not int or self.drop_wait_us < 0
        ):
            raise ValueError(f"drop_wait_us = {self.drop_wait_us!r}: expected int >= 0 (us)")
        for name in ("tls_certificate", "tls_private_key", "tls_root_ca"):
            object.__setattr__(self, name, _path_or_none(name, getattr(self, name)))
        if (self.tls_certificate is None) != (self.tls_private_key is None):
            raise ValueError("tls_certificate and tls_private_key: give both or neither")
        if self.tls_certificate is None:
            for endpoint in self.listen:
                if endpoint_protocol(endpoint) in TLS_PROTOCOLS:
                    raise ValueError(
                        f"listen = {endpoint!r}: a TLS listener needs tls_certificate and"
                        " tls_private_key"
                    )
        _int_at_least("max_program_items", self.max_program_items, 1, "items")
        _int_at_least("max_payload_bytes", self.max_payload_bytes, 1, "bytes")
        _int_at_least("burst_per_session", self.burst_per_session, 1, "commands")
        rate = self.rate_per_session_hz
        if (
            isinstance(rate, bool)
            or not isinstance(rate, int | float)
            or not (math.isfinite(rate) and rate > 0.0)
        ):
            raise ValueError(f"rate_per_session_hz = {rate!r}: expected a number > 0 (Hz)")


def acl_config(rig_id: str, operators=(), operator_interfaces=()) -> dict[str, Any]:
    """zenoh 1.x `access_control` of the controller's session: who may do what.

    | role | may, under rig/<id>/ | as zenoh messages (flow seen from here) |
    | --- | --- | --- |
    | controller | publish state, status; hold `alive`; | put, liveliness_token, |
    | (this session) | declare queryables; reply | declare_queryable, reply (egress) |
    | anyone logged | subscribe to `**`; liveliness | declare_subscriber, liveliness_query, |
    | in (viewer) | subscriber, get on `**`; query | declare_liveliness_subscriber on `**`, |
    |  | `status` | query on `status` (ingress) |
    | operator | the viewer's, and query `cmd/**` | query on `cmd/**` (ingress) |

    With neither operators nor operator_interfaces, everyone who may connect is an
    operator (the loopback default: anyone on the host may command), and the rest
    holds: no other session speaks for the controller. Without it, a session in
    "client" mode on the same host is asked every operator's command too, and its
    reply may be the one the operator sees (zenoh keeps one reply per key; measured:
    1 of 3 e-stops), or keeps a liveliness token `rig/<id>/alive` up after the
    controller is gone.

    Default deny, both flows: no other session's put, delete, liveliness token,
    queryable or reply comes in (so none is passed on to the others: a viewer cannot
    fake the status or the token, nor answer an operator's command), and nothing goes
    out but the controller's own. The ACL filters what crosses this session's
    transports, never its own local traffic. zenoh matches a message when a rule's key
    *includes* its key: a subscriber on `rig/**` is refused, one on `rig/<id>/state`
    allowed. Allow rules of several policies add up: an operator matches both.
    """
    k = telemetry.keys(rig_id)
    subjects: list[dict[str, Any]] = [{"id": "anyone"}]
    command_subjects = [] if operators or operator_interfaces else ["anyone"]
    if operators:
        subjects.append({"id": "operator users", "usernames": list(operators)})
        command_subjects.append("operator users")
    if operator_interfaces:
        subjects.append({"id": "operator interfaces", "interfaces": list(operator_interfaces)})
        command_subjects.append("operator interfaces")
    rules: list[dict[str, Any]] = [
        {
            "id": "watch",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": list(ACL_WATCH_MESSAGES),
            "key_exprs": [f"{k.prefix}/**"],
        },
        {
            "id": "ask for the status",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": [k.status],
        },
        {
            "id": "controller speaks",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ACL_CONTROLLER_MESSAGES),
            "key_exprs": [f"{k.prefix}/**"],
        },
        {
            "id": "command",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": [f"{k.cmd_prefix}/**"],
        },
    ]
    policies: list[dict[str, Any]] = [
        {
            "id": "everyone",
            "rules": ["watch", "ask for the status", "controller speaks"],
            "subjects": ["anyone"],
        }
    ]
    policies.append({"id": "operators", "rules": ["command"], "subjects": command_subjects})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def session_config(cfg: ZenohConfig, serve: bool = False) -> zenoh.Config:
    """The zenoh.Config for cfg: mode, endpoints, scouting OFF, auth, TLS, ACL, and
    for the controller's own session (serve) timestamps on what it publishes.

    serve: the controller's own session (ZenohService), which always has the access
    control of `acl_config` (so has any session given operators). A client's has
    none: the ACL would refuse it the replies to its queries.

    Endpoints are always set explicitly, listen too: a peer left to zenoh's default
    listens on tcp/[::]:0, every interface. Gossip scouting is off as well as
    multicast: every session connects where it is told and nowhere else (with gossip,
    the controller would tell each peer the others' locators and a client would open
    sessions, with its credentials, to whatever a viewer listens on). Raises
    ValueError naming the key when a TLS file cannot be read.
    """
    conf = zenoh.Config()

    def put(key: str, value: Any) -> None:
        conf.insert_json5(key, json.dumps(value))

    put("mode", cfg.mode)
    put("listen/endpoints", list(cfg.listen))
    put("connect/endpoints", list(cfg.connect))
    put("scouting/multicast/enabled", False)
    put("scouting/gossip/enabled", False)
    if cfg.drop_wait_us is not None:
        put("transport/link/tx/queue/congestion_control/drop/wait_before_drop", cfg.drop_wait_us)
    if cfg.tx_queue_batches is not None:
        put("transport/link/tx/queue/size/data", cfg.tx_queue_batches)
    if cfg.user is not None:
        put("transport/auth/usrpwd/user", cfg.user)
        put("transport/auth/usrpwd/password", cfg.password)
    if cfg.dictionary_file is not None:
        put("transport/auth/usrpwd/dictionary_file", str(cfg.dictionary_file))
    tls = {
        "listen_certificate": ("tls_certificate", cfg.tls_certificate),
        "listen_private_key": ("tls_private_key", cfg.tls_private_key),
        "root_ca_certificate": ("tls_root_ca", cfg.tls_root_ca),
    }
    for zenoh_key, (name, path) in tls.items():
        if path is not None:
            # zenoh would say "No such file" deep in a link error, or only when a link opens
            problem = file_problem(path, None)
            if problem is not None:
                raise ValueError(f"{name} = {path!r}: expected {problem}")
            put(f"transport/link/tls/{zenoh_key}", path)
    if serve or cfg.operators or cfg.operator_interfaces:
        put("access_control", acl_config(cfg.rig_id, cfg.operators, cfg.operator_interfaces))
    if serve:
        # every sample the controller publishes carries its clock's time at the put (a
        # Zenoh HLC timestamp, stamped by zenoh's Rust side: nothing in the cycle's
        # Python); a recorder makes it the message's publish time (rig.recording)
        put("timestamping/enabled", True)
    return conf


def free_loopback_endpoint(protocol: str = "tcp") -> str:
    """A zenoh endpoint (`tcp/` or `tls/`) on a loopback port that was free a moment ago
    (tests, benchmarks: each run its own port, never the shipped 7447)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{protocol}/127.0.0.1:{s.getsockname()[1]}"


def wait_connected(session: zenoh.Session, timeout_s: float, poll_s: float = 0.01) -> bool:
    """Whether `session` has a peer or router within timeout_s (s); polls, never raises
    beyond zenoh's own errors."""
    deadline = time.monotonic() + timeout_s
    info = session.info
    while True:
        if list(info.peers_zid()) or list(info.routers_zid()):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def query_source_info(session: zenoh.Session, sn: int = 0) -> zenoh.SourceInfo | None:
    """What a client puts in `session.get(..., source_info=...)`: its session's id, so
    the service's rate limit gives each session a bucket of its own. None where this
    zenoh lacks the (unstable) API: the query then counts as anonymous."""
    try:
        return zenoh.SourceInfo(session.id, sn)
    except Exception:
        return None


# --- the rate limit ---------------------------------------------------------------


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


def _source_of(query: zenoh.Query) -> str:
    """The querying session's id as the querier stated it, or ANONYMOUS."""
    try:
        info = query.source_info
        return ANONYMOUS if info is None else str(info.source_id.zid)
    except Exception:
        return ANONYMOUS


# --- commands ---------------------------------------------------------------------


def _parse_empty(payload: bytes, cfg: ZenohConfig) -> CommandError | None:
    return telemetry.parse_empty(payload, max_bytes=cfg.max_payload_bytes)


def _parse_target(payload: bytes, cfg: ZenohConfig) -> Target | CommandError:
    return telemetry.parse_target(payload, make_target=Target, max_bytes=cfg.max_payload_bytes)


def _parse_program(payload: bytes, cfg: ZenohConfig) -> list | CommandError:
    # decoded an item at a time, the item count refused before any item is looked at
    return telemetry.parse_program(
        payload, make_target=Target, make_cone=ConeSweep,
        max_items=cfg.max_program_items, max_bytes=cfg.max_payload_bytes,
    )  # fmt: skip


MOTION_COMMANDS = frozenset({"target", "program"})
"""The commands whose payloads are worth parsing off the controller's process."""

PARSERS: dict[str, Callable[[bytes, ZenohConfig], Any]] = {
    "arm": _parse_empty,
    "disarm": _parse_empty,
    "estop": _parse_empty,
    "reset": _parse_empty,
    "target": _parse_target,
    "program": _parse_program,
}


_JSON = zenoh.Encoding.APPLICATION_JSON


def _reply(query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
    """Reply and finalize the query now; False if zenoh refused (never raises)."""
    try:
        if ok:
            query.reply(key, payload, encoding=_JSON)
        else:
            query.reply_err(payload, encoding=_JSON)
        return True
    except Exception:
        return False
    finally:
        with contextlib.suppress(Exception):
            query.drop()


Send = Callable[[zenoh.Query, str, bool, bytes], bool]
"""How a reply goes out: (query, key, ok, payload) -> whether it went (or was queued)."""


def _finish(query: zenoh.Query) -> None:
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
                _finish(job[0])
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


def _payload_size(query: zenoh.Query) -> int:
    zbytes = query.payload
    return len(zbytes) if zbytes is not None else 0


def _payload(query: zenoh.Query) -> bytes:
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

    def __init__(self, config: ZenohConfig | None = None) -> None:
        self.config = config if config is not None else ZenohConfig()
        cfg = self.config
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
        session = zenoh.open(session_config(cfg, serve=True))
        try:
            self._session = session
            self._estop_replier = Replier("zenoh-estop-replier")
            self._replier = Replier("zenoh-replier")
            self._refusal_replier = Replier("zenoh-refusals", MAX_QUEUED_REFUSALS)
            drop = zenoh.CongestionControl.DROP
            self._state_pub = session.declare_publisher(
                self.keys.state, encoding=_JSON, congestion_control=drop, express=cfg.express
            )
            # its own, higher-priority transmit queue: a status is not dropped because
            # the queue is full of state samples (zenoh keeps one queue per priority)
            self._status_pub = session.declare_publisher(
                self.keys.status,
                encoding=_JSON,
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
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop taking commands (pending ones get an error reply), undeclare, close."""
        for queryable in (*self._queryables.values(), self._status_queryable):
            if queryable is not None:
                _quietly(queryable.undeclare)
        self._queryables.clear()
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
        return key != self._last_status or self.status_due(now_s)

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
            if not self._status_rate.allow(_source_of(query), time.monotonic()):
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
        budget = max_count if type(max_count) is int and max_count > 0 else 0
        if not self.config.command_callbacks:
            self._poll_queryables(budget)
        out: list[PendingCommand] = []
        estops, inbox = self._estops, self._inbox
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
        return self.take_commands(sys.maxsize)

    def _callback(self, name: str, key: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            self._admit(name, key, query)

        return on_query

    def _poll_queryables(self, budget: int) -> None:
        """command_callbacks=False: every e-stop query, at most `budget` others (round
        robin over the commands), a few status queries; the rest wait in zenoh."""
        queryables = self._queryables
        estop = queryables.get("estop")
        if estop is not None:
            for query in _received(estop, sys.maxsize):
                self._admit("estop", self.keys.estop, query)
        waiting = [(n, q) for n, q in queryables.items() if n != "estop"]
        while budget > 0 and waiting:
            still = []
            for name, queryable in waiting:
                for query in _received(queryable, 1):
                    self._admit(name, self.keys.commands[name], query)
                    budget -= 1
                    still.append((name, queryable))
                if budget <= 0:
                    break
            waiting = still
        status = self._status_queryable
        if status is not None:
            for query in _received(status, STATUS_QUERIES_PER_POLL):
                self._answer_status(query)

    def _admit(self, name: str, key: str, query: zenoh.Query) -> None:
        """Queue a valid command, refuse anything else with an error, drop a wildcard
        on the e-stop unanswered (the table of the module docstring). Runs on zenoh's
        threads (or the loop's, polled); never raises, never waits on the network."""
        try:
            source = _source_of(query)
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
            size = _payload_size(query)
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
            data = _payload(query)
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
            size = _payload_size(query)
            if size > EMPTY_COMMAND_BYTES:
                note = f"payload ignored: {size} bytes, an e-stop takes {{}} or nothing"
            else:
                error = telemetry.parse_empty(_payload(query))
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
        return _submit(self._replier, query, key, ok, payload)

    def _send_estop_ack(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """The loop's e-stop ack: queued to the e-stop replier (sent here once closed)."""
        return _submit(self._estop_replier, query, key, ok, payload)

    def _send_refusal(self, query: zenoh.Query, key: str, ok: bool, payload: bytes) -> bool:
        """A refusal or status reply: queued to the refusals' replier. False when
        MAX_QUEUED_REFUSALS wait already: the query is then let go unanswered."""
        if _submit(self._refusal_replier, query, key, ok, payload):
            return True
        self.dropped_queries += 1
        return False

    def _drop(self, query: zenoh.Query) -> None:
        """Finalize a query unanswered, on the refusals' replier (a final waits for the
        querier's transmit queue as a reply does)."""
        self.dropped_queries += 1
        replier = self._refusal_replier
        if replier is None:
            _finish(query)
        else:
            replier.discard(query)  # if full, the query goes when its last reference does


def _submit(
    replier: Replier | None, query: zenoh.Query, key: str, ok: bool, payload: bytes
) -> bool:
    """Queue the reply to replier; sent on this thread when there is none (closed)."""
    if replier is None:
        return _reply(query, key, ok, payload)
    return replier.submit(query, key, ok, payload)


def _received(queryable: zenoh.Queryable, limit: int) -> list[zenoh.Query]:
    """Up to `limit` queries waiting in a queryable's channel (never raises)."""
    out: list[zenoh.Query] = []
    while len(out) < limit:
        try:
            query = queryable.try_recv()
        except Exception:
            break
        if query is None:
            break
        out.append(query)
    return out


def _quietly(call: Callable[[], object]) -> None:
    with contextlib.suppress(Exception):
        call()
