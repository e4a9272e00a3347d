"""Analysis of characterisation runs: frequency response and step response.

Pure functions of explicit arrays and parameters (units in the names), frozen
dataclasses for results, ValueError naming what was wrong for bad input. The ground
floor: numpy and scipy only, nothing of controller/ or plant_sim/.

- `stepped_sine`: gain, phase and confidence at one known frequency (least squares);
- `swept_sine`: H1 and coherence over a band from a chirp (scipy.signal Welch spectra);
- `response`: a curve, and its -3 dB bandwidth and -90° frequency;
- `step`: rise time, overshoot, settling time, steady-state error; peak of |signal|;
- `samples`: the input checks and their messages.
"""

from rig.analysis.response import (
    FrequencyResponse,
    bandwidth_hz,
    phase_crossing_hz,
    stepped_curve,
    unwrap_phase_deg,
)
from rig.analysis.step import Peak, StepFigures, peak_abs, step_figures
from rig.analysis.stepped_sine import SineResponse, sine_response
from rig.analysis.swept_sine import swept_response

__all__ = [
    "FrequencyResponse",
    "Peak",
    "SineResponse",
    "StepFigures",
    "bandwidth_hz",
    "peak_abs",
    "phase_crossing_hz",
    "sine_response",
    "step_figures",
    "stepped_curve",
    "swept_response",
    "unwrap_phase_deg",
]
