"""Where a run is: its states, and which of them are final (see :mod:`agent.run.kernel.state`)."""

from __future__ import annotations

import enum

__all__ = ["FINAL", "RunState"]


class RunState(enum.StrEnum):
    """Where a run is."""

    PRECHECK = "PRECHECK"
    APPROVED = "APPROVED"
    RUNNING = "RUNNING"
    RETURNING = "RETURNING"
    RETURN_PENDING = "RETURN_PENDING"
    FITTING = "FITTING"
    DONE = "DONE"
    ABORTED = "ABORTED"
    FAILED = "FAILED"


FINAL = frozenset({RunState.DONE, RunState.ABORTED, RunState.FAILED})
