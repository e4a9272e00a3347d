"""What a test campaign is: its frozen dataclasses (a `Campaign` of `Matrix`es, each a
product of scenarios, plants, programs and seeds with its `Criteria`), and its cases
(`expand`: every combination, each a `Case` with its id). The file they are read from
and its parse: `rig.campaign.parse`."""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rig.config import ConfigError, ConfigIssue, MismatchConfig

NO_FAULT = "none"
"""The `fault` value that says no fault may latch."""
NOMINAL = "nominal"
"""The scenario without faults, and the plant of the configuration's own [plant.mismatch]."""
DEMO = "demo"
"""The program `rigctl run --sim` runs when told nothing (`rig.cli.run.demo_program`)."""


class PlantSet(enum.Enum):
    """A named set of plants a campaign's `plants` may list; the command expands it."""

    ENVELOPE_CORNERS = "envelope_corners"  # the robust law's 64 corners (bench_robustness)


@dataclass(frozen=True, slots=True)
class PlantSpec:
    """One simulated plant: its [plant.mismatch] and, when not None, the transducers'
    latency (s; the configuration's otherwise). `detail` says how it differs."""

    label: str
    mismatch: MismatchConfig
    transducer_latency_s: float | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ScenarioRef:
    """A scenario by its label in the case ids; path None: no faults (nominal). key:
    where the file names it (its errors are reported there)."""

    label: str
    path: Path | None
    key: str = ""


@dataclass(frozen=True, slots=True)
class ProgramRef:
    """A program by its label in the case ids; path None: the demo. key: as ScenarioRef's."""

    label: str
    path: Path | None
    key: str = ""


@dataclass(frozen=True, slots=True)
class SegmentBound:
    """Tracking bounds of every segment of one phase, mrad (None: not bounded), over
    each segment but its first `after_s` (a cone's first turn, say: its transient)."""

    rms_mrad: float | None = None
    max_mrad: float | None = None
    after_s: float = 0.0


@dataclass(frozen=True, slots=True)
class HoldSettling:
    """The run's last `tail_s` at rest, true angles' peak-to-peak under the bound; or,
    with `ends_s`, the `tail_s` before each of those run times (a hold disturbed in
    steps, settled before each next one)."""

    tail_s: float
    peak_to_peak_mrad: float
    # parsed apart from the two above (`rig.campaign.parse`): a list, optional; the
    # metadata lets the shared table builder leave it out when absent
    ends_s: tuple[float, ...] | None = field(default=None, metadata={"optional_section": True})


@dataclass(frozen=True, slots=True)
class Criteria:
    """What a case must do to pass (the module docstring says each)."""

    fault: str | None = None  # None: no fault may latch; else the FaultKind name expected
    within_cycles: int | None = None
    from_s: float | None = None  # None: the scenario's first event (0 without events)
    tracking: tuple[tuple[str, SegmentBound], ...] = ()
    hold: HoldSettling | None = None


@dataclass(frozen=True, slots=True)
class Matrix:
    name: str
    scenarios: tuple[ScenarioRef, ...]
    plants: tuple[PlantSpec | PlantSet, ...]
    programs: tuple[ProgramRef, ...]
    seeds: tuple[int, ...]
    duration_s: float
    criteria: Criteria


@dataclass(frozen=True, slots=True)
class Campaign:
    name: str
    description: str
    source: Path
    matrices: tuple[Matrix, ...]


@dataclass(frozen=True, slots=True)
class Case:
    """One lockstep run of a campaign and its criteria; `id` names it (`--case ID`)."""

    id: str
    matrix: str
    scenario: ScenarioRef
    plant: PlantSpec
    program: ProgramRef
    seed: int
    duration_s: float
    criteria: Criteria


# --- the cases ---------------------------------------------------------------------


def expand(campaign: Campaign, plant_sets: Callable[[PlantSet], Sequence[PlantSpec]]) -> list[Case]:
    """Every case of the campaign, matrix by matrix, in the order of its axes (scenarios,
    then plants, programs, seeds); `plant_sets` gives a named set's plants. Raises
    ConfigError when two cases would have the same id (two matrices of one name cannot:
    the parse refuses them)."""
    import itertools

    cases = []
    for matrix in campaign.matrices:
        plants: list[PlantSpec] = []
        for plant in matrix.plants:
            plants.extend(plant_sets(plant) if isinstance(plant, PlantSet) else (plant,))
        for scenario, plant, program, seed in itertools.product(
            matrix.scenarios, plants, matrix.programs, matrix.seeds
        ):
            case_id = f"{matrix.name}/{scenario.label}/{plant.label}/{program.label}/s{seed}"
            cases.append(
                Case(
                    case_id, matrix.name, scenario, plant, program, seed, matrix.duration_s,
                    matrix.criteria,
                )
            )  # fmt: skip
    seen: dict[str, int] = {}
    issues = []
    for case in cases:
        if case.id in seen:
            issues.append(ConfigIssue(f"matrix {case.matrix}", case.id, "case ids made once"))
        seen[case.id] = 1
    if issues:
        raise ConfigError(str(campaign.source), issues)
    return cases
