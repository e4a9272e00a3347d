"""The Zenoh contract's names: the schema version every payload carries
(`SCHEMA_VERSION`), the key expressions of a rig (`keys`) and its commands."""

from __future__ import annotations

from dataclasses import dataclass

SCHEMA_VERSION = 1
KEY_ROOT = "rig"
COMMANDS = ("arm", "disarm", "estop", "reset", "target", "program")

_FORBIDDEN_IN_ID = set("/*$?#")


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one rig, as strings."""

    rig_id: str
    prefix: str  # rig/<id>
    state: str
    status: str
    alive: str
    cmd_prefix: str  # rig/<id>/cmd
    arm: str
    disarm: str
    estop: str
    reset: str
    target: str
    program: str

    @property
    def commands(self) -> dict[str, str]:
        """Command name -> its key expression, for every command in COMMANDS."""
        return {name: getattr(self, name) for name in COMMANDS}


def keys(rig_id: str) -> Keys:
    """The key expressions under rig/<rig_id>/; rig_id must be one plain key chunk."""
    if not isinstance(rig_id, str) or not rig_id or _FORBIDDEN_IN_ID & set(rig_id):
        raise ValueError(
            f"rig id {rig_id!r}: expected a non-empty key chunk without '/', '*', '$', '?', '#'"
        )
    prefix = f"{KEY_ROOT}/{rig_id}"
    cmd = f"{prefix}/cmd"
    return Keys(
        rig_id=rig_id,
        prefix=prefix,
        state=f"{prefix}/state",
        status=f"{prefix}/status",
        alive=f"{prefix}/alive",
        cmd_prefix=cmd,
        **{name: f"{cmd}/{name}" for name in COMMANDS},
    )
