"""An acceptance run's report: `report.md` and `report.html` (the header, every test
with its figure and each limit's PASS/FAIL and margin, the failing tests first) and
`report.json` (the same, from the header's and the results' dataclasses: one schema).

The header names what was tested and with what: the procedure (its file and that
file's SHA-256), the rig id, the configuration's checksum (`rig.config.config_hash` of
the effective configuration: the SHA-256 of its canonical JSON, every section, secrets
redacted, as run, the seed included), the software (the package's version and, in a
git checkout, the commit and whether the tree had changes), the date (UTC) and the
mode (lockstep with its seed, or live at an endpoint).
"""

from __future__ import annotations

import dataclasses
import enum
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.acceptance.analyse import Status, TestResult
from rig.acceptance.verdict import Check

MARKDOWN_NAME = "report.md"
HTML_NAME = "report.html"
JSON_NAME = "report.json"
SCHEMA = "rig.acceptance/1"
"""report.json's `schema`: its version, raised when a field changes meaning."""


@dataclass(frozen=True, slots=True)
class ReportHeader:
    """What was tested, with what, when and how (the module's docstring says each)."""

    procedure: str
    description: str
    file: str
    file_sha256: str
    rig_id: str
    config_file: str
    config_sha256: str
    config_hashed: str  # what the checksum covers
    software_version: str
    git_commit: str | None  # None: not run from a git checkout
    date_utc: str
    mode: str  # "lockstep, seed 1" or "live, tcp/127.0.0.1:7447"
    wall_s: float


def failing_first(results: Sequence[TestResult]) -> list[TestResult]:
    """The tests that did not pass (in procedure order), then the passing ones."""
    return [r for r in results if not r.passed] + [r for r in results if r.passed]


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, float) and value != value:  # NaN: JSON has none
        return None
    if isinstance(value, float) and value in (float("inf"), float("-inf")):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def as_json(value: Any) -> Any:
    """A result dataclass as JSON: its fields (those not marked json=False), enums by
    value, rows tagged with their type's name, non-finite floats as null."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        body: dict[str, Any] = {}
        for f in dataclasses.fields(value):
            if f.metadata.get("json", True):
                body[f.name] = as_json(getattr(value, f.name))
        return body
    if isinstance(value, list | tuple):
        return [
            {"type": type(v).__name__, **as_json(v)} if dataclasses.is_dataclass(v) else as_json(v)
            for v in value
        ]
    return _plain(value)


def document(header: ReportHeader, results: Sequence[TestResult]) -> dict[str, Any]:
    """report.json's content."""
    passed = sum(r.passed for r in results)
    return {
        "schema": SCHEMA,
        "header": as_json(header),
        "verdict": "PASS" if passed == len(results) else "FAIL",
        "passed": passed,
        "failed": len(results) - passed,
        "tests": [
            {**as_json(r), "passed": r.passed, "checks": [_check_json(c) for c in r.checks]}
            for r in results
        ],
    }


def _check_json(check: Check) -> dict[str, Any]:
    return {**as_json(check), "passed": check.passed, "text": check.describe()}


def write_report(out: Path, header: ReportHeader, results: Sequence[TestResult]) -> list[Path]:
    """report.md, report.html and report.json in `out` (made if need be; the figures,
    named in each result, already there); their paths."""
    out.mkdir(parents=True, exist_ok=True)
    ordered = failing_first(results)
    json_path = out / JSON_NAME
    text = json.dumps(document(header, results), indent=1, allow_nan=False)
    json_path.write_text(text + "\n", encoding="utf-8")
    md_path = out / MARKDOWN_NAME
    md_path.write_text(markdown(header, ordered), encoding="utf-8")
    html_path = out / HTML_NAME
    html_path.write_text(to_html(header, ordered), encoding="utf-8")
    return [md_path, html_path, json_path]


def header_rows(header: ReportHeader) -> list[tuple[str, str]]:
    commit = header.git_commit or "not a git checkout"
    return [
        ("procedure", f"{header.procedure} ({header.file})"),
        ("procedure file sha256", header.file_sha256),
        ("rig id", header.rig_id),
        ("configuration", header.config_file),
        ("configuration sha256", f"{header.config_sha256} ({header.config_hashed})"),
        ("software", f"rig {header.software_version}, git {commit}"),
        ("date (UTC)", header.date_utc),
        ("mode", header.mode),
        ("wall time", f"{header.wall_s:.1f} s"),
    ]


def _verdict_line(ordered: Sequence[TestResult]) -> str:
    passed = sum(r.passed for r in ordered)
    word = "PASS" if passed == len(ordered) else "FAIL"
    return f"{word}: {passed} of {len(ordered)} tests pass"


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _value(check: Check) -> str:
    if check.value is None:
        return "-"
    prefix = "> " if check.measured.value == "lower_bound" else ""
    return f"{prefix}{check.value:.4g}"


def _margin(check: Check) -> tuple[str, str]:
    if check.difference is None:
        return "-", "-"
    percent = "-" if check.percent is None else f"{check.percent:+.3g} %"
    return f"{check.difference:+.4g}", percent


CHECK_COLUMNS = ("figure", "at", "value", "limit", "margin", "margin %", "verdict", "note")


def _check_cells(check: Check) -> list[str]:
    sign = "<=" if check.bound.value == "max" else ">="
    margin, percent = _margin(check)
    return [
        f"{check.figure} ({check.unit})", check.at, _value(check), f"{sign} {check.limit:g}",
        margin, percent, check.verdict.value, check.note,
    ]  # fmt: skip


def markdown(header: ReportHeader, ordered: Sequence[TestResult]) -> str:
    lines = [f"# Acceptance report: {header.procedure}", ""]
    if header.description:
        lines += [header.description, ""]
    lines += ["| | |", "| --- | --- |"]
    lines += [f"| {k} | {_md(v)} |" for k, v in header_rows(header)]
    lines += ["", f"**{_verdict_line(ordered)}**", ""]
    lines += [
        "Margin: how far the value is inside its limit (limit - value for a maximum, value -",
        "limit for a minimum), negative when outside, and in % of the limit. A value",
        "'> x' is a lower bound: the figure was not reached within what was measured.",
        "",
    ]
    for r in ordered:
        lines += [f"## {r.status.value}: test[{r.index}] {r.name} ({r.kind.value})", ""]
        if r.axis:
            lines += [f"Axis: {r.axis}.", ""]
        if r.message:
            lines += [_md(r.message), ""]
        for name in r.figures:
            lines += [f"![{r.name}]({name})", ""]
        if r.checks:
            lines += ["| " + " | ".join(CHECK_COLUMNS) + " |", "|" + " --- |" * len(CHECK_COLUMNS)]
            lines += ["| " + " | ".join(_md(c) for c in _check_cells(ch)) + " |" for ch in r.checks]
            lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def to_html(header: ReportHeader, ordered: Sequence[TestResult]) -> str:
    e = html.escape
    passed = all(r.passed for r in ordered)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>Acceptance report: {e(header.procedure)}</title>",
        "<style>body{font-family:sans-serif;max-width:60em;margin:1em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;"
        "font-size:90%}.PASS{color:#060}.FAIL,.REFUSED,.ERROR{color:#b00;font-weight:bold}"
        "img{max-width:100%}</style></head><body>",
        f"<h1>Acceptance report: {e(header.procedure)}</h1>",
    ]
    if header.description:
        parts.append(f"<p>{e(header.description)}</p>")
    parts.append("<table>")
    parts += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in header_rows(header)]
    parts.append("</table>")
    verdict = "PASS" if passed else "FAIL"
    parts.append(f'<p class="{verdict}"><strong>{e(_verdict_line(ordered))}</strong></p>')
    for r in ordered:
        parts.append(
            f'<h2><span class="{r.status.value}">{r.status.value}</span>: test[{r.index}]'
            f" {e(r.name)} ({e(r.kind.value)})</h2>"
        )
        if r.axis:
            parts.append(f"<p>Axis: {e(r.axis)}.</p>")
        if r.message:
            parts.append(f"<p>{e(r.message)}</p>")
        for name in r.figures:
            parts.append(f'<p><a href="{e(name)}"><img src="{e(name)}" alt="{e(r.name)}"></a></p>')
        if r.checks:
            parts.append("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in CHECK_COLUMNS))
            for ch in r.checks:
                cells = _check_cells(ch)
                row = "".join(
                    f'<td class="{e(c)}">{e(c)}</td>' if i == 6 else f"<td>{e(c)}</td>"
                    for i, c in enumerate(cells)
                )
                parts.append(f"<tr>{row}</tr>")
            parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def closest(checks: Sequence[Check]) -> Check:
    """The check with the smallest margin in % of its limit (in its unit for a limit
    of 0)."""
    return min(
        checks,
        key=lambda c: c.percent if c.percent is not None else c.difference or 0.0,
    )


def terminal_lines(ordered: Sequence[TestResult]) -> list[str]:
    """Per test, failing first: its status and name; for one that did not pass, why:
    each failing check with its value, limit and margin, or the refusal or error; for
    one that passed, the check closest to its limit."""
    lines = []
    for r in ordered:
        mark = "pass" if r.passed else r.status.value
        line = f"{mark}  test[{r.index}] {r.name} ({r.kind.value})"
        if r.status in (Status.REFUSED, Status.ERROR):
            lines += [line, f"      {r.message}"]
            continue
        failed = len(r.failed_checks)
        lines.append(f"{line}: {len(r.checks)} checks" + (f", {failed} fail" if failed else ""))
        if not failed and r.checks:  # the one closest to its limit
            lines.append(f"      closest: {closest(r.checks).describe()}")
        for check in r.failed_checks:
            lines.append(f"      {check.key}: {check.describe()}")
    return lines
