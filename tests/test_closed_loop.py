"""The closed loop in lockstep (simulated time, seeded noise): tracking figures with a
margin, faults ridden through or caught, refusals; and a short real-time smoke run."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import uuid

import can
import pytest

from controller.service import Controller, Mode
from controller.trajectory import Target
from plant_sim.endpoints import LockstepPlant
from plant_sim.scenario import load_scenario, parse_scenario
from plant_sim.simulator import Simulator
from rig.cli.bench_control import cone_errors, step_errors
from rig.cli.lockstep import run_lockstep
from rig.config import ControlLaw
from rig.shipped import SCENARIOS
from rig.zenoh_session import free_loopback_endpoint


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))


@pytest.fixture(scope="module")
def mismatch(config):
    return load_scenario(SCENARIOS / "mismatch.toml", config.plant.mismatch)


def with_law(config, law):
    return dataclasses.replace(config, controller=dataclasses.replace(config.controller, law=law))


@pytest.mark.lockstep
def test_cone_tracking_with_a_mismatched_plant(config, mismatch):
    """15 deg cone at 1 Hz, plant +10 % load, +20 % friction, -10 % bulk modulus,
    sensor noise on: the benchmark reaches 0.078 mrad RMS; asserted with margin."""
    errors, faults = cone_errors(config, mismatch)
    assert not faults
    assert len(errors) > 2000
    assert rms(errors) < 0.3e-3
    assert max(errors) < 1.0e-3
    baseline, _ = cone_errors(with_law(config, ControlLaw.PD), mismatch)
    assert rms(baseline) > 5 * rms(errors)


@pytest.mark.lockstep
def test_step_tracking_with_a_mismatched_plant(config, mismatch):
    errors, faults = step_errors(config, mismatch)
    assert not faults
    assert rms(errors) < 0.5e-3  # benchmark: 0.147 mrad
    assert max(errors) < 2.0e-3  # benchmark: 0.55 mrad
    baseline, _ = step_errors(with_law(config, ControlLaw.PD), mismatch)
    assert rms(baseline) > 5 * rms(errors)


def dwell_program():
    return [Target(math.radians(3.0), math.radians(-2.0), 2.5)]


@pytest.mark.lockstep
def test_a_short_sensor_dropout_is_ridden_through(config):
    scenario = load_scenario(SCENARIOS / "sensor_dropout_short.toml", config.plant.mismatch)
    result = run_lockstep(config, dwell_program(), 3.0, scenario)
    # the program ran to its end and holds its last point
    assert result.faults == () and result.final_mode == Mode.ARMED.value
    assert result.counters["frames_lost"] == 3  # the counter gap shows the loss
    nominal = run_lockstep(config, dwell_program(), 3.0)
    # the estimator predicted through: three fewer alpha samples fused, nothing else
    assert result.counters["fused"] == nominal.counters["fused"] - 3
    around = [s for s in result.segments.values() if s.name.endswith("dwell")]
    assert around and max(s.max_abs for s in around) < 0.5e-3


@pytest.mark.lockstep
def test_a_long_sensor_dropout_faults_and_nulls_the_spools(config):
    scenario = load_scenario(SCENARIOS / "sensor_dropout_long.toml", config.plant.mismatch)
    result = run_lockstep(config, dwell_program(), 3.0, scenario)
    assert result.final_mode == Mode.FAULT.value
    assert len(result.faults) == 1
    assert result.faults[0].startswith("SENSOR_TIMEOUT: TRANSDUCER_BETA")
    # from the cycle the fault latched, every command was a null spool
    faulted = [r for r in result.records if r.mode is Mode.FAULT]
    assert faulted and all(r.spool == (0.0, 0.0) for r in faulted)
    # the watchdog's 15 ms: the last sample answered the SYNC of t = 2.000 s - 1 ms
    first = faulted[0].t_s
    assert 2.0 + 0.014 < first < 2.0 + 0.018


@pytest.mark.lockstep
def test_the_outlier_gate_rejects_an_injected_spike(config):
    spike = parse_scenario(
        """
        [[event]]
        at_s = 1.0
        fault = "noise_spike"
        axis = "alpha"
        count = 1
        amplitude_rad = 0.02
        """,
        config.plant.mismatch,
    )
    result = run_lockstep(config, dwell_program(), 2.0, spike)
    assert result.faults == ()
    assert result.counters["outliers_rejected"] == 1
    assert max(s.max_abs for s in result.segments.values() if "dwell" in s.name) < 0.5e-3


@pytest.mark.lockstep
def test_an_out_of_workspace_target_is_refused_and_nothing_moves(config):
    channel = f"test-{uuid.uuid4().hex}"
    simulator = Simulator(config)
    with (
        LockstepPlant(simulator, channel) as plant,
        can.Bus(interface="rig_lockstep", channel=channel, preserve_timestamps=True) as bus,
    ):
        controller = Controller(config, bus)
        period = controller.period_s
        t = 0.0

        def run(seconds):
            nonlocal t
            for _ in range(round(seconds / period)):
                controller.cycle(t)
                t += period
                plant.step_to(t)

        run(0.3)
        assert controller.mode is Mode.IDLE
        assert controller.arm() is None and controller.mode is Mode.ARMED
        run(0.1)
        before = simulator.true_angles()
        refusal = controller.run_program([Target(0.0, 0.7, 0.0)])
        assert refusal is not None and "actuator 1" in refusal and "stroke maximum" in refusal
        run(0.5)
        after = simulator.true_angles()
        assert controller.mode is Mode.ARMED and controller.faults == ()
        assert max(abs(a - b) for a, b in zip(after, before, strict=True)) < 1e-4
        # and a program starting outside is refused before anything starts
    with pytest.raises(ValueError, match="program refused"):
        run_lockstep(config, [Target(0.0, 0.7, 0.0)], 0.1)


@pytest.mark.lockstep
def test_lockstep_runs_are_deterministic(config):
    a = run_lockstep(config, dwell_program(), 0.5)
    b = run_lockstep(config, dwell_program(), 0.5)
    assert [r.spool for r in a.records] == [r.spool for r in b.records]
    assert a.truth == b.truth


def _first_target_held(out: str) -> float | None:
    match = re.search(r"0 dwell\s+RMS\s+([\d.]+) mrad\s+max\s+([\d.]+) mrad", out)
    return None if match is None else float(match.group(2))


@pytest.mark.realtime
def test_real_time_run_against_the_simulator_reaches_the_first_target(tmp_path):
    """`rigctl run --sim --duration 2`: the demo's first target is 5 deg on alpha, its
    move and dwell over at t = 0.72 s (in lockstep: 116 cycles of move from the arm at
    0.1 s, then 500 of dwell); the rest of the demo adds nothing this test looks at.

    This is wall-clock real time on a shared 2-core VM, whose host at times takes half
    the CPU away (seen as 50 % steal in `top`); the loop then misses deadlines and the
    rig rightly fails safe, sometimes before the first target. Up to three runs are
    made; one must hold the first target within 2 mrad, and every run's outcome is in
    the failure message. Timing itself is benchmarked, never asserted.
    """
    attempts = []
    for _ in range(3):
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "rig.cli",
                "run",
                "--sim",
                "--duration",
                "2",
                "--zenoh-listen",
                free_loopback_endpoint(),
                "--flight-dir",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        out = result.stdout
        # 1: the run ended with a fault latched (the host can starve it: above)
        assert result.returncode == (1 if "\nrun ended in " in out else 0), result.stderr
        assert "real time:" in out and "timing:" in out
        held = _first_target_held(out)
        attempts.append(
            (held, [line for line in out.splitlines() if line.startswith(("timing:", "fault:"))])
        )
        if held is not None and held < 2.0:  # held the first target within 2 mrad
            return
    pytest.fail(f"no run held the first target within 2 mrad: {attempts}")


@pytest.mark.realtime
@pytest.mark.loop_free
def test_a_missing_can_interface_is_one_line_and_exit_2():
    result = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--hw", "rigtest0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "rigtest0" in lines[0] and "ip -details link show" in lines[0]
    assert "Traceback" not in result.stderr
