"""The plant's pure physics, compiled with numba.

`compile_pure(f)` compiles a pure function together with every function of this
project it calls, unchanged: each is cloned with its globals pointing at the compiled
callees and handed to `numba.njit`. The physics therefore exists once, in plain
Python (rig/ and plant_sim/plant.py), and that plain code stays the reference:
tests run both and compare them.

Handing numba the parameters as a named tuple costs ~25 us per call (it inspects and
unboxes every field), more than a millisecond of physics. So the compiled entry point
takes them as one flat float64 array and rebuilds the named tuple inside compiled
code; `flatten` and the generated `unflatten` follow the named tuples' own field
lists, so they cannot drift from them.

Compiling takes 10-60 s on a 2-core host, so the compiled entry point is kept on disk
(numba's own cache, `cache=True`) in `cache_directory()`, and later processes load it
in about a second. numba's cache checks only the entry point's own source file, not
its callees' (a change to rig/hydraulics.py would go unnoticed), so the entry point's
source is written to a directory named by a hash of everything the compiled code
depends on: the generated source, the source files of every function it reaches, and
the numba, numpy and Python versions. Any change to any of them is a new directory,
compiled afresh; nothing stale is ever loaded. `RIG_CACHE_DIR=off` compiles in memory
in every process, as without a cache.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import platform
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.plant import PlantParams, plant_advance

_OUR_PACKAGES = ("rig", "plant_sim")


CACHE_DIR_ENV = "RIG_CACHE_DIR"
"""The environment variable naming the compiled code's directory; `off` (or empty): none."""

_GENERATED_MODULE = "plant_sim.generated_plant_entry"
"""The generated entry point's module name (numba's cache re-imports it by this name)."""


def compile_pure(func: Callable[..., Any]) -> Callable[..., Any]:
    return _compile(func, {})


def _our_callees(func: types.FunctionType) -> dict[str, types.FunctionType]:
    """The functions of this project that `func` calls, by the global names it uses."""
    callees = {}
    for name in func.__code__.co_names:
        value = func.__globals__.get(name)
        if (
            isinstance(value, types.FunctionType)
            and value.__module__.split(".")[0] in _OUR_PACKAGES
        ):
            callees[name] = value
    return callees


def _compile(func: types.FunctionType, memo: dict[Any, Any], cache: bool = False) -> Any:
    """`func` and its callees (`_our_callees`, recursively) njit-ed; `cache` for `func`
    only (the callees are compiled into its code, so its cache holds them)."""
    import numba

    if func in memo:
        return memo[func]
    namespace = dict(func.__globals__)
    for name, callee in _our_callees(func).items():
        namespace[name] = _compile(callee, memo)
    clone = types.FunctionType(
        func.__code__, namespace, func.__name__, func.__defaults__, func.__closure__
    )
    compiled = numba.njit(cache=cache)(clone)
    memo[func] = compiled
    return compiled


def _reachable(func: types.FunctionType) -> list[types.FunctionType]:
    """`func` and every function of this project it reaches."""
    seen: dict[types.FunctionType, None] = {}
    pending = [func]
    while pending:
        f = pending.pop()
        if f not in seen:
            seen[f] = None
            pending.extend(_our_callees(f).values())
    return list(seen)


def cache_directory() -> Path | None:
    """Where compiled physics is kept between processes: `$RIG_CACHE_DIR`, else
    `$XDG_CACHE_HOME/rig`, else `~/.cache/rig`; None when `RIG_CACHE_DIR` is `off`."""
    chosen = os.environ.get(CACHE_DIR_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "off") else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rig"


def _dependency_key(source: str, filenames: set[str]) -> str:
    """A hash of everything the compiled code depends on (the module docstring): the
    generated source, the source files it draws on and the compilers' versions."""
    import numba

    digest = hashlib.sha256(source.encode())
    # the files' contents, not their paths: the same code installed elsewhere (a wheel
    # beside a clone) is the same compiled code
    for content in sorted(hashlib.sha256(Path(f).read_bytes()).hexdigest() for f in filenames):
        digest.update(content.encode())
    for version in (numba.__version__, np.__version__, sys.version, platform.machine()):
        digest.update(version.encode())
    return digest.hexdigest()[:20]


def flatten(params: tuple) -> np.ndarray:
    """Every float of a (nested) named tuple, depth first, as a float64 array."""
    values: list[float] = []

    def walk(x: Any) -> None:
        if isinstance(x, tuple):
            for v in x:
                walk(v)
        else:
            values.append(float(x))

    walk(params)
    return np.array(values)


def _unflatten_source(example: tuple) -> tuple[str, dict[str, type]]:
    classes: dict[str, type] = {}
    index = 0

    def build(x: Any) -> str:
        nonlocal index
        if isinstance(x, tuple) and hasattr(x, "_fields"):
            classes[type(x).__name__] = type(x)
            return f"{type(x).__name__}({', '.join(build(v) for v in x)})"
        if isinstance(x, tuple):
            return f"({', '.join(build(v) for v in x)},)"
        index += 1
        return f"flat[{index - 1}]"

    body = build(example)
    return f"def unflatten(flat):\n    return {body}\n", classes


@functools.cache
def _generated() -> tuple[str, tuple[type, ...]]:
    """The generated module's source (`_advance_flat_source`) and the named-tuple classes
    it imports, built once (for the cache's key and for the module alike)."""
    source, classes = _unflatten_source(_example_params())
    return _advance_flat_source(source, classes), tuple(classes.values())


def _advance_flat_source(source: str, classes: dict[str, type]) -> str:
    """The generated module: `unflatten` (its `source`, from `_unflatten_source`, which
    builds the `classes`) and the entry point `advance_flat`."""
    imports = "".join(
        f"from {cls.__module__} import {name}\n" for name, cls in sorted(classes.items())
    )
    return (
        f'"""Generated by plant_sim/compiled.py: do not edit (a copy is made per change)."""\n\n'
        f"from plant_sim.plant import plant_advance\n{imports}\n\n{source}\n\n"
        "def advance_flat(flat, state, command_1, command_2, supply_pa, step_s, steps):\n"
        "    plant_advance(\n"
        "        unflatten(flat), state, command_1, command_2, supply_pa, step_s, steps\n"
        "    )\n"
    )


def _generated_module(source: str, directory: Path | None) -> types.ModuleType:
    """The generated source as a module: from a file in `directory` (written there
    once, atomically: processes starting together may race) or, without one, in
    memory. Registered in sys.modules, where numba's cache looks it up again."""
    module = types.ModuleType(_GENERATED_MODULE)
    if directory is None:
        exec(compile(source, "<plant_sim.compiled: generated>", "exec"), module.__dict__)
    else:
        path = directory / "advance_flat.py"
        if not path.exists():
            directory.mkdir(parents=True, exist_ok=True)
            partial = path.with_name(f".advance_flat.{os.getpid()}.part")
            partial.write_text(source)
            os.replace(partial, path)
        spec = importlib.util.spec_from_file_location(_GENERATED_MODULE, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    sys.modules[_GENERATED_MODULE] = module
    return module


@dataclass(frozen=True)
class CompileReport:
    """How the compiled physics came to be in this process."""

    seconds: float
    compiled: bool  # False: loaded from the cache
    directory: Path | None  # where it is cached (None: not cached)
    note: str = ""  # why the cache was not used, if it was not

    def line(self) -> str:
        where = f"cached in {self.directory}" if self.directory else "not cached"
        if not self.compiled:
            return f"plant physics: loaded compiled code in {self.seconds:.1f} s ({where})"
        later = "later runs load it in about a second" if self.directory else self.note
        return f"plant physics: compiled in {self.seconds:.1f} s ({where}; {later})"


_report: CompileReport | None = None


def compile_report() -> CompileReport | None:
    """How this process got its compiled physics (None before the first use)."""
    return _report


def prepare(say: Callable[[str], None] | None = None) -> CompileReport:
    """Compiles (or loads) the physics now. When it compiles (no compiled code cached
    for this source yet: it takes long), `say` is told so first and how long it took
    after; loading from the cache goes unsaid (`compile_report` has it)."""
    directory, note = _cache_location()
    if say is not None and _report is None and not _is_cached(directory):
        where = f"; cached in {directory} for later runs" if directory else f" ({note})"
        say(f"plant physics: compiling with numba, once per change of the code{where} ...")
    _compiled_advance_flat()
    assert _report is not None
    if say is not None and _report.compiled:
        say(_report.line())
    return _report


def _is_cached(directory: Path | None) -> bool:
    return directory is not None and any((directory / "__pycache__").glob("*.nbi"))


@functools.cache
def _cache_location() -> tuple[Path | None, str]:
    """The directory of this source's compiled code (None: compile in memory) and, if
    None, why."""
    root = cache_directory()
    if root is None:
        return None, f"{CACHE_DIR_ENV}=off"
    source, classes = _generated()
    files = {f.__code__.co_filename for f in _reachable(plant_advance)}
    files |= {sys.modules[cls.__module__].__file__ or "" for cls in classes} - {""}
    key = _dependency_key(source, files)
    directory = root / f"plant-{key}"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / f".probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return None, f"cache directory {root} not writable: {exc.strerror or exc}"
    return directory, ""


@functools.cache
def _example_params() -> PlantParams:
    from plant_sim.plant import plant_params
    from rig.config import load_config

    # any PlantParams has the same layout; build one to generate the code from
    return plant_params(load_config())


@functools.cache
def _compiled_advance_flat() -> Callable[..., None]:
    global _report
    from plant_sim.plant import initial_state

    started = time.monotonic()
    example = _example_params()
    directory, note = _cache_location()
    module = _generated_module(_generated()[0], directory)
    compiled = _compile(module.advance_flat, {}, cache=directory is not None)
    state = initial_state(example)
    compiled(flatten(example), state, 0.0, 0.0, example.actuator_1.supply_pressure_pa, 1e-4, 1)
    loaded = directory is not None and sum(compiled.stats.cache_hits.values()) > 0
    _report = CompileReport(time.monotonic() - started, not loaded, directory, note)
    return compiled


class CompiledPlant:
    """`plant_advance` for one set of parameters, compiled."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self._flat = flatten(params)
        self._advance = _compiled_advance_flat()

    def advance(
        self,
        state: np.ndarray,
        command_1: float,
        command_2: float,
        supply_pa: float,
        step_s: float,
        steps: int,
    ) -> None:
        self._advance(self._flat, state, command_1, command_2, supply_pa, step_s, steps)


class ReferencePlant:
    """`plant_advance` for one set of parameters, plain Python (slow; the reference)."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params

    def advance(
        self,
        state: np.ndarray,
        command_1: float,
        command_2: float,
        supply_pa: float,
        step_s: float,
        steps: int,
    ) -> None:
        plant_advance(self.params, state, command_1, command_2, supply_pa, step_s, steps)


def compiled_plant_advance() -> Callable[..., None]:
    """A drop-in for `plant.plant_advance(params, state, ...)`, compiled.

    Convenient for tests; it flattens `params` on every call (a few microseconds),
    so loops should hold a `CompiledPlant` instead.
    """
    compiled = _compiled_advance_flat()

    def advance(
        params: PlantParams,
        state: np.ndarray,
        command_1: float,
        command_2: float,
        supply_pa: float,
        step_s: float,
        steps: int,
    ) -> None:
        compiled(flatten(params), state, command_1, command_2, supply_pa, step_s, steps)

    return advance
