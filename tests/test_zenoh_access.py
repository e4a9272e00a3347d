"""Who may do what on the rig's keys: the access control of `acl_config`, over TLS too.

The README's setup: a credentials file (operator:s3cret, viewer:look), the service
with `operators=("operator",)`. The viewer is a logged-in session that tries to pass
for the controller: it publishes a status, holds a liveliness token, declares a
command queryable. Its session is tried in "peer" mode (what our tools open) and in
"client" mode, which the controller's peer routes for (a client-mode viewer is how
the forgery reached `rigctl status` before: `test_without_access_control_a_viewer_can_forge`
shows that the attack reaches the operator when nothing stops it, so the tests that
find nothing would have found it). Everything on free loopback ports, scouting off;
the loop is played by the test (take_commands / publish_status).
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

import controller.zenoh_service as zs
from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ZenohService
from rig import telemetry
from rig.config import load_config
from rig.zenoh_session import (
    Access,
    ZenohConfig,
    free_loopback_endpoint,
    query_source_info,
    session_config,
    wait_connected,
)
from tests import tls_certs
from tests.test_zenoh_service import _record

RIG = load_config()  # the rig's own settings, overridden where a test says so

# every test here runs on the wall clock (tests/conftest.py), and none runs a control
# loop (the service is driven from the test): they may run beside a real-time run
pytestmark = [pytest.mark.realtime, pytest.mark.loop_free]

zenoh.init_log_from_env_or("error")

TIMEOUT_S = 2.0
SETTLE_S = 0.3  # after the last forged message: ample for loopback routing
REAL = telemetry.status_payload("estop", ("ESTOP: operator",), {"missed": 0}, rig_id="tvc")
FORGED = telemetry.status_payload("idle", (), {"missed": 0}, rig_id="tvc")


@pytest.fixture
def credentials(tmp_path: Path) -> Path:
    path = tmp_path / "credentials.txt"
    path.write_text("operator:s3cret\nviewer:look\n")
    path.chmod(0o600)
    return path


def _service(endpoint: str, credentials: Path, acl: bool = True, **kw) -> ZenohService:
    operators = ("operator",) if acl else ()
    svc = ZenohService(
        ServiceConfig.from_rig(
            RIG, listen=(endpoint,), dictionary_file=str(credentials), operators=operators, **kw
        )
    )
    svc.open()
    return svc


def _open(endpoint: str, user: str, password: str, mode: str = "peer", **kw) -> zenoh.Session:
    cfg = ZenohConfig.from_rig(
        RIG, mode=mode, listen=(), connect=(endpoint,), user=user, password=password, **kw
    )
    return zenoh.open(session_config(cfg))


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


class Sessions:
    """The service and its sessions, all closed at the end."""

    def __init__(self) -> None:
        self.service: ZenohService | None = None
        self.sessions: list[zenoh.Session] = []

    def open(self, *args, **kw) -> zenoh.Session:
        session = _open(*args, **kw)
        self.sessions.append(session)
        return session

    def close(self) -> None:
        for session in self.sessions:
            session.close()
        if self.service is not None:
            self.service.close()


@pytest.fixture
def world() -> Iterator[Sessions]:
    w = Sessions()
    try:
        yield w
    finally:
        w.close()


class Loop(threading.Thread):
    """The controller's loop, played: answers every command ok, naming it."""

    def __init__(self, service: ZenohService) -> None:
        super().__init__(name="loop", daemon=True)
        self.service = service
        self.received: list[str] = []
        self.stop = threading.Event()
        self.start()

    def run(self) -> None:
        while not self.stop.is_set():
            for command in self.service.take_commands(8):
                self.received.append(command.command)
                command.reply_ok(command=command.command, by="controller")
            time.sleep(0.001)

    def close(self) -> None:
        self.stop.set()
        self.join(5.0)


def _command(session: zenoh.Session, name: str, timeout_s: float = TIMEOUT_S) -> list:
    """(ok, body) of every reply to a command query, as our clients send it (DROP: no
    reply to it ever waits)."""
    out = []
    for reply in session.get(
        f"rig/tvc/cmd/{name}",
        payload=b"{}",
        timeout=timeout_s,
        congestion_control=zenoh.CongestionControl.DROP,
        source_info=query_source_info(session),
    ):
        result = reply.ok if reply.ok is not None else reply.err
        raw = result.payload.to_bytes()
        if reply.err is not None and raw == b"Timeout":
            continue  # zenoh's own end of the query, not a reply
        out.append((reply.ok is not None, json.loads(raw)))
    return out


def _until(condition, timeout_s: float = TIMEOUT_S, poll=None) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        if poll is not None:
            poll()
        time.sleep(0.01)
    return True


def _status_subscriber(service: ZenohService, session: zenoh.Session) -> tuple[list, object]:
    """A subscriber to rig/tvc/status that has received the controller's status."""
    got: list[tuple[str, bytes]] = []
    sub = session.declare_subscriber(
        "rig/tvc/status",
        lambda s: got.append((str(s.kind).rsplit(".", 1)[-1], s.payload.to_bytes())),
    )
    assert _until(lambda: got, poll=lambda: service.publish_status(REAL, force=True))
    return got, sub


def _forge_status(viewer: zenoh.Session, service: ZenohService) -> None:
    """What the viewer tries, interleaved with the controller's own status."""
    publisher = viewer.declare_publisher("rig/tvc/status")
    for _ in range(3):
        viewer.put("rig/tvc/status", FORGED)
        publisher.put(FORGED)
        viewer.delete("rig/tvc/status")
        service.publish_status(REAL, force=True)
        time.sleep(0.05)
    time.sleep(SETTLE_S)
    service.publish_status(REAL, force=True)
    time.sleep(SETTLE_S)
    publisher.undeclare()


# --- the forgeries --------------------------------------------------------------------


@pytest.mark.parametrize("viewer_mode", ["peer", "client"])
def test_a_viewers_status_never_reaches_an_operator(
    world, endpoint, credentials, viewer_mode
) -> None:
    service = world.service = _service(endpoint, credentials)
    operator = world.open(endpoint, "operator", "s3cret")
    viewer = world.open(endpoint, "viewer", "look", mode=viewer_mode)
    assert wait_connected(operator, TIMEOUT_S) and wait_connected(viewer, TIMEOUT_S)
    got, sub = _status_subscriber(service, operator)
    _forge_status(viewer, service)
    assert len(got) >= 5  # the controller's, every time
    assert set(got) == {("PUT", REAL)}, got
    sub.undeclare()

    # the viewer still watches: the state, the status (subscribed and queried)
    seen, status = [], []
    watch = viewer.declare_subscriber("rig/tvc/state", lambda s: seen.append(s))
    status_sub = viewer.declare_subscriber("rig/tvc/status", lambda s: status.append(s))
    assert _until(lambda: seen, poll=lambda: service.publish_state(_record(1)))
    assert _until(lambda: status, poll=lambda: service.publish_status(REAL, force=True))
    replies = list(viewer.get("rig/tvc/status", timeout=TIMEOUT_S))
    assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [REAL]
    watch.undeclare()
    status_sub.undeclare()


@pytest.mark.parametrize("viewer_mode", ["peer", "client"])
def test_a_viewers_liveliness_token_never_reaches_an_operator(
    world, endpoint, credentials, viewer_mode
) -> None:
    service = world.service = _service(endpoint, credentials)
    operator = world.open(endpoint, "operator", "s3cret")
    viewer = world.open(endpoint, "viewer", "look", mode=viewer_mode)
    assert wait_connected(operator, TIMEOUT_S) and wait_connected(viewer, TIMEOUT_S)
    events: list[tuple[str, str]] = []
    sub = operator.liveliness().declare_subscriber(
        "rig/tvc/**",
        lambda s: events.append((str(s.key_expr), str(s.kind).rsplit(".", 1)[-1])),
        history=True,
    )
    assert _until(lambda: ("rig/tvc/alive", "PUT") in events)
    # the viewer's tokens: one that would keep "alive" up after the controller is gone
    tokens = [viewer.liveliness().declare_token(k) for k in ("rig/tvc/alive", "rig/tvc/x")]
    time.sleep(SETTLE_S)
    found = [str(r.ok.key_expr) for r in operator.liveliness().get("rig/tvc/**", timeout=1.0)]
    assert found == ["rig/tvc/alive"]
    service.close()  # the controller goes: its token with it, the viewer's never was
    assert _until(lambda: ("rig/tvc/alive", "DELETE") in events)
    assert events == [("rig/tvc/alive", "PUT"), ("rig/tvc/alive", "DELETE")]
    for token in tokens:
        token.undeclare()
    sub.undeclare()


@pytest.mark.parametrize("viewer_mode", ["peer", "client"])
def test_a_viewers_queryable_never_gets_an_operators_query(
    world, endpoint, credentials, viewer_mode
) -> None:
    service = world.service = _service(endpoint, credentials)
    loop = Loop(service)
    try:
        operator = world.open(endpoint, "operator", "s3cret")
        viewer = world.open(endpoint, "viewer", "look", mode=viewer_mode)
        assert wait_connected(operator, TIMEOUT_S) and wait_connected(viewer, TIMEOUT_S)
        asked: list[str] = []
        fakes = [_impostor(viewer, k, asked) for k in ("rig/tvc/cmd/arm", "rig/tvc/status")]
        service.publish_status(REAL, force=True)
        time.sleep(SETTLE_S)
        for _ in range(3):
            assert _command(operator, "arm") == [
                (True, {"v": 1, "ok": True, "command": "arm", "by": "controller"})
            ]
            replies = list(operator.get("rig/tvc/status", timeout=TIMEOUT_S))
            assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [REAL]
        assert asked == []
        assert loop.received == ["arm"] * 3
        # and the viewer itself may not command: no reply, nothing reaches the loop
        assert _command(viewer, "estop", 0.5) == []
        assert loop.received == ["arm"] * 3
        for fake in fakes:
            fake.undeclare()
    finally:
        loop.close()


def _impostor(session: zenoh.Session, key: str, asked: list[str]) -> zenoh.Queryable:
    def answer(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(query.key_expr, telemetry.reply_payload(True, by="viewer"))

    return session.declare_queryable(key, answer)


def test_on_the_loopback_default_anyone_commands_and_nobody_impersonates(world, endpoint) -> None:
    """No credentials, no operators (the shipped loopback setup): every session may
    command, and still none may speak for the controller."""
    service = world.service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,)))
    service.open()
    loop = Loop(service)
    try:
        cfg = ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,))
        operator = zenoh.open(session_config(cfg))
        world.sessions.append(operator)
        rogue = zenoh.open(
            session_config(ZenohConfig.from_rig(RIG, mode="client", listen=(), connect=(endpoint,)))
        )
        world.sessions.append(rogue)
        assert wait_connected(operator, TIMEOUT_S) and wait_connected(rogue, TIMEOUT_S)
        asked: list[str] = []
        fake = _impostor(rogue, "rig/tvc/cmd/estop", asked)
        got, sub = _status_subscriber(service, operator)
        _forge_status(rogue, service)
        assert set(got) == {("PUT", REAL)}
        assert _command(operator, "estop") == [
            (True, {"v": 1, "ok": True, "command": "estop", "by": "controller"})
        ]
        assert _command(rogue, "arm") == [
            (True, {"v": 1, "ok": True, "command": "arm", "by": "controller"})
        ]  # anyone may command here
        assert asked == [] and loop.received == ["estop", "arm"]
        fake.undeclare()
        sub.undeclare()
    finally:
        loop.close()


def test_without_access_control_a_viewer_can_forge(
    world, endpoint, credentials, monkeypatch
) -> None:
    """The control experiment: the service's access control switched off (authentication
    alone), a client-mode viewer's status and token reach the operator through the
    controller's peer, and its queryable is asked the operator's e-stop too (its reply
    may be the one the operator sees: zenoh keeps one reply per key). The tests above
    would have seen all three."""

    def without_acl(cfg: ZenohConfig, access: Access | None = None) -> zenoh.Config:
        conf = session_config(cfg, access)
        conf.insert_json5("access_control/enabled", "false")
        return conf

    monkeypatch.setattr(zs, "session_config", without_acl)
    service = world.service = _service(endpoint, credentials)
    monkeypatch.undo()
    loop = Loop(service)
    try:
        operator = world.open(endpoint, "operator", "s3cret")
        viewer = world.open(endpoint, "viewer", "look", mode="client")
        assert wait_connected(operator, TIMEOUT_S) and wait_connected(viewer, TIMEOUT_S)
        got, sub = _status_subscriber(service, operator)
        _forge_status(viewer, service)
        assert ("PUT", FORGED) in got and ("DELETE", b"") in got
        token = viewer.liveliness().declare_token("rig/tvc/x")
        asked: list[str] = []
        fake = _impostor(viewer, "rig/tvc/cmd/estop", asked)
        time.sleep(SETTLE_S)
        found = [str(r.ok.key_expr) for r in operator.liveliness().get("rig/tvc/**", timeout=1.0)]
        assert sorted(found) == ["rig/tvc/alive", "rig/tvc/x"]
        _command(operator, "estop")  # whose reply wins is zenoh's consolidation's say
        assert asked == ["rig/tvc/cmd/estop"]
        fake.undeclare()
        token.undeclare()
        sub.undeclare()
    finally:
        loop.close()


def test_a_session_without_credentials_is_refused(world, endpoint, credentials) -> None:
    """The service checks every session against its dictionary_file: one that brings no
    credentials never connects, so its commands and status queries find nobody to
    answer and its subscription gets nothing; an operator, at the same time, does."""
    service = world.service = _service(endpoint, credentials)
    loop = Loop(service)
    try:
        anonymous = zenoh.open(
            session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,)))
        )
        world.sessions.append(anonymous)
        operator = world.open(endpoint, "operator", "s3cret")
        assert wait_connected(operator, TIMEOUT_S)
        assert not wait_connected(anonymous, 1.0)
        assert list(anonymous.info.peers_zid()) == []

        seen: list[zenoh.Sample] = []
        watched: list[zenoh.Sample] = []
        subs = [
            anonymous.declare_subscriber("rig/tvc/state", lambda s: seen.append(s)),
            operator.declare_subscriber("rig/tvc/state", lambda s: watched.append(s)),
        ]
        n = itertools.count()
        assert _until(lambda: watched, poll=lambda: service.publish_state(_record(next(n))))
        for _ in range(20):
            service.publish_state(_record(next(n)))
            time.sleep(0.01)
        time.sleep(SETTLE_S)
        assert seen == [] and len(watched) > 1

        service.publish_status(REAL, force=True)
        for name in ("estop", "arm"):
            assert _command(anonymous, name, 0.5) == []
        asked = list(anonymous.get("rig/tvc/status", timeout=0.5))
        assert [r for r in asked if r.ok is not None] == []
        assert loop.received == []
        # the operator's, meanwhile, reach the loop
        assert _command(operator, "estop") == [
            (True, {"v": 1, "ok": True, "command": "estop", "by": "controller"})
        ]
        assert loop.received == ["estop"]
        for sub in subs:
            sub.undeclare()
    finally:
        loop.close()


# --- TLS --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> tls_certs.TlsFiles:
    return tls_certs.make_tls_files_or_fail(tmp_path_factory.mktemp("tls"))


def test_password_and_access_control_over_tls(world, credentials, tls, tmp_path) -> None:
    endpoint = free_loopback_endpoint("tls")
    assert endpoint.startswith("tls/127.0.0.1:")
    service = world.service = _service(
        endpoint,
        credentials,
        tls_certificate=str(tls.server_certificate),
        tls_private_key=str(tls.server_private_key),
    )
    loop = Loop(service)
    try:
        ca = str(tls.ca_certificate)
        operator = world.open(endpoint, "operator", "s3cret", tls_root_ca=ca)
        viewer = world.open(endpoint, "viewer", "look", tls_root_ca=ca)
        assert wait_connected(operator, TIMEOUT_S) and wait_connected(viewer, TIMEOUT_S)
        links = [str(p) for p in operator.info.peers_zid()]
        assert links == [str(service.session.zid())]

        assert _command(operator, "arm") == [
            (True, {"v": 1, "ok": True, "command": "arm", "by": "controller"})
        ]
        assert _command(viewer, "estop", 0.5) == []  # the ACL drops it: no reply
        service.publish_status(REAL, force=True)
        replies = list(viewer.get("rig/tvc/status", timeout=TIMEOUT_S))
        assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [REAL]
        assert loop.received == ["arm"]

        # no CA: zenoh trusts the web PKI only; another CA: not this one either
        other = tls_certs.make_tls_files(tmp_path, ca_name="someone else's CA")
        strangers = [
            world.open(endpoint, "operator", "s3cret"),
            world.open(endpoint, "operator", "s3cret", tls_root_ca=str(other.ca_certificate)),
        ]
        for stranger in strangers:
            assert not wait_connected(stranger, 1.0)
            assert _command(stranger, "arm", 0.3) == []
        # nor a plain TCP client at the TLS port
        plain = world.open(endpoint.replace("tls/", "tcp/"), "operator", "s3cret")
        assert not wait_connected(plain, 1.0)
        assert loop.received == ["arm"]
    finally:
        loop.close()


# --- gossip ----------------------------------------------------------------------------


def _gossip_test(
    endpoint: str, world: Sessions, gossip: bool, monkeypatch: pytest.MonkeyPatch
) -> tuple[list[str], list, str, str]:
    """A rogue peer that listens connects to the controller; an operator connects too.
    Returns the operator's peers, the forged statuses it received, the controller's
    and the rogue's zids."""

    def configured(cfg: ZenohConfig, access: Access | None = None) -> zenoh.Config:
        conf = session_config(cfg, access)
        if gossip:  # what zenoh does by default
            conf.insert_json5("scouting/gossip/enabled", "true")
        return conf

    service = world.service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,)))
    monkeypatch.setattr(zs, "session_config", configured)
    service.open()
    monkeypatch.undo()
    rogue = zenoh.open(
        configured(
            ZenohConfig.from_rig(RIG, listen=(free_loopback_endpoint(),), connect=(endpoint,))
        )
    )
    world.sessions.append(rogue)
    assert wait_connected(rogue, TIMEOUT_S)
    operator = zenoh.open(configured(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,))))
    world.sessions.append(operator)
    assert wait_connected(operator, TIMEOUT_S)
    got: list = []
    sub = operator.declare_subscriber("rig/tvc/status", lambda s: got.append(s))
    time.sleep(1.0)  # gossip, then autoconnection, if any
    for _ in range(5):
        rogue.put("rig/tvc/status", FORGED)
        time.sleep(0.02)
    time.sleep(SETTLE_S)
    sub.undeclare()
    peers = sorted(str(z) for z in operator.info.peers_zid())
    forged = [s for s in got if s.payload.to_bytes() == FORGED]
    return peers, forged, str(service.session.zid()), str(rogue.zid())


@pytest.mark.parametrize("gossip", [False, True], ids=["ours", "zenoh's default gossip"])
def test_a_client_connects_to_the_controller_alone(world, endpoint, gossip, monkeypatch) -> None:
    """With gossip (zenoh's default) the controller tells the operator of the rogue's
    listener and the operator connects to it, past the controller's access control:
    the rogue's status then reaches it directly. session_config turns gossip off."""
    peers, forged, controller, rogue = _gossip_test(endpoint, world, gossip, monkeypatch)
    if gossip:
        assert peers == sorted([controller, rogue]) and forged
    else:
        assert peers == [controller] and forged == []
