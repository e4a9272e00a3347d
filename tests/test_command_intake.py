"""The command intake's bounds: per-session rate limit, payload and program sizes,
take_commands' order and budget (controller.zenoh_service).

The token bucket on its own (the program parser's item limit and its decoding in
short pieces: tests/test_telemetry.py); the rest through a real ZenohService on a free
loopback port (scouting off) with the loop played by the test: it calls take_commands
and replies itself.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

import controller.zenoh_service as zs
from controller.trajectory import Target
from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ANONYMOUS, SessionRateLimiter, ZenohService
from rig.config import load_config
from rig.ratelimit import Bucket, take_token
from rig.zenoh_session import (
    ZenohConfig,
    free_loopback_endpoint,
    query_source_info,
    session_config,
    wait_connected,
)

RIG = load_config()  # the rig's own settings, overridden where a test says so

zenoh.init_log_from_env_or("error")

TIMEOUT_S = 2.0


# --- the token bucket -----------------------------------------------------------------


def test_a_new_bucket_is_full_then_refills_at_the_rate() -> None:
    bucket = None
    allowed = []
    for _ in range(4):
        ok, bucket = take_token(bucket, 10.0, rate_hz=2.0, burst=3)
        allowed.append(ok)
    assert allowed == [True, True, True, False]
    assert bucket == Bucket(0.0, 10.0)
    assert take_token(bucket, 10.25, 2.0, 3)[0] is False  # half a token
    ok, bucket = take_token(bucket, 10.5, 2.0, 3)  # one token after 0.5 s at 2 Hz
    assert ok and bucket == Bucket(0.0, 10.5)
    ok, bucket = take_token(bucket, 1000.0, 2.0, 3)  # refills up to the burst, no more
    assert ok and bucket == Bucket(2.0, 1000.0)
    ok, later = take_token(Bucket(0.0, 50.0), 40.0, 2.0, 3)  # the clock went back
    assert not ok and later == Bucket(0.0, 40.0)


def test_rate_limiter_keeps_sources_apart_and_its_table_bounded() -> None:
    limiter = SessionRateLimiter(rate_hz=1.0, burst=2, max_buckets=3)
    assert [limiter.allow("a", 0.0) for _ in range(3)] == [True, True, False]
    assert [limiter.allow("b", 0.0) for _ in range(3)] == [True, True, False]
    assert limiter.allow(ANONYMOUS, 0.0)
    # the table is full (a, b, anonymous) and nobody has refilled: a newcomer shares
    # the anonymous bucket, one token left in it
    assert [limiter.allow("c", 0.0), limiter.allow("d", 0.0)] == [True, False]
    assert not limiter.allow(ANONYMOUS, 0.0)
    # 2 s later a and b are full again, as good as new: forgotten to make room
    assert limiter.allow("e", 2.0) and limiter.allow("e", 2.0)
    assert not limiter.allow("e", 2.0)
    assert limiter.allow("a", 2.0)  # a new bucket for a, full


def _program(n: int, wrap: bool = False) -> bytes:
    items = [{"target": {"alpha": 0.01, "beta": 0.0}, "dwell_s": 0.0}] * n
    return json.dumps({"v": 1, "items": items} if wrap else items).encode()


# --- through Zenoh ------------------------------------------------------------------------


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@contextlib.contextmanager
def _serving(endpoint: str, **config) -> Iterator[ZenohService]:
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), **config))
    service.open()
    try:
        yield service
    finally:
        service.close()


def _session(endpoint: str) -> zenoh.Session:
    session = zenoh.open(session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,))))
    assert wait_connected(session, TIMEOUT_S)
    return session


@pytest.fixture
def sessions(endpoint: str) -> Iterator[list[zenoh.Session]]:
    opened: list[zenoh.Session] = []
    try:
        yield opened
    finally:
        for s in opened:
            s.close()


def _send(session: zenoh.Session, name: str, payload: bytes = b"{}", source: bool = True):
    """A command query as our clients send it (the session's source info; DROP, so
    that no reply to it ever waits)."""
    kw = {"source_info": query_source_info(session)} if source else {}
    return session.get(
        f"rig/tvc/cmd/{name}",
        payload=payload,
        timeout=TIMEOUT_S,
        congestion_control=zenoh.CongestionControl.DROP,
        **kw,
    )


def _replies(handler) -> list[tuple[bool, dict]]:
    out = []
    for reply in handler:
        result = reply.ok if reply.ok is not None else reply.err
        out.append((reply.ok is not None, json.loads(result.payload.to_bytes())))
    return out


class Loop(threading.Thread):
    """The controller's loop, played: takes commands, replies ok with the command."""

    def __init__(self, service: ZenohService) -> None:
        super().__init__(name="loop", daemon=True)
        self.service = service
        self.taken: list[zs.PendingCommand] = []
        self._halt = threading.Event()
        self.start()

    def run(self) -> None:
        while not self._halt.is_set():
            for command in self.service.take_commands(4):
                self.taken.append(command)
                command.reply_ok(command=command.command)
            time.sleep(0.001)

    def close(self) -> None:
        self._halt.set()
        self.join(5.0)


def _until(condition, timeout_s: float = TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)
    return True


@pytest.mark.realtime
@pytest.mark.loop_free
def test_one_session_over_its_burst_is_refused_busy_the_others_are_not(endpoint, sessions) -> None:
    with _serving(endpoint, rate_per_session_hz=1.0, burst_per_session=5) as service:
        loop = Loop(service)
        try:
            flooder, other, anonymous = (_session(endpoint) for _ in range(3))
            sessions += [flooder, other, anonymous]
            t0 = time.monotonic()
            # at the same time: 12 from the flooder, 5 from each of the others
            handlers = [("flooder", _send(flooder, "arm")) for _ in range(12)]
            handlers += [("other", _send(other, "disarm")) for _ in range(5)]
            handlers += [("anonymous", _send(anonymous, "reset", source=False)) for _ in range(5)]
            results: dict[str, list[tuple[bool, dict]]] = {}
            for who, handler in handlers:
                results.setdefault(who, []).extend(_replies(handler))
            elapsed = time.monotonic() - t0
            print(f"\n22 commands answered in {elapsed:.3f} s")
            busy = {
                "v": 1,
                "ok": False,
                "error": "arm: busy: more than 1 commands/s from this session",
            }
            flooded = results["flooder"]
            assert len(flooded) == 12
            ok = [r for r in flooded if r[0]]
            assert 5 <= len(ok) <= 5 + int(elapsed) + 1  # the burst, and what refilled
            assert [r for r in flooded if not r[0]] == [(False, busy)] * (12 - len(ok))
            assert results["other"] == [(True, {"v": 1, "ok": True, "command": "disarm"})] * 5
            assert results["anonymous"] == [(True, {"v": 1, "ok": True, "command": "reset"})] * 5
            # an e-stop is never refused for the rate, the flooder's bucket empty or not
            assert _replies(_send(flooder, "estop")) == [
                (True, {"v": 1, "ok": True, "command": "estop"})
            ]
            sources = {c.command: c.source for c in loop.taken}
            assert sources["arm"] == sources["estop"] == str(flooder.zid())
            assert sources["disarm"] == str(other.zid())
            assert sources["reset"] == ANONYMOUS
        finally:
            loop.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_an_oversized_payload_is_refused_unread_but_an_estop_is_taken(
    endpoint, sessions, monkeypatch
) -> None:
    read: list[str] = []
    parse_target = zs.PARSERS["target"]
    monkeypatch.setitem(
        zs.PARSERS, "target", lambda p, c: read.append("target") or parse_target(p, c)
    )
    with _serving(endpoint, max_payload_bytes=200) as service:
        client = _session(endpoint)
        sessions.append(client)
        big = b'{"alpha": 0.1, "beta": 0.0}'.ljust(300)
        assert _replies(_send(client, "target", big)) == [
            (
                False,
                {
                    "v": 1,
                    "ok": False,
                    "error": "target: payload of 300 bytes, more than max_payload_bytes = 200",
                },
            )
        ]
        assert read == [] and service.waiting == 0
        small = b'{"alpha": 0.1, "beta": 0.0}'.ljust(200)
        handler = _send(client, "target", small)
        assert _until(lambda: service.waiting == 1)
        (command,) = service.take_commands(1)
        assert command.parsed == Target(0.1, 0.0) and read == ["target"]
        command.reply_ok()
        assert _replies(handler) == [(True, {"v": 1, "ok": True})]
        # e-stops: over max_payload_bytes and over what an e-stop's payload is read for
        stops = [_send(client, "estop", b"{}".ljust(5000)), _send(client, "estop", b"{} ")]
        assert _until(lambda: service.waiting == 2)
        taken = service.take_commands(0)
        assert [(c.command, c.note) for c in taken] == [
            ("estop", "payload ignored: 5000 bytes, an e-stop takes {} or nothing"),
            ("estop", None),
        ]
        for command in taken:
            command.reply_ok(warning=command.note)
        assert [_replies(h)[0][0] for h in stops] == [True, True]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_program_over_max_program_items_is_refused_naming_the_limit(
    endpoint, sessions, monkeypatch
) -> None:
    with _serving(endpoint) as service:  # the defaults: 10000 items, 1 MiB
        client = _session(endpoint)
        sessions.append(client)
        payload = _program(12000)
        assert len(payload) < service.config.max_payload_bytes
        expected = "program: more than max_program_items = 10000 items"
        assert _replies(_send(client, "program", payload)) == [
            (False, {"v": 1, "ok": False, "error": expected})
        ]
        assert service.waiting == 0  # refused, no item built (tests/test_telemetry.py)
    with _serving(free_loopback_endpoint(), max_program_items=50) as service:
        client = _session(service.config.session.listen[0])
        sessions.append(client)
        (ok, body), = _replies(_send(client, "program", _program(51, wrap=True)))  # fmt: skip
        assert not ok and body["error"] == "program: more than max_program_items = 50 items"
        handler = _send(client, "program", _program(50))
        assert _until(lambda: service.waiting == 1)
        (command,) = service.take_commands(1)
        assert len(command.parsed) == 50
        command.reply_ok()
        assert _replies(handler)[0][0]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_take_commands_every_estop_first_then_a_budget_oldest_first(endpoint, sessions) -> None:
    with _serving(endpoint) as service:
        client = _session(endpoint)
        sessions.append(client)
        handlers = []
        for i in range(5):  # one at a time, so that they queue in this order
            payload = json.dumps({"alpha": 0.01 * i, "beta": 0.0}).encode()
            handlers.append(_send(client, "target", payload))
            assert _until(lambda n=i + 1: service.waiting == n)
        handlers += [_send(client, "estop"), _send(client, "estop")]
        assert _until(lambda: service.waiting == 7)

        def names(commands) -> list[str]:
            return [
                f"target {c.parsed.alpha_rad:.2f}" if c.command == "target" else c.command
                for c in commands
            ]

        batches = [service.take_commands(2) for _ in range(4)]
        assert [names(b) for b in batches] == [
            ["estop", "estop", "target 0.00", "target 0.01"],
            ["target 0.02", "target 0.03"],
            ["target 0.04"],
            [],
        ]
        assert service.waiting == 0
        for batch in batches:
            for command in batch:
                command.reply_ok()
        assert all(_replies(h) == [(True, {"v": 1, "ok": True})] for h in handlers)
        assert service.take_commands(-1) == [] and service.pending_commands() == []


@pytest.mark.realtime
@pytest.mark.loop_free
def test_take_commands_polled_takes_only_its_budget_from_zenoh(endpoint, sessions) -> None:
    with _serving(endpoint, command_callbacks=False) as service:
        client = _session(endpoint)
        sessions.append(client)
        handlers = [_send(client, "disarm") for _ in range(5)]
        handlers.append(_send(client, "estop"))
        taken: list[zs.PendingCommand] = []

        def estop_taken() -> bool:
            taken.extend(service.take_commands(0))
            return bool(taken)

        # budget 0: the e-stop alone is taken from zenoh; the disarms stay there
        assert _until(estop_taken)
        assert [c.command for c in taken] == ["estop"]
        assert service.waiting == 0
        batches = []
        # the others are polled at every POLL_SWEEP_CALLS-th call, then at each while
        # the last found one: a few empty batches first, then 2, 2, 1
        while len(batches) < zs.POLL_SWEEP_CALLS + 3 and sum(map(len, batches)) < 5:
            batch = service.take_commands(2)
            assert len(batch) <= 2
            batches.append(batch)
            time.sleep(0.01)
        assert [c.command for b in batches for c in b] == ["disarm"] * 5
        for command in [*taken, *(c for b in batches for c in b)]:
            command.reply_ok()
        assert all(_replies(h)[0][0] for h in handlers)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_parser_that_raises_costs_an_error_reply_not_the_callback(
    endpoint, sessions, monkeypatch
) -> None:
    def broken(payload: bytes, cfg: object):
        raise RuntimeError("bug")

    monkeypatch.setitem(zs.PARSERS, "target", broken)
    with _serving(endpoint) as service:
        client = _session(endpoint)
        sessions.append(client)
        (ok, body), = _replies(_send(client, "target", b'{"alpha": 0, "beta": 0}'))  # fmt: skip
        assert not ok and body["error"] == "target: internal error RuntimeError: bug"
        assert service.waiting == 0
        # the queryable still works
        handler = _send(client, "arm")
        assert _until(lambda: service.waiting == 1)
        (command,) = service.take_commands(1)
        command.reply_ok()
        assert _replies(handler) == [(True, {"v": 1, "ok": True})]
