"""The Controller's own glue around its blocks (controller/service.py), unit by unit:
no closed loop, no clock (one `Controller` on python-can's virtual bus, nothing on it).

- the tuples the cycle builds by position (`SafetyInputs`, `Motion`, `CycleRecord`)
  have the fields it fills in that order: a field added elsewhere fails here, not as a
  shifted value on the loop;
- the chamber pressures the robust law uses (`load_pressures_pa`), as the cycle notes
  them: none before both valves sent, then each valve's p_A - p_B (fresh, else one
  SYNC late), kept while within the pressure timeout (15 ms), none once either is
  older; none at all for a law without pressure feedback.
"""

from __future__ import annotations

import dataclasses

import can
import pytest

from controller.bus_io import Inbox
from controller.safety import SafetyInputs
from controller.service import _NO_MOTION, Controller, CycleRecord, Motion, safety_inputs
from rig.config import ControlLaw
from rig.protocol import TransducerStatus, ValvePressure


@pytest.fixture
def bus():
    bus = can.Bus(interface="virtual", channel="test_service_cycle", receive_own_messages=False)
    yield bus
    bus.shutdown()


def _pressure(valve: int, a_pa: float, b_pa: float) -> ValvePressure:
    return ValvePressure(valve, TransducerStatus.OK, a_pa, b_pa, 0, 0)


def test_the_positional_tuples_have_the_fields_the_cycle_fills(config, bus):
    assert Motion._fields == (
        "ref", "segment", "spools", "forces", "saturated", "accel", "done",
        "trajectory_fault", "non_finite", "lengths",
    )  # fmt: skip
    assert [f.name for f in dataclasses.fields(CycleRecord)] == [
        "seq", "t_s", "mode", "segment", "q_meas", "q_est", "qd_est", "q_ref", "qd_ref",
        "force_n", "spool", "d_m", "faults",
    ]  # fmt: skip
    estimator = Controller(config, bus).estimator
    inputs = safety_inputs(
        Inbox(), (3, 4), estimator, False, (0.1, 0.2), (0.3, 0.4), (None, 0.2), _NO_MOTION,
        (0.41, 0.42), 5, (True, False),
    )  # fmt: skip
    assert len(inputs) == len(SafetyInputs._fields)
    assert (inputs.e2e_errors, inputs.bus_errors, inputs.missed_deadlines) == (3, 4, 5)
    assert (inputs.q_est, inputs.qd_est, inputs.d_m) == ((0.1, 0.2), (0.3, 0.4), (0.41, 0.42))
    assert (inputs.q_ref, inputs.qd_ref) == ((0.1, 0.2), (0.0, 0.0))  # no reference: here
    assert inputs.estimate_valid is False and inputs.estimate_reason  # why it is not valid
    assert (inputs.alpha_sample, inputs.beta_sample) == (False, True)
    assert inputs.pressure_samples == (True, False)


def test_the_law_s_pressures_as_the_cycle_notes_them(config, bus):
    """Cycles 1 ms apart (the rig's rate); the timeout is the safety layer's 15 ms."""
    controller = Controller(config, bus)
    timeout = controller.safety.config.pressure_timeout_s
    assert timeout == pytest.approx(0.015)
    inbox = Inbox()
    take = controller._take_pressures
    assert controller.load_pressures_pa is None  # before any cycle
    inbox.pressures[1] = _pressure(1, 9.0e6, 2.0e6)
    assert take(inbox, 0.000) == (True, False)
    assert controller.load_pressures_pa is None  # valve 2 never sent
    inbox.pressures.clear()
    inbox.late_pressures[2] = _pressure(2, 3.0e6, 4.0e6)  # one SYNC late: used
    assert take(inbox, 0.001) == (False, True)
    assert controller.load_pressures_pa == (7.0e6, -1.0e6)
    inbox.late_pressures.clear()
    assert take(inbox, 0.010) == (False, False)  # quiet, within the timeout: kept
    assert controller.load_pressures_pa == (7.0e6, -1.0e6)
    inbox.pressures[2] = _pressure(2, 5.0e6, 4.0e6)
    assert take(inbox, 0.014) == (False, True)
    assert controller.load_pressures_pa == (7.0e6, 1.0e6)  # valve 1's is 14 ms old
    inbox.pressures.clear()
    take(inbox, 0.015)
    assert controller.load_pressures_pa == (7.0e6, 1.0e6)  # 15 ms: not older yet
    take(inbox, 0.0165)
    assert controller.load_pressures_pa is None  # valve 1's older than the timeout
    inbox.pressures[1] = _pressure(1, 8.0e6, 2.0e6)
    fresh_and_late = _pressure(1, 1.0, 1.0)
    inbox.late_pressures[1] = fresh_and_late  # a fresh one is taken before a late one
    assert take(inbox, 0.017) == (True, False)
    assert controller.load_pressures_pa == (6.0e6, 1.0e6)


def test_a_law_without_pressure_feedback_uses_none(config, bus):
    cfg = dataclasses.replace(config.controller, law=ControlLaw.COMPUTED_TORQUE)
    controller = Controller(dataclasses.replace(config, controller=cfg), bus)
    assert controller.uses_pressures is False
    assert controller.load_pressures_pa is None


def test_the_cycle_s_record_builder_makes_what_cycle_record_makes():
    """`_new_record` (the slots' setters) against `CycleRecord(...)` (the dataclass's own
    `__init__`): equal, the same type, every field the same object, still frozen."""
    from controller.service import _new_record
    from rig.modes import Mode

    values = (
        7, 0.007, Mode.RUNNING, "2 cone_sweep", (0.01, None), (0.011, 0.02), (0.1, -0.2),
        (0.012, 0.021), (0.3, 0.4), (120.0, -80.0), (0.05, -0.06), (0.41, 0.42),
        ("SENSOR_TIMEOUT: alpha",),
    )  # fmt: skip
    built = _new_record(*values)
    reference = CycleRecord(*values)
    assert type(built) is CycleRecord
    assert built == reference
    for field in dataclasses.fields(CycleRecord):
        assert getattr(built, field.name) is getattr(reference, field.name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.seq = 8  # type: ignore[misc]
