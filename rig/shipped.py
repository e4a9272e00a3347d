"""The files the rig ships: the default configuration, the CAN database, the scenarios,
the test campaigns, the acceptance procedures, the characterisation configurations.

Their one copy is the repository's config/ folder (config/rig.toml, config/rig.dbc,
config/scenarios/*.toml, config/campaigns/, config/acceptance/,
config/characterise_saturation.toml: the paths the README and docs/design.md name),
which pyproject.toml installs as the package `rig._data`. Read through
importlib.resources, they are the clone's files under an editable install and the
installed copies under a wheel's, so every path into config/ is built here and
nowhere else.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_PACKAGE = "rig._data"
_REPOSITORY_FOLDER = "config"


def _folder() -> Path:
    found = resources.files(_PACKAGE)
    # cantools, the simulator's child process (--config PATH) and users need a real
    # file: an install that is not plain files (a zip) is refused here, by name
    if not isinstance(found, Path):
        raise ImportError(f"{_PACKAGE} is not a folder of files ({found!r}): install rig unzipped")
    return found


FOLDER: Path = _folder()
"""The clone's config/ (editable install) or the installed rig/_data/ (wheel)."""
CONFIG: Path = FOLDER / "rig.toml"
"""The default configuration: what a command uses without --config."""
DBC: Path = FOLDER / "rig.dbc"
"""The CAN database of the rig's bus."""
SCENARIOS: Path = FOLDER / "scenarios"
"""The folder of the simulator's shipped scenarios (*.toml)."""
CAMPAIGNS: Path = FOLDER / "campaigns"
"""The folder of the shipped test campaigns (*.toml, `rigctl campaign`; their programs in
programs/)."""
ACCEPTANCE: Path = FOLDER / "acceptance"
"""The folder of the shipped acceptance procedures (*.toml, `rigctl acceptance`)."""
CHARACTERISE_SATURATION: Path = FOLDER / "characterise_saturation.toml"
"""The default configuration with the trajectory limits and the checks that stand in the
way raised, so that `rigctl fr --config` it drives a valve into saturation (README
"Characterising the gimbal")."""


def shown(path: Path) -> str:
    """A shipped file as a message names it: its repository path (config/rig.toml) when
    the files are the clone's, else the installed file's full path (where it can be
    read: there is no config/ folder beside a wheel's install)."""
    if FOLDER.name == _REPOSITORY_FOLDER:
        return f"{_REPOSITORY_FOLDER}/{path.relative_to(FOLDER).as_posix()}"
    return str(path)


__all__ = [
    "ACCEPTANCE", "CAMPAIGNS", "CHARACTERISE_SATURATION", "CONFIG", "DBC", "FOLDER",
    "SCENARIOS", "shown",
]  # fmt: skip
