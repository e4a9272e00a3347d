"""The four characterisation items of issue 17 (Build 1) in one program, in lockstep:
each approached from where the one before left the platform, no fault, the summary's
segments in order and each tracked."""

from __future__ import annotations

import pytest

from controller.trajectory import Hold, SteppedSine, SweepSpacing, SweptSine, Triangle
from rig.config import RigConfig

PROGRAM = [
    Hold(0.01, 0.0, 0.5),
    SteppedSine(0.005, 0.0, (2.0, 4.0), 1, 2),
    SweptSine(0.005, 0.0, 1.0, 4.0, 2.0, SweepSpacing.LOGARITHMIC, 0.01),
    Triangle(0.01, 0.005, 0.05, 1, -0.005),
]


@pytest.mark.lockstep
def test_the_characterisation_items_run_one_after_another_in_lockstep(config: RigConfig) -> None:
    """Nominal plant, seeded: the segments in the summary in order, every one of them
    tracked against the estimate (15:28 UTC run: on the items' own segments, hold,
    sine, sweep, triangle, RMS 0.030-0.054 mrad; on the approaches and stops up to
    0.177 mrad RMS, the triangle's approach; max 0.339 mrad anywhere), held with a
    margin: RMS < 0.1 mrad on the items' own, < 0.3 mrad on every segment, max < 0.6."""
    from rig.cli.lockstep import run_lockstep

    result = run_lockstep(config, PROGRAM, 12.0, keep_records=False)
    assert result.faults == () and result.final_mode == "armed"
    names = [n for n in result.segments if n[0].isdigit()]
    assert names == [
        "0 hold_approach", "0 hold",
        "1 sine_approach", "1 sine", "1 sine_stop",
        "2 sweep_approach", "2 sweep", "2 sweep_stop",
        "3 triangle_approach", "3 triangle", "3 triangle_stop",
    ]  # fmt: skip
    stats = [result.segments[n] for n in names]
    worst_rms = max(s.rms for s in stats)
    worst_max = max(s.max_abs for s in stats)
    print(f"worst RMS {worst_rms * 1e3:.4f} mrad, worst max {worst_max * 1e3:.4f} mrad")
    for s in stats:
        print(f"  {s.name}: {s.cycles} cycles, RMS {s.rms * 1e3:.4f}, max {s.max_abs * 1e3:.4f}")
    assert result.segments["1 sine"].cycles == pytest.approx(3000 / 2 + 3000 / 4, abs=2)
    assert result.segments["2 sweep"].cycles == pytest.approx(2000, abs=1)
    assert worst_rms < 0.3e-3 and worst_max < 0.6e-3
    for own in ("0 hold", "1 sine", "2 sweep", "3 triangle"):
        assert result.segments[own].rms < 0.1e-3
