"""How the simulated plant answers a write (its own module: the plant and its routine
operation both need it)."""

from __future__ import annotations

import enum

__all__ = ["WriteOutcome"]


class WriteOutcome(enum.Enum):
    """How the plant answered a write."""

    OK = "ok"
    NOT_WRITABLE = "not writable in this mode"
    OUT_OF_RANGE = "out of range"
    UNKNOWN = "unknown tag"
