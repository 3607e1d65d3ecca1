"""The test run: approval, guard, journal, recorder, monitor, the run itself, recovery.

Public surface::

    from agent.run import ApprovalKeys, approve, execute, recover_all, WallClock
    keys = ApprovalKeys.load_or_create(data_dir / "keys")
    approval = approve(plan, "J. Smith", keys)
    outcome = await execute(plan, approval, dcs, WallClock(), runs_dir, keys=keys)
"""

from agent.run.kernel.approval import (
    Approval,
    ApprovalKeys,
    ApprovalStore,
    Envelope,
    approve,
    file_sha256,
    plan_hash,
)
from agent.run.kernel.guard import Gateway, Guard, WriteRecord
from agent.run.kernel.lease import LeaseTable, lease_key
from agent.run.kernel.monitor import Abort, AbortCause, Monitor
from agent.run.kernel.returning import ReturnOutcome, ReturnReport, ReturnStatus, WatchdogFate
from agent.run.kernel.state import RunState
from agent.run.record.clock import Clock, LockstepClock, WallClock
from agent.run.record.journal import Journal, JournalRead
from agent.run.record.rundir import RunDir, RunScan
from agent.run.recovery import Recovered, RecoveryScan, recover, recover_all
from agent.run.runner import Progress, RunOutcome, execute

__all__ = [
    "Abort",
    "AbortCause",
    "Approval",
    "ApprovalKeys",
    "ApprovalStore",
    "Clock",
    "Envelope",
    "Gateway",
    "Guard",
    "Journal",
    "JournalRead",
    "LeaseTable",
    "LockstepClock",
    "Monitor",
    "Progress",
    "Recovered",
    "RecoveryScan",
    "ReturnOutcome",
    "ReturnReport",
    "ReturnStatus",
    "RunDir",
    "RunOutcome",
    "RunScan",
    "RunState",
    "WallClock",
    "WatchdogFate",
    "WriteRecord",
    "approve",
    "execute",
    "file_sha256",
    "lease_key",
    "plan_hash",
    "recover",
    "recover_all",
]
