"""The safety layer: mode state machine, per-cycle checks, latched faults and reactions.

A pure block: no I/O, no clock (time is passed in), no threads. The Controller calls
`SafetySupervisor.update(t_s, inputs)` once per cycle with what the cycle knows
(`SafetyInputs`) and obeys the `SafetyDecision` it returns; operator commands are
plain method calls made between cycles.

Its parts, each with the table of what it holds in its docstring:

================ ==========================================================================
module           holds
================ ==========================================================================
``supervisor``   the mode machine (`SafetySupervisor`, `SafetyDecision`): modes and
                 transitions, latching, the stop and its escalation, the commands
``checks``       the per-cycle checks and their state (`Checks`), the arming interlocks,
                 the causes that persist at a reset
``reactions``    `Reaction`, the policy table `REACTION` with the reasons, `Fault`
``texts``        the fault texts: pure functions from values to the sentences
``config``       `SafetyConfig` (from config/rig.toml's [safety]), `following_error_limit`
``inputs``       `SafetyInputs`, what one cycle tells the layer
``streams``      the supervised frame streams (`STREAMS`) and their indices
``event_window`` the sliding-window count behind the E2E and bus error limits
================ ==========================================================================

`Mode` and `FaultKind` are the ground floor's (`rig.modes`, `rig.fault_kinds`): the
samples and the clients name modes and faults by them too. They are re-exported here,
with every name the rest of the code imports from `controller.safety`.
"""

from controller.safety.config import SafetyConfig, following_error_limit
from controller.safety.inputs import SafetyInputs
from controller.safety.reactions import REACTION, Fault, Reaction
from controller.safety.streams import STREAMS
from controller.safety.supervisor import SafetyDecision, SafetySupervisor
from rig.fault_kinds import FaultKind
from rig.modes import Mode

__all__ = [
    "REACTION",
    "STREAMS",
    "Fault",
    "FaultKind",
    "Mode",
    "Reaction",
    "SafetyConfig",
    "SafetyDecision",
    "SafetyInputs",
    "SafetySupervisor",
    "following_error_limit",
]
