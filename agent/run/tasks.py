"""The RUNNING state's task group, as small named parts (:mod:`agent.run.parts`): the
**writer** (the designed moves through the guard), the **recorder** (every plan tag each
scan into ``data.csv``), the **monitor** (judges each scan before the next is read), the
**heartbeat** (the DCS watchdog), the **identifier** (the online refit), the **stop
watch** (an operator's abort) and the **connection watch**. Any of them ending the test
raises :class:`TestEnds` with the verdict; the group then cancels the others and
:func:`run_tasks` returns that verdict (an internal error outranks it).

The parts share one :class:`RunningTest`, given to each part's constructor. This module
also keeps the names the runner and the tests import from it.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from agent.run.fits.sufficiency import Sufficiency
from agent.run.kernel.monitor import Abort
from agent.run.parts.heartbeat import Heartbeat
from agent.run.parts.identifier import FIT_ALLOWANCE_S, Identifier
from agent.run.parts.judging import Judge
from agent.run.parts.landing import Landing
from agent.run.parts.moves import Move, planned_moves
from agent.run.parts.progress import Progress
from agent.run.parts.scanning import Scanner
from agent.run.parts.shared import Online, Restarts, RunningTest, TestEnds
from agent.run.parts.soft import SoftLimits
from agent.run.parts.writer import Writer

__all__ = [
    "FIT_ALLOWANCE_S",
    "Move",
    "Online",
    "Progress",
    "Restarts",
    "RunningTest",
    "TestEnds",
    "TestOutcome",
    "leaves",
    "planned_moves",
    "run_tasks",
]


def leaves(exc: BaseException) -> list[BaseException]:
    """The exceptions inside (nested) exception groups, in order."""
    if isinstance(exc, BaseExceptionGroup):
        return [leaf for e in exc.exceptions for leaf in leaves(e)]
    return [exc]


@dataclass(frozen=True)
class TestOutcome:
    """How the RUNNING state ended: an abort, or complete (at its end, or early with the
    models good enough)."""

    abort: Abort | None = None
    sufficient: Sufficiency | None = None


async def run_tasks(test: RunningTest) -> TestOutcome:
    """The RUNNING state: readiness, then the task group. Returns the abort that ended
    the test, if any, or the verdict that ended it early (an internal error is raised
    instead)."""
    scanner, judge, landing = Scanner(test), Judge(test), Landing(test)
    writer = Writer(test, landing, SoftLimits(test, landing))
    verdict = await scanner.ready()
    if verdict is not None:
        return TestOutcome(verdict)
    hb = test.plan.run.heartbeat
    identifying = test.online is not None and test.plan.stop_when is not None
    # writer, recorder (and heartbeat, identifier)
    for _ in range(2 + (hb is not None) + identifying):
        test.clock.join()
    try:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(writer.run(), name="writer")
            test.live.recorder = tg.create_task(scanner.record(), name="recorder")
            tg.create_task(judge.watch(), name="monitor")
            if hb is not None:
                test.live.heart = tg.create_task(Heartbeat(test).run(), name="heartbeat")
            if identifying:
                test.live.identifier = tg.create_task(Identifier(test).run(), name="identifier")
            test.live.stopper = tg.create_task(judge.stop_watch(), name="stop-watch")
            test.live.lost_watch = tg.create_task(judge.connection_watch(), name="lost-watch")
    except BaseExceptionGroup as group:
        ends, rest = group.split(TestEnds)
        if rest is not None:
            raise rest from None  # an internal error outranks an abort seen at the same time
        assert ends is not None  # split of a non-empty group
        leaf = leaves(ends)[0]
        assert isinstance(leaf, TestEnds)
        return TestOutcome(leaf.abort)  # an abort outranks the models being good enough
    return TestOutcome(sufficient=test.live.ended_early)
