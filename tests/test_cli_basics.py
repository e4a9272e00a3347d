"""`rigctl`'s basics as a script sees them: --version, bad values refused in one line,
a lockstep run's output to a file (a line per status, no carriage return, the summary
whole), the exit status after a run that ended in a latched fault, and a client
whose reader went away."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version

import pytest

from rig.shipped import SCENARIOS

# every test here runs on the wall clock (a process), and none runs a control loop on it
# (lockstep runs and refusals): it may run beside one (tests/conftest.py)
pytestmark = [pytest.mark.realtime, pytest.mark.loop_free]

RIGCTL = [sys.executable, "-m", "rig.cli"]


def rigctl(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*RIGCTL, *args], capture_output=True, text=True, timeout=timeout)


def test_version():
    done = rigctl("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"rigctl {version('rig')}"


def test_a_duration_that_is_not_above_zero_is_refused_in_one_line():
    for bad in ("-1", "0", "nan", "soon"):
        done = rigctl("run", "--sim", "--lockstep", "--duration", bad)
        assert done.returncode == 2, bad
        last = done.stderr.strip().splitlines()[-1]
        assert last.startswith("rigctl run: error: argument --duration: "), last
        assert "Traceback" not in done.stderr


def test_lockstep_output_to_a_file_is_a_line_per_status_and_the_summary_whole(tmp_path):
    out = tmp_path / "run.txt"
    with out.open("w") as file:
        code = subprocess.run(
            [*RIGCTL, "run", "--sim", "--lockstep", "--duration", "1.2"],
            stdout=file,
            stderr=subprocess.STDOUT,
            timeout=300,
        ).returncode
    text = out.read_text()
    assert code == 0, text
    assert "\r" not in text
    lines = text.splitlines()
    assert [line.split()[:3] for line in lines if line.startswith(" t ")] == [
        ["t", "0.50", "s"],
        ["t", "1.00", "s"],
    ]
    assert any(line.startswith("run: 1200 cycles, 1.20 s, final mode running") for line in lines)
    assert lines[-1].startswith("lockstep: 1.20 s simulated in ")


def test_a_run_that_ends_in_a_fault_exits_1_and_says_so_last():
    """config/scenarios/pressure_faults.toml: PRESSURE_TIMEOUT at 2.016 s latches; the
    run goes on to its end in FAULT."""
    scenario = SCENARIOS / "pressure_faults.toml"
    done = rigctl("run", "--sim", "--lockstep", "--duration", "2.5", "--scenario", str(scenario))
    assert done.returncode == 1, done.stdout[-2000:] + done.stderr[-2000:]
    last = done.stdout.strip().splitlines()[-1]
    assert last == "run ended in fault (exit 1): 1 fault latched, listed above", last
    assert "fault: PRESSURE_TIMEOUT: VALVE_PRESSURE_1: no valid frame" in done.stdout


def test_a_closed_pipe_ends_a_client_quietly():
    """`rigctl status --watch | head`: the reader goes away; the client ends with exit 0
    and nothing on stderr, as a filter does (it said `I/O error: Broken pipe`, exit 1)."""
    import subprocess
    import sys

    code = (
        "import sys, argparse\n"
        "from rig.cli.client import guard_failures\n"
        "def handler(args):\n"
        "    while True:\n"
        "        print('status line', flush=True)\n"
        "args = argparse.Namespace(command='status', client_defaults_applied=True)\n"
        "sys.exit(guard_failures(handler)(args))\n"
    )
    shell = f'{sys.executable} -c "{code}" | head -1'
    done = subprocess.run(
        ["bash", "-o", "pipefail", "-c", shell], capture_output=True, text=True, timeout=60
    )
    assert done.stdout == "status line\n"
    assert done.stderr == ""
    assert done.returncode == 0


def test_a_closed_pipe_ends_any_command_quietly():
    """`rigctl can-info | head -1` through the installed script (entry point rig.rigctl):
    exit 0 and nothing on stderr (it was a BrokenPipeError traceback)."""
    import subprocess
    import sys
    from pathlib import Path

    rigctl = Path(sys.executable).parent / "rigctl"
    assert rigctl.exists(), f"{rigctl}: the test runs in the venv rigctl is installed in"
    done = subprocess.run(
        ["bash", "-o", "pipefail", "-c", f"{rigctl} can-info | head -1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.stdout.startswith("| node |"), done.stdout
    assert done.stderr == "", done.stderr
    assert done.returncode == 0


def test_a_client_command_imports_nothing_heavy():
    """`rigctl status` (here against a port where no controller listens, so it ends on
    its own --timeout) imports no controller module and none of numpy, scipy,
    filterpy, numba, ruckig, matplotlib, rich, cantools or python-can: together they
    cost 1-2 s of start-up (issue 13 measured 1.5-2.9 s per client command), which a
    client must not pay. Read from the interpreter's own import log (-X importtime)."""
    import subprocess
    import sys

    from rig.zenoh_session import free_loopback_endpoint

    command = [sys.executable, "-X", "importtime", "-m", "rig.cli", "status"]
    command += ["--zenoh-connect", free_loopback_endpoint(), "--timeout", "0.3"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr[-2000:]  # no controller: as documented
    imported = {
        line.rsplit("|", 1)[1].strip()
        for line in done.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }
    assert "zenoh" in {name.split(".")[0] for name in imported}, "the log was not read"
    heavy = {"controller", "numpy", "scipy", "filterpy", "numba", "ruckig", "matplotlib"}
    heavy |= {"rich", "cantools", "can"}
    found = sorted(name for name in imported if name.split(".")[0] in heavy)
    assert not found, f"imported by rigctl status: {found[:20]}"


def _imported(argv: list[str]) -> set[str]:
    """The modules a fresh interpreter running `argv` (after python -X importtime)
    imports, read from its import log."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-X", "importtime", *argv], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return {
        line.rsplit("|", 1)[1].strip()
        for line in done.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }


def test_a_command_imports_no_other_commands_module():
    """`rigctl sim` (the simulator every `rigctl run --sim` starts) builds only its own
    module's parser: none of the other command modules, nor the client package, is
    imported (they cost ~0.07 s of CPU to import and build)."""
    from rig.cli import COMMAND_MODULES

    imported = _imported(["-m", "rig.cli", "sim", "--help"])
    assert "rig.cli.usage" in imported, "the log was not read"
    others = {f"rig.cli.{module}" for module, _ in COMMAND_MODULES} - {"rig.cli.sim_command"}
    found = sorted(name for name in imported if name in others or name.startswith("rig.cli.client"))
    assert not found, f"imported by rigctl sim: {found}"


def test_the_checkers_process_loads_no_can_protocol_and_no_numba():
    """What the program checker's spawned process imports to check programs (its module,
    controller.program_checker) holds no CAN protocol (rig.protocol, cantools,
    python-can: ~0.15 s of its start-up) and no numba: it never touches a frame nor
    compiled code."""
    imported = _imported(["-c", "import controller.program_checker"])
    assert "controller.trajectory" in imported, "the log was not read"
    heavy = {"cantools", "can", "numba", "llvmlite"}
    found = sorted(n for n in imported if n.split(".")[0] in heavy or n.startswith("rig.protocol"))
    assert not found, f"imported by the checker's process: {found[:20]}"
