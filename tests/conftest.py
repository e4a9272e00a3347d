"""Shared fixtures, and the rule that sorts the tests into unit, lockstep and real time.

Three kinds of test, told apart by markers (registered in pyproject.toml):

- `realtime`: the test runs on the wall clock, so its outcome can depend on timing. It
  starts a process (`rigctl run --sim`, `rigctl sim`, `rigctl record`, even `rigctl
  --help`: a child runs outside the test's control and is waited for with a wall-clock
  timeout), binds or connects a network socket (socketcand, a loopback link), opens a
  Zenoh session, or sleeps.
- `lockstep`: a closed loop in simulated time: the controller against the plant
  simulator over the lockstep plant (`plant_sim.endpoints.LockstepPlant`, which the
  `Lockstep` harness and `run_lockstep` open). Seeded and exact, like a unit test.
- unit: the rest (no marker): one block in-process, no clock.

`python3 -m pytest -m "not realtime"` runs the deterministic suite alone (unit and
lockstep); `-m realtime` the wall-clock tests; `-m lockstep` the closed loops.

The rule is checked, not listed, so a new test cannot be forgotten. While a test runs
(its setup, with the fixtures it uses even when they were set up for an earlier test,
and its call), the hooks below watch the doors the wall clock comes in by, on the main
thread: a process started (`subprocess.Popen`, `os.fork`, `os.posix_spawn` audit
events; `multiprocessing` processes), a socket bound or connected (`socket.bind`,
`socket.connect` audit events), a Zenoh session opened (`zenoh.open`) and a sleep
(`time.sleep`); and the door of a closed loop: a `LockstepPlant` made. Then:

- a test that opened a wall-clock door and is not marked `realtime` fails;
- a test that made a lockstep plant and is marked neither `lockstep` nor `realtime` fails;
- a test marked `lockstep` that made no lockstep plant, or marked `realtime` that opened
  no wall-clock door, fails too: the markers say what a test does, no more.

Only passing tests are judged (a failure or a skip says enough). The watchers count and
call through: behaviour is unchanged.

The rule errs toward the wall clock: a test that only starts a process whose answer does
not depend on time (a help text, `git grep`, a wheel build, seeded lockstep cells in
worker processes) is `realtime` too, left out of the deterministic suite rather than
sorted by a list of commands.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import multiprocessing.process
import os
import random
import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

# Bytecode is cached, whatever the environment says: the suite starts some 150
# interpreters (`rigctl` runs, simulators, the workers), and where PYTHONDONTWRITEBYTECODE
# is set (as on this project's CI host) each of them compiled every module of rig/,
# controller/ and plant_sim/ from source again, ~0.3 s a start, and every test worker
# rewrote every test module's asserts again (~4 s of a collection's 10-19 s).
# __pycache__/ is in .gitignore. Set here, before the workers and the tests' processes
# start, which inherit it.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

# (imported after it: they obey it)
import pytest  # noqa: E402
import zenoh  # noqa: E402

from plant_sim.endpoints import LockstepPlant  # noqa: E402
from rig.config import RigConfig, load_config  # noqa: E402
from rig.kinematics import in_workspace  # noqa: E402
from rig.model import RigModel  # noqa: E402

# --- the doors (see the module docstring) ----------------------------------------------

WALL_CLOCK_DOORS = frozenset({"process", "socket", "zenoh", "sleep"})
LOCKSTEP_DOOR = "lockstep plant"
_AUDITED = {
    "subprocess.Popen": "process",
    "os.fork": "process",
    "os.posix_spawn": "process",
    "socket.bind": "socket",
    "socket.connect": "socket",
}
_MAIN_THREAD = threading.main_thread().ident
# times each door was opened on the main thread; a test's doors are those whose count
# grew while it ran (helper threads left by earlier tests do not count against later ones)
_opened: collections.Counter[str] = collections.Counter()


def _open(door: str) -> None:
    if threading.get_ident() == _MAIN_THREAD:
        _opened[door] += 1


def _audit(event: str, args: tuple) -> None:
    door = _AUDITED.get(event)
    if door is not None:
        _open(door)


def _watched(door: str, function: Callable) -> Callable:
    @functools.wraps(function)
    def watched(*args: Any, **kwargs: Any) -> Any:
        _open(door)
        return function(*args, **kwargs)

    return watched


# audit hooks see the C-level calls, whoever makes them; the rest is wrapped where
# it is looked up (before the test modules import anything that binds `time.sleep`)
sys.addaudithook(_audit)
time.sleep = _watched("sleep", time.sleep)
multiprocessing.process.BaseProcess.start = _watched(
    "process", multiprocessing.process.BaseProcess.start
)
zenoh.open = _watched("zenoh", zenoh.open)
LockstepPlant.__init__ = _watched(LOCKSTEP_DOOR, LockstepPlant.__init__)

_since_setup = pytest.StashKey[collections.Counter[str]]()


def _grown(before: collections.Counter[str]) -> frozenset[str]:
    return frozenset(door for door, n in _opened.items() if n > before[door])


def _verdict(item: pytest.Item, doors: frozenset[str]) -> str | None:
    """Why the test's markers do not say what it did (None: they do)."""
    marked = {mark.name for mark in item.iter_markers()}
    wall = sorted(doors & WALL_CLOCK_DOORS)
    lockstep = LOCKSTEP_DOOR in doors
    if wall and "realtime" not in marked:
        return f"it runs on the wall clock ({', '.join(wall)}) but is not marked realtime"
    if lockstep and not marked & {"lockstep", "realtime"}:
        return "it runs a closed loop (a lockstep plant) but is not marked lockstep"
    if "lockstep" in marked and not lockstep:
        return "it is marked lockstep but runs no closed loop (no lockstep plant)"
    if "realtime" in marked and not wall:
        return "it is marked realtime but opens none of the wall clock's doors"
    if "loop_free" in marked and "realtime" not in marked:
        return "it is marked loop_free, which only a realtime test is"
    return None


class _KindCheck:
    """The hooks that judge each test. A plugin of its own, registered below: a
    conftest's hooks are asked only about its folder's nodes, so they would miss the
    setup of a session-scoped fixture (whose node is the session)."""

    def __init__(self) -> None:
        self.fixture_doors: dict[Any, frozenset[str]] = {}

    @pytest.hookimpl(wrapper=True)
    def pytest_fixture_setup(self, fixturedef: Any, request: pytest.FixtureRequest) -> Any:
        """Notes the doors a fixture opens, for every test that uses it (a run of wider
        scope is set up once, for the first of its tests)."""
        before = _opened.copy()
        try:
            return (yield)
        finally:
            if doors := _grown(before):
                self.fixture_doors[fixturedef] = self.fixture_doors.get(fixturedef, doors) | doors

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_setup(self, item: pytest.Item) -> Any:
        item.stash[_since_setup] = _opened.copy()
        return (yield)

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_call(self, item: pytest.Item) -> Any:
        """Judges a passing test's markers by the doors it opened (the module docstring)."""
        result = yield
        doors = _grown(item.stash[_since_setup]).union(*self._doors_of_fixtures(item))
        why = _verdict(item, doors)
        if why is not None:
            pytest.fail(f"{item.nodeid}: {why} (the rule: tests/conftest.py)", pytrace=False)
        return result

    def _doors_of_fixtures(self, item: pytest.Item) -> Iterable[frozenset[str]]:
        info = getattr(item, "_fixtureinfo", None)
        for defs in info.name2fixturedefs.values() if info is not None else ():
            for fixturedef in defs:
                yield self.fixture_doors.get(fixturedef, frozenset())


def pytest_configure(config: pytest.Config) -> None:
    config.pluginmanager.register(_KindCheck(), "rig-test-kinds")


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """`-n auto` (pyproject's addopts): one worker more than the CPUs this process may
    run on. The serial group's worker (below) spends much of its time waiting on the
    wall clock (a controller starting, a simulator serving, a run of fixed length); with
    a worker per CPU, a CPU then sat idle. Measured on the 2-core host, alone, one run
    after the other (2026-12-18): 228 s of pytest with two workers, 207 s with three.
    PYTEST_XDIST_AUTO_NUM_WORKERS, where set, still decides (xdist's own reading of it)."""
    if "PYTEST_XDIST_AUTO_NUM_WORKERS" in os.environ:
        return None
    return len(os.sched_getaffinity(0)) + 1


BESIDE_NICENESS = 5
"""The niceness a worker runs a test at (and every process that test starts) when the
test is not of the serial group. The serial group is the suite's longest path: its
real-time runs' start-ups, simulators and clients run at normal priority, and the tests
beside it take the CPU it leaves (at 5, about a quarter of a contended CPU; the loops
themselves are at SCHED_FIFO either way). Under xdist only (with `-n 0` nothing runs
beside). `.ci/run` on fresh clones, alone on the 2-core host, alternated (2026-12-18):
182-184 s of pytest without, 174-175 s with."""


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    """Each test at its niceness (`BESIDE_NICENESS`): 0 for the serial group's tests. A
    worker that may not lower its niceness again (not root, no CAP_SYS_NICE) stays at
    whatever it has: its tests then share the CPU evenly, as without this."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return
    serial = any(mark.args == ("realtime",) for mark in item.iter_markers("xdist_group"))
    wanted = 0 if serial else BESIDE_NICENESS
    if os.getpriority(os.PRIO_PROCESS, 0) != wanted:
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, wanted)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Which tests share a pytest-xdist worker (`--dist loadgroup`, pyproject's addopts);
    found from the markers and fixtures, not listed, so a new test cannot be forgotten.

    - Every `realtime` test runs in one worker, one after another: two real-time runs at
      once pin both their loops to the same CPU at SCHED_FIFO and make each other miss
      deadlines (and their simulators fight for the other CPU); beside a unit or lockstep
      test, which runs at normal priority, the loop preempts it. A `realtime` test marked
      `loop_free` too (processes that compile, build, or run lockstep cases: no control
      loop on the wall clock) may run beside them, as a unit test does.
    - The tests that share a module-scoped fixture run in one worker: spread over two,
      each worker set the fixture up again (the corners' 60 s twice, once).
    - Every other test goes to whichever worker is free.
    """
    for item in items:
        marked = {mark.name for mark in item.iter_markers()}
        if "realtime" in marked and "loop_free" not in marked:
            item.add_marker(pytest.mark.xdist_group("realtime"))
            continue
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        shared = any(
            fixturedef.scope == "module"
            for name in info.names_closure
            for fixturedef in info.name2fixturedefs.get(name, ())
        )
        if shared:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


# --- fixtures ----------------------------------------------------------------------------

# the fault tests' bench and the runs that tests of several files share
pytest_plugins = ("tests.fault_bench",)


@pytest.fixture(scope="session")
def config() -> RigConfig:
    return load_config()


@pytest.fixture(scope="session")
def model(config: RigConfig) -> RigModel:
    return RigModel.from_config(config)


def random_workspace_states(
    model: RigModel, count: int, seed: int, rate_rad_s: float = 3.0
) -> list[tuple[float, float, float, float]]:
    """Seeded random (alpha, beta, alpha_dot, beta_dot) with both strokes inside limits."""
    rng = random.Random(seed)
    states = []
    while len(states) < count:
        alpha, beta = rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7)
        if in_workspace(model, alpha, beta):
            states.append(
                (
                    alpha,
                    beta,
                    rng.uniform(-rate_rad_s, rate_rad_s),
                    rng.uniform(-rate_rad_s, rate_rad_s),
                )
            )
    return states
