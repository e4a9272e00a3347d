"""The ground floor's numba machinery (rig/compiled.py) serves the controller too: a
pure function of controller/ compiles with its callee in rig/, through the same
`compile_pure`, flat parameters and on-disk cache the plant uses, and gives the plain
call's bits.

The example is `controller.control.compression_flow` (the flow that compresses the
oil for a force rate), which calls `rig.hydraulics.chamber_volumes`. No control cycle
runs here: these are calls of one function, compiled (in memory: ~1 s; the cached
entry: ~2 s, then a process loading it ~2 s) against plain Python.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from controller.control import (
    compression_flow,
    mid_stroke_length_m,
    oil_column_frequency_rad_s,
    oil_column_stiffness_n_m,
)
from rig import compiled
from rig.dynamics import joint_space_terms
from rig.hydraulics import chamber_volumes, hydraulic_params
from rig.model import RigModel

# lengths below, inside and beyond the stroke (the volumes clamp at the end stops),
# force rates of both signs
LENGTHS_M = (0.20, 0.35, 0.41, 0.5, 0.62, 0.9)
FORCE_RATES_N_S = (-2.5e6, -1.0, 0.0, 3.0e4, 7.7e5)


@pytest.fixture(scope="module")
def hp(config):
    return hydraulic_params(config)


def _points(hp):
    stroke = (hp.stroke_min_m, 0.5 * (hp.stroke_min_m + hp.stroke_max_m), hp.stroke_max_m)
    return [(length, rate) for length in LENGTHS_M + stroke for rate in FORCE_RATES_N_S]


def test_a_controller_function_reaches_its_rig_callee():
    """The controller is one of the project's packages: its function's callees in rig/
    are found (and so compiled with it)."""
    assert chamber_volumes in compiled.reachable(compression_flow)


def test_a_controller_function_compiles_with_its_controller_and_rig_callees(config, hp):
    """`oil_column_frequency_rad_s` calls functions of controller/control.py and of
    rig/dynamics.py (which call rig/ in turn): all of them are compiled with it, which
    needs controller among the project's packages; the result has the plain call's bits."""
    reached = compiled.reachable(oil_column_frequency_rad_s)
    assert {oil_column_stiffness_n_m, mid_stroke_length_m, joint_space_terms} <= set(reached)
    assert chamber_volumes in reached  # two calls down, through the controller's helper
    model = RigModel.from_config(config)
    fast = compiled.compile_pure(oil_column_frequency_rad_s)
    assert fast(model, hp) == oil_column_frequency_rad_s(model, hp)


def test_a_controller_function_compiled_gives_the_plain_calls_bits(hp):
    fast = compiled.compile_pure(compression_flow)
    for length_m, rate in _points(hp):
        assert fast(hp, length_m, rate) == compression_flow(hp, length_m, rate), (length_m, rate)
    # the compiled one calls the compiled callee (a numba dispatcher), not the plain one
    assert type(fast.py_func.__globals__["chamber_volumes"]).__module__.startswith("numba")
    assert compression_flow.__globals__["chamber_volumes"] is chamber_volumes


def _entry(hp_example) -> compiled.GeneratedEntry:
    """`compression_flow` with its parameters as one flat array, a generated entry."""
    source, classes = compiled.unflatten_source(hp_example)
    return compiled.GeneratedEntry(
        module="controller.generated_compression_flow_for_test",
        filename="compression_flow_flat.py",
        source=(
            "from controller.control import compression_flow\n"
            f"{compiled.class_imports(classes)}\n\n{source}\n\n"
            "def compression_flow_flat(flat, length_m, force_rate_n_s):\n"
            "    return compression_flow(unflatten(flat), length_m, force_rate_n_s)\n"
        ),
        reaches=(compression_flow,),
        classes=tuple(classes.values()),
        prefix="test-compression-flow",
    )


def _cached_compression_flow(hp_example):
    """The entry compiled (or loaded) with numba's disk cache, called once; whether it
    was loaded, where it is."""
    entry = _entry(hp_example)
    directory, note = compiled.cache_location(entry)
    assert directory is not None, note
    module = compiled.generated_module(entry, directory)
    fast = compiled.compile_entry(module.compression_flow_flat, cache=True)
    fast(compiled.flatten(hp_example), 0.4, 1.0)
    return fast, compiled.loaded_from_cache(fast), directory


# a second process: loads the entry the test compiled, prints its results exactly
LOAD = """
import json, sys
from rig import compiled
from rig.config import load_config
from rig.hydraulics import hydraulic_params
from tests.test_compiled_controller import _cached_compression_flow, _points

hp = hydraulic_params(load_config())
fast, loaded, directory = _cached_compression_flow(hp)
flat = compiled.flatten(hp)
print(json.dumps({
    "loaded": loaded, "directory": str(directory),
    "values": [repr(fast(flat, length, rate)) for length, rate in _points(hp)],
}))
"""


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_controller_entry_is_cached_on_disk_and_loaded_by_another_process(
    hp, tmp_path, monkeypatch
):
    """The plant's disk cache serves a controller entry: compiled once into a directory
    keyed by its dependencies (controller/control.py and rig/hydraulics.py among them),
    loaded by a later process; both give the plain call's bits."""
    monkeypatch.setenv(compiled.CACHE_DIR_ENV, str(tmp_path / "cache"))
    files = {Path(f).name for f in _entry(hp).dependency_files()}
    assert {"control.py", "hydraulics.py"} <= files, files

    fast, loaded, directory = _cached_compression_flow(hp)
    assert loaded is False
    assert directory.parent == tmp_path / "cache"
    assert directory.name.startswith("test-compression-flow-")
    assert compiled.is_cached(directory)
    flat = compiled.flatten(hp)
    plain = [compression_flow(hp, length, rate) for length, rate in _points(hp)]
    assert [fast(flat, length, rate) for length, rate in _points(hp)] == plain

    root = Path(__file__).parents[1]
    done = subprocess.run(
        [sys.executable, "-c", LOAD],
        capture_output=True,
        text=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root)},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    second = json.loads(done.stdout.splitlines()[-1])
    assert second["loaded"] is True and second["directory"] == str(directory), second
    assert [float(v) for v in second["values"]] == plain


def test_a_generated_module_outside_the_project_is_refused():
    """Its `unflatten` would not be recognised as the project's, so not compiled."""
    with pytest.raises(ValueError, match="outside"):
        compiled.GeneratedEntry("elsewhere.entry", "e.py", "", (), (), "x")
