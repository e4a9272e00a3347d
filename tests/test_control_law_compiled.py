"""The robust law's kernel compiled by numba (controller/compiled_law.py: what the
Controller runs with `law_kernel = "compiled"`) against the plain path it is compiled
from, bit for bit.

`robust_law_kernel` is the law's per-cycle arithmetic, once: `robust_control` calls it
in plain Python on tuples and a list, `compiled_robust_law_kernel` (the generated entry
point, through rig/compiled.py's disk cache) compiles the same source over float64
arrays (no fastmath). The two must give the same bits, output and
state, cycle after cycle: tests/test_control_law.py holds the plain path to the law
composed of the reference physics, so this holds the compiled one to it as well.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from controller.compiled_law import (
    CompiledRobustLaw,
    compiled_robust_law_kernel,
    direct_entry,
)
from controller.control import ControlLawState, ControlOutput, robust_control
from rig.config import ControlLaw
from rig.hydraulics import hydraulic_params
from tests.test_control_law import _law_variants, law_inputs

CYCLES = 20000


def _bits(values) -> bytes:
    """The float64 bits of each value (booleans as 1.0 / 0.0): -0.0 is not 0.0 here,
    and a NaN is compared by its payload."""
    return struct.pack(f"{len(values)}d", *values)


@pytest.fixture(scope="module")
def inputs(model, hp):
    return law_inputs(model, hp, CYCLES, seed=2718)


@pytest.fixture(scope="module")
def hp(config):
    return hydraulic_params(config)


@pytest.mark.parametrize("variant", ["robust", "robust_no_lowpass", "robust_no_adaptation"])
def test_the_compiled_kernel_is_the_plain_law_bit_for_bit(config, model, hp, inputs, variant):
    """20000 cycles of 1 ms (`law_inputs`, seeded: saturation, holds, supply drops, one
    cycle in ten without pressures), the plain `robust_control` on one state and the
    compiled kernel on a float64 copy of the same state: every output and every float
    of the state after every cycle are the same bits."""
    cfg = _law_variants(config.controller)[variant]
    kernel = compiled_robust_law_kernel()
    plain = ControlLawState()
    robust_control(model, hp, cfg, plain, *inputs[0])  # derives the constants
    compiled_state = ControlLawState()
    robust_control(model, hp, cfg, compiled_state, *inputs[0])
    dynamics = np.array(plain.constants.dynamics, dtype=np.float64)
    constants = np.array(plain.kernel_constants, dtype=np.float64)
    flat = np.array(compiled_state.flat, dtype=np.float64)
    assert _bits(plain.flat) == flat.tobytes()
    learnt = saturated = 0
    for k, (period_s, alpha, beta, alpha_dot, beta_dot, ref, supply, pressures) in enumerate(
        inputs[1:], 1
    ):
        assert period_s == plain.constants.period_s
        out = robust_control(
            model, hp, cfg, plain, period_s, alpha, beta, alpha_dot, beta_dot, ref, supply,
            pressures,
        )  # fmt: skip
        (q_a, q_b), (qd_a, qd_b), (qdd_a, qdd_b), (jerk_a, jerk_b) = (
            ref.q_ref, ref.qd_ref, ref.qdd_ref, ref.jerk_ref
        )  # fmt: skip
        have, (load_1, load_2) = pressures is not None, pressures or (0.0, 0.0)
        compiled = kernel(
            dynamics, constants, flat, alpha, beta, alpha_dot, beta_dot, q_a, q_b, qd_a,
            qd_b, qdd_a, qdd_b, jerk_a, jerk_b, supply, have, load_1, load_2,
        )  # fmt: skip
        assert _bits(out) == _bits(compiled), k
        assert ControlOutput(*compiled) == out, k  # booleans as booleans
        assert _bits(plain.flat) == flat.tobytes(), k
        saturated += out.saturated_1 or out.saturated_2
        learnt += plain.valve_gain != [1.0, 1.0]
    assert 0 < saturated < CYCLES  # both sides of the clamp
    if cfg.valve_adaptation.enabled:
        assert learnt > 0  # the adaptation's arithmetic ran (and was held)


def test_a_reset_state_is_the_same_for_both(config, model, hp, inputs):
    """The flat state after `reset` (the integral and filters afresh, the valves'
    estimates kept) drives the compiled kernel as it drives the plain law."""
    cfg = config.controller
    assert cfg.law is ControlLaw.ROBUST  # the rig's
    kernel = compiled_robust_law_kernel()
    plain = ControlLawState()
    for args in inputs[:500]:
        robust_control(model, hp, cfg, plain, *args)
    plain.reset()
    flat = np.array(plain.flat, dtype=np.float64)
    dynamics = np.array(plain.constants.dynamics, dtype=np.float64)
    constants = np.array(plain.kernel_constants, dtype=np.float64)
    for args in inputs[500:1000]:
        _, alpha, beta, alpha_dot, beta_dot, ref, supply, pressures = args
        out = robust_control(model, hp, cfg, plain, *args)
        have, (load_1, load_2) = pressures is not None, pressures or (0.0, 0.0)
        compiled = kernel(
            dynamics, constants, flat, alpha, beta, alpha_dot, beta_dot, *ref.q_ref,
            *ref.qd_ref, *ref.qdd_ref, *ref.jerk_ref, supply, have, load_1, load_2,
        )  # fmt: skip
        assert _bits(out) == _bits(compiled)
        assert _bits(plain.flat) == flat.tobytes()


def test_the_direct_entry_is_the_dispatcher_bit_for_bit(config, model, hp, inputs):
    """What a Controller's compiled law calls (`direct_entry`: the one overload's own
    entry, no type dispatch) gives the dispatcher's bits, output and state, cycle after
    cycle; an int where a float goes (a supply pressure written without a point) is
    converted as the dispatcher converts it; and it is what `CompiledRobustLaw` calls."""
    cfg = config.controller
    kernel = compiled_robust_law_kernel()
    entry = direct_entry(kernel)
    assert entry is not kernel and len(kernel.overloads) == 1
    plain = ControlLawState()
    robust_control(model, hp, cfg, plain, *inputs[0])
    dynamics = np.array(plain.constants.dynamics, dtype=np.float64)
    constants = np.array(plain.kernel_constants, dtype=np.float64)
    flat_d = np.array(plain.flat, dtype=np.float64)
    flat_e = flat_d.copy()
    for k, (_, alpha, beta, alpha_dot, beta_dot, ref, supply, pressures) in enumerate(
        inputs[1:3000], 1
    ):
        have, (load_1, load_2) = pressures is not None, pressures or (0.0, 0.0)
        supply = round(supply) if k % 3 == 0 else supply  # an int now and then
        args = (
            alpha, beta, alpha_dot, beta_dot, *ref.q_ref, *ref.qd_ref, *ref.qdd_ref,
            *ref.jerk_ref, supply, have, load_1, load_2,
        )  # fmt: skip
        by_dispatch = kernel(dynamics, constants, flat_d, *args)
        by_entry = entry(dynamics, constants, flat_e, *args)
        assert _bits(by_dispatch) == _bits(by_entry), k
        assert flat_d.tobytes() == flat_e.tobytes(), k
    law = CompiledRobustLaw(kernel, model, hp, cfg, ControlLawState(), 1.0 / cfg.rate_hz)
    assert law._kernel is entry
