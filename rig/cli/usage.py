"""What `rigctl`'s parsers share: the exit statuses, each command's table of them, the
way a command's `--help` is laid out, and argument types that refuse a bad number.

A command's `--help` ends with its "exit status:" lines, drawn from the same table
(`ExitStatus`) that names the constants its code returns, so the two cannot drift
apart. argparse itself exits 2 on a bad command line (0 after --help or --version);
every command keeps 2 for the bad usage it finds later (options that do not go
together, a file that cannot be used), so that a script can tell "fix the command"
from "the command ran, and this is how it went".

This module is imported for every `rigctl` command, `--help` included: the standard
library only.
"""

from __future__ import annotations

import argparse
import math
import textwrap
from dataclasses import dataclass

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2  # argparse's own status for a bad command line
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command Ctrl-C ended

WIDTH = 79  # of descriptions and epilogs, which argparse prints as written
EXIT_STATUS_HEADING = "exit status:"


@dataclass(frozen=True, slots=True)
class ExitStatus:
    """A command's exit statuses in order, each (code, what it means): its `--help`
    lists them (`epilog`). Written with the constants the command returns:
    `ExitStatus(((EXIT_OK, "..."), (EXIT_USAGE, "...")))`. A code given twice is an
    error: each code means one thing, however many ways lead to it."""

    codes: tuple[tuple[int, str], ...]

    def __post_init__(self) -> None:
        numbers = [code for code, _ in self.codes]
        if not numbers or len(set(numbers)) != len(numbers):
            raise ValueError(f"expected distinct exit codes, got {numbers}")

    def epilog(self) -> str:
        """The "exit status:" lines, each meaning wrapped under its code."""
        column = max(len(str(code)) for code, _ in self.codes) + 4
        lines = [EXIT_STATUS_HEADING]
        for code, meaning in self.codes:
            lines += textwrap.wrap(
                meaning,
                WIDTH,
                initial_indent=f"  {code:<{column - 2}}",
                subsequent_indent=" " * column,
                break_on_hyphens=False,  # an option's name stays whole
            )
        return "\n".join(lines)


def add_command(
    sub: argparse._SubParsersAction,
    name: str,
    *,
    help: str,
    description: str,
    exits: ExitStatus,
    notes: str = "",
) -> argparse.ArgumentParser:
    """A subcommand laid out as every `rigctl` command's: `help`, its line in the list
    of commands; `description`, one paragraph on what it does and what it needs
    (wrapped here); `notes`, more text kept as written; then its exit statuses."""
    epilog = "\n\n".join(part for part in (notes.rstrip(), exits.epilog()) if part)
    return sub.add_parser(
        name,
        help=help,
        description=textwrap.fill(description, WIDTH, break_on_hyphens=False),
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


@dataclass(frozen=True, slots=True)
class Number:
    """An argparse type: a finite number (`whole`: an integer) within the bounds given,
    else a one-line error saying what was expected and what was given, which argparse
    prints after the option: `rigctl run: error: argument --duration: expected a number
    of seconds > 0, got '-1'` (exit 2)."""

    what: str  # "a number of seconds", "a whole number", "a rate in Hz"
    above: float | None = None  # the value must be greater
    at_least: float | None = None
    at_most: float | None = None
    whole: bool = False

    def __call__(self, text: str) -> float:
        try:
            value: float = int(text) if self.whole else float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and self.within(value)):
            raise argparse.ArgumentTypeError(f"expected {self.expected}, got {text!r}")
        return value

    def within(self, value: float) -> bool:
        return (
            (self.above is None or value > self.above)
            and (self.at_least is None or value >= self.at_least)
            and (self.at_most is None or value <= self.at_most)
        )

    @property
    def expected(self) -> str:
        """What the value must be, in words: `a whole number >= 1`."""
        if self.at_least is not None and self.at_most is not None:
            return f"{self.what} from {self.at_least:g} to {self.at_most:g}"
        bounds = [
            f"{sign} {bound:g}"
            for sign, bound in ((">", self.above), (">=", self.at_least), ("<=", self.at_most))
            if bound is not None
        ]
        return " ".join([self.what, *bounds[:1]]) + "".join(f" and {b}" for b in bounds[1:])


SECONDS = Number("a number of seconds", above=0.0)
COUNT = Number("a whole number", at_least=1, whole=True)
