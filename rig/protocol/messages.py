"""The protocol's vocabulary: the wire's enums (values the raw values, names those of
the DBC's VAL_ tables), the decoded messages (and `message_builder`, their fast
constructor), `FrameFault`, the counters' moduli."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeAlias

from rig.axis import Axis  # defined outside the protocol, re-exported as its own (rig/axis.py)

COUNTER_MODULUS = 16
"""Alive counters of the protected frames are 4 bits: 0..15, wrapping."""
SYNC_COUNTER_MODULUS = 256
"""The SYNC counter (and the `sync_counter` echoed by samples and commands) is 8 bits."""


# --- enums: values are the raw values on the wire, names those of the DBC's VAL_ tables


class TransducerStatus(Enum):
    OK = 0
    INITIALIZING = 1
    ERROR = 2


class ValveMode(Enum):
    NULL = 0
    """Hold the spool at null whatever the spool field says."""
    ACTIVE = 1


class ValveState(Enum):
    BOOT = 0
    READY = 1
    """At null, no command received yet."""
    ACTIVE = 2
    FAILSAFE = 3
    """Command timeout: the spool is at its fail-safe position."""
    FAULT = 4


class HpuState(Enum):
    OFF = 0
    RUNNING = 1
    FAULT = 2


class FrameFaultKind(Enum):
    UNKNOWN_ID = "unknown id"
    WRONG_LENGTH = "wrong length"
    BAD_CRC = "bad CRC"
    OUT_OF_RANGE = "out of range"
    BAD_ENUM = "bad enum value"
    REMOTE_FRAME = "remote frame"
    ERROR_FRAME = "error frame"
    FD_FRAME = "CAN FD frame"
    MALFORMED = "malformed frame object"
    """Not a frame python-can would produce (e.g. data that is not bytes)."""


class CounterCheck(Enum):
    OK = "ok"
    FIRST = "first"
    """No previous counter on this stream: nothing to compare with."""
    REPEATED = "repeated"
    SKIPPED = "skipped"


# --- messages


@dataclass(frozen=True, slots=True)
class Sync:
    counter: int
    """0..255, wrapping."""


@dataclass(frozen=True, slots=True)
class TransducerSample:
    axis: Axis
    angle_rad: float
    status: TransducerStatus
    counter: int
    """Alive counter, 0..15."""
    sync_counter: int
    """The SYNC counter this sample answers, 0..255."""


@dataclass(frozen=True, slots=True)
class ValvePressure:
    """A valve node's two chamber pressures, sampled on SYNC like a `TransducerSample`."""

    valve: int
    """1 or 2, the actuator's number."""
    status: TransducerStatus
    """Health of the node's pressure transducers; the pressures are valid only when OK."""
    pressure_a_pa: float
    """Chamber A (extends the actuator), absolute, 0.01 bar steps."""
    pressure_b_pa: float
    counter: int
    """Alive counter, 0..15."""
    sync_counter: int
    """The SYNC counter this sample answers, 0..255."""


@dataclass(frozen=True, slots=True)
class ValveCommand:
    valve: int
    """1 or 2, the actuator's number."""
    mode: ValveMode
    spool: float
    """Commanded spool position, fraction of full opening in [-1, 1]."""
    counter: int
    sync_counter: int
    """The SYNC counter of the cycle that computed this command."""


@dataclass(frozen=True, slots=True)
class ValveStatus:
    valve: int
    state: ValveState
    spool_position: float
    """Measured spool position, fraction of full opening."""
    pressure_a_pa: float
    pressure_b_pa: float
    counter: int


@dataclass(frozen=True, slots=True)
class HpuStatus:
    state: HpuState
    supply_pressure_pa: float
    return_pressure_pa: float
    oil_temperature_c: float
    counter: int


Decoded: TypeAlias = (
    Sync | TransducerSample | ValvePressure | ValveCommand | ValveStatus | HpuStatus
)
"""Any rig message: what `encode` takes and `decode` returns."""


@dataclass(frozen=True, slots=True)
class FrameFault:
    """Why a received frame was not accepted."""

    kind: FrameFaultKind
    arbitration_id: int
    """As received (-1 if the frame object had none)."""
    detail: str


def message_builder(message: type) -> Callable[..., Any]:
    """``message(*fields)``, for a frozen dataclass with slots and no __post_init__, in
    about half its time: its __init__ sets each field with ``object.__setattr__`` (the
    class is frozen), this calls each slot's own setter. The same object (type and
    fields; the tests hold it to the class); a class of another shape: the class."""
    names = [f.name for f in dataclasses.fields(message)]
    params = message.__dataclass_params__  # type: ignore[attr-defined]
    if (
        not params.frozen
        or "__slots__" not in message.__dict__
        or hasattr(message, "__post_init__")
        or any(
            not f.init or f.default is not dataclasses.MISSING for f in dataclasses.fields(message)
        )
        or len(names) not in (5, 6)
    ):
        return message
    setters = [message.__dict__[name].__set__ for name in names]
    new = object.__new__
    if len(names) == 5:
        s0, s1, s2, s3, s4 = setters

        def build5(f0: Any, f1: Any, f2: Any, f3: Any, f4: Any) -> Any:
            m = new(message)
            s0(m, f0)
            s1(m, f1)
            s2(m, f2)
            s3(m, f3)
            s4(m, f4)
            return m

        return build5
    t0, t1, t2, t3, t4, t5 = setters

    def build6(f0: Any, f1: Any, f2: Any, f3: Any, f4: Any, f5: Any) -> Any:
        m = new(message)
        t0(m, f0)
        t1(m, f1)
        t2(m, f2)
        t3(m, f3)
        t4(m, f4)
        t5(m, f5)
        return m

    return build6
