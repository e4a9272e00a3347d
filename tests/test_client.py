"""rig.cli.client (`rigctl arm|disarm|estop|reset|target|program|status`) over real Zenoh.

Each test runs a `ZenohService` on a free loopback port (multicast scouting off) and
a responder thread that plays the controller's loop: it drains pending_commands,
replies, records what it received, and publishes a status every 50 ms. The client
commands run in this thread, through argparse like `rigctl`, with small timeouts.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from controller.trajectory import ConeSweep, Target
from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ANONYMOUS, ZenohService
from rig import telemetry
from rig.cli import client
from rig.config import load_config
from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config
from tests import tls_certs

RIG = load_config()  # the rig's own settings, overridden where a test says so

zenoh.init_log_from_env_or("error")

TIMEOUT = "1.0"
SHORT_TIMEOUT_S = 0.5
RESET_REFUSAL = "cause persists: valve 1 in FAILSAFE"
FAULT = "following_error: alpha 0.07 rad > 0.06 rad"


def rigctl_main(argv: list[str]) -> int:
    """rigctl as a whole (monitor and record too), in this process."""
    from rig.cli import main

    return main(argv)


def rigctl(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="rigctl")
    client.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.handler(args)


class Responder:
    """The controller's loop, in a thread: commands answered, status published."""

    def __init__(self, service: ZenohService, answer: bool = True) -> None:
        self.service = service
        self.answer = answer
        self.received: list[tuple[str, object]] = []
        self.sources: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="responder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        status = telemetry.status_payload(
            "armed",
            faults=(FAULT,),
            timing={"cycles": 1200, "missed": 0, "lateness_p99_us": 41.5},
            rig_id="tvc",
        )
        next_status = 0.0
        while not self._stop.is_set():
            if self.answer:
                for command in self.service.pending_commands():
                    self.received.append((command.command, command.parsed))
                    self.sources.append(command.source)
                    self._reply(command)
            if time.monotonic() >= next_status:
                self.service.publish_status(status, force=True)
                next_status = time.monotonic() + 0.05
            time.sleep(0.001)

    @staticmethod
    def _reply(command) -> None:
        if command.command == "arm":
            command.reply_ok(mode="armed")
        elif command.command == "reset":
            command.reply_error(RESET_REFUSAL)
        elif command.command == "disarm":  # a broken controller: a reply that is not JSON
            command.query.reply(command.key, b"disarmed, sort of")
            command.query.drop()
        elif command.command == "program":
            command.reply_ok(mode="running", items=len(command.parsed))
        else:
            command.reply_ok(mode="running")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


@pytest.fixture(autouse=True)
def no_credentials_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(client.USER_ENV, raising=False)
    monkeypatch.delenv(client.PASSWORD_ENV, raising=False)
    monkeypatch.delenv(client.TLS_ROOT_CA_ENV, raising=False)


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


def _serve(endpoint: str, answer: bool = True, **config) -> Iterator[Responder]:
    service = ZenohService(
        ServiceConfig.from_rig(RIG, listen=(endpoint,), command_callbacks=False, **config)
    )
    service.open()
    responder = Responder(service, answer)
    try:
        yield responder
    finally:
        responder.stop()
        service.close()


@pytest.fixture
def controller(endpoint: str) -> Iterator[Responder]:
    yield from _serve(endpoint)


def _opts(endpoint: str, timeout: str = TIMEOUT) -> tuple[str, ...]:
    return ("--zenoh-connect", endpoint, "--timeout", timeout)


# --- commands ---------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_arm_ok(controller, endpoint, capsys) -> None:
    assert rigctl("arm", *_opts(endpoint)) == client.EXIT_OK
    out, err = capsys.readouterr()
    assert out == "arm: ok (mode armed)\n" and err == ""
    assert controller.received == [("arm", None)]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_json_prints_the_raw_reply(controller, endpoint, capsys) -> None:
    assert rigctl("estop", *_opts(endpoint), "--json") == client.EXIT_OK
    assert json.loads(capsys.readouterr().out) == {"v": 1, "ok": True, "mode": "running"}
    assert rigctl("reset", *_opts(endpoint), "--json") == client.EXIT_REFUSED
    body = json.loads(capsys.readouterr().out)
    assert body == {"v": 1, "ok": False, "error": RESET_REFUSAL}


@pytest.mark.realtime
@pytest.mark.loop_free
def test_reset_refused(controller, endpoint, capsys) -> None:
    assert rigctl("reset", *_opts(endpoint)) == client.EXIT_REFUSED
    out, err = capsys.readouterr()
    assert out == ""
    assert err == f"rigctl: reset refused: {RESET_REFUSAL}\n"


@pytest.mark.realtime
@pytest.mark.loop_free
def test_reply_not_json(controller, endpoint, capsys) -> None:
    assert rigctl("disarm", *_opts(endpoint)) == client.EXIT_REFUSED
    err = capsys.readouterr().err
    assert "disarm: the reply is not JSON: disarmed, sort of" in err


@pytest.mark.realtime
@pytest.mark.loop_free
def test_target_in_degrees_arrives_in_radians(controller, endpoint, capsys) -> None:
    code = rigctl("target", "--alpha-deg", "5", "--beta-deg", "-3.5", *_opts(endpoint))
    assert code == client.EXIT_OK
    assert capsys.readouterr().out == "target: ok (mode running)\n"
    assert controller.received == [("target", Target(math.radians(5), math.radians(-3.5)))]


@pytest.mark.parametrize(
    ("alpha", "words"),
    [("nan", ["alpha = NaN", "not a finite number"]), ("200", ["alpha = 3.49", "outside"])],
)
@pytest.mark.realtime
@pytest.mark.loop_free
def test_bad_target_not_sent(controller, endpoint, capsys, alpha, words) -> None:
    assert rigctl("target", "--alpha-deg", alpha, "--beta-deg", "0", *_opts(endpoint)) == 2
    err = capsys.readouterr().err
    assert err.startswith("rigctl: target not sent: ")
    for w in words:
        assert w in err
    # a target sent after it arrives alone: the bad one never left
    assert rigctl("target", "--alpha-deg", "1", "--beta-deg", "0", *_opts(endpoint)) == 0
    assert controller.received == [("target", Target(math.radians(1), 0.0))]


PROGRAM = [
    Target(0.1, 0.0, 1.0),
    ConeSweep(0.17, 1.0, 2.0, 0.0),
    Target(0.0, -0.05, 0.0),
]
PROGRAM_JSON = """{"items": [
    {"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 1.0},
    {"cone": {"theta": 0.17, "phi_rate": 1.0, "turns": 2}},
    {"target": {"alpha": 0.0, "beta": -0.05}}
]}"""
PROGRAM_TOML = """\
# a step, a dwell, two turns of a cone, back
[[items]]
target = {alpha = 0.1, beta = 0.0}
dwell_s = 1.0

[[items]]
cone = {theta = 0.17, phi_rate = 1.0, turns = 2}

[[items]]
[items.target]
alpha = 0.0
beta = -0.05
"""


@pytest.mark.parametrize(("name", "text"), [("p.json", PROGRAM_JSON), ("p.toml", PROGRAM_TOML)])
@pytest.mark.realtime
@pytest.mark.loop_free
def test_program_from_a_file(controller, endpoint, capsys, tmp_path: Path, name, text) -> None:
    path = tmp_path / name
    path.write_text(text)
    parsed = client.read_program_file(path)[1]
    assert parsed == PROGRAM
    assert client.load_program_file(path) == PROGRAM  # what `rigctl run --program` loads
    assert rigctl("program", str(path), *_opts(endpoint)) == client.EXIT_OK
    assert capsys.readouterr().out == "program: ok (mode running, items 3)\n"
    assert controller.received == [("program", PROGRAM)]


@pytest.mark.parametrize(
    ("name", "text", "words"),
    [
        ("bad.json", '[{"cone": {"theta": 0.1, "turns": 1}}]',
         ["program[0].cone: missing field 'phi_rate'", "field program[0].cone.phi_rate"]),
        ("bad.json", '[{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": -1}]',
         ["program[0].dwell_s = -1.0 s: outside"]),
        ("bad.json", '[{"target": {"alpha": 0.1, "beta": 0.0}', ["payload is not JSON"]),
        ("bad.toml", "[[items]]\ntarget = {alpha = 0.1, beta = nan}\n",
         ["program[0].target.beta = NaN", "not a finite number"]),
        ("bad.toml", "[[items]]\ncone = {theta = 0.1, phi_rate = 1.0, turns = 0}\n",
         ["program[0].cone.turns = 0.0: outside"]),
        ("bad.toml", "[[items]]\ntarget = {alpha = 0.1 beta = 0}\n", ["not valid TOML", "line 2"]),
        ("bad.toml", "items = 3\n", ["expected a JSON list of items", "field items"]),
        ("absent.json", None, ["cannot read it", "No such file"]),
    ],
)  # fmt: skip
@pytest.mark.realtime
@pytest.mark.loop_free
def test_bad_program_file_not_sent(
    controller, endpoint, capsys, tmp_path: Path, name, text, words
) -> None:
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    assert rigctl("program", str(path), *_opts(endpoint)) == client.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"rigctl: program not sent: program file {path}: "), err
    for w in words:
        assert w in err, err
    assert isinstance(client.load_program_file(path), str)
    time.sleep(0.05)
    assert controller.received == []


@pytest.mark.realtime
@pytest.mark.loop_free
def test_no_controller_at_the_endpoint(endpoint, capsys) -> None:
    t0 = time.monotonic()
    assert rigctl("arm", *_opts(endpoint, str(SHORT_TIMEOUT_S))) == client.EXIT_NO_CONTROLLER
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert err == (
        f"rigctl: no controller at {endpoint}: could not connect within 0.5 s"
        " (is rigctl run going? wrong --zenoh-connect, or wrong user/password?)\n"
    )
    print(f"\nno controller: exit 3 after {elapsed:.2f} s (timeout {SHORT_TIMEOUT_S} s)")
    assert elapsed < SHORT_TIMEOUT_S + 2.0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_controller_that_never_replies(endpoint, capsys) -> None:
    for _ in _serve(endpoint, answer=False):
        t0 = time.monotonic()
        assert rigctl("estop", *_opts(endpoint, str(SHORT_TIMEOUT_S))) == 3
        elapsed = time.monotonic() - t0
        err = capsys.readouterr().err
        assert err == (
            "rigctl: no reply from rig/tvc/cmd/estop within 0.5 s (no controller running"
            " with rig id 'tvc', or this user may not command)\n"
        )
        print(f"\nunanswered: exit 3 after {elapsed:.2f} s (timeout {SHORT_TIMEOUT_S} s)")
        assert SHORT_TIMEOUT_S <= elapsed < SHORT_TIMEOUT_S + 2.0


@pytest.mark.realtime
@pytest.mark.loop_free
def test_other_rig_id_gets_no_reply(controller, endpoint, capsys) -> None:
    assert rigctl("arm", "--rig-id", "other", *_opts(endpoint, "0.5")) == 3
    assert "no reply from rig/other/cmd/arm" in capsys.readouterr().err
    assert controller.received == []


@pytest.mark.realtime
@pytest.mark.loop_free
def test_usage_errors(endpoint, capsys) -> None:
    assert rigctl("arm", "--user", "operator", *_opts(endpoint)) == client.EXIT_USAGE
    assert "a user needs a password" in capsys.readouterr().err
    assert rigctl("arm", "--rig-id", "a/b", *_opts(endpoint)) == client.EXIT_USAGE
    assert "--rig-id: rig id 'a/b'" in capsys.readouterr().err
    assert rigctl("arm", "--zenoh-connect", "localhost:7447") == client.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("rigctl: cannot open a Zenoh session to localhost:7447: Endpoints")
    assert "/root/" not in err and "\n" not in err.rstrip("\n")
    with pytest.raises(SystemExit):
        rigctl("arm", "--timeout", "0")


@pytest.mark.realtime
@pytest.mark.loop_free
def test_credentials_and_access_control(endpoint, capsys, tmp_path, monkeypatch) -> None:
    creds = tmp_path / "credentials.txt"
    creds.write_text("operator:s3cret\nviewer:look\n")
    creds.chmod(0o600)
    for responder in _serve(endpoint, dictionary_file=str(creds), operators=("operator",)):
        monkeypatch.setenv(client.USER_ENV, "operator")
        monkeypatch.setenv(client.PASSWORD_ENV, "s3cret")
        assert rigctl("arm", *_opts(endpoint)) == client.EXIT_OK
        assert capsys.readouterr().out == "arm: ok (mode armed)\n"
        # the command line wins over the environment; a viewer may watch, not command
        viewer = ("--user", "viewer", "--password", "look")
        assert rigctl("estop", *viewer, *_opts(endpoint, "0.5")) == 3
        assert "no reply from rig/tvc/cmd/estop" in capsys.readouterr().err
        assert rigctl("status", *viewer, *_opts(endpoint)) == client.EXIT_OK
        assert "mode armed" in capsys.readouterr().out
        monkeypatch.setenv(client.PASSWORD_ENV, "guess")
        assert rigctl("arm", *_opts(endpoint, "0.5")) == 3
        assert "could not connect within 0.5 s" in capsys.readouterr().err
        assert responder.received == [("arm", None)]


# --- status -----------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_summary(controller, endpoint, capsys) -> None:
    assert rigctl("status", *_opts(endpoint)) == client.EXIT_OK
    out, err = capsys.readouterr()
    assert out == (
        "rig tvc: mode armed\n"
        "  latched faults (1):\n"
        f"    {FAULT}\n"
        "  timing: cycles 1200, missed 0, lateness_p99_us 41.5\n"
    )
    assert err == ""


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_json(controller, endpoint, capsys) -> None:
    assert rigctl("status", *_opts(endpoint), "--json") == client.EXIT_OK
    body = json.loads(capsys.readouterr().out)
    assert body["v"] == telemetry.SCHEMA_VERSION and body["mode"] == "armed"
    assert body["faults"] == [FAULT]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_watch_until_ctrl_c(controller, endpoint, capsys, monkeypatch) -> None:
    shown = []
    show = client._show_status

    def show_then_interrupt(args, raw):  # Ctrl-C after the third status
        shown.append(show(args, raw))
        if len(shown) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(client.status, "_show_status", show_then_interrupt)
    assert rigctl("status", "--watch", *_opts(endpoint)) == client.EXIT_OK
    out = capsys.readouterr().out
    assert shown == [0, 0, 0] and out.count(": mode armed\n") == 3


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_without_a_controller(endpoint, capsys) -> None:
    assert rigctl("status", *_opts(endpoint, "0.5")) == client.EXIT_NO_CONTROLLER
    assert "could not connect within 0.5 s" in capsys.readouterr().err
    # something listens there, but it is no controller: no token, no status
    bystander = ZenohConfig.from_rig(RIG, listen=(endpoint,))
    session = zenoh.open(session_config(bystander))
    try:
        t0 = time.monotonic()
        assert rigctl("status", *_opts(endpoint, "0.5")) == client.EXIT_NO_CONTROLLER
        elapsed = time.monotonic() - t0
    finally:
        session.close()
    err = capsys.readouterr().err
    assert err == (
        f"rigctl: status: no controller with rig id 'tvc' at {endpoint}: no liveliness token"
        " rig/tvc/alive and no status within 0.5 s (is rigctl run going? wrong --rig-id?)\n"
    )
    assert elapsed < 2.5


def test_format_status_without_faults() -> None:
    body = json.loads(telemetry.status_payload("idle", timing={"missed": 2}, seq=7, t=1.5))
    text = client.format_status(body, "tvc")
    assert text == "rig tvc: mode idle\n  latched faults: none\n  timing: missed 2\n  seq 7, t 1.5"


class _Events:
    """A scripted event queue for _status: Ctrl-C once the script runs out."""

    def __init__(self, script: list[tuple[str, object]]) -> None:
        self.script = list(script)

    def get(self, timeout: float) -> tuple[str, object]:
        if not self.script:
            raise KeyboardInterrupt
        return self.script.pop(0)


def test_watch_reports_the_controller_leaving_and_returning(capsys) -> None:
    alive = threading.Event()
    alive.set()
    status = telemetry.status_payload("running")
    events = _Events([("alive", True), ("status", status), ("alive", False),
                      ("alive", True), ("status", b"garbage"), ("status", status)])  # fmt: skip
    args = argparse.Namespace(watch=True, json=False, timeout=0.5, rig_id="tvc")
    assert client._status(args, telemetry.keys("tvc"), events, alive) == client.EXIT_OK
    out, err = capsys.readouterr()
    assert out.count(": mode running\n") == 2
    assert err.splitlines() == [
        "rigctl: status: the controller is gone (liveliness token withdrawn)",
        "rigctl: status: the controller is back",
        "rigctl: status: not a JSON status message: garbage",
    ]


@pytest.mark.realtime
@pytest.mark.loop_free
def test_every_command_counts_for_its_own_session(controller, endpoint, capsys) -> None:
    """rigctl sends its session's id as the query's source info: 25 commands in a row,
    more than one session's burst (20), each from a new session, none refused busy."""
    for _ in range(25):
        assert rigctl("arm", *_opts(endpoint)) == client.EXIT_OK
    assert capsys.readouterr().out == "arm: ok (mode armed)\n" * 25
    assert len(set(controller.sources)) == 25 and ANONYMOUS not in controller.sources


# --- status from the queryable, and without it --------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_is_asked_for_not_waited_for(endpoint, capsys) -> None:
    """The status was published once, before rigctl connected, and never since: only
    the queryable can have answered."""
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,), status_period_s=3600.0))
    service.open()
    try:
        payload = telemetry.status_payload("estop", ("ESTOP: operator",), rig_id="tvc")
        assert service.publish_status(payload, force=True)
        assert rigctl("status", *_opts(endpoint)) == client.EXIT_OK
        out, err = capsys.readouterr()
        assert out == "rig tvc: mode estop\n  latched faults (1):\n    ESTOP: operator\n"
        assert err == "" and service.status_puts == 1 and service.status_replies == 1
    finally:
        service.close()


class OlderController:
    """A controller of before the status queryable: token and periodic status only."""

    def __init__(self, endpoint: str, first_status_after_s: float = 0.0) -> None:
        self.session = zenoh.open(session_config(ZenohConfig.from_rig(RIG, listen=(endpoint,))))
        self.token = self.session.liveliness().declare_token("rig/tvc/alive")
        self.status = telemetry.status_payload("running", rig_id="tvc")
        self.first_status_after_s = first_status_after_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self._stop.wait(self.first_status_after_s)
        while not self._stop.is_set():
            self.session.put("rig/tvc/status", self.status)
            self._stop.wait(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.token.undeclare()
        self.session.close()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_status_of_an_older_controller_comes_on_the_subscription(endpoint, capsys) -> None:
    older = OlderController(endpoint)
    try:
        assert rigctl("status", *_opts(endpoint)) == client.EXIT_OK
        out, err = capsys.readouterr()
        assert out == "rig tvc: mode running\n  latched faults: none\n" and err == ""
    finally:
        older.close()


@pytest.mark.realtime
def test_status_before_the_first_one_waits_for_it(endpoint, capsys) -> None:
    """A controller that has published nothing yet answers "no status yet": rigctl
    then waits on the subscription for the first one."""
    service = ZenohService(ServiceConfig.from_rig(RIG, listen=(endpoint,)))
    service.open()
    published = threading.Timer(
        0.3, lambda: service.publish_status(telemetry.status_payload("init"), force=True)
    )
    try:
        published.start()
        assert rigctl("status", *_opts(endpoint)) == client.EXIT_OK
        assert capsys.readouterr().out.startswith("rig tvc: mode init\n")
    finally:
        published.cancel()
        service.close()


# --- TLS ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> tls_certs.TlsFiles:
    return tls_certs.make_tls_files_or_fail(tmp_path_factory.mktemp("tls"))


@pytest.mark.realtime
@pytest.mark.loop_free
def test_commands_over_tls(tls, tmp_path, capsys, monkeypatch) -> None:
    creds = tmp_path / "credentials.txt"
    creds.write_text("operator:s3cret\nviewer:look\n")
    creds.chmod(0o600)
    endpoint = free_loopback_endpoint("tls")
    for responder in _serve(
        endpoint,
        dictionary_file=str(creds),
        operators=("operator",),
        tls_certificate=str(tls.server_certificate),
        tls_private_key=str(tls.server_private_key),
    ):
        operator = ("--user", "operator", "--password", "s3cret")
        ca = ("--tls-root-ca", str(tls.ca_certificate))
        assert rigctl("arm", *operator, *ca, *_opts(endpoint)) == client.EXIT_OK
        assert capsys.readouterr().out == "arm: ok (mode armed)\n"
        monkeypatch.setenv(client.TLS_ROOT_CA_ENV, str(tls.ca_certificate))
        assert rigctl("estop", *operator, *_opts(endpoint)) == client.EXIT_OK
        assert capsys.readouterr().out == "estop: ok (mode running)\n"
        viewer = ("--user", "viewer", "--password", "look")
        assert rigctl("reset", *viewer, *_opts(endpoint, "0.5")) == client.EXIT_NO_CONTROLLER
        assert "no reply from rig/tvc/cmd/reset" in capsys.readouterr().err
        assert rigctl("status", *viewer, *_opts(endpoint)) == client.EXIT_OK
        assert "mode armed" in capsys.readouterr().out
        monkeypatch.delenv(client.TLS_ROOT_CA_ENV)
        assert rigctl("arm", *operator, *_opts(endpoint, "0.5")) == client.EXIT_NO_CONTROLLER
        assert capsys.readouterr().err == (
            f"rigctl: no controller at {endpoint}: could not connect within 0.5 s (is rigctl"
            " run going? wrong --zenoh-connect, or wrong user/password, or the --tls-root-ca"
            " that signed its certificate?)\n"
        )
        absent = str(tmp_path / "absent.pem")
        code = rigctl("arm", *operator, "--tls-root-ca", absent, *_opts(endpoint))
        assert code == client.EXIT_USAGE
        assert capsys.readouterr().err == (
            f"rigctl: arm: tls_root_ca = {absent!r}: expected a readable file (No such file"
            " or directory)\n"
        )
        assert responder.received == [("arm", None), ("estop", None)]


@pytest.mark.parametrize("command", ["monitor", "record"])
@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_watching_tools_read_tls_root_ca_too(command, endpoint, tmp_path, capsys) -> None:
    """`rigctl monitor` and `rigctl record` pass --tls-root-ca to their session: one
    that cannot be read is a usage error naming it (nothing is opened)."""
    absent = str(tmp_path / "absent.pem")
    # short limits: were the option ignored, the command would run and fail, not hang
    extra = {
        "monitor": ["--once", "--timeout", "0.5"],
        "record": ["--out", str(tmp_path / "r.mcap"), "--duration", "0.5"],
    }[command]
    argv = [command, *extra, "--tls-root-ca", absent, "--zenoh-connect", endpoint]
    assert rigctl_main(argv) == client.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"tls_root_ca = {absent!r}: expected a readable file" in err, err
    assert err.count("\n") == 1 and not (tmp_path / "r.mcap").exists()


@pytest.mark.realtime
@pytest.mark.loop_free
def test_monitor_and_record_over_tls(tls, tmp_path, capsys) -> None:
    """A viewer watches a TLS controller with the CA's certificate: `monitor --once`
    shows its state and status, `record` records them; without the CA, nothing."""
    from tests.test_zenoh_service import _record

    creds = tmp_path / "credentials.txt"
    creds.write_text("operator:s3cret\nviewer:look\n")
    creds.chmod(0o600)
    endpoint = free_loopback_endpoint("tls")
    for responder in _serve(
        endpoint,
        dictionary_file=str(creds),
        operators=("operator",),
        tls_certificate=str(tls.server_certificate),
        tls_private_key=str(tls.server_private_key),
    ):
        stop = threading.Event()

        def publish_state(service: ZenohService, stop: threading.Event) -> None:
            seq = 0
            while not stop.wait(0.01):
                service.publish_state(_record(seq))
                seq += 1

        publisher = threading.Thread(
            target=publish_state, args=(responder.service, stop), daemon=True
        )
        publisher.start()
        try:
            watch = ["--user", "viewer", "--password", "look", "--zenoh-connect", endpoint]
            ca = ["--tls-root-ca", str(tls.ca_certificate)]
            assert rigctl_main(["monitor", "--once", "--json", *watch, *ca, "--timeout", "5"]) == 0
            view = json.loads(capsys.readouterr().out)
            assert view["status"]["mode"] == "armed" and view["state"]["seq"] >= 0
            out = tmp_path / "tls.mcap"
            record = ["record", "--out", str(out), "--duration", "1.5", "--json", *watch, *ca]
            assert rigctl_main(record) == 0, capsys.readouterr().err
            messages = json.loads(capsys.readouterr().out)["messages"]
            assert messages["rig/tvc/state"] > 0 and messages["rig/tvc/status"] > 0
            assert messages["rig/tvc/alive"] == 1
            # the web PKI does not know this CA: no connection, nothing seen
            code = rigctl_main(["monitor", "--once", *watch, "--timeout", "0.5"])
            assert code == client.EXIT_NO_CONTROLLER
            assert "rigctl: monitor: no controller at tls/" in capsys.readouterr().err
        finally:
            stop.set()
            publisher.join(5.0)


# --- what every query of ours says ------------------------------------------------------


class _SpySession:
    """A zenoh.Session that notes the options of every get()."""

    def __init__(self, session: zenoh.Session, gets: list[tuple[str, dict]]) -> None:
        self._session = session
        self._gets = gets

    def get(self, selector, *args, **kw):
        self._gets.append((str(selector), kw))
        return self._session.get(selector, *args, **kw)

    def __getattr__(self, name: str):
        return getattr(self._session, name)


@pytest.mark.realtime
@pytest.mark.loop_free
def test_every_query_is_sent_with_congestion_control_drop(
    controller, endpoint, capsys, monkeypatch
) -> None:
    """zenoh sends the controller's reply with the query's congestion control: with
    BLOCK (zenoh's default) a client that stopped reading would hold the controller's
    replier for up to 5 s; every get() rigctl makes asks for DROP."""
    gets: list[tuple[str, dict]] = []
    real_open = zenoh.open
    monkeypatch.setattr(zenoh, "open", lambda conf: _SpySession(real_open(conf), gets))
    assert rigctl("arm", *_opts(endpoint)) == client.EXIT_OK
    assert rigctl("status", *_opts(endpoint)) == client.EXIT_OK
    capsys.readouterr()
    assert [key for key, _ in gets] == ["rig/tvc/cmd/arm", "rig/tvc/status"]
    for _, options in gets:
        assert options["congestion_control"] == zenoh.CongestionControl.DROP
        assert "source_info" in options
