"""What the program items' tests share: programs checked in the checker's process
(`controller.program_checker`) from a trajectory generator's snapshot, as the service
sends them there while the rig moves (a payload each, parsed in that process)."""

from __future__ import annotations

import json
import time
import types
from collections.abc import Sequence
from typing import Any

from rig.config import RigConfig
from rig.program import ProgramItem
from rig.telemetry import program_items


def checked_in_the_checkers_process(
    config: RigConfig, snapshot: Any, lead: int, programs: Sequence[Sequence[ProgramItem]]
) -> list[Any]:
    """Each program's payload checked in a checker process of its own from `snapshot`,
    stepped `lead` steps ahead there; the results in the order sent (waited for up to
    30 s after the process is ready: a child process, so a realtime test's)."""
    from controller.program_checker import CheckJob, ProgramChecker

    period = 1.0 / config.controller.rate_hz
    command = types.SimpleNamespace(command="program")
    payloads = [json.dumps(program_items(list(items))).encode() for items in programs]
    checker = ProgramChecker(config, period)
    try:
        assert checker.wait_ready(60.0)
        for order, payload in enumerate(payloads):
            checker.submit(CheckJob(command, (), snapshot, lead, order, 0, payload=payload))
        deadline = time.monotonic() + 30.0
        while len(checker.results) < len(payloads) and time.monotonic() < deadline:
            time.sleep(0.01)
        return list(checker.results)
    finally:
        checker.close()
