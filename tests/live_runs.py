"""The live tests' ground: `rigctl run --sim` for a test that talks to it over Zenoh
(`start`, `stop`, `running`: on an endpoint, with a configuration and a folder for its
flight records, ended after the test by SIGTERM, SIGKILL if it is not gone within 30 s),
and how a live run's figures are held to lockstep's (`fr_differences`,
`close_in_one_of_two`). The live tests of `rigctl fr`, `rigctl acceptance`, `rigctl
triangle` and `rigctl hold` run against it.

One of two: on this shared host a stall of the hypervisor within a measuring window
moves a live figure now and then (seen: a 0.5 mrad point at 10 Hz by 0.6 dB under three
helpers' load, by 0.94 dB in a full .ci/run, 2026-12-18), so a live run whose figures
are not close is run once more, against a controller of its own; a difference of the
code's fails both runs."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


def start(endpoint: str, config: Path, flight_dir: Path) -> subprocess.Popen:
    """The controller against the simulator, no demo, listening on `endpoint`."""
    return subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", "--sim", "--no-demo", "--zenoh-listen",
         endpoint, "--config", str(config), "--flight-dir", str(flight_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def stop(process: subprocess.Popen) -> str:
    """Ends the controller; the tail of its output (for a failure's message)."""
    process.terminate()
    try:
        out, err = process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return f"controller stdout:\n{out[-1500:]}\ncontroller stderr:\n{err[-1500:]}"


@contextlib.contextmanager
def running(endpoint: str, config: Path, flight_dir: Path) -> Iterator[subprocess.Popen]:
    """`start`, then `stop` on the way out, however the test leaves."""
    process = start(endpoint, config, flight_dir)
    try:
        yield process
    finally:
        stop(process)


def fr_differences(lockstep: list[dict], live: list[dict]) -> list[str]:
    """Where live frequency-response points are not within 0.5 dB and 4 deg of the
    lockstep ones (the points pair up: the same amplitude and frequency)."""
    found = []
    for a, b in zip(lockstep, live, strict=True):
        point = ("amplitude_mrad", "frequency_hz")
        assert [a[k] for k in point] == [b[k] for k in point]
        if abs(b["gain_db"] - a["gain_db"]) > 0.5 or abs(b["phase_deg"] - a["phase_deg"]) > 4.0:
            found.append(f"lockstep {a}, live {b}")
    return found


def close_in_one_of_two(differences_of_run: Callable[[int], list[str]]) -> int:
    """Passes when the first run (`differences_of_run(0)`) or, failing it, a second
    (`differences_of_run(1)`) is close to lockstep, and says which (0 or 1); else fails
    naming both runs' differences (the module docstring: why two)."""
    found = []
    for attempt in range(2):
        differences = differences_of_run(attempt)
        if not differences:
            return attempt
        found += [f"run {attempt + 1}: {d}" for d in differences]
    pytest.fail("live against lockstep, twice:\n" + "\n".join(found))
