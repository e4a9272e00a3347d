"""A configuration for the wall-clock smoke tests that rides through this host's stalls.

The real-time tests check the service end to end (Zenoh, commands, shutdown), not the
host's scheduling. On the shared 2-core machines these run on, the hypervisor at
times takes the CPU away for 20-45 ms at once (seen: an empty loop missing 7 % of its
deadlines in runs of 25), which the rig's real limits rightly treat as faults: 15 ms
without a transducer sample or a valve's chamber pressures, 20 ms of prediction, 20 missed deadlines in a row, 20 ms
without a valve command, 100 healthy cycles before arming. Those limits are asserted
exactly in lockstep (tests/test_faults_*.py); here they are widened, so that a run
checks what it is for instead of the host. Every other value is the shipped
config/rig.toml.
"""

from __future__ import annotations

import re
from pathlib import Path

from rig.config import DEFAULT_CONFIG_PATH

TOLERANT = {
    "max_prediction_s": "0.25",
    "transducer_timeout_s": "0.2",
    "pressure_timeout_s": "0.2",
    "valve_status_timeout_s": "0.25",
    "hpu_status_timeout_s": "0.25",
    "max_consecutive_missed_deadlines": "250",
    "arm_healthy_cycles": "10",
    "command_timeout_s": "0.25",
}


def tolerant_text(text: str | None = None) -> str:
    """config/rig.toml's text (or `text`) with the timing limits of TOLERANT."""
    text = DEFAULT_CONFIG_PATH.read_text() if text is None else text
    for key, value in TOLERANT.items():
        text, count = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]+", f"{key} = {value}  ", text)
        assert count == 1, f"{key} not found once in the configuration"
    return text


def tolerant_config(directory: Path, text: str | None = None) -> Path:
    """Write the tolerant configuration into `directory`; its path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "rig-host-tolerant.toml"
    path.write_text(tolerant_text(text))
    return path
