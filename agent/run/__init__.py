"""The test run, on top of its three rooms.

- :mod:`agent.run.kernel` — the safety kernel: everything a plant write or a return
  passes through (approval, leases, the guard and the one place the write gateway is
  built, the monitor, soft limits, the way back, the states), and nothing else;
- :mod:`agent.run.record` — what a run writes down: clocks, in-force values, the
  recorder, the journal, the run directory;
- :mod:`agent.run.fits` — the models from a run's record: final, online, sufficiency.

Here on top: the runner (:mod:`~agent.run.runner`: admission, the run, its finish), the
RUNNING state's parts (:mod:`agent.run.parts`, grouped by :mod:`~agent.run.tasks`) and
recovery (:mod:`~agent.run.recovery`).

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
