"""The Zenoh service's settings: its session, its access, and what only it does.

`ServiceConfig` holds the session every Zenoh session of the rig has
(`rig.zenoh_session.ZenohConfig`), what only the serving one has (`Access`), and the
service's own fields: how often it publishes and how it takes commands. Those the
config file sets ([zenoh] and [commands]) have no default here: `ServiceConfig.from_rig`
takes them from the file, with explicit overrides (the command line's, a test's).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from rig.config import RigConfig
from rig.zenoh_session import Access, ZenohConfig, check_tls_listeners


def _int_at_least(name: str, value: object, least: int, unit: str) -> None:
    if type(value) is not int or value < least:
        raise ValueError(f"{name} = {value!r}: expected an int >= {least} ({unit})")


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    """How the service joins Zenoh, publishes and takes commands.

    session / access: its session (`ZenohConfig`) and what only a serving session has
    (`Access`: authentication, operators, the listener's certificate).
    state_decimation: publish every n-th state sample (>= 1); status_period_s: status at
    least this often (s). express: publish state without batching. command_callbacks:
    take commands on zenoh's callback threads (True) or on the loop's, in
    take_commands() (False).

    parse_motion_up_to_bytes: target and program payloads up to this size are parsed
    where the service takes them (zenoh's callback thread; the loop's, in
    take_commands, with command_callbacks off), a malformed one refused at once;
    larger ones are handed on unread as `RawMotion`, for the checker's process to
    parse, off the controller's process and its lock (`rigctl run`: 4096). None: all
    parsed here.

    Command intake (controller.zenoh_service's docstring): max_payload_bytes: a larger
    payload is refused unread (an e-stop is taken anyway); max_program_items: a longer
    program is refused before its items are checked; rate_per_session_hz /
    burst_per_session: a token bucket per querying session, the excess refused "busy"
    (e-stops never).
    """

    session: ZenohConfig
    access: Access
    state_decimation: int
    status_period_s: float
    max_program_items: int
    max_payload_bytes: int
    rate_per_session_hz: float
    burst_per_session: int
    express: bool = True
    command_callbacks: bool = True
    parse_motion_up_to_bytes: int | None = None

    def __post_init__(self) -> None:
        if type(self.state_decimation) is not int or self.state_decimation < 1:
            raise ValueError(f"state_decimation = {self.state_decimation!r}: expected int >= 1")
        if not (math.isfinite(self.status_period_s) and self.status_period_s > 0.0):
            raise ValueError(f"status_period_s = {self.status_period_s!r}: expected > 0 s")
        check_tls_listeners(self.session.listen, self.access)
        _int_at_least("max_program_items", self.max_program_items, 1, "items")
        _int_at_least("max_payload_bytes", self.max_payload_bytes, 1, "bytes")
        _int_at_least("burst_per_session", self.burst_per_session, 1, "commands")
        rate = self.rate_per_session_hz
        if (
            isinstance(rate, bool)
            or not isinstance(rate, int | float)
            or not (math.isfinite(rate) and rate > 0.0)
        ):
            raise ValueError(f"rate_per_session_hz = {rate!r}: expected a number > 0 (Hz)")

    @property
    def rig_id(self) -> str:
        return self.session.rig_id

    @classmethod
    def from_rig(cls, config: RigConfig, **overrides: Any) -> ServiceConfig:
        """The service as the [zenoh] and [commands] sections of `config` have it, then
        `overrides`: each a field of this type, of `ZenohConfig` (the session's) or of
        `Access`; an unknown name raises TypeError naming it."""
        session_names = {f.name for f in dataclasses.fields(ZenohConfig)}
        access_names = {f.name for f in dataclasses.fields(Access)}
        own_names = {f.name for f in dataclasses.fields(cls)} - {"session", "access"}
        unknown = sorted(set(overrides) - session_names - access_names - own_names)
        if unknown:
            raise TypeError(f"ServiceConfig.from_rig: no setting named {', '.join(unknown)}")
        z, commands = config.zenoh, config.commands
        own: dict[str, Any] = {
            "state_decimation": z.state_decimation,
            "status_period_s": z.status_period_s,
            "max_program_items": commands.max_program_items,
            "max_payload_bytes": commands.max_payload_bytes,
            "rate_per_session_hz": commands.rate_per_session_hz,
            "burst_per_session": commands.burst_per_session,
        }
        own |= {k: v for k, v in overrides.items() if k in own_names}
        return cls(
            session=ZenohConfig.from_rig(
                config, **{k: v for k, v in overrides.items() if k in session_names}
            ),
            access=Access.from_rig(
                config, **{k: v for k, v in overrides.items() if k in access_names}
            ),
            **own,
        )
