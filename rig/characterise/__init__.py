"""Characterisation tests of the gimbal: the frequency response (`rigctl fr`) and the step
response (`rigctl step`), from program to figures.

The ground floor's part (no controller, simulator or roof imported): what a test asks
(`plan`: `FrPlan`, `StepPlan`, checked, made into program items), a run's state samples
and the segments in them (`samples`), the analysis through `rig.analysis` (`fr`,
`step`), and the results on disk (`output`: CSV and JSON from one dataclass each, the
Bode and step figures). Where a test runs (lockstep, live over Zenoh, a recording) is
`rig.cli.characterise_run`'s, the commands `rig.cli.fr` and `rig.cli.step`.
"""

from rig.characterise.fr import (
    MEASURED,
    AnalysisError,
    FrPoint,
    FrResult,
    FrSummary,
    analyse_fr,
    compare,
    default_segment_s,
)
from rig.characterise.output import read_curves
from rig.characterise.plan import Axis, Excitation, FrPlan, Plan, StepPlan, plan_from_json, to_json
from rig.characterise.samples import Samples, segment_runs
from rig.characterise.step import StepResult, StepRow, analyse_steps

__all__ = [
    "MEASURED",
    "AnalysisError",
    "Axis",
    "Excitation",
    "FrPlan",
    "FrPoint",
    "FrResult",
    "FrSummary",
    "Plan",
    "Samples",
    "StepPlan",
    "StepResult",
    "StepRow",
    "analyse_fr",
    "analyse_steps",
    "compare",
    "default_segment_s",
    "plan_from_json",
    "read_curves",
    "segment_runs",
    "to_json",
]
