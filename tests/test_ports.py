"""The controller's typed ports (controller/ports.py) against the real blocks plugged
into them: every member a port declares exists on its block, and every method takes
at least the parameters the port names, with the same defaults kind (a required one
stays required). Renaming a method or a parameter of a block without its port (or the
other way round) fails here, before the node's first call to it on a rig."""

from __future__ import annotations

import inspect
import typing

import pytest

from controller import ports
from controller.recorder import DumpOutcome, FlightRecorder
from controller.zenoh_service import PendingCommand, ZenohService
from rig.canlog import CanLogWriter

PAIRS = [
    (ports.TelemetryPort, ZenohService),
    (ports.CommandPort, PendingCommand),
    (ports.FlightRecorderPort, FlightRecorder),
    (ports.DumpOutcomePort, DumpOutcome),
    (ports.CanLogPort, CanLogWriter),
]


def _members(port: type) -> tuple[list[str], list[str]]:
    """(methods, attributes) the port declares."""
    methods = [
        name
        for name, value in vars(port).items()
        if inspect.isfunction(value) and not name.startswith("_")
    ]
    attributes = [name for name in typing.get_type_hints(port) if not name.startswith("_")]
    # read-only attributes, declared as properties (a frozen dataclass satisfies those)
    attributes += [
        name
        for name, value in vars(port).items()
        if isinstance(value, property) and not name.startswith("_")
    ]
    return methods, attributes


def _instance_attributes(block: type) -> set[str]:
    """Names a block's instances get: its class's annotations and the attributes its
    __init__ assigns (read from its source), for plain classes and dataclasses alike."""
    names = set(getattr(block, "__annotations__", {}))
    for klass in block.__mro__:
        init = vars(klass).get("__init__")
        if init is not None and inspect.isfunction(init):
            try:
                source = inspect.getsource(init)
            except OSError:  # a dataclass's generated __init__: its annotations say it
                continue
            names |= {
                line.split("self.", 1)[1].split("=")[0].split(":")[0].strip()
                for line in source.splitlines()
                if line.strip().startswith("self.") and "=" in line
            }
    return names


@pytest.mark.parametrize("port, block", PAIRS, ids=lambda x: x.__name__)
def test_the_block_has_what_its_port_declares(port, block):
    methods, attributes = _members(port)
    assert methods or attributes, f"{port.__name__} declares nothing"
    for name in methods:
        real = getattr(block, name, None)
        assert callable(real), f"{block.__name__} has no method {name} ({port.__name__})"
        wanted = inspect.signature(getattr(port, name)).parameters
        have = inspect.signature(real).parameters
        for parameter in wanted.values():
            if parameter.kind is inspect.Parameter.VAR_KEYWORD:
                assert any(p.kind is inspect.Parameter.VAR_KEYWORD for p in have.values())
                continue
            assert parameter.name in have, f"{block.__name__}.{name} lacks {parameter.name}"
            required = parameter.default is inspect.Parameter.empty
            real_required = have[parameter.name].default is inspect.Parameter.empty
            assert required == real_required, f"{block.__name__}.{name}({parameter.name})"
    instance = _instance_attributes(block)
    for name in attributes:
        assert name in instance or hasattr(block, name), f"{block.__name__} has no {name}"
