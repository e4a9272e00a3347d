"""What a characterisation test asks of the rig: `FrPlan` (a frequency response, stepped
or swept, at one or more amplitudes), `StepPlan` (steps of stated sizes),
`TrianglePlan` (a triangle: slew rate and hysteresis) and `HoldPlan` (a hold: drift),
each checked field by field and made into program items (`rig.program`).

A plan is also what a run's recording carries (`to_json` / `plan_from_json`, derived
from the dataclass's fields and `KINDS`), so that `rigctl fr --from run.mcap` analyses
the run as the run itself did.
"""

from __future__ import annotations

import enum
import json
import math
import typing
from dataclasses import asdict, dataclass, fields
from typing import Any

from rig.program import (
    Hold,
    ProgramItem,
    SteppedSine,
    SweepSpacing,
    SweptSine,
    Target,
    Triangle,
)


class Axis(enum.Enum):
    """The axis a test moves (the other stays at 0)."""

    ALPHA = "alpha"
    BETA = "beta"

    @property
    def index(self) -> int:
        """Its element in an [alpha, beta] pair."""
        return 0 if self is Axis.ALPHA else 1


class Excitation(enum.Enum):
    """How a frequency response is excited."""

    STEPPED = "stepped"  # a SteppedSine: a sine per frequency (segment `sine` each)
    SWEPT = "swept"  # a SweptSine: one chirp over a band (segment `sweep`)


def _positive(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number ({unit}), got {value!r}")
    if value <= 0.0:
        # an angle is given in mrad on the command line and in the procedure files
        shown = f"{value * 1e3:g} mrad ({value:g} rad)" if unit == "rad" else f"{value:g} {unit}"
        raise ValueError(f"{name}: {shown}: expected a positive value")
    return float(value)


def _count(name: str, value: int, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{name}: expected a whole number >= {least}, got {value!r}")
    return value


def _pair(axis: Axis, value: float) -> tuple[float, float]:
    return (value, 0.0) if axis is Axis.ALPHA else (0.0, value)


@dataclass(frozen=True)
class FrPlan:
    """A frequency-response test on one axis at each of `amplitudes_rad`.

    Stepped: at each amplitude, one sine per frequency of `frequencies_hz`, of
    `settle_cycles` + `measure_cycles` whole cycles, the first `settle_cycles` left out
    of the measurement (the transient after the jerk-limited approach). Swept: at each
    amplitude a chirp from `start_hz` to `end_hz` over `duration_s`, linear in
    frequency or (`logarithmic`) geometric. Checked on construction: ValueError naming
    the field (as the option that set it reads)."""

    axis: Axis
    amplitudes_rad: tuple[float, ...]
    excitation: Excitation
    frequencies_hz: tuple[float, ...] = ()
    settle_cycles: int = 2
    measure_cycles: int = 5
    start_hz: float = 0.0
    end_hz: float = 0.0
    duration_s: float = 0.0
    logarithmic: bool = False

    def __post_init__(self) -> None:
        if not self.amplitudes_rad:
            raise ValueError("amplitude: at least one amplitude needed")
        for a in self.amplitudes_rad:
            _positive("amplitude", a, "rad")
        if len(set(self.amplitudes_rad)) != len(self.amplitudes_rad):
            raise ValueError(f"amplitude: an amplitude given twice in {list(self.amplitudes_rad)}")
        _count("settle", self.settle_cycles, 0)
        _count("cycles", self.measure_cycles, 1)
        if self.excitation is Excitation.STEPPED:
            if not self.frequencies_hz:
                raise ValueError("stepped: at least one frequency needed")
            for f in self.frequencies_hz:
                _positive("stepped", f, "Hz")
            if len(set(self.frequencies_hz)) != len(self.frequencies_hz):
                raise ValueError(f"stepped: a frequency given twice in {list(self.frequencies_hz)}")
        else:
            _positive("swept F0", self.start_hz, "Hz")
            _positive("swept F1", self.end_hz, "Hz")
            _positive("duration", self.duration_s, "s")
            if not self.start_hz < self.end_hz:
                raise ValueError(
                    f"swept: F0 {self.start_hz:g} Hz must be below F1 {self.end_hz:g} Hz"
                )

    @property
    def segment_phase(self) -> str:
        """The trajectory segment each measurement is read from."""
        return "sine" if self.excitation is Excitation.STEPPED else "sweep"

    @property
    def cycles(self) -> int:
        """Cycles of each stepped sine: settling and measuring."""
        return self.settle_cycles + self.measure_cycles

    def measurements(self) -> list[tuple[float, float | None]]:
        """(amplitude, frequency) of each measured segment in program order (swept: the
        frequency None, one chirp per amplitude): the n-th segment of `segment_phase`
        is the n-th of these."""
        if self.excitation is Excitation.SWEPT:
            return [(a, None) for a in self.amplitudes_rad]
        return [(a, f) for a in self.amplitudes_rad for f in self.frequencies_hz]

    def program(self) -> tuple[ProgramItem, ...]:
        """The program items, amplitude after amplitude: a `SteppedSine` each (run as its
        `sines()`, one `Sine` per frequency: the n-th `sine` segment is the n-th
        frequency) or a `SweptSine` each."""
        if self.excitation is Excitation.STEPPED:
            return tuple(
                SteppedSine(
                    *_pair(self.axis, a),
                    self.frequencies_hz,
                    self.settle_cycles,
                    self.measure_cycles,
                )
                for a in self.amplitudes_rad
            )
        spacing = SweepSpacing.LOGARITHMIC if self.logarithmic else SweepSpacing.LINEAR
        return tuple(
            SweptSine(
                *_pair(self.axis, a),
                start_frequency_hz=self.start_hz,
                end_frequency_hz=self.end_hz,
                duration_s=self.duration_s,
                spacing=spacing,
            )
            for a in self.amplitudes_rad
        )

    def nominal_s(self) -> float:
        """Time on the measured segments, s (the approaches and stops come on top)."""
        if self.excitation is Excitation.SWEPT:
            return self.duration_s * len(self.amplitudes_rad)
        return len(self.amplitudes_rad) * sum(self.cycles / f for f in self.frequencies_hz)


@dataclass(frozen=True)
class StepPlan:
    """Steps on one axis: for each of `sizes_rad`, a target at that angle held
    `hold_s`, then back to 0 held `hold_s` (both steps measured); the settling band is
    ±`band_fraction` of the step."""

    axis: Axis
    sizes_rad: tuple[float, ...]
    band_fraction: float = 0.02
    hold_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.sizes_rad:
            raise ValueError("size: at least one step size needed")
        for s in self.sizes_rad:
            if isinstance(s, bool) or not isinstance(s, int | float) or not math.isfinite(s):
                raise ValueError(f"size: expected a finite number (rad), got {s!r}")
            if s == 0.0:
                raise ValueError("size: a step of 0 mrad: expected a size other than 0")
        if not (math.isfinite(self.band_fraction) and 0.0 < self.band_fraction < 1.0):
            raise ValueError(
                f"band: {self.band_fraction * 100:g} %: expected a percentage in (0, 100)"
            )
        _positive("hold", self.hold_s, "s")

    def program(self) -> tuple[ProgramItem, ...]:
        items: list[ProgramItem] = []
        for s in self.sizes_rad:
            items.append(Target(*_pair(self.axis, s), self.hold_s))
            items.append(Target(0.0, 0.0, self.hold_s))
        return tuple(items)

    def steps(self) -> list[tuple[int, float]]:
        """(program item index, commanded angle) of each step."""
        out = []
        for i, s in enumerate(self.sizes_rad):
            out += [(2 * i, s), (2 * i + 1, 0.0)]
        return out


@dataclass(frozen=True)
class TrianglePlan:
    """A triangle on one axis: strokes between -`amplitude_rad` and +`amplitude_rad` at
    `rate_rad_s` for `cycles` whole periods (a `Triangle` about 0; its turnarounds
    jerk-limited). Analysed for the slew rate (the slope over `window_s`, the peak and
    the median over the strokes) and the hysteresis loop on `levels` bins (its cycles
    after the first, when it has more than one: the transient after the approach)."""

    axis: Axis
    amplitude_rad: float
    rate_rad_s: float
    cycles: int = 2
    levels: int = 20
    window_s: float = 0.02

    def __post_init__(self) -> None:
        _positive("amplitude", self.amplitude_rad, "rad")
        _positive("rate", self.rate_rad_s, "rad/s")
        _count("cycles", self.cycles, 1)
        _count("levels", self.levels, 4)
        _positive("window", self.window_s, "s")

    def program(self) -> tuple[ProgramItem, ...]:
        return (Triangle(*_pair(self.axis, self.amplitude_rad), self.rate_rad_s, self.cycles),)

    def nominal_s(self) -> float:
        """Time on the triangle, s: a period is four strokes of the amplitude (the
        turnarounds aside)."""
        return self.cycles * 4.0 * self.amplitude_rad / self.rate_rad_s


@dataclass(frozen=True)
class HoldPlan:
    """A hold at (`alpha_rad`, `beta_rad`) for `duration_s`, its first `settle_s` left
    out: both axes' drift over the rest (`rig.analysis.drift_at_hold`)."""

    alpha_rad: float
    beta_rad: float
    duration_s: float
    settle_s: float = 0.5

    def __post_init__(self) -> None:
        for name, value in (("alpha", self.alpha_rad), ("beta", self.beta_rad)):
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
            ):
                raise ValueError(f"{name}: expected a finite number (rad), got {value!r}")
        _positive("duration", self.duration_s, "s")
        if (
            isinstance(self.settle_s, bool)
            or not isinstance(self.settle_s, int | float)
            or not 0.0 <= self.settle_s < self.duration_s
        ):
            raise ValueError(
                f"settle: expected a time >= 0 s under the duration ({self.duration_s:g} s),"
                f" got {self.settle_s!r}"
            )

    def program(self) -> tuple[ProgramItem, ...]:
        return (Hold(self.alpha_rad, self.beta_rad, self.duration_s),)

    def nominal_s(self) -> float:
        return self.duration_s


Plan = FrPlan | StepPlan | TrianglePlan | HoldPlan

KINDS: dict[str, type] = {
    "fr": FrPlan,
    "step": StepPlan,
    "triangle": TrianglePlan,
    "hold": HoldPlan,
}
"""Each plan's `kind` in its JSON."""


def kind_of(plan: Plan) -> str:
    """The plan's `kind`, as its JSON names it."""
    return next(k for k, cls in KINDS.items() if isinstance(plan, cls))


def to_json(plan: Plan) -> str:
    """The plan as JSON (what a run's recording carries in its metadata): its kind and
    its fields, an Enum as its value."""
    body: dict[str, Any] = asdict(plan)
    body = {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in body.items()}
    return json.dumps({"kind": kind_of(plan), **body})


def plan_from_json(text: str) -> Plan:
    """`to_json`'s plan back, each field as its type says (an Enum from its value, a
    tuple from a list); ValueError naming what was wrong."""
    try:
        body = json.loads(text)
        kind = body.pop("kind")
        cls = KINDS.get(kind)
        if cls is None:
            raise ValueError(f"kind {kind!r}: expected one of {', '.join(KINDS)}")
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            if f.name not in body:
                continue
            hint = hints[f.name]
            if isinstance(hint, type) and issubclass(hint, enum.Enum):
                body[f.name] = hint(body[f.name])
            elif typing.get_origin(hint) is tuple:
                body[f.name] = tuple(body[f.name])
        return cls(**body)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"not a test plan: {exc}") from None
