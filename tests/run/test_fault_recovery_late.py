"""Fault: the agent dies while a write it gave up at a reconnect may still land.

The write's old session may outlive the agent: bytes the network held land it later,
after a recovery has put the MV back. The guard kept such a write in memory only, so
the recovery (another process) did not know of it: it found the MV back, finished, and
the write then landed with nobody watching — the MV displaced. It is journalled now
(``late``, with the wall time its session is gone by), and the recovery watches it as
the run's own return would."""

from __future__ import annotations

import asyncio
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from agent.run import ReturnStatus, recover
from agent.run.kernel.facts import journal_facts, late_writes
from agent.run.record.events import (
    Event,
    InitialEvent,
    IntentEvent,
    LateEvent,
    ResolvedEvent,
    UnconfirmedEvent,
    WrittenEvent,
)
from agent.run.record.journal import Journal

from .deadrun import dead_run
from .harness import open_loop_plant, rig

pytestmark = pytest.mark.integration

LATE_VALUE = 58.0


def _died_with_a_late_write(journal_path: Path, replaced: float, gone_by: datetime) -> None:
    """Then a write of 58 was sent, its reply lost; read back at ``replaced`` on a new
    session, it may still land until ``gone_by``; the agent died."""
    journal = Journal(journal_path)
    now = datetime(2026, 1, 5, 7, 30, tzinfo=UTC)
    journal.append(IntentEvent("TIC-101.OP", LATE_VALUE, replaced, now))
    journal.append(UnconfirmedEvent("TIC-101.OP", LATE_VALUE, replaced, math.nan, "no reply", now))
    journal.append(LateEvent("TIC-101.OP", LATE_VALUE, replaced, gone_by, now))
    journal.append(ResolvedEvent("TIC-101.OP", replaced, True, now))
    journal.close()


@pytest.mark.asyncio
async def test_a_write_that_may_still_land_after_the_agent_died_is_walked_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The recovery returns the OP and goes on watching it while the dead agent's write
    may land; it lands (the network delivers it) right after the return's write and is
    walked back as the agent's own (it was taken as the operator's, and the OP left at
    58): the OP ends at its value before the test."""
    plant = open_loop_plant()
    async with asyncio.timeout(60), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan, arm=False)
        gone_by = datetime.now(UTC) + timedelta(seconds=20)
        _died_with_a_late_write(dead.rd.journal, dead.moved_to, gone_by)

        returned = asyncio.Event()  # the recovery's return has written the OP back
        append = Journal.append

        def noting(journal: Journal, event: Event) -> None:
            append(journal, event)
            if isinstance(event, WrittenEvent) and event.value == dead.initial:
                returned.set()

        monkeypatch.setattr(Journal, "append", noting)

        async def network_delivers() -> None:
            """Once the OP is back, the held write lands."""
            await returned.wait()
            await r.server.operator_write("TIC-101.OP", LATE_VALUE)

        delivery = asyncio.create_task(network_delivers())
        rec = await recover(dead.rd, r.dcs, r.clock, r.keys)
        await asyncio.wait_for(delivery, 5)
        op = plant.value("TIC-101.OP")
    assert op == pytest.approx(dead.initial), rec.returns
    assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED], rec.returns
    # The landing was taken as the dead agent's own write (never the operator's).
    seen = [e for e in Journal.read(dead.rd.journal) if isinstance(e, ResolvedEvent)]
    assert (seen[-1].value, seen[-1].ours) == (LATE_VALUE, True)


def test_the_journal_says_which_writes_may_still_land() -> None:
    """A late write is pending until its session is gone by, and not once it was seen
    landing; a recovery's guard gets those of its MVs still pending, on its clock."""
    t = datetime(2026, 1, 5, 7, tzinfo=UTC)
    wall = datetime(2026, 12, 23, 12, tzinfo=UTC)
    pending = LateEvent("TIC-101.OP", 58.0, 54.0, wall + timedelta(seconds=30), t)
    gone = LateEvent("TIC-101.OP", 57.0, 54.0, wall - timedelta(seconds=1), t)
    landed = LateEvent("FIC-101.OP", 30.0, 25.0, wall + timedelta(seconds=30), t)
    facts = journal_facts(
        [
            InitialEvent("TIC-101.OP", 50.0, t),
            InitialEvent("FIC-101.OP", 25.0, t),
            pending,
            gone,
            landed,
            ResolvedEvent("TIC-101.OP", 54.0, True, t),  # read back unchanged: still late
            ResolvedEvent("FIC-101.OP", 30.0, True, t),  # the late write seen landing
        ]
    )
    assert facts.late == (pending, gone)
    got = late_writes(facts, {"TIC-101.OP", "FIC-101.OP"}, lambda: 1000.0, lambda: wall)
    assert [(w.node, w.value, w.replaced, w.until) for w in got] == [
        ("TIC-101.OP", 58.0, 54.0, 1030.0)
    ]
    assert late_writes(facts, {"FIC-101.OP"}, lambda: 1000.0, lambda: wall) == []
