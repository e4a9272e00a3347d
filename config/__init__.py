"""This folder is also the package `rig._data` (pyproject.toml maps it), so that an
installed rig carries rig.toml, rig.dbc and scenarios/ too; rig.shipped reads them."""
