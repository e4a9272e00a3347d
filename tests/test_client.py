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
from controller.zenoh_service import (
    ZenohConfig,
    ZenohService,
    free_loopback_endpoint,
    session_config,
)
from rig import telemetry
from rig.cli import client

zenoh.init_log_from_env_or("error")

TIMEOUT = "1.0"
SHORT_TIMEOUT_S = 0.5
RESET_REFUSAL = "cause persists: valve 1 in FAILSAFE"
FAULT = "following_error: alpha 0.07 rad > 0.06 rad"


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


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


def _serve(endpoint: str, answer: bool = True, **config) -> Iterator[Responder]:
    service = ZenohService(ZenohConfig(listen=(endpoint,), command_callbacks=False, **config))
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


def test_arm_ok(controller, endpoint, capsys) -> None:
    assert rigctl("arm", *_opts(endpoint)) == client.EXIT_OK
    out, err = capsys.readouterr()
    assert out == "arm: ok (mode armed)\n" and err == ""
    assert controller.received == [("arm", None)]


def test_json_prints_the_raw_reply(controller, endpoint, capsys) -> None:
    assert rigctl("estop", *_opts(endpoint), "--json") == client.EXIT_OK
    assert json.loads(capsys.readouterr().out) == {"v": 1, "ok": True, "mode": "running"}
    assert rigctl("reset", *_opts(endpoint), "--json") == client.EXIT_REFUSED
    body = json.loads(capsys.readouterr().out)
    assert body == {"v": 1, "ok": False, "error": RESET_REFUSAL}


def test_reset_refused(controller, endpoint, capsys) -> None:
    assert rigctl("reset", *_opts(endpoint)) == client.EXIT_REFUSED
    out, err = capsys.readouterr()
    assert out == ""
    assert err == f"rigctl: reset refused: {RESET_REFUSAL}\n"


def test_reply_not_json(controller, endpoint, capsys) -> None:
    assert rigctl("disarm", *_opts(endpoint)) == client.EXIT_REFUSED
    err = capsys.readouterr().err
    assert "disarm: the reply is not JSON: disarmed, sort of" in err


def test_target_in_degrees_arrives_in_radians(controller, endpoint, capsys) -> None:
    code = rigctl("target", "--alpha-deg", "5", "--beta-deg", "-3.5", *_opts(endpoint))
    assert code == client.EXIT_OK
    assert capsys.readouterr().out == "target: ok (mode running)\n"
    assert controller.received == [("target", Target(math.radians(5), math.radians(-3.5)))]


@pytest.mark.parametrize(
    ("alpha", "words"),
    [("nan", ["alpha = NaN", "not a finite number"]), ("200", ["alpha = 3.49", "outside"])],
)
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
def test_program_from_a_file(controller, endpoint, capsys, tmp_path: Path, name, text) -> None:
    path = tmp_path / name
    path.write_text(text)
    parsed = client.read_program_file(path, make_target=Target, make_cone=ConeSweep)[1]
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


def test_other_rig_id_gets_no_reply(controller, endpoint, capsys) -> None:
    assert rigctl("arm", "--rig-id", "other", *_opts(endpoint, "0.5")) == 3
    assert "no reply from rig/other/cmd/arm" in capsys.readouterr().err
    assert controller.received == []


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


def test_status_json(controller, endpoint, capsys) -> None:
    assert rigctl("status", *_opts(endpoint), "--json") == client.EXIT_OK
    body = json.loads(capsys.readouterr().out)
    assert body["v"] == telemetry.SCHEMA_VERSION and body["mode"] == "armed"
    assert body["faults"] == [FAULT]


def test_status_watch_until_ctrl_c(controller, endpoint, capsys, monkeypatch) -> None:
    shown = []
    show = client._show_status

    def show_then_interrupt(args, raw):  # Ctrl-C after the third status
        shown.append(show(args, raw))
        if len(shown) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(client, "_show_status", show_then_interrupt)
    assert rigctl("status", "--watch", *_opts(endpoint)) == client.EXIT_OK
    out = capsys.readouterr().out
    assert shown == [0, 0, 0] and out.count(": mode armed\n") == 3


def test_status_without_a_controller(endpoint, capsys) -> None:
    assert rigctl("status", *_opts(endpoint, "0.5")) == client.EXIT_NO_CONTROLLER
    assert "could not connect within 0.5 s" in capsys.readouterr().err
    # something listens there, but it is no controller: no token, no status
    bystander = ZenohConfig(listen=(endpoint,))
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
