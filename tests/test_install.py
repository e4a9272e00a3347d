"""A real install: the wheel `pip install .` builds, installed into a fresh virtualenv
(not editable), runs from a folder that is not the clone.

The wheel is built from a copy of the clone's files (git's list: tracked and not
ignored), so that setuptools' build/ and egg-info never land in the clone. The new
environment gets this environment's site-packages as a path (a .pth line) for the
dependencies, not its .pth files: the editable `rig` stays out, and the tests check
that the `rig` imported is the installed one. Never skipped: a wheel that does not
build (setuptools comes from the package index, as for `pip install .`) fails here.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from rig import shipped
from rig.zenoh_session import free_loopback_endpoint

pytestmark = pytest.mark.realtime  # every test here runs on the wall clock (tests/conftest.py)

ROOT = Path(__file__).resolve().parent.parent
CODE = ("rig", "controller", "plant_sim")  # the packages' folders in the clone


@dataclass(frozen=True)
class Installed:
    wheel: Path
    python: Path
    rigctl: Path
    site_packages: Path
    workdir: Path  # an empty folder outside the clone, the commands' working directory
    env: dict[str, str]

    def run(self, *argv: str | Path, timeout_s: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(a) for a in argv],
            cwd=self.workdir, env=self.env, capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip


def _clone_files(*, untracked: bool) -> list[str]:
    """The clone's files by git: the tracked ones, and with `untracked` those not yet
    added that are not ignored either (what a build of this working tree would see)."""
    others = ["--others", "--exclude-standard"] if untracked else []
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", *others],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert listed.returncode == 0, f"git ls-files in {ROOT} failed: {listed.stderr}"
    return [name for name in listed.stdout.split("\0") if name and (ROOT / name).is_file()]


def _failed(what: str, done: subprocess.CompletedProcess) -> str:
    return f"{what} failed (exit {done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    base = tmp_path_factory.mktemp("install")
    source = base / "source"
    for name in _clone_files(untracked=True):
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, source / name)
    outside = ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")  # nothing of this environment's
    env = {k: v for k, v in os.environ.items() if k not in outside}
    dist = base / "dist"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, source],
        cwd=base, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert built.returncode == 0, _failed(
        "building the wheel (pip's isolated build takes setuptools>=68 and wheel from the"
        " package index)",
        built,
    )
    (wheel,) = dist.glob("rig-*.whl")

    prefix = base / "venv"
    venv.EnvBuilder(with_pip=False).create(prefix)
    python = prefix / "bin" / "python"
    site_packages = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True, text=True, check=True, env=env,
        ).stdout.strip()
    )  # fmt: skip
    # this environment's dependencies (and pip) as plain paths, after the new
    # environment's own site-packages: .pth files there (the editable rig's) are not run
    ours = dict.fromkeys(sysconfig.get_paths()[key] for key in ("purelib", "platlib"))
    (site_packages / "_test_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    # --ignore-installed: the editable rig's metadata is on that path too
    done = subprocess.run(
        [python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed",
         wheel],
        cwd=base, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, _failed(f"installing {wheel.name}", done)
    workdir = base / "work"
    workdir.mkdir()
    return Installed(wheel, python, prefix / "bin" / "rigctl", site_packages, workdir, env)


def test_the_wheel_holds_every_module_and_the_shipped_files(installed):
    """Every tracked .py file of rig/, controller/, plant_sim/ and every tracked file of
    config/ is in the wheel, config/'s as rig/_data/ (pyproject.toml names the packages
    and the data files: one left off shows here)."""
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    assert shipped.FOLDER.is_relative_to(ROOT), f"these tests' rig is not {ROOT}'s (editable)"
    folder = shipped.FOLDER.relative_to(ROOT).as_posix()  # config: the package-dir mapping
    files = _clone_files(untracked=False)
    modules = {n for n in files if n.endswith(".py") and n.split("/", 1)[0] in CODE}
    data = {
        "rig/_data/" + n.removeprefix(f"{folder}/") for n in files if n.startswith(f"{folder}/")
    }
    assert {
        "rig/_data/rig.toml", "rig/_data/rig.dbc", "rig/_data/scenarios/mismatch.toml",
        "rig/_data/characterise_saturation.toml",
    } <= data  # fmt: skip
    missing = (modules | data) - names
    assert not missing, f"not in {installed.wheel.name}: {sorted(missing)}"


def test_the_installed_rig_is_the_wheels_and_reads_its_own_files(installed):
    """`import rig.protocol` (which loads the DBC) works outside the clone, and rig, its
    DBC and its default configuration are the new environment's, not the clone's."""
    probe = (
        "import json, rig, rig.protocol, rig.config, rig.shipped as s;"
        "print(json.dumps([rig.__file__, str(rig.protocol.DBC_PATH),"
        " str(rig.config.DEFAULT_CONFIG_PATH), sorted(p.name for p in s.SCENARIOS.glob('*.toml'))]))"
    )
    done = installed.run(installed.python, "-c", probe)
    assert done.returncode == 0, _failed("python -c 'import rig.protocol'", done)
    module, dbc, config, scenarios = json.loads(done.stdout)
    packaged = installed.site_packages / "rig"
    assert Path(module) == packaged / "__init__.py", f"rig imported from {module}"
    assert Path(dbc) == packaged / "_data" / "rig.dbc"
    assert Path(config) == packaged / "_data" / "rig.toml"
    assert scenarios == sorted(p.name for p in shipped.SCENARIOS.glob("*.toml"))  # the clone's


def test_check_config_without_a_config_checks_the_packaged_default(installed):
    done = installed.run(installed.rigctl, "check-config")
    assert done.returncode == 0, _failed("rigctl check-config", done)
    packaged = installed.site_packages / "rig" / "_data" / "rig.toml"
    assert done.stdout.startswith(f"{packaged}: OK\n"), done.stdout


def test_paper_writes_what_it_says(installed):
    out = installed.workdir / "paper"
    done = installed.run(installed.rigctl, "paper", "--out", out)
    assert done.returncode == 0, _failed("rigctl paper --out DIR", done)
    written = re.search(rf"^wrote {re.escape(str(out))}/: (.+)$", done.stdout, re.M)
    assert written, done.stdout
    names = written[1].split(", ")
    assert {"sim1.csv", "sim2.csv", "summary.json"} <= set(names)
    assert any(name.endswith(".png") for name in names), names
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    assert all((out / name).stat().st_size > 0 for name in names)
    assert "simulation1" in json.loads((out / "summary.json").read_text())


def test_run_sim_runs_the_simulator_on_the_packaged_files(installed):
    """The simulator child gets `--config` the packaged rig.toml's path; a 2 s run on
    the wall clock ends with its summary (the plant's numba compile is in the time)."""
    done = installed.run(
        installed.rigctl, "run", "--sim", "--duration", "2",
        "--zenoh-listen", free_loopback_endpoint(), timeout_s=180,
    )  # fmt: skip
    # 1: the run ended with a fault latched (a stall of this host can latch one with the
    # shipped limits: tests/host_tolerant.py), said in the summary
    assert done.returncode == (1 if "\nrun ended in " in done.stdout else 0), _failed(
        "rigctl run --sim --duration 2", done
    )
    assert "plant simulator listening on 127.0.0.1:" in done.stdout, done.stdout
    assert re.search(r"^run: \d+ cycles, ", done.stdout, re.M), done.stdout
    assert "timing: " in done.stdout
