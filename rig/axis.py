"""The joint axes, alpha and beta: `Axis`, its value the index in `[alpha, beta]`
vectors.

A module of its own, importing nothing of the rig, so that what names an axis need not
load the CAN protocol: `rig.protocol` re-exports it (the transducers' frames are per
axis), and the program checker's process, which checks programs per axis and never
touches a frame, does not pay for cantools and python-can (~0.1 s of its start-up).
"""

from __future__ import annotations

from enum import Enum


class Axis(Enum):
    """Joint axis; the value is the index in `[alpha, beta]` vectors."""

    ALPHA = 0
    BETA = 1

    # the inbox's samples are keyed by axis, set and looked up four times a cycle: an
    # Enum's own hash is a Python call (hash of its name, ~0.15 us), the identity hash
    # a C slot. Members are singletons compared by identity, so the two agree with ==.
    __hash__ = object.__hash__
