"""What the command modules share: the config a command runs with, and its option."""

from __future__ import annotations

import argparse
import contextlib
import gc
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.usage import (
    EXIT_FAILURE,
)
from rig.config import DEFAULT_CONFIG_PATH, ConfigError, RigConfig, load_config

if TYPE_CHECKING:
    pass


@contextlib.contextmanager
def collector_paused(pause: bool = True) -> Iterator[None]:
    """Python's cyclic collector off for a real-time start-up (`rigctl run`'s and `rigctl
    sim`'s, up to where each collects once and freezes its heap before the first
    deadline), back as it was after (`pause` False: left alone).

    Why: what a start-up imports and loads (numba and the compiled code above all) is a
    heap of ~130 000 objects, and the collector, run by allocation counts, scans it ~280
    times on the way, three of them whole: 0.12-0.17 s of CPU of each process's 1-1.2 s
    (measured 2026-12-18), to find ~1400 objects of cyclic garbage, which the one
    collection at the freeze finds all the same."""
    if not pause:
        yield
        return
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def load_or_report(path: Path) -> RigConfig | None:
    try:
        return load_config(path)
    except ConfigError as exc:
        print(f"rigctl: invalid configuration {exc}", file=sys.stderr)
        return None


def unusable_here(config: RigConfig, source: Path) -> bool:
    """Report what this machine cannot give the configuration (files, memory), as a
    configuration error; True when there is something (`rig.config.environment_issues`:
    checked by check-config and run, not by every load: a replay elsewhere needs none
    of the run's files)."""
    from rig.config import environment_issues

    issues = environment_issues(config)
    if issues:
        print(f"rigctl: invalid configuration {ConfigError(str(source), issues)}", file=sys.stderr)
    return bool(issues)


def with_config(
    handler: Callable[[argparse.Namespace, RigConfig], int],
) -> Callable[[argparse.Namespace], int]:
    """A subcommand that needs `--config`: loaded and validated first, or exit 1."""

    def run(args: argparse.Namespace) -> int:
        config = load_or_report(args.config)
        return EXIT_FAILURE if config is None else handler(args, config)

    return run


CONFIG_HELP = "the rig's configuration (TOML)"


def add_config(parser: argparse.ArgumentParser, what: str = CONFIG_HELP) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG_PATH,
        metavar="FILE",
        help=f"{what} (default: %(default)s)",
    )
