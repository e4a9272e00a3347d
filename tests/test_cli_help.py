"""`rigctl`'s help, walked through the parser tree: every command (nested ones too) has
a description and an "exit status:" epilog drawn from its table, every option has
help, every default is shown, every numeric option refuses a bad value with a one-line
argparse error naming the option (exit 2); and `rigctl run --help` in a subprocess
prints all of it."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections.abc import Iterator

import pytest

from rig.cli import COMMAND_GROUPS, COMMAND_MODULES, build_parser
from rig.cli.run_command import RUN_EXITS
from rig.cli.usage import EXIT_OK, EXIT_STATUS_HEADING, EXIT_USAGE, ExitStatus, Number

HIDDEN = {("sim", "--parent-fd")}
"""Options left out of --help on purpose: `rigctl run --sim`'s lifeline to its simulator."""

UNBOUNDED = {
    ("bench robustness", "--seed"): "any integer seeds the cells",
    ("target", "--alpha-deg"): "checked by rig.telemetry.parse_target before sending",
    ("target", "--beta-deg"): "checked by rig.telemetry.parse_target before sending",
    ("sim", "--parent-fd"): "hidden, set by rigctl run --sim",
}
"""Numeric options whose type is not a bounded `Number`, and why."""


def _commands(
    parser: argparse.ArgumentParser, path: str = ""
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """(command path, parser) for rigctl and every subcommand under it, depth first."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _commands(child, f"{path} {name}".strip())


def _options(parser: argparse.ArgumentParser) -> Iterator[argparse.Action]:
    for action in parser._actions:
        if not isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            yield action


def _name(action: argparse.Action) -> str:
    return max(action.option_strings, key=len) if action.option_strings else action.dest


def _listed_codes(epilog: str) -> list[int]:
    """The codes of the epilog's "exit status:" lines, in order."""
    section = epilog[epilog.index(EXIT_STATUS_HEADING) :]
    return [int(code) for code in re.findall(r"(?m)^  (\d+)  ", section)]


COMMANDS = list(_commands(build_parser()))


def test_the_walk_reaches_every_command_and_the_nested_ones():
    paths = {path for path, _ in COMMANDS}
    assert {"", "run", "sim", "status", "record", "bench", "bench timing"} <= paths
    assert len(paths) == len(COMMANDS) > 20


@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=[p or "rigctl" for p, _ in COMMANDS])
def test_every_command_has_a_description_and_its_exit_statuses(path, parser):
    """A description of a sentence or more, and an epilog ending in "exit status:" with
    0 and 2 (argparse's own for bad usage, which every command can meet) among the
    codes, each code once and in order."""
    assert parser.description and len(parser.description.split()) >= 8, path
    assert parser.epilog and EXIT_STATUS_HEADING in parser.epilog, path
    codes = _listed_codes(parser.epilog)
    assert codes == sorted(set(codes)), (path, codes)
    assert {EXIT_OK, EXIT_USAGE} <= set(codes), (path, codes)
    assert isinstance(parser.formatter_class, type)
    assert issubclass(parser.formatter_class, argparse.RawDescriptionHelpFormatter), path


@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=[p or "rigctl" for p, _ in COMMANDS])
def test_every_option_has_help_and_shows_its_default(path, parser):
    for action in _options(parser):
        key = (path, _name(action))
        if action.help == argparse.SUPPRESS:
            assert key in HIDDEN, key
            continue
        assert action.help and action.help.strip(), key
        shown = action.default not in (None, False, argparse.SUPPRESS) and not action.required
        if shown and not isinstance(action, argparse._VersionAction):
            assert "default" in action.help, key
            # and it expands: "%(default)s" must be formatted, not printed
            formatted = parser._get_formatter()._expand_help(action)
            assert "%(" not in formatted, key


@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=[p or "rigctl" for p, _ in COMMANDS])
def test_every_numeric_option_is_bounded(path, parser):
    """A numeric option's type is a `Number` (finite, within bounds), or it is one of
    UNBOUNDED, with its reason: a new `type=float` cannot slip in unchecked."""
    for action in _options(parser):
        key = (path, _name(action))
        if action.type in (int, float):
            assert key in UNBOUNDED, key
        elif isinstance(action.type, Number):
            assert key not in UNBOUNDED, key


def test_the_top_level_description_names_every_command_once():
    top = build_parser()
    grouped = [name for _, names in COMMAND_GROUPS for name in names]
    registered = dict(_commands(top))
    commands = {path for path in registered if path and " " not in path}
    assert sorted(grouped) == sorted(commands)
    for name in grouped:
        assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", top.description), name


def test_an_exit_status_table_refuses_a_code_twice_and_wraps_under_its_code():
    with pytest.raises(ValueError, match="distinct"):
        ExitStatus(((0, "ok"), (1, "failed"), (1, "refused")))
    text = ExitStatus(((0, "ok"), (130, "interrupted " * 12))).epilog()
    lines = text.splitlines()
    assert lines[0] == "exit status:"
    assert lines[1] == "  0    ok"
    assert lines[2].startswith("  130  interrupted")
    assert all(line.startswith(" " * 7 + "interrupted") for line in lines[3:])
    assert max(map(len, lines)) <= 79


@pytest.mark.realtime
@pytest.mark.loop_free
def test_rigctl_run_help_shows_the_description_the_options_and_the_exit_statuses():
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "\nRun the controller: " in out
    config_help = re.search(r"--config FILE\s+(.+?)\n  --", out, re.S)
    assert config_help and "configuration" in config_help.group(1), out
    assert "(default:" in config_help.group(1)
    assert re.search(r"--duration S\s+stop after S seconds", out), out
    tail = out[out.index("exit status:") :]
    for code, meaning in RUN_EXITS.codes:
        assert f"\n  {code}  {meaning.split()[0]}" in tail, (code, tail)
    assert "latched fault" in tail and "Ctrl-C" in tail and "bad usage" in tail


BAD_VALUES = [
    (["run", "--sim", "--duration", "-1"], "--duration"),
    (["sim", "--listen", "127.0.0.1:0", "--duration", "0"], "--duration"),
    (["bench", "model", "--calls", "0"], "--calls"),
    (["bench", "model", "--batches", "-3"], "--batches"),
    (["bench", "model", "--calls", "2.5"], "--calls"),
    (["bench", "plant", "--seconds", "-1"], "--seconds"),
    (["bench", "robustness", "--interior", "-1"], "--interior"),
    (["bench", "robustness", "--jobs", "0"], "--jobs"),
    (["bench", "robustness", "--turns", "1"], "--turns"),
    (["bench", "lockstep", "--seconds", "nan"], "--seconds"),
    (["bench", "timing", "--seconds", "inf"], "--seconds"),
    (["bench", "service", "--seconds", "0"], "--seconds"),
    (["bench", "service", "--stall", "-1"], "--stall"),
    (["status", "--timeout", "-1"], "--timeout"),
    (["record", "--out", "x.mcap", "--duration", "-5"], "--duration"),
    (["monitor", "--interval", "0.001"], "--interval"),
    (["monitor", "--refresh", "-2"], "--refresh"),
    (["plot", "x.mcap", "--out", "d", "--dpi", "5"], "--dpi"),
]


@pytest.mark.parametrize(("argv", "option"), BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_a_bad_number_is_refused_in_one_line_naming_the_option(argv, option, capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(argv)
    assert exit_.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    last = err.rstrip("\n").splitlines()[-1]
    paths = {path for path, _ in COMMANDS}
    words = max(n for n in range(len(argv) + 1) if " ".join(argv[:n]) in paths)
    prog = " ".join(["rigctl", *argv[:words]])
    assert last.startswith(f"{prog}: error: argument {option}: expected "), last
    assert last.endswith(f"got {argv[argv.index(option) + 1]!r}"), last
    assert "Traceback" not in err


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_bad_number_is_refused_by_rigctl_itself():
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "bench", "robustness", "--jobs", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == EXIT_USAGE
    assert done.stderr.splitlines()[-1] == (
        "rigctl bench robustness: error: argument --jobs: expected a whole number >= 1, got '0'"
    )
    assert done.stdout == ""


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


CLIENT_ARGVS = [
    ["status"],
    ["status", "--watch", "--json", "--timeout", "2"],
    ["target", "--alpha-deg", "5", "--beta-deg", "-2", "--rig-id", "bench"],
    ["program", "prog.json", "--zenoh-connect", "tcp/127.0.0.1:7450"],
    ["arm"], ["disarm"], ["estop"], ["reset", "--timeout", "0.5"],
]  # fmt: skip


def _comparable(args: argparse.Namespace) -> dict:
    # the handlers are closures made per parser: compared by the function they wrap
    seen = vars(args).copy()
    handler = seen.pop("handler")
    return {**seen, "handler": getattr(handler, "__wrapped__", handler).__qualname__}


@pytest.mark.parametrize("argv", CLIENT_ARGVS, ids=lambda a: " ".join(a))
def test_the_clients_own_parser_parses_as_the_whole_one(argv):
    """`rigctl status` builds only the client commands' parser (its start-up): it reads
    every client command line as the whole parser does, and says the same help."""
    from rig.cli import build_parser
    from rig.cli.client import COMMANDS

    whole, own = build_parser(), build_parser(command=argv[0])
    assert _comparable(own.parse_args(argv)) == _comparable(whole.parse_args(argv))
    assert set(_subparsers(own)) == set(COMMANDS)
    assert _subparsers(own)[argv[0]].format_help() == _subparsers(whole)[argv[0]].format_help()


def test_the_command_modules_list_every_command_in_the_whole_parsers_order():
    """`rig.cli.COMMAND_MODULES` (what `main` builds one module's parser from) names
    every command of the whole parser once, in its order (its --help's)."""
    from rig.cli import command_module

    listed = [name for _, names in COMMAND_MODULES for name in names]
    assert listed == list(_subparsers(build_parser()))
    assert command_module("sim") == "sim_command" and command_module("--help") is None


COMMAND_ARGVS = [
    *CLIENT_ARGVS,
    ["run", "--sim", "--duration", "1"],
    ["run", "--sim", "--lockstep", "--duration", "2", "--scenario", "x.toml"],
    ["sim", "--listen", "127.0.0.1:0", "--listen-canframe", "@"],
    ["check-config", "x.toml"],
    ["bench", "timing"],
    ["monitor"],
    ["record", "--out", "out.csv", "--json"],
]


@pytest.mark.parametrize("argv", COMMAND_ARGVS, ids=lambda a: " ".join(a))
def test_a_commands_own_parser_parses_as_the_whole_one(argv):
    """`rigctl run` (or any command named first) builds only the parser of the module
    that adds it (its start-up, and its simulator's): it reads the command line as the
    whole parser does."""
    whole, own = build_parser(), build_parser(command=argv[0])
    assert _comparable(own.parse_args(argv)) == _comparable(whole.parse_args(argv))


@pytest.mark.parametrize("module", [module for module, _ in COMMAND_MODULES])
def test_a_modules_own_parser_holds_its_commands_with_the_whole_ones_help(module):
    """Each module's own parser has exactly the commands `COMMAND_MODULES` gives it
    (so the table is what its `register` adds), each with the whole parser's help."""
    names = dict(COMMAND_MODULES)[module]
    whole, own = _subparsers(build_parser()), _subparsers(build_parser(command=names[0]))
    assert list(own) == list(names)
    for name in names:
        assert own[name].format_help() == whole[name].format_help(), name


def test_the_collector_is_paused_for_a_start_up_and_back_as_it_was():
    import gc

    from rig.cli.common import collector_paused

    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
    assert gc.isenabled()
    with pytest.raises(RuntimeError), collector_paused():
        raise RuntimeError("a start-up that failed")
    assert gc.isenabled()
    with collector_paused(False):  # a lockstep run: left alone
        assert gc.isenabled()
    gc.disable()
    try:
        with collector_paused():  # off before (the loop froze the heap): stays off
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
