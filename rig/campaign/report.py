"""A campaign's report: the table per case (CSV and JSON) and a Markdown summary.

Every table's columns are `rig.campaign.figures.COLUMNS` (CaseResult's fields). The
failing cases come first, in the summary and in the terminal's lines, each with its
figures, what it failed and the command that runs it alone; then the passing ones.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.campaign.figures import COLUMNS, CaseResult

CSV_NAME = "cases.csv"
JSON_NAME = "cases.json"
SUMMARY_NAME = "summary.md"


@dataclass(frozen=True, slots=True)
class ReportHeader:
    """What ran: the campaign, its file, the configuration (its hash), where it ran."""

    campaign: str
    description: str
    file: str
    config_hash: str
    engine: str  # where: "in this process", "on the Dask cluster at tcp://...", ...
    wall_s: float
    cases_planned: int


def failing_first(results: Sequence[CaseResult]) -> list[CaseResult]:
    """The failing cases (in campaign order), then the passing ones."""
    return [r for r in results if not r.passed] + [r for r in results if r.passed]


def write_report(out: Path, header: ReportHeader, results: Sequence[CaseResult]) -> list[Path]:
    """cases.csv, cases.json and summary.md in `out` (made if need be); their paths."""
    out.mkdir(parents=True, exist_ok=True)
    ordered = failing_first(results)
    csv_path = out / CSV_NAME
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for result in ordered:
            writer.writerow({k: _cell(v) for k, v in result.row().items()})
    json_path = out / JSON_NAME
    document = {
        "campaign": header.campaign,
        "file": header.file,
        "config_hash": header.config_hash,
        "engine": header.engine,
        "wall_s": round(header.wall_s, 3),
        "cases_planned": header.cases_planned,
        "passed": sum(r.passed for r in results),
        "failed": sum(not r.passed for r in results),
        "columns": list(COLUMNS),
        "cases": [r.json_row() for r in ordered],
    }
    json_path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    summary_path = out / SUMMARY_NAME
    summary_path.write_text(markdown(header, ordered), encoding="utf-8")
    return [csv_path, json_path, summary_path]


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # every digit: the CSV holds the same figure as the JSON
    return value


def _mrad(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def _fault(result: CaseResult) -> str:
    return f"{result.first_fault} @ {result.fault_cycle}" if result.first_fault else "none"


def markdown(header: ReportHeader, ordered: Sequence[CaseResult]) -> str:
    failed = [r for r in ordered if not r.passed]
    passed = [r for r in ordered if r.passed]
    lines = [
        f"# Campaign: {header.campaign}",
        "",
        header.description,
        "",
        f"- file: `{header.file}`; configuration hash `{header.config_hash}`",
        f"- ran {header.engine}, {header.wall_s:.1f} s wall",
        f"- **{len(passed)} of {len(ordered)} cases pass**, {len(failed)} fail"
        + (
            f"; {header.cases_planned - len(ordered)} not run (interrupted)"
            if header.cases_planned > len(ordered)
            else ""
        ),
        "",
        "Figures: the first fault's kind @ the cycle it latched in; the worst segment's",
        "tracking RMS and max against the plant's true angles (mrad); the true angles'",
        "peak-to-peak over the hold's tail (mrad). A case's run stops at its first fault.",
        "",
    ]
    table = (
        "| case | first fault | worst RMS (segment) | worst max (segment) | hold p-p | why |",
        "| --- | --- | --- | --- | --- | --- |",
    )
    for title, group in (("Failing cases", failed), ("Passing cases", passed)):
        if not group:
            continue
        lines += [f"## {title}", "", *table]
        for r in group:
            lines.append(
                f"| `{r.case}` | {_fault(r)} | {_mrad(r.worst_rms_mrad)} ({r.worst_rms_segment})"
                f" | {_mrad(r.worst_max_mrad)} ({r.worst_max_segment}) | {_mrad(r.hold_pp_mrad)}"
                f" | {_escape(r.why) or 'pass'} |"
            )
        lines.append("")
        if group is failed:
            lines += ["Each alone:", "", "```sh", *(r.reproduce for r in failed), "```", ""]
            for r in failed:
                if r.plant_detail:
                    lines.append(f"- `{r.case}`: plant {r.plant_detail}")
                if r.faults:
                    lines.append(f"- `{r.case}`: {_escape(r.faults)}")
            lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def terminal_lines(ordered: Sequence[CaseResult]) -> list[str]:
    """One line per case, the failing first: FAIL or pass, its id, its figures, why."""
    lines = []
    for r in ordered:
        mark = "pass" if r.passed else "FAIL"
        line = (
            f"{mark}  {r.case}  fault {_fault(r)}  RMS {_mrad(r.worst_rms_mrad)}"
            f"  max {_mrad(r.worst_max_mrad)} mrad"
        )
        if r.hold_pp_mrad is not None:
            line += f"  hold p-p {r.hold_pp_mrad:.4f}"
        if not r.passed:
            line += f"\n      {r.why}\n      alone: {r.reproduce}"
        lines.append(line)
    return lines
