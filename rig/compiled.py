"""Pure functions of this project compiled with numba, and kept compiled on disk.

`compile_pure(f)` compiles a pure function together with every function of this
project it calls (in rig/, controller/ or plant_sim/), unchanged: each is cloned with
its globals pointing at the compiled callees and handed to `numba.njit`. The numerics
therefore exist once, in plain Python, and that plain code stays the reference: tests
run both and compare them. This module is the ground floor's, so that the plant
(plant_sim/compiled.py) and the controller compile through the same machinery; it
names the other floors' packages only to recognise their functions, never imports them.

Handing numba parameters as a named tuple costs ~25 us per call (it inspects and
unboxes every field). So a compiled entry point takes them as one flat float64 array
and rebuilds the named tuple inside compiled code; `flatten` and the generated
`unflatten` (`unflatten_source`) follow the named tuples' own field lists, so they
cannot drift from them.

Compiling takes seconds to a minute on a 2-core host, so an entry point is kept on
disk (numba's own cache, `cache=True`) in `cache_directory()`, and later processes
load it in about a second. numba's cache checks only the entry point's own source
file, not its callees' (a change to rig/hydraulics.py would go unnoticed), so the
entry point's source (a `GeneratedEntry`) is written to a directory named by a hash
of everything the compiled code depends on: the generated source, the source files
of every function it reaches, and the numba, numpy and Python versions. Any change
to any of them is a new directory, compiled afresh; nothing stale is ever loaded.
`RIG_CACHE_DIR=off` compiles in memory in every process, as without a cache.

numba is imported through `import_numba`, which keeps it from importing scipy.linalg
(`import_numba` says why and what that changes).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.util
import os
import platform
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

_BLAS_PROBE = "scipy.linalg"
"""What numba.np.arraymath imports on its import only to learn whether BLAS is there."""

_OUR_PACKAGES = ("rig", "plant_sim", "controller")
"""Whose functions a compiled function's callees are compiled with it (by module)."""

CACHE_DIR_ENV = "RIG_CACHE_DIR"
"""The environment variable naming the compiled code's directory; `off` (or empty): none."""


def compile_pure(func: Callable[..., Any]) -> Callable[..., Any]:
    """`func` and every function of this project it calls, njit-ed (in memory)."""
    return _compile(func, {})


def compile_entry(func: Callable[..., Any], cache: bool) -> Any:
    """`compile_pure`, with numba's disk cache for `func` when `cache` (a generated
    module's entry point, from `generated_module`, whose directory keys the cache)."""
    return _compile(func, {}, cache=cache)


def import_numba() -> types.ModuleType:
    """numba, imported without scipy.linalg where that is not imported yet.

    numba.np.arraymath, imported at a process's first compile or cache load, imports
    scipy.linalg.cython_blas just to set a flag (`_HAVE_BLAS`) that only np.correlate's
    and np.convolve's inner product read: scipy.linalg's import is 0.3-0.4 s of CPU, paid
    by every process that runs compiled code (the controller, the simulator, every
    lockstep worker). No compiled function of this project calls np.correlate or
    np.convolve, so that one import is made with scipy.linalg hidden: the flag reads
    false, which would give those two a plain loop instead of BLAS. Anything else that
    needs BLAS (np.dot, np.linalg) imports scipy.linalg when it is compiled, as before
    (tests/test_compiled_cache.py compiles an np.dot after this). Should a numba release
    need scipy.linalg for that import, it is imported again, plainly."""
    import numba

    if "numba.np.arraymath" in sys.modules or _BLAS_PROBE in sys.modules:
        return numba
    hide = _Hidden(_BLAS_PROBE)
    sys.meta_path.insert(0, hide)
    try:
        import numba.np.arraymath
    except ImportError:
        sys.meta_path.remove(hide)
        import numba.np.arraymath
    finally:
        if hide in sys.meta_path:
            sys.meta_path.remove(hide)
    return numba


class _Hidden(importlib.abc.MetaPathFinder):
    """An import finder under which a package and its modules cannot be imported."""

    def __init__(self, package: str) -> None:
        self.package = package

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name == self.package or name.startswith(self.package + "."):
            raise ImportError(f"{name} hidden while numba.np.arraymath is imported")
        return None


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
    numba = import_numba()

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


def reachable(func: types.FunctionType) -> list[types.FunctionType]:
    """`func` and every function of this project it reaches."""
    seen: dict[types.FunctionType, None] = {}
    pending = [func]
    while pending:
        f = pending.pop()
        if f not in seen:
            seen[f] = None
            pending.extend(_our_callees(f).values())
    return list(seen)


def loaded_from_cache(compiled: Any) -> bool:
    """Whether a `compile_entry(..., cache=True)` dispatcher, once called, loaded its
    code from the disk cache rather than compiling it."""
    return sum(compiled.stats.cache_hits.values()) > 0


def cache_directory() -> Path | None:
    """Where compiled code is kept between processes: `$RIG_CACHE_DIR`, else
    `$XDG_CACHE_HOME/rig`, else `~/.cache/rig`; None when `RIG_CACHE_DIR` is `off`."""
    chosen = os.environ.get(CACHE_DIR_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "off") else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rig"


def dependency_key(source: str, filenames: set[str]) -> str:
    """A hash of everything the compiled code depends on (the module docstring): the
    generated source, the source files it draws on and the compilers' versions."""
    numba = import_numba()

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


def unflatten_source(example: tuple) -> tuple[str, dict[str, type]]:
    """The source of `unflatten(flat)`, the inverse of `flatten` for named tuples laid
    out as `example`, and the named-tuple classes it builds (by name)."""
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


def class_imports(classes: dict[str, type]) -> str:
    """The import lines of `unflatten_source`'s classes, for a generated module."""
    return "".join(
        f"from {cls.__module__} import {name}\n" for name, cls in sorted(classes.items())
    )


@dataclass(frozen=True)
class GeneratedEntry:
    """A generated module holding a compiled entry point: what it is called and holds,
    and what its cache directory's key covers besides its source."""

    # its module name (numba's cache re-imports it by this name), under one of
    # _OUR_PACKAGES: its own functions (`unflatten`) are compiled as the entry's callees
    module: str
    filename: str  # its file's name in its cache directory
    source: str
    reaches: tuple[types.FunctionType, ...]  # the project's functions its code calls
    classes: tuple[type, ...]  # the named tuples it imports (their modules' files count)
    prefix: str  # its cache directory is named `<prefix>-<dependency key>`

    def __post_init__(self) -> None:
        if self.module.split(".")[0] not in _OUR_PACKAGES:
            raise ValueError(f"generated module {self.module!r} is outside {_OUR_PACKAGES}")

    def dependency_files(self) -> set[str]:
        """The source files the key covers: of every function reached, of the classes."""
        files = {f.__code__.co_filename for r in self.reaches for f in reachable(r)}
        files |= {sys.modules[cls.__module__].__file__ or "" for cls in self.classes} - {""}
        return files


def cache_location(entry: GeneratedEntry) -> tuple[Path | None, str]:
    """The directory of `entry`'s compiled code (None: compile in memory) and, if None,
    why (for the caller's messages)."""
    root = cache_directory()
    if root is None:
        return None, f"{CACHE_DIR_ENV}=off"
    key = dependency_key(entry.source, entry.dependency_files())
    directory = root / f"{entry.prefix}-{key}"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / f".probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return None, f"cache directory {root} not writable: {exc.strerror or exc}"
    return directory, ""


def is_cached(directory: Path | None) -> bool:
    """Whether numba has left compiled code (its index) in `directory`."""
    return directory is not None and any((directory / "__pycache__").glob("*.nbi"))


def generated_module(entry: GeneratedEntry, directory: Path | None) -> types.ModuleType:
    """`entry`'s source as a module: from a file in `directory` (written there once,
    atomically: processes starting together may race) or, without one, in memory.
    Registered in sys.modules, where numba's cache looks it up again."""
    module = types.ModuleType(entry.module)
    if directory is None:
        exec(compile(entry.source, f"<{entry.module}: generated>", "exec"), module.__dict__)
    else:
        path = directory / entry.filename
        if not path.exists():
            directory.mkdir(parents=True, exist_ok=True)
            partial = path.with_name(f".{path.stem}.{os.getpid()}.part")
            partial.write_text(entry.source)
            os.replace(partial, path)
        spec = importlib.util.spec_from_file_location(entry.module, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    sys.modules[entry.module] = module
    return module


@dataclass(frozen=True)
class CompileReport:
    """How a compiled entry point came to be in this process."""

    seconds: float
    compiled: bool  # False: loaded from the cache
    directory: Path | None  # where it is cached (None: not cached)
    note: str = ""  # why the cache was not used, if it was not
    subject: str = "compiled code"  # what was compiled, as the lines name it

    def line(self) -> str:
        where = f"cached in {self.directory}" if self.directory else "not cached"
        if not self.compiled:
            return f"{self.subject}: loaded compiled code in {self.seconds:.1f} s ({where})"
        later = "later runs load it in about a second" if self.directory else self.note
        return f"{self.subject}: compiled in {self.seconds:.1f} s ({where}; {later})"
