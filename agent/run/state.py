"""The run's states and the only transitions allowed between them.

``PRECHECK -> APPROVED -> RUNNING -> RETURNING -> FITTING -> DONE``, or ``ABORTED``
(stopped for a plant or operator reason, MVs returned or left to the operator) or
``FAILED`` (the agent itself failed: an internal error, a return it could not confirm,
a fit that could not be made). Every transition is journalled (fsynced) and logged; a
journal whose last state is not final belongs to a run that did not finish.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from datetime import datetime
from typing import Any

from agent.errors import StepAgentError
from agent.logs import get_logger
from agent.run.journal import Journal

__all__ = ["FINAL", "RunState", "StateMachine"]

_log = get_logger(__name__)


class RunState(enum.StrEnum):
    """Where a run is."""

    PRECHECK = "PRECHECK"
    APPROVED = "APPROVED"
    RUNNING = "RUNNING"
    RETURNING = "RETURNING"
    FITTING = "FITTING"
    DONE = "DONE"
    ABORTED = "ABORTED"
    FAILED = "FAILED"


FINAL = frozenset({RunState.DONE, RunState.ABORTED, RunState.FAILED})

_ALLOWED: dict[RunState, frozenset[RunState]] = {
    RunState.PRECHECK: frozenset({RunState.APPROVED, RunState.ABORTED, RunState.FAILED}),
    RunState.APPROVED: frozenset({RunState.RUNNING, RunState.ABORTED, RunState.FAILED}),
    RunState.RUNNING: frozenset({RunState.RETURNING, RunState.FAILED}),
    RunState.RETURNING: frozenset({RunState.FITTING, RunState.ABORTED, RunState.FAILED}),
    RunState.FITTING: frozenset({RunState.DONE, RunState.FAILED}),
}


class StateMachine:
    """The state of one run, journalled at every change.

    Parameters
    ----------
    journal
        The run's journal.
    now
        The run's clock.
    """

    def __init__(self, journal: Journal, now: Callable[[], datetime]) -> None:
        self._journal = journal
        self._now = now
        self.state = RunState.PRECHECK
        self.reason = ""
        self._record(RunState.PRECHECK, "run created")

    def _record(self, state: RunState, reason: str, **extra: Any) -> None:
        self._journal.append(
            {"event": "state", "state": state.value, "reason": reason, "t": self._now().isoformat()}
            | extra
        )
        _log.info("run state", state=state.value, reason=reason, **extra)

    def to(self, state: RunState, reason: str = "", **extra: Any) -> None:
        """Move to ``state``.

        Raises
        ------
        StepAgentError
            When the transition is not allowed (a bug in the caller, not a plant event).
        """
        if state not in _ALLOWED.get(self.state, frozenset()):
            raise StepAgentError(f"run state {self.state} cannot go to {state}")
        self.state, self.reason = state, reason
        self._record(state, reason, **extra)
