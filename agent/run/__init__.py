"""The test run: approval, guard, journal, recorder, monitor, the run itself, recovery.

Public surface::

    from agent.run import approve, execute, recover_all, RunDir, RunState, WallClock
    outcome = await execute(plan, approve(plan, "J. Smith"), dcs, WallClock(), runs_dir)
"""

from agent.run.approval import Approval, approve, plan_hash
from agent.run.clock import Clock, LockstepClock, WallClock
from agent.run.guard import Gateway, Guard, WriteRecord
from agent.run.journal import Journal
from agent.run.monitor import Abort, AbortCause, Monitor
from agent.run.recovery import Recovered, recover, recover_all
from agent.run.returning import ReturnOutcome, ReturnStatus
from agent.run.rundir import RunDir
from agent.run.runner import Progress, RunOutcome, execute
from agent.run.state import RunState

__all__ = [
    "Abort",
    "AbortCause",
    "Approval",
    "Clock",
    "Gateway",
    "Guard",
    "Journal",
    "LockstepClock",
    "Monitor",
    "Progress",
    "Recovered",
    "ReturnOutcome",
    "ReturnStatus",
    "RunDir",
    "RunOutcome",
    "RunState",
    "WallClock",
    "WriteRecord",
    "approve",
    "execute",
    "plan_hash",
    "recover",
    "recover_all",
]
