"""A campaign file, parsed: a matrix of lockstep cases and what each case must do to pass.

A campaign is a TOML file (README, "Test campaigns"):

    name = "regression, fast"
    description = "every shipped scenario once, the demo's first seconds"
    duration_s = 2.3              # each case's simulated time (a matrix may say its own)
    programs = ["demo"]           # axes every [[matrix]] starts from (optional)
    plants = ["nominal"]
    seeds = [1]

    [pass]                        # the criteria every matrix starts from (optional)
    fault = "none"
    tracking.cone_sweep = { rms_mrad = 1.0, max_mrad = 3.0 }

    [[matrix]]
    name = "link"
    scenarios = ["silent_bus", "sensor_faults", "mine/x.toml"]
    pass = { fault = "SENSOR_TIMEOUT", within_cycles = 16 }

A matrix's cases are every combination of its scenarios, plants, programs and seeds.

- scenarios: "nominal" (no faults), a shipped scenario's name (config/scenarios/NAME.toml)
  or a scenario file's path (relative to the campaign file).
- plants: "nominal" (the configuration's own [plant.mismatch]), "envelope_corners"
  (the robust law's 64 corners, `rigctl bench robustness`), or a table of
  [plant.mismatch] keys (any of them; the others are the configuration's) with an
  optional `name` and `transducer_latency_s`. A scenario's own [mismatch] keys win over
  the plant's, as they do over [plant.mismatch].
- programs: "demo" (`rigctl run --sim`'s) or a program file's path (JSON or TOML, as
  `rigctl program` reads it; relative to the campaign file).
- seeds: the simulator's noise seeds ([plant] seed; default the configuration's).

Pass criteria (`[pass]`, overridden key by key by a matrix's `pass`; `tracking` phase
by phase):

- `fault = "none"`: no fault may latch; or a fault kind (`rig.fault_kinds.FaultKind`'s
  name, as fault lines show it): the first fault to latch is of that kind, and with
  `within_cycles = N` it latches within N cycles of `from_s` (default: the scenario's
  first event; 0 s for a scenario without events), not before.
- `tracking.PHASE = { rms_mrad = R, max_mrad = M, after_s = T }`: every segment of that
  phase (a program segment's phase: move, dwell, cone_approach, cone_sweep, cone_stop,
  hold, ...) that the run has tracks the plant's true angles within R (RMS) and M
  (max), mrad, after its first T seconds (default 0: all of it).
- `hold = { tail_s = T, peak_to_peak_mrad = P }`: the run's last T seconds are at rest
  in a dwell or hold, and the true angles' peak-to-peak there (the larger axis) is
  under P. With `ends_s = [t1, t2, ...]` (run times, s, rising), the T seconds before
  each of those times instead: a hold disturbed in steps (a scenario's sensor offset
  steps), settled before each next one.

Every error names its key, the value found and what was expected, and all of a file's
errors are reported at once (`ConfigError`, as a configuration's). Parsing is pure: the
files a campaign names are checked to exist here and read by the command
(`rig.cli.campaign_run`), which adds their errors to the same list.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Any

from rig.campaign.model import (
    DEMO,
    NO_FAULT,
    NOMINAL,
    Campaign,
    Criteria,
    HoldSettling,
    Matrix,
    PlantSet,
    PlantSpec,
    ProgramRef,
    ScenarioRef,
    SegmentBound,
)
from rig.config import (
    ConfigError,
    ConfigIssue,
    IssueKind,
    MismatchConfig,
    RigConfig,
    build_table,
    parse_toml,
    read_toml_file,
)
from rig.fault_kinds import FaultKind

_LABEL = re.compile(r"^[A-Za-z0-9_.+-]+$")
_LABEL_EXPECTED = "a name of letters, digits and _ . + - (it goes into the case's id)"

# --- parsing -----------------------------------------------------------------------

_TOP_LEVEL = (
    "name", "description", "duration_s", "scenarios", "plants", "programs", "seeds", "pass",
    "matrix",
)  # fmt: skip
_AXES = ("scenarios", "plants", "programs", "seeds", "duration_s")
_MATRIX_KEYS = ("name", *_AXES, "pass")
_PASS_KEYS = ("fault", "within_cycles", "from_s", "tracking", "hold")
_BOUND_KEYS = ("rms_mrad", "max_mrad", "after_s")
_PLANT_EXTRA = ("name", "transducer_latency_s")


def load_campaign(
    path: str | Path, config: RigConfig, scenarios: Path, phases: Collection[str]
) -> Campaign:
    """Read and validate a campaign file; raise ConfigError listing every problem.

    config: the rig's configuration (its [plant.mismatch] and seed are the defaults);
    scenarios: the shipped scenarios' folder (a scenario named without a path);
    phases: the segment phases a `tracking` bound may name.
    """
    path = Path(path)
    return campaign_from_mapping(read_toml_file(path), path, config, scenarios, phases)


def parse_campaign(
    text: str,
    source: Path,
    config: RigConfig,
    scenarios: Path,
    phases: Collection[str],
) -> Campaign:
    """`load_campaign` of a text; relative paths are taken from `source`'s folder."""
    return campaign_from_mapping(parse_toml(text, str(source)), source, config, scenarios, phases)


def campaign_from_mapping(
    data: dict[str, Any],
    source: Path,
    config: RigConfig,
    scenarios: Path,
    phases: Collection[str],
) -> Campaign:
    issues: list[ConfigIssue] = []
    reader = _Reader(source.parent, config, scenarios, frozenset(phases), issues)
    for key in data:
        if key not in _TOP_LEVEL:
            issues.append(ConfigIssue.unknown(key, data[key], _TOP_LEVEL))
    name = reader.text(data, "name", "", source.stem)
    description = reader.text(data, "description", "", "")
    defaults = {key: data[key] for key in _AXES if key in data}
    base_pass = reader.criteria_table(data.get("pass", {}), "pass.")
    raw_matrices = data.get("matrix")
    matrices: list[Matrix] = []
    if raw_matrices is None:
        issues.append(
            ConfigIssue("matrix", None, "one or more [[matrix]] tables", IssueKind.MISSING)
        )
    elif not isinstance(raw_matrices, list) or not raw_matrices:
        issues.append(ConfigIssue("matrix", raw_matrices, "one or more [[matrix]] tables"))
    else:
        names: set[str] = set()
        for i, raw in enumerate(raw_matrices):
            matrix = reader.matrix(raw, i, defaults, base_pass)
            if matrix is None:
                continue
            if matrix.name in names:
                issues.append(
                    ConfigIssue(f"matrix[{i}].name", matrix.name, "a name no other matrix has")
                )
            names.add(matrix.name)
            matrices.append(matrix)
    if issues:
        # a campaign-wide key every matrix inherits is reported once, not per matrix
        unique: dict[tuple[str, str, str, IssueKind], ConfigIssue] = {}
        for issue in issues:
            unique.setdefault((issue.key, repr(issue.value), issue.expected, issue.kind), issue)
        raise ConfigError(str(source), list(unique.values()))
    return Campaign(name, description, source, tuple(matrices))


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


class _Reader:
    """The parse of one file: where its relative paths start, the defaults it needs,
    and the list every problem goes to."""

    def __init__(
        self,
        folder: Path,
        config: RigConfig,
        scenarios: Path,
        phases: frozenset[str],
        issues: list[ConfigIssue],
    ) -> None:
        self.folder = folder
        self.config = config
        self.scenarios = scenarios
        self.phases = phases
        self.issues = issues

    def problem(self, key: str, value: Any, expected: str) -> None:
        self.issues.append(ConfigIssue(key, value, expected))

    def text(self, table: dict[str, Any], key: str, prefix: str, default: str) -> str:
        value = table.get(key, default)
        if not isinstance(value, str):
            self.problem(f"{prefix}{key}", value, "a string")
            return default
        return value

    def number(
        self, value: Any, key: str, check: Callable[[float], bool], expected: str
    ) -> float | None:
        if not _is_number(value) or not check(value):
            self.problem(key, value, expected)
            return None
        return float(value)

    def label(self, value: Any, key: str) -> str | None:
        if not isinstance(value, str) or not _LABEL.match(value):
            self.problem(key, value, _LABEL_EXPECTED)
            return None
        return value

    def listed(self, value: Any, key: str, what: str) -> list[Any]:
        if not isinstance(value, list) or not value:
            self.problem(key, value, f"a list of one or more {what}")
            return []
        return value

    # --- a matrix ------------------------------------------------------------------

    def matrix(
        self, raw: Any, i: int, defaults: dict[str, Any], base_pass: dict[str, Any]
    ) -> Matrix | None:
        prefix = f"matrix[{i}]."
        if not isinstance(raw, dict):
            self.problem(f"matrix[{i}]", raw, "a table")
            return None
        before = len(self.issues)
        for key in raw:
            if key not in _MATRIX_KEYS:
                self.issues.append(ConfigIssue.unknown(f"{prefix}{key}", raw[key], _MATRIX_KEYS))
        name = self.label(raw.get("name", f"matrix{i}"), f"{prefix}name")
        # an axis the matrix leaves out is the campaign's (its key named where it is)
        axes = {}
        for key in _AXES:
            if key in raw:
                axes[key] = (raw[key], f"{prefix}{key}")
            elif key in defaults:
                axes[key] = (defaults[key], key)
        scenarios = self.scenario_axis(*axes.get("scenarios", (None, f"{prefix}scenarios")))
        plants = self.plant_axis(*axes.get("plants", ([NOMINAL], "plants")))
        programs = self.program_axis(*axes.get("programs", ([DEMO], "programs")))
        seeds = self.seed_axis(*axes.get("seeds", ([self.config.plant.seed], "seeds")))
        duration = self.duration(*axes.get("duration_s", (None, f"{prefix}duration_s")))
        own = self.criteria_table(raw.get("pass", {}), f"{prefix}pass.")
        merged = {**base_pass, **own}
        merged["tracking"] = {**base_pass.get("tracking", {}), **own.get("tracking", {})}
        criteria = self.criteria(merged, own, f"{prefix}pass.")
        if len(self.issues) > before or name is None or duration is None or criteria is None:
            return None
        return Matrix(
            name, tuple(scenarios), tuple(plants), tuple(programs), tuple(seeds), duration,
            criteria,
        )  # fmt: skip

    def duration(self, value: Any, key: str) -> float | None:
        if value is None:
            self.issues.append(
                ConfigIssue(key, None, "a simulated time > 0 (s)", IssueKind.MISSING)
            )
            return None
        return self.number(value, key, lambda v: v > 0, "a simulated time > 0 (s)")

    def unique(self, labels: Iterable[str], key: str, what: str) -> None:
        seen: set[str] = set()
        for label in labels:
            if label in seen:
                self.problem(key, label, f"{what} listed once (their names make the case ids)")
            seen.add(label)

    def scenario_axis(self, value: Any, key: str) -> list[ScenarioRef]:
        if value is None:
            self.issues.append(
                ConfigIssue(key, None, "a list of one or more scenarios", IssueKind.MISSING)
            )
            return []
        refs = []
        for j, entry in enumerate(self.listed(value, key, "scenarios")):
            where = f"{key}[{j}]"
            if not isinstance(entry, str) or not entry:
                self.problem(where, entry, f"'{NOMINAL}', a shipped scenario's name or a path")
                continue
            if entry == NOMINAL:
                refs.append(ScenarioRef(NOMINAL, None))
                continue
            path = self.file(entry, where, self.scenarios, "scenario")
            if path is not None:
                refs.append(ScenarioRef(path.stem, path, where))
        self.unique((r.label for r in refs), key, "each scenario")
        return refs

    def program_axis(self, value: Any, key: str) -> list[ProgramRef]:
        refs = []
        for j, entry in enumerate(self.listed(value, key, "programs")):
            where = f"{key}[{j}]"
            if not isinstance(entry, str) or not entry:
                self.problem(where, entry, f"'{DEMO}' or a program file's path")
                continue
            if entry == DEMO:
                refs.append(ProgramRef(DEMO, None))
                continue
            path = self.file(entry, where, None, "program")
            if path is not None:
                refs.append(ProgramRef(path.stem, path, where))
        self.unique((r.label for r in refs), key, "each program")
        return refs

    def file(self, entry: str, key: str, shipped: Path | None, what: str) -> Path | None:
        """A named file: a bare name (no folder, no .toml) is a shipped one's, else a path
        from the campaign file's folder; None (and an issue) when there is no such file."""
        if shipped is not None and "/" not in entry and not entry.endswith(".toml"):
            path = shipped / f"{entry}.toml"
            names = sorted(p.stem for p in shipped.glob("*.toml"))
            expected = f"'{NOMINAL}', a shipped scenario ({', '.join(names)}) or a file's path"
        else:
            path = self.folder / entry
            expected = f"a readable {what} file (from {self.folder})"
        if not path.is_file():
            self.problem(key, entry, expected)
            return None
        return path

    def seed_axis(self, value: Any, key: str) -> list[int]:
        seeds = []
        for j, entry in enumerate(self.listed(value, key, "seeds")):
            if not isinstance(entry, int) or isinstance(entry, bool) or entry < 0:
                self.problem(f"{key}[{j}]", entry, "an integer >= 0 (the simulator's seed)")
                continue
            seeds.append(entry)
        self.unique((str(s) for s in seeds), key, "each seed")
        return seeds

    def plant_axis(self, value: Any, key: str) -> list[PlantSpec | PlantSet]:
        plants: list[PlantSpec | PlantSet] = []
        sets = [s.value for s in PlantSet]
        for j, entry in enumerate(self.listed(value, key, "plants")):
            where = f"{key}[{j}]"
            if isinstance(entry, str):
                if entry == NOMINAL:
                    plants.append(PlantSpec(NOMINAL, self.config.plant.mismatch))
                elif entry in sets:
                    plants.append(PlantSet(entry))
                else:
                    expected = f"'{NOMINAL}', one of {', '.join(map(repr, sets))} or a table"
                    self.problem(where, entry, f"{expected} of [plant.mismatch] keys")
                continue
            spec = self.plant_table(entry, where, j)
            if spec is not None:
                plants.append(spec)
        self.unique((p.label for p in plants if isinstance(p, PlantSpec)), key, "each plant")
        return plants

    def plant_table(self, raw: Any, key: str, j: int) -> PlantSpec | None:
        if not isinstance(raw, dict):
            self.problem(key, raw, f"'{NOMINAL}', a named set or a table")
            return None
        before = len(self.issues)
        label = self.label(raw.get("name", f"plant{j}"), f"{key}.name")
        latency = None
        if "transducer_latency_s" in raw:
            latency = self.number(
                raw["transducer_latency_s"], f"{key}.transducer_latency_s", lambda v: v >= 0,
                "a latency >= 0 (s)",
            )  # fmt: skip
        factors = {k: v for k, v in raw.items() if k not in _PLANT_EXTRA}
        base = self.config.plant.mismatch
        # the base as TOML would give it (lists, not tuples): the scenario files' way
        plain = {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(base).items()
        }
        for name in factors:
            if name not in plain:
                self.issues.append(
                    ConfigIssue.unknown(f"{key}.{name}", factors[name], [*plain, *_PLANT_EXTRA])
                )
        known = {k: v for k, v in factors.items() if k in plain}
        mismatch = build_table(MismatchConfig, {**plain, **known}, f"{key}.", self.issues)
        if len(self.issues) > before or label is None or mismatch is None:
            return None
        detail = ", ".join(f"{name} {_show(value)}" for name, value in known.items()) + (
            f", transducer_latency_s {latency:g}" if latency is not None else ""
        )
        return PlantSpec(label, mismatch, latency, detail.lstrip(", "))

    # --- criteria ------------------------------------------------------------------

    def criteria_table(self, raw: Any, prefix: str) -> dict[str, Any]:
        """A `pass` table's valid keys, each checked alone (merged, then cross-checked
        in `criteria`)."""
        if not isinstance(raw, dict):
            self.problem(prefix.rstrip("."), raw, "a table")
            return {}
        out: dict[str, Any] = {}
        for key, value in raw.items():
            where = f"{prefix}{key}"
            if key == "fault":
                kinds = [k.name for k in FaultKind]
                if value == NO_FAULT or value in kinds:
                    out[key] = None if value == NO_FAULT else value
                else:
                    self.problem(where, value, f"'{NO_FAULT}' or a fault kind: {', '.join(kinds)}")
            elif key == "within_cycles":
                if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
                    out[key] = value
                else:
                    self.problem(where, value, "an integer >= 0 (cycles)")
            elif key == "from_s":
                number = self.number(value, where, lambda v: v >= 0, "a time >= 0 (s)")
                if number is not None:
                    out[key] = number
            elif key == "tracking":
                out[key] = self.tracking(value, where)
            elif key == "hold":
                ends = None
                if isinstance(value, dict):  # a copy: the file's mapping stays as read
                    value = dict(value)
                    ends = value.pop("ends_s", None)
                hold = build_table(HoldSettling, value, f"{where}.", self.issues)
                if ends is not None:
                    ends = self.hold_ends(ends, f"{where}.ends_s")
                if hold is not None:
                    hold = self.checked_hold(dataclasses.replace(hold, ends_s=ends), where)
                    if hold is not None and hold.ends_s is not None:
                        self.check_ends_after_tail(hold, where)
                    out[key] = hold
            else:
                self.issues.append(ConfigIssue.unknown(where, value, _PASS_KEYS))
        return out

    def hold_ends(self, raw: Any, where: str) -> tuple[float, ...] | None:
        """`ends_s`: a list of run times, rising, each > 0 (s)."""
        expected = "a list of one or more run times (s), each > 0, rising"
        if not isinstance(raw, list) or not raw:
            self.problem(where, raw, expected)
            return None
        ends = []
        for j, entry in enumerate(raw):
            number = self.number(entry, f"{where}[{j}]", lambda v: v > 0, "a time > 0 (s)")
            if number is None:
                return None
            ends.append(number)
        if any(b <= a for a, b in itertools.pairwise(ends)):
            self.problem(where, raw, expected)
            return None
        return tuple(ends)

    def check_ends_after_tail(self, hold: HoldSettling, where: str) -> None:
        assert hold.ends_s is not None
        if hold.ends_s[0] < hold.tail_s:
            self.problem(
                f"{where}.ends_s[0]", hold.ends_s[0], f"a time >= tail_s ({hold.tail_s:g} s)"
            )

    def checked_hold(self, hold: HoldSettling, where: str) -> HoldSettling | None:
        if hold.tail_s <= 0:
            self.problem(f"{where}.tail_s", hold.tail_s, "a positive duration (s)")
        if hold.peak_to_peak_mrad <= 0:
            self.problem(f"{where}.peak_to_peak_mrad", hold.peak_to_peak_mrad, "a bound > 0 (mrad)")
        return hold if hold.tail_s > 0 and hold.peak_to_peak_mrad > 0 else None

    def tracking(self, raw: Any, where: str) -> dict[str, SegmentBound]:
        if not isinstance(raw, dict):
            self.problem(where, raw, "a table of phases, each { rms_mrad, max_mrad }")
            return {}
        bounds = {}
        for phase, entry in raw.items():
            key = f"{where}.{phase}"
            if phase not in self.phases:
                self.issues.append(ConfigIssue.unknown(key, entry, sorted(self.phases)))
                continue
            if not isinstance(entry, dict):
                self.problem(key, entry, "a table of rms_mrad and/or max_mrad (and after_s)")
                continue
            values: dict[str, float | None] = {}
            for name, value in entry.items():
                if name not in _BOUND_KEYS:
                    self.issues.append(ConfigIssue.unknown(f"{key}.{name}", value, _BOUND_KEYS))
                elif name == "after_s":
                    values[name] = self.number(
                        value, f"{key}.{name}", lambda v: v >= 0, "a time >= 0 (s)"
                    )
                else:
                    values[name] = self.number(
                        value, f"{key}.{name}", lambda v: v > 0, "a bound > 0 (mrad)"
                    )
            if not {"rms_mrad", "max_mrad"} & set(values):
                self.problem(key, entry, "a table of rms_mrad and/or max_mrad (and after_s)")
            elif all(v is not None for v in values.values()):
                bounds[phase] = SegmentBound(**values)
        return bounds

    def criteria(self, merged: dict[str, Any], own: dict[str, Any], prefix: str) -> Criteria | None:
        """The merged criteria, checked across keys; a problem is named where the key
        that makes it is written (the matrix's `pass`, or the campaign's)."""
        fault = merged.get("fault")
        within = merged.get("within_cycles")
        from_s = merged.get("from_s")
        if fault is None and (within is not None or from_s is not None):
            key = "within_cycles" if within is not None else "from_s"
            self.problem(
                f"{prefix if key in own else 'pass.'}{key}",
                within if within is not None else from_s,
                "a fault kind in `fault` as well (a window for the fault expected)",
            )
            return None
        return Criteria(
            fault, within, from_s, tuple(sorted(merged["tracking"].items())), merged.get("hold")
        )


def _show(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{x:g}" for x in value) + "]"
    return f"x{value:g}" if _is_number(value) else str(value)
