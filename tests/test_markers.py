"""The rule that sorts the tests (tests/conftest.py) holds: a test that runs on the wall
clock or a closed loop without saying so fails, and so does a marker that says more than
the test does. Shown on a small suite run by a child pytest whose conftest is ours."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest

# the check runs a child pytest: a process, but no real-time control loop
pytestmark = [pytest.mark.realtime, pytest.mark.loop_free]

ROOT = Path(__file__).resolve().parent.parent

SUITE = '''
import socket
import time

import pytest

from plant_sim.endpoints import LockstepPlant
from plant_sim.scenario import NO_FAULTS
from plant_sim.simulator import Simulator


def _closed_loop(config):
    LockstepPlant(Simulator(config, NO_FAULTS, compiled=False), "markers-check").close()


@pytest.fixture(scope="module")
def sleeper():
    time.sleep(0)


@pytest.fixture(scope="session")
def session_sleeper():
    time.sleep(0)


def test_pure():
    assert 1 + 1 == 2


def test_sleeps_unmarked():
    time.sleep(0)


@pytest.mark.realtime
def test_sleeps_marked():
    time.sleep(0)


def test_binds_a_socket_unmarked():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))


def test_starts_a_process_unmarked():
    import subprocess

    subprocess.run(["true"], check=True)


def test_first_user_of_a_sleeping_fixture(sleeper):
    pass


def test_second_user_of_a_sleeping_fixture(sleeper):
    """The fixture was set up for the test before: its door still counts here."""


def test_first_user_of_a_sleeping_session_fixture(session_sleeper):
    pass


def test_second_user_of_a_sleeping_session_fixture(session_sleeper):
    pass


@pytest.mark.realtime
def test_marked_realtime_but_on_no_clock():
    pass


def test_closed_loop_unmarked(config):
    _closed_loop(config)


@pytest.mark.lockstep
def test_closed_loop_marked(config):
    _closed_loop(config)


@pytest.mark.lockstep
def test_marked_lockstep_but_no_loop():
    pass


@pytest.mark.loop_free
def test_marked_loop_free_but_not_realtime():
    pass


def test_failing_is_judged_by_its_failure():
    time.sleep(0)
    raise AssertionError("its own failure")
'''

EXPECTED = {  # None: passes; else what its failure says
    "test_pure": None,
    "test_sleeps_unmarked": "it runs on the wall clock (sleep) but is not marked realtime",
    "test_sleeps_marked": None,
    "test_binds_a_socket_unmarked": "it runs on the wall clock (socket) but is not marked realtime",
    "test_starts_a_process_unmarked": "it runs on the wall clock (process) but is not marked realtime",
    "test_first_user_of_a_sleeping_fixture": "it runs on the wall clock (sleep) but is not marked realtime",
    "test_second_user_of_a_sleeping_fixture": "it runs on the wall clock (sleep) but is not marked realtime",
    "test_first_user_of_a_sleeping_session_fixture": "it runs on the wall clock (sleep) but is not marked realtime",
    "test_second_user_of_a_sleeping_session_fixture": "it runs on the wall clock (sleep) but is not marked realtime",
    "test_marked_realtime_but_on_no_clock": "it is marked realtime but opens none of the wall clock's doors",
    "test_closed_loop_unmarked": "it runs a closed loop (a lockstep plant) but is not marked lockstep",
    "test_closed_loop_marked": None,
    "test_marked_lockstep_but_no_loop": "it is marked lockstep but runs no closed loop (no lockstep plant)",
    "test_marked_loop_free_but_not_realtime": "it is marked loop_free, which only a realtime test is",
    "test_failing_is_judged_by_its_failure": "AssertionError: its own failure",
}


def test_the_rule_fails_every_test_whose_markers_do_not_say_what_it_does(tmp_path):
    """Each kind of mistake fails with a line naming it; marked tests and pure ones pass;
    a test that fails on its own is reported by its own failure."""
    (tmp_path / "conftest.py").write_text("from tests.conftest import *  # noqa: F403\n")
    (tmp_path / "test_suite.py").write_text(SUITE)
    report = tmp_path / "report.xml"
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-c", str(ROOT / "pyproject.toml"), f"--confcutdir={tmp_path}",
         "-p", "no:cacheprovider", "-n", "0", "-q", f"--junitxml={report}",
         str(tmp_path / "test_suite.py")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert report.is_file(), done.stdout + done.stderr
    outcomes = {}
    for case in ElementTree.parse(report).iter("testcase"):
        failure = case.find("failure")
        outcomes[case.get("name")] = None if failure is None else failure.get("message")
    assert outcomes.keys() == EXPECTED.keys(), done.stdout
    for name, why in EXPECTED.items():
        got = outcomes[name]
        assert (got is None) if why is None else (got is not None and why in got), (name, got)
