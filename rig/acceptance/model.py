"""What an acceptance procedure is: its tests in order, each of a `TestKind` with its
parameters and its `Limit`s, as frozen dataclasses. The file they are read from and its
parse: `rig.acceptance.parse`; the figures each kind yields and how a limit on one is
judged: `rig.acceptance.verdict`.

Angles are in mrad in the file and here (the unit the engineer's specification uses for
a gimbal of a few degrees' travel); the program items they become are in rad
(`rig.program`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from rig.characterise.plan import Axis  # the axis a test moves, as `rigctl fr`'s


class TestKind(enum.Enum):
    """A test's kind, as the file's `kind` names it."""

    __test__ = False  # (pytest: not a test class)

    FREQUENCY_RESPONSE = "frequency_response"
    STEP = "step"
    SLEW = "slew"
    HYSTERESIS = "hysteresis"
    DRIFT = "drift"


class Bound(enum.Enum):
    """Which side of its limit a figure must stay on: `min_X` (at least) or `max_X`."""

    MIN = "min"
    MAX = "max"


@dataclass(frozen=True, slots=True)
class Limit:
    """One pass limit: `figure` (a name of `rig.acceptance.verdict.FIGURES[kind]`) at
    least (MIN) or at most (MAX) `value`, in the figure's unit; `key`: where the file
    sets it (`test[2].limits.max_overshoot_pct`), what a report names."""

    figure: str
    bound: Bound
    value: float
    key: str

    @property
    def name(self) -> str:
        """As the file writes it: `max_overshoot_pct`."""
        return f"{self.bound.value}_{self.figure}"


@dataclass(frozen=True, slots=True)
class FrequencyResponseTest:
    """Stepped sines on `axis` at each amplitude: one sine per frequency of
    `settle_cycles` + `measure_cycles` whole cycles, the first left out of the fit.
    Gain and phase limits apply at `check_at_hz` (each one of `frequencies_hz`)."""

    __test__ = False

    amplitudes_mrad: tuple[float, ...]
    frequencies_hz: tuple[float, ...]
    settle_cycles: int
    measure_cycles: int
    check_at_hz: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class StepTest:
    """For each size, a target at that angle held `hold_s`, then back to 0 held
    `hold_s`; both steps judged, settling to ±`band_pct` % of the step."""

    __test__ = False

    sizes_mrad: tuple[float, ...]
    hold_s: float
    band_pct: float


@dataclass(frozen=True, slots=True)
class SlewTest:
    """A triangle of `amplitude_mrad` about 0 at `rate_rad_s` for `cycles`: the
    measured angle's peak rate each way, beside the reference's."""

    __test__ = False

    amplitude_mrad: float
    rate_rad_s: float
    cycles: int


@dataclass(frozen=True, slots=True)
class HysteresisTest:
    """A slow triangle of `amplitude_mrad` about 0 at `rate_rad_s` for `cycles`: the
    loop of the measured angle against the reference on `levels` bins."""

    __test__ = False

    amplitude_mrad: float
    rate_rad_s: float
    cycles: int
    levels: int


@dataclass(frozen=True, slots=True)
class DriftTest:
    """A hold at (alpha_mrad, beta_mrad) for `duration_s`, its first `settle_s` left
    out: both axes' drift rate and peak-to-peak over the rest."""

    __test__ = False

    alpha_mrad: float
    beta_mrad: float
    duration_s: float
    settle_s: float


Parameters = FrequencyResponseTest | StepTest | SlewTest | HysteresisTest | DriftTest


@dataclass(frozen=True, slots=True)
class AcceptanceTest:
    """One test of a procedure: its name (unique in the file), kind, axis (None for a
    drift test, which holds a point), parameters and limits; `index`: its place."""

    __test__ = False

    index: int
    name: str
    kind: TestKind
    axis: Axis | None
    parameters: Parameters
    limits: tuple[Limit, ...]

    @property
    def key(self) -> str:
        """Where the file defines it: `test[2]`."""
        return f"test[{self.index}]"


@dataclass(frozen=True, slots=True)
class Procedure:
    """An acceptance procedure: its tests in order; `rig_id`: the rig it is written
    for (None: any), checked against the one it runs on before anything moves."""

    name: str
    description: str
    source: Path
    rig_id: str | None
    tests: tuple[AcceptanceTest, ...]
