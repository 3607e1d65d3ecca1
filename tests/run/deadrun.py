"""A run whose agent died mid-test, left on disk and on the plant as a real one would be.

Written with the agent's own pieces (run directory, signed approval, journal events), and
the plant put where that agent had left it (OP moved, watchdog armed): the material for
recovery tests, planted variants included.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agent.plan import Plan
from agent.run import ApprovalKeys, RunDir, RunState, approve
from agent.run.record.events import (
    HeartbeatEvent,
    InitialEvent,
    IntentEvent,
    StateEvent,
    WrittenEvent,
)
from agent.run.record.journal import Journal

from .harness import Rig


@dataclass(frozen=True)
class DeadRun:
    """The run directory and what the dead agent had done."""

    rd: RunDir
    initial: float  # the journal's TIC-101.OP before the test
    moved_to: float  # where the agent left it


async def dead_run(
    r: Rig,
    runs: Path,
    plan: Plan,
    *,
    initial: float | None = None,
    moved_to: float = 54.0,
    keys: ApprovalKeys | None = None,
    approved: bool = True,
    arm: bool = True,
    died_sending_a_count: bool = False,
) -> DeadRun:
    """Leave a run that died in RUNNING after moving TIC-101.OP to ``moved_to``.

    Parameters
    ----------
    initial
        What its journal says TIC-101.OP was before the test (default: what it is).
    keys
        The key that signed its approval (default: the rig's, as this agent would).
    approved
        Write ``approval.json`` at all.
    arm
        The dead agent had armed the DCS watchdog (count 1).
    died_sending_a_count
        It then journalled count 2 and died before sending it: the DCS shows 1.
    """
    now = r.clock.now()
    before = r.plant.value("TIC-101.OP") if initial is None else initial
    rd = RunDir.create(runs, plan, now)
    if approved:
        approve(plan, "test operator", keys or r.keys, now=now).save(rd.path / "approval.json")
    journal = Journal(rd.journal)
    started = r.dcs.server_started.isoformat() if r.dcs.server_started else None
    for state in (RunState.PRECHECK, RunState.APPROVED, RunState.RUNNING):
        extra = {"server_started": started} if state is RunState.RUNNING else {}
        journal.append(StateEvent(state, "as the dead agent journalled it", now, extra))
    journal.append(InitialEvent("TIC-101.OP", before, now))
    if arm:
        journal.append(HeartbeatEvent("WATCHDOG.COUNT", 1, now))
        await r.server.operator_write("WATCHDOG.COUNT", 1.0)
    journal.append(IntentEvent("TIC-101.OP", moved_to, r.plant.value("TIC-101.OP"), now))
    await r.server.operator_write("TIC-101.OP", moved_to)  # what the dead agent's write did
    journal.append(WrittenEvent("TIC-101.OP", moved_to, moved_to, now))
    if arm and died_sending_a_count:
        journal.append(HeartbeatEvent("WATCHDOG.COUNT", 2, now))
    journal.close()
    return DeadRun(rd, before, moved_to)
