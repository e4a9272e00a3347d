"""Analysis of characterisation runs: frequency and step response, slew, hysteresis, drift.

Pure functions of explicit arrays and parameters (units in the names), frozen
dataclasses for results, ValueError naming what was wrong for bad input. The ground
floor: numpy and scipy only, nothing of controller/ or plant_sim/.

- `stepped_sine`: gain, phase and confidence at one known frequency (least squares);
- `swept_sine`: H1 and coherence over a band from a chirp (scipy.signal Welch spectra);
- `response`: a curve, and its -3 dB bandwidth and -90° frequency;
- `step`: rise time, overshoot, settling time, steady-state error; peak of |signal|;
- `slew`: the peak rates of the measured angle and the reference (least-squares slope);
- `hysteresis`: a triangle's loop: its width, dead band and gain;
- `drift`: drift rate, peak-to-peak and RMS about the trend over a hold;
- `samples`: the input checks and their messages.
"""

from rig.analysis.drift import DriftFigures, drift_at_hold
from rig.analysis.hysteresis import Hysteresis, hysteresis
from rig.analysis.response import (
    FrequencyResponse,
    bandwidth_hz,
    phase_crossing_hz,
    stepped_curve,
    unwrap_phase_deg,
)
from rig.analysis.slew import Rate, SlewRate, StrokeRate, slew_rate
from rig.analysis.step import Peak, StepFigures, peak_abs, step_figures
from rig.analysis.stepped_sine import SineResponse, sine_response
from rig.analysis.swept_sine import swept_response, tiled_segment_s

__all__ = [
    "DriftFigures",
    "FrequencyResponse",
    "Hysteresis",
    "Peak",
    "Rate",
    "SineResponse",
    "SlewRate",
    "StepFigures",
    "StrokeRate",
    "bandwidth_hz",
    "drift_at_hold",
    "hysteresis",
    "peak_abs",
    "phase_crossing_hz",
    "sine_response",
    "slew_rate",
    "step_figures",
    "stepped_curve",
    "swept_response",
    "tiled_segment_s",
    "unwrap_phase_deg",
]
