"""The DCS watchdog's count read not good at the moment of its release (a Bad or
Uncertain status for a moment, a busy server): no evidence that anyone else wrote it.
The count is read again for a moment; the watchdog is disarmed once it reads good and
shows this run's count. Before, the first such read was taken for "not this run's any
more" and the watchdog left armed, to trip later and put the loop back over whoever
then runs it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent.run import Guard, Journal, ReturnStatus, WatchdogFate
from agent.run.kernel.returning import return_and_release

from ..fakes import FakeClock, FakeGateway, one_mv_plan

pytestmark = pytest.mark.asyncio


class UnreadCount(FakeGateway):
    """The watchdog's count reads not good (NaN) ``unread`` times once the walk is done."""

    def __init__(self, value: float, unread: int) -> None:
        super().__init__(value)
        self.unread = unread
        self.walked = False

    async def current(self, node: str) -> float:
        if node == "WATCHDOG.COUNT" and self.walked and self.unread > 0:
            self.unread -= 1
            return math.nan
        return await super().current(node)

    async def write(self, node: str, value: float) -> float:
        back = await super().write(node, value)
        if node != "WATCHDOG.COUNT" and value == 40.0:
            self.walked = True  # back at its value before the test
        return back


async def release(tmp_path: Path, unread: int) -> tuple[UnreadCount, WatchdogFate]:
    plan = one_mv_plan(
        30.0, 70.0, 5.0, run={"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}}
    )
    gw = UnreadCount(40.0, unread)
    guard = Guard(plan, gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.heartbeat(1)
    await guard.write("TIC-101.OP", 45.0)
    report = await return_and_release(guard, FakeClock())
    assert [o.status for o in report.outcomes] == [ReturnStatus.RETURNED]
    return gw, report.watchdog


async def test_a_count_read_not_good_for_a_moment_is_read_again_and_disarmed(
    tmp_path: Path,
) -> None:
    """Two reads of the count not good, then this run's: disarmed (0 written)."""
    gw, fate = await release(tmp_path, unread=2)
    assert fate is WatchdogFate.DISARMED
    assert gw.heartbeats[-1] == 0.0


async def test_a_count_never_read_good_is_not_disarmed_and_not_called_anothers(
    tmp_path: Path,
) -> None:
    """The count never reads good: left armed as not disarmed (its state unknown), not
    as another's."""
    gw, fate = await release(tmp_path, unread=10**6)
    assert fate is WatchdogFate.NOT_DISARMED
    assert gw.heartbeats[-1] == 1.0
