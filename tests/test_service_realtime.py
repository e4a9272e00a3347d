"""`rigctl run --sim` as a service, in real time, observed and commanded from another
Zenoh session (issue 5): state samples with increasing seq, a target sent by a get and
reached, a malformed target refused with nothing changed, and with authentication
configured a wrong password cannot command.

Wall-clock runs on a shared machine: they run with the host-tolerant timing limits of
tests/host_tolerant.py (the limits themselves are asserted in lockstep), and a run that
still fails safe on missed deadlines is retried, up to three runs in all, every run's
output in the failure message. Timing is benchmarked (`rigctl bench service`), never
asserted.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from rig.config import load_config
from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config, wait_connected
from tests.host_tolerant import tolerant_config, tolerant_text

RIG = load_config()  # the rig's own settings, overridden where a test says so

pytestmark = pytest.mark.realtime  # every test here runs on the wall clock (tests/conftest.py)

zenoh.init_log_from_env_or("error")
# a reply to us never holds up the controller (see rigctl's own queries)
DROP = zenoh.CongestionControl.DROP

TARGET = (0.05, -0.03)  # rad: 2.9 and -1.7 deg, well inside the workspace
UP_S = 120.0
"""Deadline for a controller to come up (its Zenoh listener, then its loop's first
status): a deadline, not a wait. Its start (the simulator compiled first) took 25-35 s
on a loaded 2-core host (issue 13); 15 s was too short there."""


def _start(
    endpoint: str,
    tmp_path: Path,
    *extra: str,
    config: Path | None = None,
    duration_s: float = 8.0,
):
    command = [sys.executable, "-m", "rig.cli", "run", "--sim", "--duration", f"{duration_s:g}"]
    command += ["--zenoh-listen", endpoint, "--flight-dir", str(tmp_path / "flight")]
    command += ["--config", str(config if config is not None else tolerant_config(tmp_path))]
    return subprocess.Popen(
        [*command, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _session(endpoint: str, **kw) -> zenoh.Session:
    return zenoh.open(
        session_config(ZenohConfig.from_rig(RIG, listen=(), connect=(endpoint,), **kw))
    )


def _get(session: zenoh.Session, key: str, payload: bytes, timeout_s: float = 2.0):
    """[(ok, body)] of every reply (an empty list when nobody answered)."""
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout_s, congestion_control=DROP):
        if reply.ok is not None:
            out.append((True, json.loads(reply.ok.payload.to_bytes())))
        else:
            out.append((False, json.loads(reply.err.payload.to_bytes())))
    return out


def _finish(process: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return process.returncode, out, err


def _one_run(tmp_path: Path) -> tuple[str | None, str]:
    """One service run; (None, output) when every check held, else (what failed, output)."""
    endpoint = free_loopback_endpoint()
    process = _start(endpoint, tmp_path)
    samples: list[dict] = []
    failure = None
    session = _session(endpoint)
    try:
        if not wait_connected(session, 15.0):
            failure = "no connection to the controller's Zenoh endpoint"
        else:
            sub = session.declare_subscriber(
                "rig/tvc/state", lambda s: samples.append(json.loads(s.payload.to_bytes()))
            )
            failure = _exercise(session, samples)
            sub.undeclare()
    finally:
        session.close()
        # the checks are done: the run is ended as an operator ends one (SIGTERM: null
        # spools, a clean close, exit 0), not waited for to the end of its 8 s, which
        # only bound how long the checks may take (a run ending at its --duration with
        # exit 0: tests/test_closed_loop.py's real-time run, among others)
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    code, out, err = _finish(process)
    if failure is None and code != 0:
        failure = f"exit status {code}"
    return failure, f"stdout:\n{out[-3000:]}\nstderr:\n{err[-3000:]}"


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def _exercise(session: zenoh.Session, samples: list[dict]) -> str | None:
    # the simulation arms itself and starts the demo program
    if not _wait(lambda: samples and samples[-1]["mode"] in ("armed", "running"), 6.0):
        return f"never armed; last mode {samples[-1]['mode'] if samples else None}"
    seqs = [s["seq"] for s in samples]
    if not all(b > a for a, b in itertools.pairwise(seqs)):
        return "state seq not increasing"
    for sample in samples[-5:]:
        assert sample["v"] == 1 and len(sample["q_est"]) == 2 and len(sample["d"]) == 2

    replies = _get(session, "rig/tvc/cmd/target", json.dumps(
        {"alpha": TARGET[0], "beta": TARGET[1]}).encode())  # fmt: skip
    if len(replies) != 1 or not replies[0][0]:
        return f"target not accepted: {replies}"

    def at_target() -> bool:
        s = samples[-1]
        err = math.hypot(s["q_est"][0] - TARGET[0], s["q_est"][1] - TARGET[1])
        return s["mode"] == "armed" and err < 1e-3 and max(map(abs, s["qd_est"])) < 0.01

    if not _wait(at_target, 3.0):
        return f"target not reached: last sample {samples[-1]}"

    # a malformed target and an unreachable one: error replies naming the problem
    before = len(samples)
    bad = _get(session, "rig/tvc/cmd/target", b'{"alpha": "up", "beta": 0.0}')
    if len(bad) != 1 or bad[0][0] or "alpha" not in bad[0][1]["error"]:
        return f"malformed target not refused by name: {bad}"
    far = _get(session, "rig/tvc/cmd/target", b'{"alpha": 0.0, "beta": 0.7}')
    if len(far) != 1 or far[0][0] or "stroke" not in far[0][1]["error"]:
        return f"out-of-workspace target not refused: {far}"
    time.sleep(0.3)
    after = samples[before:]
    if not after:
        return "no state samples after the refused targets"
    moved = max(math.hypot(s["q_ref"][0] - TARGET[0], s["q_ref"][1] - TARGET[1]) for s in after)
    modes = sorted({s["mode"] for s in after})
    if modes != ["armed"]:  # a fault on this host (e.g. missed deadlines): say which
        return f"not armed throughout after the refused targets: modes {modes}, {after[-1]}"
    if moved > 1e-9:
        return f"a refused target changed the motion: reference moved {moved} rad"
    return None


def test_service_publishes_state_takes_a_target_and_refuses_bad_ones(tmp_path):
    outcomes = []
    for attempt in range(3):
        failure, output = _one_run(tmp_path / str(attempt))
        if failure is None:
            return
        outcomes.append(f"run {attempt + 1}: {failure}\n{output}")
    pytest.fail("\n\n".join(outcomes))


def _auth_config(tmp_path: Path) -> Path:
    credentials = tmp_path / "credentials.txt"
    credentials.write_text("operator:s3cret\nviewer:look\n")
    credentials.chmod(0o600)
    text = tolerant_text()
    text = text.replace('dictionary_file = ""', f'dictionary_file = "{credentials}"')
    text = text.replace("operators = []", 'operators = ["operator"]')
    assert str(credentials) in text and '"operator"' in text
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def test_with_authentication_a_wrong_password_cannot_command(tmp_path):
    """With Zenoh authentication and operators = ["operator"]: a session with a wrong
    password never connects and gets no reply to a command; the viewer (a valid user
    without the command right) sees the status but gets no reply either; the operator's
    disarm is answered ok.

    Every check waits for what it needs instead of a fixed time, whatever a loaded host
    makes of the start: the operator's connection (the controller's listener is up),
    then the viewer's first status (its loop runs and takes commands). Only then is the
    wrong password tried, against a listener that is there, so that its refusal is the
    authentication's and not a controller still starting (it was opened with the
    others and given 0.5 s, while the start could take 25 s or more: it then passed for
    the wrong reason, and the operator failed instead). The run is long enough for any
    host and ended by SIGTERM once the checks are done (an 8 s run could end under
    them)."""
    endpoint = free_loopback_endpoint()
    process = _start(
        endpoint, tmp_path, "--no-demo", config=_auth_config(tmp_path), duration_s=UP_S + 60.0
    )
    sessions = {}
    results: dict[str, object] = {}
    try:
        sessions["operator"] = _session(endpoint, user="operator", password="s3cret")
        sessions["viewer"] = _session(endpoint, user="viewer", password="look")
        results["operator connected"] = wait_connected(sessions["operator"], UP_S)
        statuses: list[dict] = []
        sessions["viewer"].declare_subscriber(
            "rig/tvc/status", lambda s: statuses.append(json.loads(s.payload.to_bytes()))
        )
        results["viewer sees status"] = _wait(lambda: bool(statuses), UP_S)
        sessions["wrong"] = _session(endpoint, user="operator", password="guess")
        # the listener is up: the right password connects at once here, the wrong never
        results["wrong connected"] = wait_connected(sessions["wrong"], 2.0)
        # disarm is harmless in any mode: only whether a reply comes back matters; no
        # reply is waited for its whole timeout, a reply ends the wait when it comes
        for who in ("wrong", "viewer"):
            results[f"{who} replies"] = _get(sessions[who], "rig/tvc/cmd/disarm", b"{}", 1.5)
        results["operator replies"] = _get(sessions["operator"], "rig/tvc/cmd/disarm", b"{}", 10.0)
    finally:
        for session in sessions.values():
            session.close()
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    code, out, err = _finish(process)
    detail = f"{results}\nstdout:\n{out[-2000:]}\nstderr:\n{err[-2000:]}"
    # 1: the run ended with a fault latched (a starved host can fault it)
    assert code == (1 if "\nrun ended in " in out else 0), detail
    assert results["operator connected"] and not results["wrong connected"], detail
    assert results["wrong replies"] == [] and results["viewer replies"] == [], detail
    assert results["viewer sees status"], detail
    replies = results["operator replies"]
    assert len(replies) == 1 and replies[0][0] and replies[0][1]["command"] == "disarm", detail


def _running_service(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    """`rigctl run --sim --no-demo` with no duration, once its state says it is armed:
    holding the pose, spools active."""
    endpoint = free_loopback_endpoint()
    command = [sys.executable, "-m", "rig.cli", "run", "--sim", "--no-demo"]
    command += ["--zenoh-listen", endpoint]
    command += ["--flight-dir", str(tmp_path / "flight")]
    command += ["--config", str(tolerant_config(tmp_path))]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    modes: list[str] = []
    session = _session(endpoint)
    try:
        # patient: two interpreters' start-up on a 2-core host beside other tests' work
        # has taken over 15 s; a quick start ends the waits at once
        if wait_connected(session, 30.0):
            session.declare_subscriber(
                "rig/tvc/state", lambda s: modes.append(json.loads(s.payload.to_bytes())["mode"])
            )
            _wait(lambda: bool(modes) and modes[-1] == "armed", 15.0)
    finally:
        session.close()
    return process, modes[-1] if modes else "no state"


def test_sigterm_nulls_the_spools_closes_and_exits_0(tmp_path):
    """SIGTERM while armed (spools active, holding): null spools, clean close, exit 0.
    A run that never got armed (it failed safe on this host's missed deadlines) is
    retried, up to three runs; every run must still shut down cleanly."""
    outcomes = []
    for attempt in range(3):
        process, mode = _running_service(tmp_path / str(attempt))
        process.send_signal(signal.SIGTERM)
        code, out, err = _finish(process)
        detail = f"mode before: {mode}\nstdout:\n{out[-1500:]}\nstderr:\n{err[-1500:]}"
        assert code == (1 if "\nrun ended in " in out else 0), detail  # 1: a fault latched
        if "rigctl: SIGTERM during start-up: stopped before the loop ran" in err:
            # signalled before its loop ran (a starved host's start-up): nothing was
            # commanded, and it said so and exited 0; another run
            assert mode == "no state" and code == 0, detail
            outcomes.append(detail)
            continue
        # the simulator's valve nodes took null as the controller's last command
        assert re.search(r"last commands: valve 1 NULL at t = [\d.]+ s, valve 2 NULL", out), detail
        assert "real time:" in out and "timing:" in out, detail
        if mode == "armed":
            return
        outcomes.append(detail)
    pytest.fail("never armed when signalled:\n\n" + "\n\n".join(outcomes))


def test_a_second_signal_exits_at_once(tmp_path):
    process, mode = _running_service(tmp_path)
    process.send_signal(signal.SIGINT)
    # Python runs one handler for signals that arrive before it looks: give the first
    # its turn (the shutdown after it takes far longer: nulls, Zenoh, the simulator)
    time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    started = time.monotonic()
    code, out, err = _finish(process)
    detail = f"mode before: {mode}\nstdout:\n{out[-2000:]}\nstderr:\n{err[-2000:]}"
    assert code == 1 and "second signal, exiting at once" in err, detail
    assert time.monotonic() - started < 5.0, detail
