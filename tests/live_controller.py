"""`rigctl run --sim` for a test that talks to it over Zenoh: started on an endpoint with
a configuration and a folder for its flight records, and ended after the test
(SIGTERM, SIGKILL if it is not gone within 30 s). The live tests of `rigctl fr`,
`rigctl acceptance`, `rigctl triangle` and `rigctl hold` run against it."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path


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
