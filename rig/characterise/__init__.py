"""Characterisation tests of the gimbal: the frequency response (`rigctl fr`), the step
response (`rigctl step`), the slew rate and hysteresis of a triangle (`rigctl
triangle`) and the drift at a hold (`rigctl hold`), from program to figures.

The ground floor's part (no controller, simulator or roof imported): what a test asks
(`plan`: `FrPlan`, `StepPlan`, `TrianglePlan`, `HoldPlan`, checked, made into program
items), a run's state samples and the segments in them (`samples`), the analysis
through `rig.analysis` (`fr`, `step`, `triangle`, `hold`), and the results on disk
(`output`: CSV and JSON from one dataclass each, the Bode and step figures). Where a
test runs (lockstep, live over Zenoh, a recording) is `rig.cli.characterise_run`'s, the
commands `rig.cli.fr`, `rig.cli.step`, `rig.cli.triangle` and `rig.cli.hold`.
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
from rig.characterise.hold import DriftRow, HoldResult, analyse_hold
from rig.characterise.output import read_curves
from rig.characterise.plan import (
    Axis,
    Excitation,
    FrPlan,
    HoldPlan,
    Plan,
    StepPlan,
    TrianglePlan,
    plan_from_json,
    to_json,
)
from rig.characterise.samples import Samples, segment_runs
from rig.characterise.step import StepResult, StepRow, analyse_steps
from rig.characterise.triangle import (
    HysteresisRow,
    SlewRow,
    TriangleResult,
    analyse_hysteresis,
    analyse_slew,
    analyse_triangle,
)

__all__ = [
    "MEASURED",
    "AnalysisError",
    "Axis",
    "DriftRow",
    "Excitation",
    "FrPlan",
    "FrPoint",
    "FrResult",
    "FrSummary",
    "HoldPlan",
    "HoldResult",
    "HysteresisRow",
    "Plan",
    "Samples",
    "SlewRow",
    "StepPlan",
    "StepResult",
    "StepRow",
    "TrianglePlan",
    "TriangleResult",
    "analyse_fr",
    "analyse_hold",
    "analyse_hysteresis",
    "analyse_slew",
    "analyse_steps",
    "analyse_triangle",
    "compare",
    "default_segment_s",
    "plan_from_json",
    "read_curves",
    "segment_runs",
    "to_json",
]
