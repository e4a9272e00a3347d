"""What the controller's service (`controller.node.ControllerNode`) needs of the blocks
plugged into it: typed ports, structural (`typing.Protocol`), so that a test's stand-in
needs only these members and a real one is checked against them by the type checker.

- `TelemetryPort` (`controller.zenoh_service.ZenohService`): `publish_state` every
  cycle, `status_wanted` and `publish_status`, `take_commands`, `keys.rig_id`;
- `CommandPort` (its `PendingCommand`): `command`, `parsed`, `reply_ok` and
  `reply_error`, which never block;
- `FlightRecorderPort` (`controller.recorder.FlightRecorder`): `record` every cycle,
  `dump_async` on a latched fault, `take_outcomes`;
- `CanLogPort` (`rig.canlog.CanLogWriter`): `take_errors` (write errors to say),
  `path`, `frames`, `lost` (the status's evidence).

None of them may block or raise on the loop's thread: that is each block's own rule,
documented where it is implemented.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from rig.telemetry import Keys


class CommandPort(Protocol):
    """A command taken from the operator's side, waiting for the loop's answer."""

    command: str  # arm, disarm, estop, reset, target, program
    parsed: Any  # None, a Target, or a list of program items

    def reply_ok(self, **fields: Any) -> bool: ...

    def reply_error(self, reason: object, **fields: Any) -> bool: ...


class TelemetryPort(Protocol):
    """Where the state and the status go, and where commands come from (Zenoh)."""

    keys: Keys

    def publish_state(self, record: Any, late_us: float = ..., compute_us: float = ...) -> bool: ...

    def status_wanted(self, key: object, now_s: float | None = None) -> bool: ...

    def publish_status(
        self,
        payload: bytes,
        force: bool = False,
        *,
        key: object = None,
        now_s: float | None = None,
    ) -> bool: ...

    def take_commands(self, max_count: int) -> Sequence[CommandPort]: ...


class DumpOutcomePort(Protocol):
    """How a flight record's dump ended (read only: the recorder's are frozen)."""

    @property
    def path(self) -> Path: ...

    @property
    def reason(self) -> str: ...

    @property
    def error(self) -> str | None: ...


class FlightRecorderPort(Protocol):
    """The ring buffer of the last cycles, written out off the loop after a fault."""

    def record(self, rec: Any, lateness_us: float = ..., compute_us: float = ...) -> None: ...

    def dump_async(self, reason: str, t_s: float) -> Path: ...

    def take_outcomes(self) -> Sequence[DumpOutcomePort]: ...


class CanLogPort(Protocol):
    """The run's CAN log, as the node reports on it (its frames are logged by the bus)."""

    path: Path
    frames: int
    lost: int

    def take_errors(self) -> list[str]: ...
