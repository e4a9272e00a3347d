"""The repository keeps its promises: README commands, CI, layout boundaries."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = text.split("```sh\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_readme_opens_with_the_run_and_test_commands():
    run, test = _readme_commands()[:2]
    assert "pip install" in run and "rigctl " in run
    assert "pip install" in test and "pytest" in test


def test_ci_runs_the_readme_test_command_verbatim():
    ci_lines = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _readme_commands()[1] in ci_lines


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def _imported_modules(path: Path) -> set[str]:
    """Every module `path` imports, dotted, at any level (functions included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


ROOF = ("rig/cli", "rig/rigctl.py")
"""The roof: what assembles and operates the rig (the command line and its entry point).
It may import every floor below it; nothing below imports it."""


def _in_roof(path: Path) -> bool:
    relative = path.relative_to(ROOT).as_posix()
    return any(relative == roof or relative.startswith(roof + "/") for roof in ROOF)


def _imports_the_roof(path: Path) -> bool:
    return any(m == "rig.cli" or m.startswith("rig.cli.") for m in _imported_modules(path))


def test_layout_boundaries():
    """The floors (docs/design.md, layout), with no exemption: the ground floor (rig/
    but its roof) imports neither controller/, plant_sim/ nor the roof, in any function;
    controller/ and plant_sim/ never import each other nor the roof; the roof (rig/cli/,
    rig/rigctl.py) may import every floor below it. (Where the roof imports inside
    functions, that is for start-up time, and says so there.)"""
    checked = 0
    for path in (ROOT / "rig").rglob("*.py"):
        if _in_roof(path):
            continue
        found = _imports(path)
        assert not found & {"controller", "plant_sim"}, f"{path} imports {found}"
        assert not _imports_the_roof(path), f"{path} (the ground floor) imports rig.cli"
        checked += 1
    for path in (ROOT / "controller").rglob("*.py"):
        assert "plant_sim" not in _imports(path), path
        assert not _imports_the_roof(path), f"{path} imports rig.cli"
    for path in (ROOT / "plant_sim").rglob("*.py"):
        assert "controller" not in _imports(path), path
        assert not _imports_the_roof(path), f"{path} imports rig.cli"
    assert checked > 20, "the ground floor was not walked"


# --- the README's tables say what the code does --------------------------------------


def _readme() -> str:
    return (ROOT / "README.md").read_text()


def _row(table_start: str) -> str:
    """The README's table row that starts with `table_start`."""
    rows = [line for line in _readme().splitlines() if line.startswith(table_start)]
    assert len(rows) == 1, f"{table_start!r}: {len(rows)} rows"
    return rows[0]


def _exit_codes(text: str) -> set[int]:
    """The codes of a row's "exit 0 ok, 1 refused (why), 2 ...": numbers that open the
    list or follow a comma, parentheses left out, up to the end of the sentence."""
    import re

    listed = re.sub(r"\([^)]*\)", "", text.split(" exit ", 1)[1])
    listed = re.split(r"[;|]", listed, maxsplit=1)[0]
    return {int(n) for n in re.findall(r"(?:^|, )(\d+)\b", listed)}


MODULE_LINES = 600
"""A module of the project beyond this many lines holds one thing and says so: its
docstring states why it is one module "at this size" (issue 14's rule)."""


def test_a_long_module_says_why_it_is_one():
    """Every module of rig/, controller/, plant_sim/ and tools/ over MODULE_LINES lines
    states, in its docstring, why it is one module at this size; a long module without
    the reason fails, naming it."""
    unexplained = []
    for folder in ("rig", "controller", "plant_sim", "tools"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            text = path.read_text()
            if text.count("\n") <= MODULE_LINES:
                continue
            docstring = ast.get_docstring(ast.parse(text)) or ""
            if "at this size" not in docstring:
                unexplained.append(f"{path.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not unexplained, "split these, or say at their top why each is one: " + ", ".join(
        unexplained
    )


def test_readme_node_timeouts_are_the_configs():
    from rig.config import load_config

    config = load_config()
    valve = _row("| valve nodes 1, 2 |")
    ms = config.valve_nodes.command_timeout_s * 1e3
    assert f"no valid command for {ms:g} ms (`command_timeout_s`)" in valve
    safety = config.safety
    text = " ".join(_readme().split())
    assert f"transducers {safety.transducer_timeout_s * 1e3:g} ms" in text
    assert f"valve heartbeats and HPU status {safety.valve_status_timeout_s * 1e3:g} ms" in text
    assert safety.hpu_status_timeout_s == safety.valve_status_timeout_s
    window = f"{safety.e2e_window_s * 1e3:g} ms"
    assert f"repeated counters) more than {safety.e2e_error_limit} within {window}" in text
    assert (
        f"more than {safety.bus_error_limit} within {safety.bus_error_window_s * 1e3:g} ms" in text
    )


def test_readme_exit_codes_are_the_commands():
    from rig.cli import client, record, replay

    assert _exit_codes(_row("| `rigctl record --out FILE")) == {
        client.EXIT_OK, record.EXIT_WRITE_FAILED, client.EXIT_USAGE, client.EXIT_NO_CONTROLLER
    }  # fmt: skip
    assert _exit_codes(_row("| `rigctl arm` / `disarm`")) == {
        client.EXIT_OK, client.EXIT_REFUSED, client.EXIT_USAGE, client.EXIT_NO_CONTROLLER
    }  # fmt: skip
    assert _exit_codes(_row("| `rigctl replay FILE")) == {
        replay.EXIT_OK, replay.EXIT_DIVERGED, replay.EXIT_USAGE
    }  # fmt: skip


def test_readme_roles_are_the_access_control():
    """The roles table against rig.zenoh_session.acl_config: what each role's
    row says it may do is what the rules allow, message for message."""
    from rig.zenoh_session import acl_config

    acl = acl_config("tvc", operators=("operator",))
    rules = {rule["id"]: rule for rule in acl["rules"]}
    policies = {p["id"]: p for p in acl["policies"]}

    def allowed(flow: str, subject: str) -> set[tuple[str, str]]:
        out = set()
        for policy in policies.values():
            if subject not in policy["subjects"]:
                continue
            for rule_id in policy["rules"]:
                rule = rules[rule_id]
                if flow in rule["flows"]:
                    out |= {(m, k) for m in rule["messages"] for k in rule["key_exprs"]}
        return out

    controller = _row("| controller |")
    for words in ("publish `state` and `status`", "hold `alive`", "serve the queryables"):
        assert words in controller
    assert allowed("egress", "anyone") == {
        (m, "rig/tvc/**") for m in ("put", "liveliness_token", "declare_queryable", "reply")
    }
    viewer = _row("| viewer |")
    assert "subscribe to anything under `rig/<id>/`" in viewer and "ask `status`" in viewer
    watch = {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}
    assert allowed("ingress", "anyone") == {(m, "rig/tvc/**") for m in watch} | {
        ("query", "rig/tvc/status")
    }
    assert "send commands (`cmd/*`)" in _row("| operator |")
    assert allowed("ingress", "operator users") == {("query", "rig/tvc/cmd/**")}


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_repository_carries_its_own_design_and_points_nowhere_outside():
    import subprocess

    assert (ROOT / "docs" / "design.md").is_file()
    assert "docs/design.md" in _readme()
    outside = ("../" + "shared", "DESIGN" + ".md")  # spelt apart: not found in this file
    found = subprocess.run(
        ["git", "grep", "-n", "-F", "-e", outside[0], "-e", outside[1], "--", ":!.ci/*"],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert found.stdout == "", found.stdout


# --- the README for a newcomer --------------------------------------------------------


def _github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped (letters,
    digits, `_`, `-` and spaces kept), each space a hyphen."""
    import re

    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_readme_contents_link_every_section_in_order():
    """The contents near the top link each `##` section by its GitHub anchor, in the
    order of the sections, and nothing else."""
    import re

    text = _readme()
    sections = [line[3:] for line in text.splitlines() if line.startswith("## ")]
    contents = text.split("**Contents**", 1)[1].split("\n## ", 1)[0]
    linked = re.findall(r"\]\(#([^)]+)\)", contents)
    assert linked == [_github_anchor(s) for s in sections]
    assert text.index("**Contents**") < text.index("\n## ")  # before the first section
    assert _github_anchor("Bus logs and replay: `--can-log`, `rigctl replay`") == (
        "bus-logs-and-replay---can-log-rigctl-replay"
    )


@pytest.mark.realtime
@pytest.mark.loop_free
def test_readme_bus_budget_is_the_one_rig_busload_prints():
    import subprocess
    import sys

    printed = subprocess.run(
        [sys.executable, "-m", "rig.busload"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    classic = printed.split("\n\n", 1)[0].strip()
    assert classic in _readme()
