"""`rigctl monitor` (rig/cli/monitor.py, with its feed, link and render modules) and the
example subscriber (tools/subscriber.py).

The view is a pure function of a snapshot, rendered to text here; the holder's counts
are driven with synthetic samples on a fake clock; the Zenoh side and the command line
run against a lockstep controller publishing over a real Zenoh session on loopback.

The lockstep controllers here use the plant's plain-Python reference integration
instead of the numba-compiled one: compiling costs ~10 s per process, and these tests
need wall time to pass (connections, the 1 Hz status), not fast simulation.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from rich.console import Console

from controller.zenoh_config import ServiceConfig
from controller.zenoh_service import ZenohService
from rig.cli import main
from rig.cli.monitor_feed import MonitorFeed, MonitorView
from rig.cli.monitor_link import Link, open_link
from rig.cli.monitor_render import Limits, render, view_json
from rig.config import load_config
from rig.zenoh_session import free_loopback_endpoint

ROOT = Path(__file__).resolve().parent.parent
ENDPOINT = "tcp/127.0.0.1:7447"

zenoh.init_log_from_env_or("error")


# --- helpers ------------------------------------------------------------------------


class Clock:
    """A settable clock, seconds."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


CONFIG = load_config()  # the rig's own limits: the config file is their one source


def make_feed(clock: Clock) -> MonitorFeed:
    return MonitorFeed("tvc", ENDPOINT, monotonic=clock, wall=lambda: 1.7e9 + clock.t)


def state(seq: int, **fields: object) -> bytes:
    body = {
        "v": 1, "seq": seq, "t": seq * 1e-3, "mode": "running", "segment": "4 cone_sweep",
        "q_meas": [math.radians(5.0), math.radians(-2.5)],
        "q_est": [math.radians(5.0), math.radians(-2.5)],
        "qd_est": [0.0, 0.0],
        "q_ref": [math.radians(5.0) + 1.5e-3, math.radians(-2.5)],
        "qd_ref": [0.0, 0.0], "force": [18.0, -15.0], "spool": [0.25, -0.5],
        "d": [0.2480, 0.2965], "faults": [], "late_us": 12.0, "compute_us": 400.0,
    }  # fmt: skip
    body.update(fields)
    return json.dumps(body).encode()


def status(**fields: object) -> bytes:
    body = {
        "v": 1, "mode": "running", "faults": [], "rig_id": "tvc", "seq": 1, "t": 0.0,
        "timing": {"cycles": 5000, "missed": 2, "longest_miss_run": 1,
                   "lateness_p50_us": 8.0, "lateness_p99_us": 41.0,
                   "compute_p50_us": 380.0, "compute_p99_us": 520.0, "compute_max_us": 910.0},
        "stopping": False, "faults_since_start": [],
        "counters": {"fused": 9000, "e2e_errors": 3}, "flight_records": [],
    }  # fmt: skip
    body.update(fields)
    return json.dumps(body).encode()


def text_of(view: MonitorView, now_s: float, limits: Limits | None = None) -> str:
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(render(view, now_s, limits or Limits.from_config(CONFIG)))
    return console.export_text()


def wait_for(link: Link, what: Callable[[MonitorView], object], timeout_s: float) -> None:
    """Poll as the monitor's main loop does, until what(view) or the timeout."""
    deadline = time.monotonic() + timeout_s
    while not (link.poll_connected() is not None and what(view := link.feed.snapshot())):
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {view}")
        time.sleep(0.02)


class Rig:
    """A lockstep controller publishing on `endpoint`, stepped by a thread on simulated
    time as fast as it goes (here slower than real time: the reference plant)."""

    def __init__(self, config, endpoint: str) -> None:
        from rig.cli.lockstep import Lockstep

        self.service = ZenohService(
            ServiceConfig.from_rig(CONFIG, listen=(endpoint,), command_callbacks=False)
        )
        self.service.open()
        self.lockstep = Lockstep(config, zenoh=self.service, autostart=[], compiled=False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.lockstep.step()
            time.sleep(0)  # let zenoh's and the monitor's threads in

    def close(self) -> None:
        """Stop and close the session: the liveliness token is withdrawn."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.lockstep.close()
        self.service.close()


@pytest.fixture(scope="module")
def rig(config) -> Iterator[tuple[Rig, str]]:
    """One controller for the tests that only watch it."""
    endpoint = free_loopback_endpoint()
    running = Rig(config, endpoint)
    try:
        yield running, endpoint
    finally:
        running.close()


# --- the view -------------------------------------------------------------------------


def test_render_shows_mode_angles_actuators_timing_and_faults(config):
    clock = Clock()
    feed = make_feed(clock)
    feed.on_alive(True)
    for seq in range(1, 501):
        clock.t += 1e-3
        feed.on_state(state(seq))
    feed.on_status(status())
    limits = Limits.from_config(config)
    text = text_of(feed.snapshot(), clock.t, limits)
    assert "RUNNING" in text and "4 cone_sweep" in text
    assert "+5.000" in text and "-2.500" in text  # measured, estimated, degrees
    assert "+1.500" in text  # the tracking error on alpha, mrad
    assert "+18.0" in text and "+0.250" in text and "-0.500" in text  # force, spools
    assert "248.00" in text and "296.50" in text  # lengths, mm
    assert "stroke 198 … 298 mm" in text  # the limits from the config
    assert "p99 41" in text and "max 910" in text and "missed 2" in text  # status timing
    assert "e2e_errors 3" in text
    assert "stale" not in text and "faults: none latched" in text

    cause = "SENSOR_TIMEOUT: TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    clock.t += 1e-3
    feed.on_state(state(501, mode="fault", faults=[cause]))
    text = text_of(feed.snapshot(), clock.t, limits)
    assert "FAULT" in text and cause in text


def test_stroke_within_the_safety_margin_is_red():
    clock = Clock()
    feed = make_feed(clock)
    feed.on_state(state(1, d=[0.2480, 0.2965]))  # d2 1.5 mm from its end: margin 2 mm
    console = Console(record=True, width=120, file=io.StringIO(), color_system="truecolor")
    console.print(render(feed.snapshot(), clock.t, Limits.from_config(CONFIG)))
    row = next(line for line in console.export_text(clear=False).splitlines() if "d2" in line)
    assert "296.50" in row and " 1.5 " in row  # the length, and mm to the end
    html = console.export_html(inline_styles=True)
    row = next(line for line in html.splitlines() if "296.50" in line)
    assert "#800000" in row or "#ff0000" in row  # red, in rich's palette


def test_stale_and_gone_controller_render_their_notes():
    clock = Clock()
    feed = make_feed(clock)
    feed.on_alive(True)
    feed.on_state(state(1))
    feed.on_status(status())
    clock.t += 2.0
    text = text_of(feed.snapshot(), clock.t)
    assert "stale: last sample 2.00 s ago" in text
    assert "controller gone" not in text

    feed.on_alive(False)
    gone_at = time.strftime("%H:%M:%S", time.localtime(1.7e9 + clock.t))
    text = text_of(feed.snapshot(), clock.t)
    assert f"controller gone since {gone_at}: rig/tvc/alive withdrawn" in text
    assert "(last known)" in text and "withdrawn at" in text


def test_waiting_for_a_controller():
    clock = Clock()
    feed = make_feed(clock)
    text = text_of(feed.snapshot(), clock.t)
    assert f"waiting for a controller at {ENDPOINT} (rig/tvc/alive)" in text
    assert "not connected yet" in text
    feed.on_peers(frozenset({"a-peer"}))
    text = text_of(feed.snapshot(), clock.t)
    assert "no rig/tvc/alive token (another --rig-id?)" in text


# --- the holder -----------------------------------------------------------------------


def test_feed_counts_gaps_and_rate():
    clock = Clock()
    feed = make_feed(clock)
    for seq in [*range(1, 101), *range(104, 1201), 1250]:  # 3 missing, then 49 missing
        clock.t += 1e-3
        feed.on_state(state(seq))
    view = feed.snapshot()
    assert (view.samples, view.seq_gaps, view.gap_events, view.restarts) == (1198, 52, 2, 0)
    assert view.rate_hz == pytest.approx(1000.0, rel=0.02)
    assert view.state is not None and view.state.seq == 1250
    assert view.late_max_us == 12.0 and view.compute_max_us == 400.0
    clock.t += 1.5  # nothing for 1.5 s: the rate counts the last second only
    assert feed.snapshot().rate_hz == 0.0


def test_feed_tells_a_restart_from_a_reconnection():
    clock = Clock()
    feed = make_feed(clock)
    feed.on_alive(True)
    feed.on_peers(frozenset({"aa"}))
    for seq in range(1, 11):
        feed.on_state(state(seq))
    # the link went away and came back; the same controller session kept running
    feed.on_alive(False)
    feed.on_peers(frozenset())
    assert feed.snapshot().connected is False
    feed.on_alive(True)
    assert feed.snapshot().back_note == "no state sample yet"
    feed.on_state(state(500))
    feed.on_peers(frozenset({"aa"}))
    view = feed.snapshot()
    assert view.restarts == 0 and view.seq_gaps == 0  # an outage is not a gap
    assert "kept running (489 samples missed while away)" in view.back_note

    # a new run: its seq starts again (and it has a new session id): one restart
    feed.on_alive(False)
    feed.on_alive(True)
    feed.on_state(state(1))
    feed.on_peers(frozenset({"bb"}))
    view = feed.snapshot()
    assert view.restarts == 1 and "restarted (seq went back from 500 to 1)" in view.back_note
    assert "controller back since" in text_of(view, clock.t)

    # a new run first seen after its seq passed the old one: the session id tells
    feed.on_alive(False)
    feed.on_alive(True)
    feed.on_state(state(900))
    assert "kept running" in feed.snapshot().back_note
    feed.on_peers(frozenset({"cc"}))
    view = feed.snapshot()
    assert view.restarts == 2 and view.back_note == "restarted (a new Zenoh session)"
    feed.on_state(state(1))  # seq back without the token going away (a second controller?)
    assert feed.snapshot().restarts == 3


def test_feed_counts_bad_payloads_and_survives_odd_fields():
    clock = Clock()
    feed = make_feed(clock)
    feed.on_state(b"not json")
    feed.on_state(b'{"v": 1}')  # no seq
    feed.on_status(b"[1, 2]")
    feed.on_state(state(1, q_meas=None, spool=["x", 0.1], force=[1e999, 1.0], mode="idle"))
    view = feed.snapshot()
    assert view.bad_payloads == 3 and "status" in view.last_bad
    assert view.state is not None and view.state.q_meas == (None, None)
    text = text_of(view, clock.t)
    assert "IDLE" in text and "no sample" in text and "3 payloads" in text


# --- against a controller ------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_monitor_waits_sees_a_controller_and_follows_its_restart(config):
    endpoint = free_loopback_endpoint()
    feed = MonitorFeed("tvc", endpoint)
    limits = Limits.from_config(config)
    # the monitor first: nothing to connect to yet, it waits
    with open_link(endpoint, feed, rig_id="tvc") as link:
        link.poll_connected()
        assert "waiting for a controller" in text_of(feed.snapshot(), time.monotonic())
        first = Rig(config, endpoint)
        try:
            wait_for(link, lambda v: v.state and v.status and v.alive and v.samples > 50, 10.0)
            link.poll_connected()
            view = feed.snapshot()
            text = text_of(view, time.monotonic(), limits)
            assert view.connected and view.state is not None
            assert view.state.mode.upper() in text and "attitude" in text
            assert "waiting" not in text and "stale" not in text
            assert view.restarts == 0  # (seq gaps may be: telemetry drops when busy)
        finally:
            first.close()
        wait_for(link, lambda v: v.alive is False, 5.0)
        assert "controller gone since" in text_of(feed.snapshot(), time.monotonic(), limits)

        second = Rig(config, endpoint)  # the same port: zenoh's retry finds it again
        try:
            wait_for(link, lambda v: v.alive and v.restarts == 1, 10.0)
            text = text_of(feed.snapshot(), time.monotonic(), limits)
            assert "controller back since" in text and "restarted" in text
        finally:
            second.close()


def run_rigctl(*args: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "120"}
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env,
    )  # fmt: skip


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_monitor_once_prints_a_frame(rig):
    _, endpoint = rig
    common = ("monitor", "--once", "--zenoh-connect", endpoint, "--timeout", "10")
    frame = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", *common],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "COLUMNS": "120"},
    )  # fmt: skip
    as_json = run_rigctl(*common, "--json")
    out, err = frame.communicate(timeout=20)
    assert frame.returncode == 0, err
    assert "\x1b[" not in out  # a pipe gets no escape codes
    assert "rigctl monitor rig tvc" in out and "attitude" in out and "actuators" in out
    assert any(mode in out for mode in ("INIT", "IDLE", "ARMED"))
    assert as_json.returncode == 0, as_json.stderr
    body = json.loads(as_json.stdout)
    assert body["state"]["mode"] in ("init", "idle", "armed") and body["link"]["alive"]
    assert body["status"]["rig_id"] == "tvc"


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_monitor_once_without_a_controller_exits_3():
    result = run_rigctl(
        "monitor", "--once", "--zenoh-connect", free_loopback_endpoint(), "--timeout", "0.5"
    )
    assert result.returncode == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rigctl: monitor: no controller at tcp/")
    assert "Traceback" not in result.stderr


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_monitor_once_with_another_rig_id_says_so(rig, capsys):
    _, endpoint = rig
    args = ["monitor", "--once", "--zenoh-connect", endpoint, "--rig-id", "other"]
    assert main([*args, "--timeout", "1"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no controller with rig id 'other'" in err[0], err


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--rig-id", "a/b"], "--rig-id"),
        (["--zenoh-connect", "nonsense"], "cannot open a Zenoh session to nonsense"),
        (["--user", "viewer"], "a user needs a password"),
    ],
)
def test_monitor_bad_arguments_are_one_line_and_exit_2(args, words, capsys):
    assert main(["monitor", "--once", "--timeout", "0.2", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rigctl: ") and words in err[0]


def test_monitor_bad_interval_and_config(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        main(["monitor", "--interval", "0"])
    assert exit_.value.code == 2 and "--interval" in capsys.readouterr().err
    # as every command with --config: rigctl's report of an invalid config, exit 1
    assert main(["monitor", "--once", "--config", str(tmp_path / "missing.toml")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigctl: invalid configuration") and "No such file" in err


def test_view_json_is_one_line():
    clock = Clock()
    feed = make_feed(clock)
    feed.on_state(state(7))
    line = view_json(feed.snapshot(), clock.t)
    body = json.loads(line)
    assert "\n" not in line and body["state"]["seq"] == 7 and body["status"] is None


# --- tools/subscriber.py ---------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.loop_free
def test_example_subscriber_prints_state_lines(rig):
    _, endpoint = rig
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "tools" / "subscriber.py"), endpoint, "20"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = _read_line(process, 10.0)
    finally:
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=10)
    assert line.startswith("t ") and " s " in line and "alpha" in line and "beta" in line
    assert any(mode in line for mode in ("init", "idle", "armed")), line
    assert process.returncode == 0 and "Traceback" not in err, err


@pytest.mark.realtime
@pytest.mark.loop_free
def test_example_subscriber_bad_argument():
    result = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "subscriber.py"), ENDPOINT, "zero"],
        capture_output=True, text=True, timeout=20,
    )  # fmt: skip
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "EVERY" in result.stderr.strip().splitlines()[-1]


def _read_line(process: subprocess.Popen, timeout_s: float) -> str:
    box: list[str] = []
    reader = threading.Thread(target=lambda: box.append(process.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    assert box and box[0], "the subscriber printed nothing"
    return box[0]
