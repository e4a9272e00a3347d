"""The compiled robust law on the Controller's path (controller/compiled_law.py).

- the choice is made once, when the Controller is built: `[controller] law_kernel`
  "compiled" (the shipped configuration's) runs the compiled kernel on float64 arrays,
  "python" (or another law than the robust one) the plain reference; the state's named
  views read back Python floats either way;
- a kernel that cannot be compiled falls back to the reference with a warning naming
  why, and `prepare` says so; when it compiles it says so before and after, once;
- the compiled kernel takes an int argument without compiling anew (no compile on the
  loop);
- in lockstep (the controller against the plant simulator on simulated time, 1 ms
  cycles), the demo program on the nominal plant and under the sensor-fault scenario
  gives the same cycle records with either kernel, bit for bit (every float's repr),
  with the same faults on the same cycles and the same learnt valve balance.
"""

from __future__ import annotations

import dataclasses
import sys

import can
import numpy as np
import pytest

from controller import compiled_law
from controller.service import Controller
from plant_sim.scenario import load_scenario
from rig import compiled
from rig.cli.lockstep import run_lockstep
from rig.cli.run import demo_program
from rig.config import ControlLaw, LawKernel, RigConfig
from rig.shipped import SCENARIOS


def _with(config: RigConfig, **controller) -> RigConfig:
    return dataclasses.replace(
        config, controller=dataclasses.replace(config.controller, **controller)
    )


@pytest.fixture
def bus():
    bus = can.Bus(interface="virtual", channel="test_compiled_law", receive_own_messages=False)
    yield bus
    bus.shutdown()


def test_the_shipped_configuration_runs_the_compiled_kernel(config, bus):
    """Chosen once at construction: the state's floats become one float64 array, the
    views read Python floats (a float64's repr would leak into summaries)."""
    assert config.controller.law_kernel is LawKernel.COMPILED
    controller = Controller(config, bus)
    assert controller.law_kernel is LawKernel.COMPILED and controller.law_fallback == ""
    assert isinstance(controller.law_step, compiled_law.CompiledRobustLaw)
    assert isinstance(controller.law.flat, np.ndarray)
    assert controller.law.flat.dtype == np.float64
    (g1, g2), (b1, b2) = controller.valve_balance
    assert all(type(x) is float for x in (g1, g2, b1, b2)), controller.valve_balance
    assert type(controller.law.integral_alpha) is float


@pytest.mark.parametrize(
    "controller_keys",
    [
        {"law_kernel": LawKernel.PYTHON},
        {"law": ControlLaw.COMPUTED_TORQUE},  # only the robust law has a kernel
        {"law": ControlLaw.PD},
    ],
)
def test_the_reference_runs_when_configured_or_for_another_law(config, bus, controller_keys):
    controller = Controller(_with(config, **controller_keys), bus)
    assert controller.law_kernel is LawKernel.PYTHON and controller.law_fallback == ""
    assert isinstance(controller.law.flat, list)


def test_a_kernel_that_does_not_compile_falls_back_to_the_reference_with_a_warning(
    config, bus, monkeypatch
):
    """The Controller is built all the same, on the plain law, and says why; `prepare`
    (what a command calls at start) says it in one line."""
    failed = compiled_law._Compiled(None, None, "TypingError: no LLVM today")
    monkeypatch.setattr(compiled_law, "_outcome", failed)
    with pytest.warns(RuntimeWarning, match="no LLVM today.*plain-Python reference"):
        controller = Controller(config, bus)
    assert controller.law_kernel is LawKernel.PYTHON
    assert controller.law_fallback == "TypingError: no LLVM today"
    assert isinstance(controller.law.flat, list)
    controller.cycle(0.0)  # it runs (INIT: no samples yet, spools at null)
    with pytest.raises(RuntimeError, match="no LLVM today"):
        compiled_law.compiled_robust_law_kernel()
    monkeypatch.setattr(compiled_law, "_outcome", None)
    monkeypatch.setattr(compiled_law, "_compile", lambda: failed)
    said: list[str] = []
    assert compiled_law.prepare(said.append) is None
    assert said[-1].startswith("control law: numba could not compile")
    assert "no LLVM today" in said[-1]


def test_a_failure_to_compile_is_caught_not_raised(monkeypatch):
    """Whatever numba raises while compiling becomes the fallback's reason."""

    def broken(func, cache):
        raise ValueError("cannot compile this\nsecond line")

    monkeypatch.setattr(compiled_law, "_outcome", None)
    monkeypatch.setattr(compiled_law, "compile_entry", broken)
    outcome = compiled_law._compile()
    assert outcome.kernel is None and outcome.failure == "ValueError: cannot compile this"
    assert compiled_law.compile_failure() == outcome.failure


def test_a_run_start_with_numba_unimportable_says_the_fallback_and_goes_on(monkeypatch):
    """`prepare` (what a run calls before its first Controller) where numba cannot be
    imported: one line saying the reference runs instead, never an exception (found
    in review: finding the cache directory imports numba, outside the fallback)."""
    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` raises ImportError
    monkeypatch.setattr(compiled_law, "_outcome", None)
    compiled_law._cache_location.cache_clear()
    try:
        said: list[str] = []
        assert compiled_law.prepare(said.append) is None
        assert len(said) == 1 and "numba could not compile" in said[0], said
        assert 'law_kernel = "python"' in said[0]
    finally:
        compiled_law._cache_location.cache_clear()


def test_compiling_is_said_once_and_a_cached_kernel_loads_silently(tmp_path, monkeypatch):
    """A fresh cache directory: `prepare` says it compiles, then how long it took;
    once cached (a process starting afresh: nothing compiled in memory) it loads and
    says nothing; the kernel came from the disk cache."""
    monkeypatch.setenv(compiled.CACHE_DIR_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(compiled_law, "_outcome", None)
    compiled_law._cache_location.cache_clear()
    try:
        said: list[str] = []
        report = compiled_law.prepare(said.append)
        assert report is not None and report.compiled, said
        assert report.directory is not None and report.directory.parent == tmp_path / "cache"
        assert report.directory.name.startswith("law-")
        assert [line.split(":")[0] for line in said] == ["control law", "control law"]
        assert "compiling with numba" in said[0] and "compiled in" in said[1]
        assert compiled_law.prepare(said.append) is report and len(said) == 2  # once
        monkeypatch.setattr(compiled_law, "_outcome", None)
        again: list[str] = []
        loaded = compiled_law.prepare(again.append)
        assert loaded is not None and not loaded.compiled and again == []
        assert loaded.directory == report.directory
    finally:
        compiled_law._cache_location.cache_clear()


def test_an_int_argument_is_converted_not_compiled(config, bus):
    """The kernel compiles once, at start: a call whose floats come as ints (a supply
    pressure decoded as an integer, say) is converted to the same signature."""
    kernel = compiled_law.compiled_robust_law_kernel()
    controller = Controller(config, bus)
    law = controller.law_step
    before = len(kernel.signatures)
    constants = (law._dynamics, law._constants)
    state_f, state_i = law.state.flat.copy(), law.state.flat.copy()  # changed in place
    as_floats = kernel(*constants, state_f, 0.01, *([0.0] * 11), 2.0e7, True, 0.0, 0.0)
    as_ints = kernel(*constants, state_i, 0.01, *([0] * 11), 20_000_000, True, 0, 0)
    assert as_ints == as_floats and state_f.tobytes() == state_i.tobytes()
    assert len(kernel.signatures) == before == 1


def _records(config: RigConfig, scenario_name: str | None, seconds: float):
    scenario = (
        load_scenario(SCENARIOS / f"{scenario_name}.toml", config.plant.mismatch)
        if scenario_name
        else None
    )
    result = run_lockstep(config, demo_program(), seconds, scenario, keep_records=True)
    rows = [
        (*(repr(getattr(rec, f.name)) for f in dataclasses.fields(rec)), repr(truth))
        for rec, truth in zip(result.records, result.truth, strict=True)
    ]
    return result, rows


@pytest.mark.lockstep
@pytest.mark.parametrize(("scenario", "seconds"), [(None, 9.0), ("sensor_faults", 4.0)])
def test_compiled_and_python_kernels_give_the_same_records(config, scenario, seconds):
    """The demo program (steps and a cone sweep), 1 ms cycles on simulated time: every
    cycle record (estimate, reference, forces, spools, lengths, mode, faults) and the
    plant's truth are the same bits with the compiled kernel and the reference; the
    sensor-fault scenario latches its fault on the same cycle with either."""
    fast, fast_rows = _records(config, scenario, seconds)
    plain, plain_rows = _records(_with(config, law_kernel=LawKernel.PYTHON), scenario, seconds)
    assert len(fast_rows) == len(plain_rows) == round(seconds * config.controller.rate_hz)
    first_difference = next(
        (k for k, (a, b) in enumerate(zip(fast_rows, plain_rows, strict=True)) if a != b), None
    )
    assert first_difference is None, (first_difference, fast_rows[first_difference or 0])
    assert fast.faults == plain.faults
    assert fast.valve_balance == plain.valve_balance
    if scenario is None:
        assert fast.faults == () and fast.valve_balance is not None
    else:
        assert len(fast.faults) == 1, fast.faults  # the scenario's fault, latched by both
