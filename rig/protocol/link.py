"""How a failed read or send of the bus is named (`link_error_text`)."""

from __future__ import annotations

import can

# --- the link


def link_error_text(exc: BaseException) -> str:
    """How a failed read or send of the bus is named, in the BUS_LINK_LOST fault and in
    the replay journal: python-can's own message (its errors say what failed), else the
    exception's type and message. A replay raises `can.CanOperationError(text)`, whose
    text this gives back unchanged, so the replayed fault names the same cause."""
    text = str(exc).strip()
    if isinstance(exc, can.CanError) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
