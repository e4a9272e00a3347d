"""Fault reactions of the closed loop in lockstep (issue 5's "Must show"): the transducers' streams:
a sensor's frames lost for a while or for long, and the simulator's other fault
kinds on them (burst losses, repeated or stale counters, wrong lengths, out-of-range
angles, noise spikes, a transducer's ERROR status, a frozen sensor, a step in its
offset).

The bench, its timing and the runs several files look at: tests/fault_bench.py.
"""

from __future__ import annotations

import itertools

import pytest

from controller.safety import REACTION, FaultKind, Mode, Reaction
from plant_sim.scenario import load_scenario
from rig.shipped import SCENARIOS
from tests.fault_bench import (
    ARM_AT_S,
    FAULT_AT_S,
    all_active,
    all_null,
    cone_program,
    event,
    hold_program,
    kinds,
    latched,
    moved,
    shipped,
    since,
    tracking_error,
)

pytestmark = pytest.mark.lockstep  # every test here: a closed loop (tests/conftest.py)


# --- sensor dropouts -----------------------------------------------------------------


def test_short_sensor_dropout_is_ridden_through(config, bench_factory):
    """sensor_dropout_short.toml (3 TRANSDUCER_ALPHA frames lost at t = 2 s), during a
    cone sweep.

    The samples of SYNCs t to t + 2 ms are lost, so the cycles t + 1 to t + 3 ms fuse
    beta alone and the estimator predicts alpha through them; 3 ms is far inside the
    15 ms watchdog and the estimator's 20 ms: no fault, the sweep goes on, and the
    tracking error against the true angles stays below 0.5 mrad (0.13 mrad nominal).
    """
    scenario_, at = shipped(config, "sensor_dropout_short")
    bench = bench_factory(scenario_)
    bench.start(cone_program())
    bench.run_to(at + 0.1)
    window = since(bench.cycles, at)
    assert kinds(bench) == []
    assert all(c.rec.mode is Mode.RUNNING and c.rec.segment == "0 cone_sweep" for c in window)
    missing = [round(c.t - at, 3) for c in window if c.rec.q_meas[0] is None]
    assert missing == [0.001, 0.002, 0.003]
    assert all(c.rec.q_meas[1] is not None for c in window)
    io = bench.controller.io
    assert io.lost_frames == {"ALPHA": 3} and io.e2e_errors == 0
    # beta alone is fused in those three cycles, both axes otherwise
    steps = [b.fused - a.fused for a, b in itertools.pairwise(window)]
    assert steps.count(1) == 3 and steps.count(2) == len(steps) - 3
    assert all_active(window)
    assert max(tracking_error(c) for c in window) < 0.5e-3


def test_long_sensor_dropout_faults_and_nulls_the_spools(long_dropout):
    """SENSOR_TIMEOUT on TRANSDUCER_BETA, NULL_SPOOLS, in cycle t + 16 ms (t = 2 s, the
    dropout's start): the last beta sample (of SYNC t - 1 ms) is read in cycle t, and
    the 15 ms watchdog is exceeded (strictly) 16 ms later. From that cycle on every
    record has null spools and every command on the bus is a NULL command; the platform
    holds within hydraulic compliance while the sensor is away (0.21 mrad; bound 0.5)."""
    bench, notes = long_dropout
    at = notes["at"]
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.SENSOR_TIMEOUT]
    fault = faults[0]
    assert fault.reaction is Reaction.NULL_SPOOLS
    assert fault.cause == "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    first_fault = latched(bench.cycles)
    assert first_fault.t == pytest.approx(at + 0.016, abs=1e-9) == fault.t_s
    before = [c for c in bench.cycles if ARM_AT_S <= c.t < first_fault.t]
    assert all(c.rec.mode is Mode.RUNNING for c in before) and all_active(before)
    during = [c for c in bench.cycles if first_fault.t <= c.t <= at + 0.2]
    assert all(c.rec.mode is Mode.FAULT for c in during)
    assert all_null(during)
    assert moved(during, bench.at(at).truth) < 0.5e-3
    assert any(
        line.startswith(f"FAULT at t = {at + 0.016:.3f} s: SENSOR_TIMEOUT: TRANSDUCER_BETA")
        and line.endswith("-> null_spools (mode fault)")
        for line in bench.lockstep.log_lines
    )


def test_reset_is_refused_while_the_sensor_is_away_and_works_once_it_is_back(long_dropout):
    """reset() names SENSOR_TIMEOUT while TRANSDUCER_BETA is silent, up to and including
    its last cycle without a sample (t + 200 ms); after cycle t + 201 ms, which fuses the
    sample of SYNC t + 200 ms, it succeeds (mode IDLE, the estimate valid again), arm()
    works, and the rig holds its pose: no new fault, within 0.3 mrad (0.12 here)."""
    bench, notes = long_dropout
    for key in ("reset during", "reset in the last cycle"):
        refusal = notes[key]
        assert isinstance(refusal, str) and refusal.startswith("cause persists: SENSOR_TIMEOUT:")
        assert "TRANSDUCER_BETA: no valid frame for" in refusal
    assert notes["mode in the last cycle"] is Mode.FAULT
    assert notes["reset after"] is None and notes["mode after reset"] is Mode.IDLE
    assert notes["arm after reset"] is None and notes["mode after arm"] is Mode.ARMED
    held = since(bench.cycles, notes["at"] + 0.202)
    assert all(c.rec.mode is Mode.ARMED and c.rec.faults == () for c in held)
    assert all_active(held)
    assert len(bench.controller.fault_history) == 1
    assert moved(held, held[0].truth) < 0.3e-3


# --- the other fault kinds of the simulator's scenarios --------------------------------

RIDDEN_THROUGH = [
    # (fault, its keys, what the bus reader / estimator counted)
    (
        "burst_loss",
        {"duration_s": 0.01},
        {
            "lost": {
                "ALPHA": 10,
                "BETA": 10,
                "VALVE_PRESSURE_1": 10,
                "VALVE_PRESSURE_2": 10,
                "VALVE_STATUS_1": 1,
                "VALVE_STATUS_2": 1,
                "HPU_STATUS": 1,
            }
        },
    ),
    (
        "repeated_counter",
        {"message": "TRANSDUCER_BETA", "count": 2},
        {"rejected": {"BETA: repeated counter": 2}, "e2e": 2},
    ),
    (
        "stale_frame",
        {"message": "TRANSDUCER_ALPHA", "count": 2},
        {"rejected": {"ALPHA: repeated counter": 2}, "e2e": 2},
    ),
    (
        "wrong_length",
        {"message": "TRANSDUCER_BETA", "count": 1, "dlc": 5},
        {"frame_faults": {"wrong length": 1}, "lost": {"BETA": 1}, "e2e": 1},
    ),
    (
        "out_of_range_angle",
        {"axis": "beta", "count": 1, "angle_rad": 2.0},
        {"frame_faults": {"out of range": 1}, "lost": {"BETA": 1}, "e2e": 1},
    ),
    ("noise_spike", {"axis": "alpha", "count": 2, "amplitude_rad": 0.05}, {"outliers": 2}),
    (
        "transducer_error",
        {"axis": "beta", "duration_s": 0.01},
        {"rejected": {"BETA: status ERROR": 10}},
    ),
]


@pytest.mark.parametrize(
    ("fault", "keys", "counted"), RIDDEN_THROUGH, ids=[case[0] for case in RIDDEN_THROUGH]
)
def test_brief_faults_are_ridden_through(config, bench_factory, fault, keys, counted):
    """One short fault at 0.300 s during the cone sweep: the bad, lost or refused frames
    are counted (and E2E errors, where the frame failed a check), none is fused, no
    stream is silent for more than 10 ms (under the 15 ms watchdog), so no fault: the
    sweep goes on with the tracking error against the truth under 0.5 mrad (0.13 mrad
    nominal) over the next 50 ms."""
    bench = bench_factory(event(config, fault, **keys))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.05)
    io, estimator = bench.controller.io, bench.controller.estimator
    assert kinds(bench) == []
    window = since(bench.cycles, FAULT_AT_S)
    assert all(c.rec.mode is Mode.RUNNING for c in window) and all_active(window)
    assert dict(io.lost_frames) == counted.get("lost", {})
    assert dict(io.rejected) == counted.get("rejected", {})
    assert dict(io.frame_faults) == counted.get("frame_faults", {})
    assert io.e2e_errors == counted.get("e2e", 0)
    assert estimator.rejected == counted.get("outliers", 0)
    assert max(tracking_error(c) for c in window) < 0.5e-3


def test_frozen_sensor_at_rest_is_harmless(config, bench_factory):
    """A transducer frozen for 50 ms while the platform holds still repeats what it would
    have measured: nothing to detect, no fault, the platform within 0.3 mrad of the same
    hold undisturbed (0.19 here: the hold still settles by ~0.09 mrad after 0.3 s, and
    for 50 ms the loop holds a value that no longer follows it)."""
    bench = bench_factory(event(config, "frozen_sensor", axis="alpha", duration_s=0.05))
    undisturbed = bench_factory()
    for b in (bench, undisturbed):
        b.start(hold_program())
        b.run_to(FAULT_AT_S + 0.1)
    assert kinds(bench) == []
    window = since(bench.cycles, FAULT_AT_S)
    assert all_active(window)
    calm = since(undisturbed.cycles, FAULT_AT_S)
    apart = max(abs(a.truth[0] - b.truth[0]) for a, b in zip(window, calm, strict=True))
    assert apart < 0.3e-3


def test_frozen_sensor_in_motion_is_caught(config, bench_factory):
    """alpha frozen for 50 ms during the sweep (alpha moving at ~0.5 rad/s): the frozen
    samples part from the estimate; a fault latches within 25 cycles and ends in null
    spools. Which fault depends on the estimator's gate (reworked as this is written):
    today FOLLOWING_ERROR (HOLD_STOP) at 0.324 s; rejecting every frozen sample instead
    gives ESTIMATE_INVALID (NULL_SPOOLS) after max_prediction_s, at 0.320 s."""
    bench = bench_factory(event(config, "frozen_sensor", axis="alpha", duration_s=0.05))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.15)
    faults = bench.controller.fault_history
    assert faults and faults[0].kind in (FaultKind.FOLLOWING_ERROR, FaultKind.ESTIMATE_INVALID)
    assert faults[0].reaction is REACTION[faults[0].kind]
    assert faults[0].t_s <= FAULT_AT_S + 0.025
    assert bench.controller.mode is Mode.FAULT and all_null(bench.cycles[-10:])


def test_small_sensor_offset_step_moves_the_platform_by_it(config, bench_factory):
    """A 0.3 mrad step in alpha's mounting offset (within the gate): no fault; the loop
    holds the measured angle, so the platform moves by -0.3 mrad against the same hold
    undisturbed (which still settles by ~0.09 mrad after 0.3 s under the robust law)."""
    offset = 3e-4
    bench = bench_factory(event(config, "sensor_offset_step", axis="alpha", offset_rad=offset))
    undisturbed = bench_factory()
    for b in (bench, undisturbed):
        b.start(hold_program())
        b.run_to(FAULT_AT_S + 0.15)
    assert kinds(bench) == []
    assert bench.controller.estimator.rejected == 0
    moved_by = bench.cycles[-1].truth[0] - undisturbed.cycles[-1].truth[0]
    assert moved_by == pytest.approx(-offset, abs=0.05e-3)


def test_large_sensor_offset_step_invalidates_the_estimate(config, bench_factory):
    """A 20 mrad step in alpha's offset, beyond anything the estimator believes (gate,
    and the re-acquisition's 10 mrad): every sample is refused from cycle 0.301 s; the
    last fused one (of SYNC 0.299 s, fused in cycle 0.300) is more than max_prediction_s
    (20 ms) old in cycle 0.320 s, where ESTIMATE_INVALID latches with NULL_SPOOLS."""
    bench = bench_factory(event(config, "sensor_offset_step", axis="alpha", offset_rad=0.02))
    bench.start(hold_program())
    bench.run_to(FAULT_AT_S + 0.05)
    faults = bench.controller.fault_history
    assert [f.kind for f in faults] == [FaultKind.ESTIMATE_INVALID]
    assert faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].cause.startswith("estimate invalid: alpha: no fused measurement")
    assert faults[0].t_s == pytest.approx(FAULT_AT_S + 0.020, abs=1e-9)
    assert all_null(since(bench.cycles, faults[0].t_s))


@pytest.mark.parametrize(
    ("fault", "keys", "cause"),
    [
        (
            "burst_loss",
            {"duration_s": 0.02},
            "TRANSDUCER_ALPHA: no valid frame for 16.0 ms (timeout 15.0 ms);"
            " TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)",
        ),
        (
            "transducer_error",
            {"axis": "beta", "duration_s": 0.05},
            "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)",
        ),
    ],
    ids=["burst_loss", "transducer_error"],
)
def test_longer_sensor_faults_time_out(config, bench_factory, fault, keys, cause):
    """20 ms of lost frames, or 50 ms of a transducer reporting ERROR, from 0.300 s
    during the sweep: SENSOR_TIMEOUT latches with NULL_SPOOLS in cycle 0.316 s (the last
    good samples were read in cycle 0.300 s; 15 ms watchdog + 1 cycle). A burst loses
    the chamber pressures as well: PRESSURE_TIMEOUT latches in the same cycle."""
    bench = bench_factory(event(config, fault, **keys))
    bench.start(cone_program())
    bench.run_to(FAULT_AT_S + 0.03)
    faults = bench.controller.fault_history
    expected = [FaultKind.SENSOR_TIMEOUT]
    if fault == "burst_loss":
        expected.append(FaultKind.PRESSURE_TIMEOUT)
        assert faults[1].t_s == faults[0].t_s
    assert [f.kind for f in faults] == expected
    assert faults[0].cause == cause and faults[0].reaction is Reaction.NULL_SPOOLS
    assert faults[0].t_s == pytest.approx(FAULT_AT_S + 0.016, abs=1e-9)
    assert all_null(since(bench.cycles, faults[0].t_s))
    assert all_active([c for c in bench.cycles if FAULT_AT_S <= c.t < faults[0].t_s])


def test_sensor_faults_scenario(config, bench_factory):
    """sensor_faults.toml as shipped (one of each transducer fault), holding a target.

    The noise spike (1.0 s, 2 samples) is gated out, the out-of-range frame (1.5 s)
    counted as an E2E error, the frozen sensor (2.0-2.1 s, at rest) ridden through: its
    release is a 1.2 mrad step (the platform drifted meanwhile), which the estimator
    re-acquires (before that rework it oscillated into ESTIMATE_INVALID at 2.353 s). The
    first fault is the transducer error (2.5 s, 50 ms of ERROR status): SENSOR_TIMEOUT on
    TRANSDUCER_BETA in cycle 2.516 s (15 ms watchdog + 1 cycle). The later events find
    the rig in FAULT; each kind has its own test above."""
    bench = bench_factory(load_scenario(SCENARIOS / "sensor_faults.toml", config.plant.mismatch))
    bench.start(hold_program())
    bench.run_to(2.52)
    faults = bench.controller.fault_history
    assert [(f.kind, f.t_s) for f in faults] == [(FaultKind.SENSOR_TIMEOUT, pytest.approx(2.516))]
    assert faults[0].cause == "TRANSDUCER_BETA: no valid frame for 16.0 ms (timeout 15.0 ms)"
    assert bench.controller.io.frame_faults == {"out of range": 1}
    assert bench.controller.estimator.rejected >= 2
