"""controller.zenoh_service over real Zenoh sessions on a free loopback TCP port.

Each test opens its own sessions (multicast scouting off): the service listens, a
client session connects. Timing figures are printed, bounds are loose (shared machine).
No control loop runs here (the test drives the service), so the wall-clock tests are
`loop_free` and may run beside a real-time run (tests/conftest.py), except
`test_stalled_subscriber_does_not_slow_publish_state`, whose bound is a put()'s time.
Access control and TLS: tests/test_zenoh_access.py; the command intake's limits:
tests/test_command_intake.py.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from controller.service import CycleRecord, Mode
from controller.trajectory import ConeSweep, Target
from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import MAX_PENDING_COMMANDS, ZenohService
from rig import telemetry
from rig.config import load_config
from rig.zenoh_session import (
    Access,
    ZenohConfig,
    acl_config,
    free_loopback_endpoint,
    session_config,
    wait_connected,
)

RIG = load_config()  # the rig's own settings, overridden where a test says so

zenoh.init_log_from_env_or("error")

GET_TIMEOUT_S = 2.0
DROP = zenoh.CongestionControl.DROP
UNLIMITED = {"rate_per_session_hz": 1e6, "burst_per_session": 10**6}
"""For the tests that send many commands from one session: the rate limit is
tests/test_command_intake.py's."""


def _record(seq: int, **changes) -> CycleRecord:
    fields = dict(
        seq=seq, t_s=seq * 1e-3, mode=Mode.RUNNING, segment="0 move",
        q_meas=(0.1, -0.05), q_est=(0.1, -0.05), qd_est=(0.5, -0.25),
        q_ref=(0.1, -0.05), qd_ref=(0.49, -0.26), force_n=(18.25, -15.5),
        spool=(0.125, -0.0625), d_m=(0.2481, 0.2479), faults=(),
    )  # fmt: skip
    fields.update(changes)
    return CycleRecord(**fields)


def _client_config(endpoint: str, **kw) -> ZenohConfig:
    return ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,), **kw)


def _wait_connected(session: zenoh.Session, timeout_s: float = 3.0) -> bool:
    return wait_connected(session, timeout_s)


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@pytest.fixture
def service(endpoint: str) -> Iterator[ZenohService]:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), **UNLIMITED))
    try:
        svc.open()
        yield svc
    finally:
        svc.close()


@pytest.fixture
def client(endpoint: str, service: ZenohService) -> Iterator[zenoh.Session]:
    session = zenoh.open(session_config(_client_config(endpoint)))
    try:
        assert _wait_connected(session), "client did not connect to the service"
        yield session
    finally:
        session.close()


def _replies(handler) -> list[tuple[bool, dict]]:
    out = []
    for reply in handler:
        if reply.ok is not None:
            assert str(reply.ok.encoding) == "application/json"
            out.append((True, json.loads(reply.ok.payload.to_bytes())))
        else:
            assert str(reply.err.encoding) == "application/json"
            out.append((False, json.loads(reply.err.payload.to_bytes())))
    return out


def _get(session: zenoh.Session, key: str, payload: bytes | None = None):
    """A query as our clients send it: DROP, so that no reply to it ever waits."""
    kw = {} if payload is None else {"payload": payload}
    return session.get(key, timeout=GET_TIMEOUT_S, congestion_control=DROP, **kw)


def _serve_one(service: ZenohService, timeout_s: float = GET_TIMEOUT_S):
    """What the loop does: poll pending_commands until one arrives."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pending = service.pending_commands()
        if pending:
            assert len(pending) == 1
            return pending[0]
        time.sleep(0.001)
    raise AssertionError("no command reached the loop")


def _subscribe_until_flowing(service: ZenohService, client: zenoh.Session, key: str, sink):
    """Declare a subscriber and publish until the first sample arrives (routing is async)."""
    sub = client.declare_subscriber(key, sink)
    deadline = time.monotonic() + 3.0
    while not sink.samples and time.monotonic() < deadline:
        service.publish_state(_record(0))
        time.sleep(0.01)
    assert sink.samples, "subscriber never received a sample"
    return sub


class _Sink:
    """A subscriber's callback that keeps what it gets; with `delay_s`, it stalls that
    long on each sample until `release`d. Released, the samples still queued for it go
    through at once: left stalling, Zenoh's callback thread worked through them for
    seconds after the test, and held up the test worker's exit (xdist killed it after
    ~10 s, at the end of every suite)."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.samples: list[zenoh.Sample] = []
        self.delay_s = delay_s
        self._released = threading.Event()

    def __call__(self, sample: zenoh.Sample) -> None:
        self.samples.append(sample)
        if self.delay_s:
            self._released.wait(self.delay_s)

    def release(self) -> None:
        self._released.set()


# --- configuration -------------------------------------------------------------------


def test_session_config_sets_the_contract(tmp_path: Path) -> None:
    served = ServiceConfig.from_rig(
        RIG, user="op", password="pw", dictionary_file=str(tmp_path / "d.txt"), operators=("op",)
    )
    conf = session_config(served.session, served.access)
    get = lambda key: json.loads(conf.get_json(key))  # noqa: E731
    assert get("mode") == "peer"
    assert get("scouting/multicast/enabled") is False
    assert get("scouting/gossip/enabled") is False  # nobody is told of the others
    assert get("listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get("connect/endpoints") == []
    assert get("transport/auth/usrpwd/user") == "op"
    assert get("transport/auth/usrpwd/dictionary_file").endswith("d.txt")
    assert get("transport/link/tx/queue/congestion_control/drop/wait_before_drop") == 100
    acl = get("access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    expected = acl_config("tvc", ("op",))
    assert acl["rules"] == expected["rules"] and acl["policies"] == expected["policies"]
    users = {x["id"]: x["usernames"] for x in acl["subjects"]}  # zenoh fills in nulls
    assert users == {"anyone": None, "operator users": ["op"]}
    client = json.loads(
        session_config(ZenohConfig.from_rig(RIG, listen=())).get_json("listen/endpoints")
    )
    assert client == []  # explicit: a peer's default would listen on tcp/[::]:0
    assert get("transport/link/tls/root_ca_certificate") is None  # zenoh's default, kept
    # the service's own session: access control always, anyone an operator by default
    served = session_config(ZenohConfig.from_rig(RIG), Access.from_rig(RIG))
    assert json.loads(served.get_json("access_control")) == _filled(acl_config("tvc"))
    policies = acl_config("tvc")["policies"]
    assert {p["id"]: p["subjects"] for p in policies} == {
        "everyone": ["anyone"],
        "operators": ["anyone"],
    }
    assert (
        json.loads(session_config(ZenohConfig.from_rig(RIG)).get_json("access_control/enabled"))
        is False
    )


def test_session_config_tls_keys(tmp_path: Path) -> None:
    for name in ("cert.pem", "key.pem", "ca.pem"):
        (tmp_path / name).write_text("PEM\n")
    listener = ServiceConfig.from_rig(
        RIG,
        listen=("tls/127.0.0.1:7447",),
        tls_certificate=tmp_path / "cert.pem",  # a Path is taken too
        tls_private_key=str(tmp_path / "key.pem"),
    )
    assert listener.access.tls_certificate == str(tmp_path / "cert.pem")
    conf = session_config(listener.session, listener.access)
    get = lambda key: json.loads(conf.get_json(key))  # noqa: E731
    assert get("transport/link/tls/listen_certificate") == str(tmp_path / "cert.pem")
    assert get("transport/link/tls/listen_private_key") == str(tmp_path / "key.pem")
    assert get("transport/link/tls/root_ca_certificate") is None
    client = session_config(
        ZenohConfig.from_rig(
            RIG, listen=(), connect=("tls/127.0.0.1:7447",), tls_root_ca=tmp_path / "ca.pem"
        )
    )
    assert json.loads(client.get_json("transport/link/tls/root_ca_certificate")) == str(
        tmp_path / "ca.pem"
    )
    assert json.loads(client.get_json("transport/link/tls/listen_certificate")) is None
    # rig.config's check (check-config's): named, with what was expected and why not
    absent = str(tmp_path / "absent.pem")
    with pytest.raises(ValueError) as refused:
        session_config(ZenohConfig.from_rig(RIG, listen=(), tls_root_ca=absent))
    assert str(refused.value) == (
        f"tls_root_ca = {absent!r}: expected a readable file (No such file or directory)"
    )
    with pytest.raises(ValueError, match=r"tls_certificate = .*: expected a readable file \(not a"):
        session_config(
            ZenohConfig.from_rig(RIG),
            Access.from_rig(
                RIG, tls_certificate=str(tmp_path), tls_private_key=tmp_path / "key.pem"
            ),
        )


def _filled(acl: dict) -> dict:
    """acl as zenoh reads it back: the subject fields not given are null."""
    out = json.loads(json.dumps(acl))
    for subject in out["subjects"]:
        for name in ("interfaces", "cert_common_names", "usernames", "link_protocols", "zids"):
            subject.setdefault(name, None)
    return out


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="rig id"):
        ZenohConfig.from_rig(RIG, rig_id="a/b")
    with pytest.raises(ValueError, match="state_decimation"):
        ServiceConfig.from_rig(RIG, state_decimation=0)
    with pytest.raises(ValueError, match="give both"):
        ZenohConfig.from_rig(RIG, user="op")
    with pytest.raises(ValueError, match="mode"):
        ZenohConfig.from_rig(RIG, mode="broker")
    with pytest.raises(ValueError, match="listen"):
        ZenohConfig.from_rig(RIG, listen="tcp/127.0.0.1:7447")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tls_certificate and tls_private_key: give both"):
        Access.from_rig(RIG, tls_certificate="cert.pem")
    with pytest.raises(ValueError, match=r"listen = 'tls/127.0.0.1:7447': a TLS listener needs"):
        ServiceConfig.from_rig(RIG, listen=("tls/127.0.0.1:7447",))
    with pytest.raises(ValueError, match=r"listen = 'tls/127.0.0.1:7447': a TLS listener needs"):
        session_config(ZenohConfig.from_rig(RIG, listen=("tls/127.0.0.1:7447",)))
    with pytest.raises(TypeError, match="no setting named listen_on"):
        ServiceConfig.from_rig(RIG, listen_on=())
    with pytest.raises(ValueError, match="tls_root_ca = 5: expected a path"):
        ZenohConfig.from_rig(RIG, tls_root_ca=5)  # type: ignore[arg-type]
    for name, bad in [
        ("max_program_items", 0),
        ("max_program_items", 10.0),
        ("max_payload_bytes", 0),
        ("burst_per_session", 0),
        ("burst_per_session", True),
        ("rate_per_session_hz", 0.0),
        ("rate_per_session_hz", math.inf),
        ("rate_per_session_hz", math.nan),
        ("rate_per_session_hz", "20"),
    ]:
        with pytest.raises(ValueError, match=f"{name} = "):
            ServiceConfig.from_rig(RIG, **{name: bad})
    from_file = ServiceConfig.from_rig(RIG)
    commands = RIG.commands
    assert (from_file.max_program_items, from_file.max_payload_bytes) == (
        commands.max_program_items,
        commands.max_payload_bytes,
    )
    assert (from_file.rate_per_session_hz, from_file.burst_per_session) == (
        commands.rate_per_session_hz,
        commands.burst_per_session,
    )
    assert (from_file.state_decimation, from_file.status_period_s, from_file.rig_id) == (
        RIG.zenoh.state_decimation,
        RIG.zenoh.status_period_s,
        RIG.zenoh.rig_id,
    )


# --- telemetry -----------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_state_samples_increasing_seq_valid_json(service, client) -> None:
    sink = _Sink()
    sub = _subscribe_until_flowing(service, client, service.keys.state, sink)
    try:
        start = len(sink.samples)
        for seq in range(1, 101):  # at the loop's pace: a burst would meet DROP
            assert service.publish_state(_record(seq))
            time.sleep(0.001)
        deadline = time.monotonic() + 2.0
        while len(sink.samples) < start + 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        got = sink.samples[start:]
        assert len(got) >= 90  # DROP may drop, on loopback it rarely does
        seqs = []
        for sample in got:
            assert str(sample.key_expr) == "rig/tvc/state"
            assert str(sample.encoding) == "application/json"
            msg = json.loads(sample.payload.to_bytes())
            assert msg["v"] == telemetry.SCHEMA_VERSION and msg["mode"] == "running"
            seqs.append(msg["seq"])
        assert seqs == sorted(set(seqs))
        st = service.put_stats
        print(f"\nput(): {st.puts} puts, mean {st.mean_us:.1f} us, max {st.max_ns / 1e3:.1f} us")
    finally:
        sub.undeclare()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_state_decimation(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), state_decimation=3))
    session = None
    try:
        svc.open()
        sent = [svc.publish_state(_record(i)) for i in range(10)]
        assert sent == [i % 3 == 0 for i in range(10)]
        assert svc.put_stats.puts == 4
    finally:
        svc.close()
        if session is not None:
            session.close()
    assert not svc.publish_state(_record(11))  # closed: a no-op, no raise


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_on_change_and_period(service, client) -> None:
    sink = _Sink()
    sub = client.declare_subscriber(service.keys.status, sink)
    try:
        idle = telemetry.status_payload(Mode.IDLE, timing={"missed": 0})
        deadline = time.monotonic() + 3.0
        t = 100.0
        while not sink.samples and time.monotonic() < deadline:  # until routed
            service.publish_status(idle, force=True, now_s=t)
            time.sleep(0.01)
        assert sink.samples
        n0 = len(sink.samples)
        period = service.config.status_period_s
        assert not service.publish_status(idle, now_s=t + 0.1)  # same bytes, within period
        key = ("idle", ())
        assert service.publish_status(idle, key=key, now_s=t + 0.2)  # a key, not the bytes
        assert not service.publish_status(idle, key=key, now_s=t + 0.3)
        # other timing figures, same key, within the period: not a change
        busy = telemetry.status_payload(Mode.IDLE, timing={"missed": 5})
        assert not service.publish_status(busy, key=key, now_s=t + 0.4)
        running = telemetry.status_payload(Mode.RUNNING, timing={"missed": 5})
        assert service.publish_status(running, key=("running", ()), now_s=t + 0.5)
        assert not service.status_due(now_s=t + 0.5 + 0.9 * period)
        assert service.status_due(now_s=t + 0.5 + period)
        assert service.publish_status(running, key=("running", ()), now_s=t + 0.5 + period)
        assert service.publish_status(running, force=True, key=("running", ()), now_s=t + 1.6)
        deadline = time.monotonic() + 2.0
        while len(sink.samples) < n0 + 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        modes = [json.loads(s.payload.to_bytes())["mode"] for s in sink.samples[n0:]]
        assert modes[:4] == ["idle", "running", "running", "running"], modes
        assert all(str(s.encoding) == "application/json" for s in sink.samples)
        assert all(json.loads(s.payload.to_bytes())["v"] == 1 for s in sink.samples)
    finally:
        sub.undeclare()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_liveliness_token_visible_and_withdrawn(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,)))
    session = None
    events: list[tuple[str, str]] = []
    try:
        svc.open()
        session = zenoh.open(session_config(_client_config(endpoint)))
        assert _wait_connected(session)
        sub = session.liveliness().declare_subscriber(
            "rig/tvc/alive",
            lambda s: events.append(
                (str(s.key_expr), "PUT" if s.kind == zenoh.SampleKind.PUT else "DELETE")
            ),
            history=True,
        )
        replies = list(session.liveliness().get("rig/tvc/**", timeout=GET_TIMEOUT_S))
        assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == ["rig/tvc/alive"]
        svc.close()
        deadline = time.monotonic() + 3.0
        while ("rig/tvc/alive", "DELETE") not in events and time.monotonic() < deadline:
            time.sleep(0.01)
        assert events[0] == ("rig/tvc/alive", "PUT")
        assert ("rig/tvc/alive", "DELETE") in events
        sub.undeclare()
    finally:
        svc.close()
        if session is not None:
            session.close()


# --- commands ------------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_valid_target_reaches_the_loop_and_gets_its_reply(service, client) -> None:
    handler = _get(client, "rig/tvc/cmd/target", b'{"alpha": 0.1, "beta": -0.05}')
    cmd = _serve_one(service)
    assert cmd.command == "target"
    assert cmd.parsed == Target(0.1, -0.05) and isinstance(cmd.parsed, Target)
    t0 = time.perf_counter_ns()
    assert cmd.reply_ok(accepted="target", mode="running")
    reply_us = (time.perf_counter_ns() - t0) / 1e3
    assert not cmd.reply_error("twice")  # one reply only
    replies = _replies(handler)
    assert replies == [(True, {"v": 1, "ok": True, "accepted": "target", "mode": "running"})]
    # the loop's refusal (e.g. the trajectory's) goes back as an error reply
    handler = _get(client, "rig/tvc/cmd/target", b'{"alpha": 0.5, "beta": 0.5}')
    cmd = _serve_one(service)
    t0 = time.perf_counter_ns()
    cmd.reply_error("target: outside the workspace: actuator 1 above its maximum stroke")
    err_us = (time.perf_counter_ns() - t0) / 1e3
    (ok, body), = _replies(handler)  # fmt: skip
    assert not ok and body["ok"] is False and "outside the workspace" in body["error"]
    print(f"\nreply_ok {reply_us:.1f} us, reply_error {err_us:.1f} us (the loop's cost)")


@pytest.mark.realtime
@pytest.mark.loop_free
def test_reply_cost_printed(service, client) -> None:
    """reply_ok from the loop: figures over 50 commands (printed, loosely bounded)."""
    costs = []
    for i in range(50):
        handler = _get(client, "rig/tvc/cmd/arm", b"")
        cmd = _serve_one(service)
        t0 = time.perf_counter_ns()
        cmd.reply_ok(n=i)
        costs.append(time.perf_counter_ns() - t0)
        assert _replies(handler) == [(True, {"v": 1, "ok": True, "n": i})]
    costs.sort()
    p50, p99, mx = costs[25] / 1e3, costs[49] / 1e3, costs[-1] / 1e3
    print(f"\nreply_ok + drop: p50 {p50:.1f} us, max {mx:.1f} us over 50 (p99 {p99:.1f})")
    assert p50 < 5000.0


@pytest.mark.parametrize(
    ("payload", "words"),
    [
        (b'{"alpha": 0.1, "beta": 0.2, "gamma": 0.3}', ["unknown field 'gamma'"]),
        (b'{"alpha": "0.1", "beta": 0.2}', ['alpha = "0.1"', "expected a number"]),
        (b'{"alpha": NaN, "beta": 0.2}', ["alpha = NaN", "not a finite number"]),
        (b'{"alpha": 0.1}', ["missing field 'beta'"]),
        (b"alpha 0.1 beta 0.2", ["not JSON"]),
        (None, ["expected a JSON object"]),
        (b'{"alpha": 3.0, "beta": 0.0}', ["alpha = 3.0 rad", "outside"]),
    ],
)
@pytest.mark.realtime
@pytest.mark.loop_free
def test_malformed_target_error_reply_nothing_reaches_the_loop(
    service, client, payload, words
) -> None:
    (ok, body), = _replies(_get(client, "rig/tvc/cmd/target", payload))  # fmt: skip
    assert not ok and body["ok"] is False and body["v"] == 1
    assert body["error"].startswith("target: ")
    for w in words:
        assert w in body["error"], body
    assert service.pending_commands() == []
    assert service.refused_commands == 1


@pytest.mark.realtime
@pytest.mark.loop_free
def test_program_and_empty_commands(service, client) -> None:
    program = b"""[{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 0.5},
                   {"cone": {"theta": 0.17, "phi_rate": 1.0, "turns": 1}}]"""
    handler = _get(client, "rig/tvc/cmd/program", program)
    cmd = _serve_one(service)
    assert cmd.command == "program"
    assert cmd.parsed == [Target(0.1, 0.0, 0.5), ConeSweep(0.17, 1.0, 1.0, 0.0)]
    cmd.reply_ok(items=2)
    assert _replies(handler) == [(True, {"v": 1, "ok": True, "items": 2})]
    (ok, body), = _replies(_get(client, "rig/tvc/cmd/program", b'[{"cone": {"theta": 0.1}}]'))  # fmt: skip
    assert (
        not ok
        and "program[0].cone" in body["error"]
        and body["field"] == "program[0].cone.phi_rate"
    )
    for name in ("arm", "disarm", "estop", "reset"):
        for payload in (None, b"{}"):
            handler = _get(client, f"rig/tvc/cmd/{name}", payload)
            cmd = _serve_one(service)
            assert (cmd.command, cmd.parsed) == (name, None)
            cmd.reply_ok()
            assert _replies(handler) == [(True, {"v": 1, "ok": True})]
    (ok, body), = _replies(_get(client, "rig/tvc/cmd/arm", b'{"force": true}'))  # fmt: skip
    assert not ok and "unknown field 'force'" in body["error"]
    assert service.pending_commands() == []


def _refused_by(replies: list[tuple[bool, dict]]) -> list[str]:
    """The command keys named by "name one command" refusals (all of them must be)."""
    assert all(not ok and "name one command" in body["error"] for ok, body in replies)
    return sorted(body["error"].rsplit(" ", 1)[-1].strip("'") for _, body in replies)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_wildcard_command_query_refused_but_the_estop_never_answers_it(service, client) -> None:
    """The e-stop's queryable drops a wildcard (its thread is for e-stops alone); the
    others refuse it, so the querier still learns why."""
    replies = _replies(_get(client, "rig/tvc/cmd/**", b""))
    others = sorted(f"rig/tvc/cmd/{n}" for n in telemetry.COMMANDS if n != "estop")
    assert _refused_by(replies) == others
    assert service.pending_commands() == []
    assert service.dropped_queries == 1 and service.refused_commands == len(others)
    # and the e-stop's queryable still takes e-stops
    handler = _get(client, "rig/tvc/cmd/estop", b"{}")
    stop = _serve_one(service)
    assert stop.command == "estop" and stop.reply_ok()
    assert _replies(handler) == [(True, {"v": 1, "ok": True})]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_wildcard_command_query_polled_is_dropped_by_the_estop_too(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False))
    session = None
    try:
        svc.open()
        session = zenoh.open(session_config(_client_config(endpoint)))
        assert _wait_connected(session)
        handler = _get(session, "rig/tvc/cmd/**", b"")
        deadline = time.monotonic() + GET_TIMEOUT_S
        while svc.refused_commands + svc.dropped_queries < 6 and time.monotonic() < deadline:
            assert svc.take_commands(8) == []
            time.sleep(0.001)
        others = sorted(f"rig/tvc/cmd/{n}" for n in telemetry.COMMANDS if n != "estop")
        assert _refused_by(_replies(handler)) == others
        assert svc.dropped_queries == 1
    finally:
        svc.close()
        if session is not None:
            session.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_flood_is_refused_busy_and_close_answers_pending(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), **UNLIMITED))
    session = None
    try:
        svc.open()
        session = zenoh.open(session_config(_client_config(endpoint)))
        assert _wait_connected(session)
        handlers = [_get(session, "rig/tvc/cmd/disarm") for _ in range(MAX_PENDING_COMMANDS + 3)]
        busy = [_replies(h) for h in handlers[MAX_PENDING_COMMANDS:]]
        assert all(not r[0][0] and "busy" in r[0][1]["error"] for r in busy)
        # an e-stop is never refused busy, nor for its payload: it is queued, with a note
        stop = _get(session, "rig/tvc/cmd/estop", b'{"reason": "smoke"}')
        deadline = time.monotonic() + GET_TIMEOUT_S
        while svc.waiting <= MAX_PENDING_COMMANDS and time.monotonic() < deadline:
            time.sleep(0.005)
        # the e-stop first, though it came last
        first = svc.take_commands(1)
        assert [c.command for c in first] == ["estop", "disarm"]
        estop = first[0]
        assert estop.parsed is None and "payload ignored" in estop.note
        assert "reason" in estop.note
        estop.reply_ok()
        first[1].reply_ok()
        assert _replies(stop) == [(True, {"v": 1, "ok": True})]
        rest = svc.pending_commands()
        assert len(rest) == MAX_PENDING_COMMANDS - 1 and {c.command for c in rest} == {"disarm"}
        for command in rest[:-1]:
            command.reply_ok()
        svc._inbox.appendleft(rest[-1])  # as if the loop had not got to it
        svc.close()  # the loop never answered: close does, with an error
        last = _replies(handlers[MAX_PENDING_COMMANDS - 1])
        assert last == [(False, {"v": 1, "ok": False, "error": "controller shutting down"})]
    finally:
        svc.close()
        if session is not None:
            session.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_polled_commands_without_python_callbacks(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False))
    session = None
    try:
        svc.open()
        session = zenoh.open(session_config(_client_config(endpoint)))
        assert _wait_connected(session)
        handler = _get(session, "rig/tvc/cmd/target", b'{"alpha": 0.1, "beta": 0.2}')
        bad = _get(session, "rig/tvc/cmd/target", b'{"alpha": 0.1, "beta": "x"}')
        cmd = _serve_one(svc)  # parsing happens here, on the caller's thread
        assert cmd.parsed == Target(0.1, 0.2)
        cmd.reply_ok()
        assert _replies(handler) == [(True, {"v": 1, "ok": True})]
        # the malformed one may arrive after the first poll: the loop goes on polling,
        # and it is answered there with an error, never handed to the loop
        deadline = time.monotonic() + GET_TIMEOUT_S / 2
        while svc.refused_commands == 0 and time.monotonic() < deadline:
            assert svc.pending_commands() == []
            time.sleep(0.001)
        (ok, body), = _replies(bad)  # fmt: skip
        assert not ok and 'beta = "x"' in body["error"]
        assert svc.pending_commands() == []
    finally:
        svc.close()
        if session is not None:
            session.close()


# --- a stalled subscriber ----------------------------------------------------------


def _put_times(service: ZenohService, n: int) -> list[int]:
    times = []
    for i in range(n):
        before = service.put_stats.total_ns
        service.publish_state(_record(i))
        times.append(service.put_stats.total_ns - before)
        end = time.perf_counter() + 0.0005  # ~1 kHz
        while time.perf_counter() < end:
            pass
    return sorted(times)


@pytest.mark.realtime
def test_stalled_subscriber_does_not_slow_publish_state(service, client) -> None:
    n = 1500
    fast = _Sink()
    sub = _subscribe_until_flowing(service, client, service.keys.state, fast)
    try:
        baseline = _put_times(service, n)
    finally:
        sub.undeclare()
    stalled = _Sink(delay_s=0.05)  # a callback that stalls 50 ms per sample
    sub = _subscribe_until_flowing(service, client, service.keys.state, stalled)
    try:
        slow = _put_times(service, n)
        received = len(stalled.samples)
    finally:
        stalled.release()
        sub.undeclare()

    def figures(t: list[int]) -> str:
        return (f"mean {sum(t) / len(t) / 1e3:7.1f} p50 {t[len(t) // 2] / 1e3:7.1f}"
                f" p99 {t[len(t) * 99 // 100] / 1e3:7.1f} max {t[-1] / 1e3:7.1f} us")  # fmt: skip

    print(f"\nput(), subscriber keeping up: {figures(baseline)}")
    print(f"put(), stalled subscriber:    {figures(slow)}  ({received} of {n} delivered)")
    assert sum(slow) / n < 5e6  # < 5 ms per put on average: loose, the point is no blocking
    assert received < n  # the stalled subscriber really was behind


# --- authentication and access control ---------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_usrpwd_auth_and_operator_acl(tmp_path: Path, endpoint: str) -> None:
    creds = tmp_path / "credentials.txt"
    creds.write_text("operator:s3cret\nviewer:look\n")
    creds.chmod(0o600)
    svc = ZenohService(
        ServiceConfig.from_rig(
            RIG, listen=(endpoint,), dictionary_file=str(creds), operators=("operator",)
        )
    )
    sessions: dict[str, zenoh.Session] = {}
    try:
        svc.open()
        for who, user, password in (
            ("operator", "operator", "s3cret"),
            ("wrong", "operator", "guess"),
            ("viewer", "viewer", "look"),
            ("anonymous", None, None),
        ):
            sessions[who] = zenoh.open(
                session_config(_client_config(endpoint, user=user, password=password))
            )
        assert _wait_connected(sessions["operator"])
        assert _wait_connected(sessions["viewer"])
        assert not _wait_connected(sessions["wrong"], 0.5)
        assert not _wait_connected(sessions["anonymous"], 0.2)

        # the operator commands
        handler = _get(sessions["operator"], "rig/tvc/cmd/target", b'{"alpha": 0.1, "beta": 0}')
        cmd = _serve_one(svc)
        cmd.reply_ok()
        assert _replies(handler) == [(True, {"v": 1, "ok": True})]

        # wrong password and no credentials: not connected, so no reply; nothing queued
        for who in ("wrong", "anonymous", "viewer"):
            t0 = time.monotonic()
            replies = _replies(_get(sessions[who], "rig/tvc/cmd/estop"))
            print(f"\n{who}: {len(replies)} replies after {time.monotonic() - t0:.3f} s")
            assert replies == []
        time.sleep(0.05)
        assert svc.pending_commands() == []

        # the viewer may watch: state and the liveliness token
        sink = _Sink()
        sub = _subscribe_until_flowing(svc, sessions["viewer"], "rig/tvc/state", sink)
        sub.undeclare()
        alive = list(sessions["viewer"].liveliness().get("rig/tvc/alive", timeout=GET_TIMEOUT_S))
        assert len(alive) == 1 and alive[0].ok is not None
    finally:
        for s in sessions.values():
            s.close()
        svc.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_callback_thread_is_not_the_callers(service, client) -> None:
    """Evidence for the module doc: zenoh-python runs callbacks on its own Python thread."""
    seen: list[str] = []
    sub = client.declare_subscriber(
        service.keys.state, lambda s: seen.append(threading.current_thread().name)
    )
    try:
        deadline = time.monotonic() + 3.0
        while not seen and time.monotonic() < deadline:
            service.publish_state(_record(1))
            time.sleep(0.01)
        assert seen and seen[0] != threading.current_thread().name
        print(f"\ncallback thread: {seen[0]!r}")
    finally:
        sub.undeclare()


def test_the_data_transmit_queue_holds_16_batches() -> None:
    """zenoh's 2 batches hold 2 express samples: a 2 ms hiccup of its transmit thread
    dropped state samples (measured: 8 and 70 missing of 10 s at 2, none at 16)."""
    conf = session_config(ZenohConfig.from_rig(RIG))
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == 16
    kept = session_config(ZenohConfig.from_rig(RIG, tx_queue_batches=None))
    assert json.loads(kept.get_json("transport/link/tx/queue/size/data")) == 2
    for bad in (0, 65, 2.0, True):
        with pytest.raises(ValueError, match="tx_queue_batches"):
            ZenohConfig.from_rig(RIG, tx_queue_batches=bad)


# --- the status queryable ------------------------------------------------------------


def _status_replies(session: zenoh.Session) -> list[tuple[bool, str, bytes]]:
    out = []
    for reply in session.get("rig/tvc/status", timeout=GET_TIMEOUT_S):
        sample = reply.ok if reply.ok is not None else reply.err
        assert str(sample.encoding) == "application/json"
        key = str(reply.ok.key_expr) if reply.ok is not None else ""
        out.append((reply.ok is not None, key, sample.payload.to_bytes()))
    return out


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_query_answers_with_the_latest_status_published(service, client) -> None:
    """Answered from zenoh's callback: the loop (take_commands) is never called here."""
    no_status = telemetry.reply_payload(False, error="no status yet")
    assert _status_replies(client) == [(False, "", no_status)]
    first = telemetry.status_payload(Mode.ESTOP, ("ESTOP: operator",), {"missed": 0}, seq=1)
    assert service.publish_status(first, key=("estop",), now_s=10.0)
    assert _status_replies(client) == [(True, "rig/tvc/status", first)]
    # a payload the service built but did not publish (same key, within the period)
    unsent = telemetry.status_payload(Mode.ESTOP, ("ESTOP: operator",), {"missed": 3}, seq=2)
    assert not service.publish_status(unsent, key=("estop",), now_s=10.1)
    assert _status_replies(client) == [(True, "rig/tvc/status", first)]
    idle = telemetry.status_payload(Mode.IDLE, (), {"missed": 3}, seq=3)
    assert service.publish_status(idle, key=("idle",), now_s=10.2)
    assert _status_replies(client) == [(True, "rig/tvc/status", idle)]
    assert service.status_replies == 3
    assert service.pending_commands() == []  # a status query is no command


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_query_polled_on_the_loop_without_callbacks(endpoint: str) -> None:
    svc = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False))
    session = None
    try:
        svc.open()
        session = zenoh.open(session_config(_client_config(endpoint)))
        assert _wait_connected(session)
        status = telemetry.status_payload(Mode.IDLE, seq=1)
        svc.publish_status(status, force=True)
        handler = session.get("rig/tvc/status", timeout=GET_TIMEOUT_S)
        deadline = time.monotonic() + GET_TIMEOUT_S
        while svc.status_replies == 0 and time.monotonic() < deadline:
            assert svc.take_commands(1) == []  # the loop's cycle answers it
            time.sleep(0.001)
        replies = [(r.ok is not None, r.result.payload.to_bytes()) for r in handler]
        assert replies == [(True, status)]
    finally:
        svc.close()
        if session is not None:
            session.close()


# --- the loop's replies ----------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_loops_replies_go_out_on_the_replier_thread(service, client, monkeypatch) -> None:
    """zenoh's reply waits for the querier's transmit queue (BLOCK is the querier's
    choice; measured: 5 s to a session whose subscriber callback stalls): the loop's
    reply_ok / reply_error only queue the reply, the service's thread sends it."""
    import controller.zenoh_intake as intake  # where the repliers send from

    sent_on: list[str] = []
    release = threading.Event()
    real_reply = intake._reply

    def stuck_reply(query, key, ok, payload):  # as zenoh does to a querier that stalls
        sent_on.append(threading.current_thread().name)
        release.wait(5.0)
        return real_reply(query, key, ok, payload)

    # one query after the other: two sent at once may arrive in either order
    handlers, commands = [], []
    deadline = time.monotonic() + GET_TIMEOUT_S
    for key in ("rig/tvc/cmd/arm", "rig/tvc/cmd/reset"):
        handlers.append(_get(client, key))
        while len(commands) < len(handlers) and time.monotonic() < deadline:
            commands += service.take_commands(2)
            time.sleep(0.001)
    assert [c.command for c in commands] == ["arm", "reset"]
    monkeypatch.setattr(intake, "_reply", stuck_reply)
    assert commands[0].reply_ok(mode="armed")  # returns though the send is stuck
    assert commands[1].reply_error("cause persists")
    release.set()
    assert _replies(handlers[0]) == [(True, {"v": 1, "ok": True, "mode": "armed"})]
    assert _replies(handlers[1]) == [(False, {"v": 1, "ok": False, "error": "cause persists"})]
    assert sent_on == ["zenoh-replier", "zenoh-replier"]
    # the replier counts a reply once zenoh returned from sending it, which may be just
    # after the querier had it (a race CI once lost under load): counted within 1 s
    deadline = time.monotonic() + 1.0
    while service.replies_sent < 2 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert service.replies_sent == 2


@pytest.mark.realtime
@pytest.mark.loop_free
def test_refusals_and_status_replies_are_sent_by_their_own_replier(
    service, client, monkeypatch
) -> None:
    """Never on zenoh's callback thread: what the callback decides, a thread of the
    service's sends (a stalled querier would hold the callback's thread up to 5 s)."""
    import controller.zenoh_intake as zs  # where the repliers send from

    sent: list[tuple[str, str, bool]] = []
    real_reply = zs._reply

    def recorded(query, key, ok, payload):
        sent.append((threading.current_thread().name, key, ok))
        return real_reply(query, key, ok, payload)

    monkeypatch.setattr(zs, "_reply", recorded)
    service.publish_status(telemetry.status_payload(Mode.IDLE, seq=1), force=True)
    assert _replies(_get(client, "rig/tvc/cmd/target", b'{"alpha": "x"}'))[0][0] is False
    assert [r.ok is not None for r in _get(client, "rig/tvc/status")] == [True]
    handler = _get(client, "rig/tvc/cmd/estop", b"{}")
    _serve_one(service).reply_ok()
    assert _replies(handler) == [(True, {"v": 1, "ok": True})]
    assert sent == [
        ("zenoh-refusals", "rig/tvc/cmd/target", False),
        ("zenoh-refusals", "rig/tvc/status", True),
        ("zenoh-estop-replier", "rig/tvc/cmd/estop", True),
    ]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_an_estop_is_taken_and_acked_while_every_other_reply_is_stuck(
    service, client, monkeypatch
) -> None:
    """Every reply but the e-stop's ack stalls, as zenoh's reply does to a querier whose
    transmit queue is full: a wildcard that reached the e-stop's queryable, a refused
    command and a loop's reply wait; the e-stops that come after them are taken and
    acked all the same (their queryable's thread and their replier wait for no one)."""
    import controller.zenoh_intake as zs  # where the repliers send from

    release = threading.Event()
    real_reply = zs._reply
    real_finish = zs.finish

    def stalled(query, key, ok, payload):
        if not (key == "rig/tvc/cmd/estop" and ok):
            release.wait(10.0)
        return real_reply(query, key, ok, payload)

    def stalled_final(query):
        release.wait(10.0)
        real_finish(query)

    monkeypatch.setattr(zs, "_reply", stalled)
    monkeypatch.setattr(zs, "finish", stalled_final)
    try:
        arm = _get(client, "rig/tvc/cmd/arm")
        armed = _serve_one(service)
        assert armed.reply_ok(mode="armed")  # queued: its send is stuck
        wildcard = _get(client, "rig/tvc/cmd/**", b"")
        refused = _get(client, "rig/tvc/cmd/target", b"not json")
        deadline = time.monotonic() + GET_TIMEOUT_S
        while service.dropped_queries + service.refused_commands < 7:
            assert time.monotonic() < deadline, "the intake did not see every query"
            time.sleep(0.001)
        for i in range(3):
            stop = _get(client, "rig/tvc/cmd/estop", b"{}")
            command = _serve_one(service)
            assert command.command == "estop" and command.reply_ok(n=i)
            assert _replies(stop) == [(True, {"v": 1, "ok": True, "n": i})]
        assert not release.is_set()  # all this while, the others were stuck
    finally:
        release.set()
    assert _replies(arm) == [(True, {"v": 1, "ok": True, "mode": "armed"})]
    assert len(_replies(wildcard)) == len(telemetry.COMMANDS) - 1
    assert not _replies(refused)[0][0]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_refusals_beyond_the_bound_are_let_go_unanswered(service, client, monkeypatch) -> None:
    """A stalled replier holds at most MAX_QUEUED_REFUSALS queries (each holds its
    payload); the next ones are finalized without a reply, and counted."""
    import controller.zenoh_intake as zs  # where the repliers send from

    replier = zs.Replier("test-refusals", max_queued=2)
    sending, release = threading.Event(), threading.Event()
    real_reply = zs._reply

    def stalled(query, key, ok, payload):
        sending.set()
        release.wait(10.0)
        return real_reply(query, key, ok, payload)

    monkeypatch.setattr(zs, "_reply", stalled)
    monkeypatch.setattr(service, "_refusal_replier", replier)
    try:
        handlers = [_get(client, "rig/tvc/cmd/arm", b"[]")]
        assert sending.wait(GET_TIMEOUT_S)  # the first refusal in the replier's hands
        handlers += [_get(client, "rig/tvc/cmd/arm", b"[]") for _ in range(3)]
        deadline = time.monotonic() + GET_TIMEOUT_S
        while service.refused_commands < 4:
            assert time.monotonic() < deadline, "the intake did not see every query"
            time.sleep(0.001)
        # two queued behind it; the fourth let go
        assert service.dropped_queries == 1 and replier.overflowed == 1
    finally:
        release.set()
    assert [len(_replies(h)) for h in handlers] == [1, 1, 1, 0]
    replier.close()
