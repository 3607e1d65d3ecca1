"""The run's states and the only transitions allowed between them.

``PRECHECK -> APPROVED -> RUNNING -> RETURNING -> FITTING -> DONE``, or ``ABORTED``
(stopped for a plant or operator reason, MVs returned or left to the operator) or
``FAILED`` (the agent itself failed: an internal error, a fit that could not be made).
A return that could not finish (the DCS unreachable, a write refused, a CV crossing its
limit on the way back) leaves the run in ``RETURN_PENDING``: not final, so ``stepagent
recover`` (and the start of every later run) takes it up again,
``RETURN_PENDING -> RETURNING -> ...``.

Every transition is journalled (fsynced) and logged; a journal whose last state is not
final belongs to a run that did not finish. During the way back the journal is best
effort: a full disk is reported, never a reason to leave an MV where it is.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime
from typing import TYPE_CHECKING, Any

from agent.errors import RecordError, StepAgentError
from agent.logs import get_logger
from agent.run.record.events import StateEvent
from agent.run.record.runstate import FINAL, RunState

if TYPE_CHECKING:
    from agent.run.record.journal import Journal

__all__ = ["FINAL", "RunState", "StateMachine"]

_log = get_logger(__name__)


_ALLOWED: dict[RunState, frozenset[RunState]] = {
    RunState.PRECHECK: frozenset({RunState.APPROVED, RunState.ABORTED, RunState.FAILED}),
    RunState.APPROVED: frozenset({RunState.RUNNING, RunState.ABORTED, RunState.FAILED}),
    RunState.RUNNING: frozenset({RunState.RETURNING, RunState.FAILED}),
    RunState.RETURNING: frozenset(
        {RunState.FITTING, RunState.ABORTED, RunState.FAILED, RunState.RETURN_PENDING}
    ),
    RunState.RETURN_PENDING: frozenset({RunState.RETURNING}),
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
    resume
        The state a journal ended in, to take up a run that did not finish (recovery);
        ``None`` starts a new run in PRECHECK (journalled).
    listener
        Called with every new state and its reason (a service's events stream).
    """

    def __init__(
        self,
        journal: Journal,
        now: Callable[[], datetime],
        *,
        resume: RunState | None = None,
        listener: Callable[[RunState, str], None] | None = None,
    ) -> None:
        self._journal = journal
        self._now = now
        self._listener = listener
        self.unrecorded: list[str] = []
        if resume is None:
            self.state = RunState.PRECHECK
            self.reason = ""
            self._record(RunState.PRECHECK, "run created", best_effort=False)
        else:
            self.state, self.reason = resume, "resumed"

    def _record(self, state: RunState, reason: str, *, best_effort: bool, **extra: Any) -> None:
        try:
            self._journal.append(StateEvent(state, reason, self._now(), extra))
        except RecordError as exc:
            if not best_effort:
                raise
            self.unrecorded.append(f"{state.value}: {exc}")
            _log.error("state not journalled", state=state.value, reason=str(exc))
        _log.info("run state", state=state.value, reason=reason, **extra)

    def to(
        self, state: RunState, reason: str = "", *, best_effort: bool = False, **extra: Any
    ) -> None:
        """Move to ``state``.

        Parameters
        ----------
        state
            The next state.
        reason
            Why, in words.
        best_effort
            The transition happens even when the journal cannot be written (the failure
            is logged and kept in :attr:`unrecorded`): for the way back and the end.
        **extra
            Facts journalled with it (JSON values).

        Raises
        ------
        StepAgentError
            When the transition is not allowed (a bug in the caller, not a plant event).
        RecordError
            When the journal cannot be written and ``best_effort`` is false.
        """
        if state not in _ALLOWED.get(self.state, frozenset()):
            raise StepAgentError(f"run state {self.state} cannot go to {state}")
        self._record(state, reason, best_effort=best_effort, **extra)
        self.state, self.reason = state, reason
        if self._listener is not None:
            self._listener(state, reason)
