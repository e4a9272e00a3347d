"""Telemetry schema, key expressions and command payloads of the Zenoh contract (docs/design.md).

Pure: no zenoh import, nothing here talks to the network. `controller.zenoh_service`
serves what this module builds and parses.

Keys (`keys(rig_id)`, default rig id `tvc`)::

    rig/<id>/state        one sample per control cycle (or decimated)
    rig/<id>/status       mode, latched faults, timing; on change and at 1 Hz
    rig/<id>/alive        liveliness token while the controller runs
    rig/<id>/cmd/<name>   queryables: arm, disarm, estop, reset, target, program

Every payload is JSON (encoding `application/json`) and carries `"v"`, the schema
version (`SCHEMA_VERSION`). JSON has no NaN or infinity: a non-finite number in a
state sample is sent as `null`; a finite one as its shortest repr (parsed back, the
very float sent).

State sample (`state_payload`), SI units, pairs are `[alpha, beta]` or per actuator
`[1, 2]`; its fields are defined once, in `STATE_FIELDS`, which the recordings' JSON
Schema (`rig.recording.state_schema`) and the flight record's columns
(`controller.recorder`) follow::

    {"v": 1, "seq": 1234, "t": 1.234, "mode": "running", "segment": "0 move",
     "q_meas": [0.1, -0.05],        # rad, null for a missing sample
     "q_est": [..], "qd_est": [..], # rad, rad/s
     "q_ref": [..], "qd_ref": [..], # rad, rad/s
     "force": [..],                 # N, per actuator
     "spool": [..],                 # fraction of full opening, [-1, 1]
     "d": [..],                     # actuator lengths, m
     "faults": ["..."],             # names (reasons) of the latched faults
     "late_us": 12.5,               # this cycle's wake-up after its deadline, us
                                    # (null with no wall-clock deadline: lockstep)
     "compute_us": 410.0}           # this cycle's read..write in the controller, us

Commands (queries on `rig/<id>/cmd/<name>`, payload JSON; a `"v"` field is optional
in every command and, when given, must equal `SCHEMA_VERSION`):

- `arm`, `disarm`, `estop`, `reset`: empty payload or `{}` (`parse_empty`).
- `target`: `{"alpha": 0.1, "beta": -0.05}`, rad (`parse_target`: a `rig.program.Target`).
- `program`: a JSON list of items, or `{"v": 1, "items": [...]}` (`parse_program`: the
  `rig.program` items, `Target`, `ConeSweep`, `Sine`, `SteppedSine`, `SweptSine`,
  `Triangle`, `Hold`). An item is exactly one of::

      {"target": {"alpha": rad, "beta": rad}, "dwell_s": s}      # dwell_s optional, 0
      {"cone": {"theta": rad, "phi_rate": rad/s, "turns": n,     # phi_start optional, 0
                "phi_start": rad}}
      {"sine": {"alpha_amplitude": rad, "beta_amplitude": rad,   # one amplitude > 0;
                "frequency_hz": Hz, "cycles": n,                 # the rest optional, 0
                "alpha_offset": rad, "beta_offset": rad,
                "alpha_phase": rad, "beta_phase": rad}}
      {"stepped_sine": {"frequencies_hz": [Hz, ...],             # settling_cycles
                        "measuring_cycles": n, ...}}             # optional, 0; the rest
                                                                 # as a sine's
      {"swept_sine": {"start_frequency_hz": Hz,                  # spacing optional,
                      "end_frequency_hz": Hz, "duration_s": s,   # "linear"; the rest
                      "spacing": "logarithmic", ...}}            # as a sine's
      {"triangle": {"alpha_amplitude": rad, "beta_amplitude": rad,  # offsets optional
                    "rate": rad/s, "cycles": n}}
      {"hold": {"alpha": rad, "beta": rad, "duration_s": s}}

  Example, a step, a 2 s dwell, then two turns of a 10 degree cone at 1 rad/s::

      [{"target": {"alpha": 0.1, "beta": 0.0}, "dwell_s": 2.0},
       {"cone": {"theta": 0.1745, "phi_rate": 1.0, "turns": 2}}]

Validation here is of form only: unknown or duplicate fields, wrong types (a bool is
not a number), NaN/inf (including the literals `NaN` and `Infinity` that Python's
json accepts, and overflows such as `1e999`), angles outside `MAX_ANGLE_RAD`, cone
parameters outside their domain. Each error is a `CommandError` naming the field (with
the program item's index) and the value. Workspace, path and limit checks are the
trajectory generator's: the loop replies with its refusal.

The parts, each a module of this package (all re-exported here):

| module | holds |
|---|---|
| `contract` | `SCHEMA_VERSION`, the key expressions (`keys`, `Keys`), `COMMANDS` |
| `state` | the state sample (`STATE_FIELDS`, `state_payload`) and `status_payload` |
| `commands` | the command payloads' parsing (`CommandError`), `program_items`, `reply_payload` |
"""

from rig.telemetry.commands import (
    MAX_ANGLE_RAD,
    MAX_COMMAND_BYTES,
    MAX_DWELL_S,
    MAX_PROGRAM_ITEMS,
    MAX_TURNS,
    CommandError,
    RawMotion,
    named_reason,
    parse_empty,
    parse_program,
    parse_target,
    program_items,
    reply_payload,
)
from rig.telemetry.contract import COMMANDS, KEY_ROOT, SCHEMA_VERSION, Keys, keys
from rig.telemetry.state import (
    ACTUATORS,
    AXES,
    MODES,
    PAIR_FIELDS,
    STATE_FIELDS,
    FieldKind,
    StateField,
    mode_name,
    state_body,
    state_payload,
    status_payload,
)

__all__ = [
    "ACTUATORS",
    "AXES",
    "COMMANDS",
    "KEY_ROOT",
    "MAX_ANGLE_RAD",
    "MAX_COMMAND_BYTES",
    "MAX_DWELL_S",
    "MAX_PROGRAM_ITEMS",
    "MAX_TURNS",
    "MODES",
    "PAIR_FIELDS",
    "SCHEMA_VERSION",
    "STATE_FIELDS",
    "CommandError",
    "FieldKind",
    "Keys",
    "RawMotion",
    "StateField",
    "keys",
    "mode_name",
    "named_reason",
    "parse_empty",
    "parse_program",
    "parse_target",
    "program_items",
    "reply_payload",
    "state_body",
    "state_payload",
    "status_payload",
]
