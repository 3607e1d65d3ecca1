"""Fault: the task writing a move is cancelled while the write is on its way (a stop, a
sibling task failing) — after the DCS has applied it, before the reply came back.

Found on the wall clock: the return then took the agent's own value for someone else's
and left the OP displaced. The write is in flight from before it is sent until it is
confirmed, so the return settles it as the agent's and walks the MV back.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from agent.run import Guard, Journal, ReturnStatus
from agent.run.kernel.returning import return_mvs

from .fakes import FakeClock, FakeGateway, one_mv_plan
from .harness import assert_done_not_fitted, open_loop_plant, rig, run_dirs

pytestmark = pytest.mark.asyncio


class SlowReply(FakeGateway):
    """Applies each write at once; its reply never comes until ``reply`` is set."""

    def __init__(self, value: float) -> None:
        super().__init__(value)
        self.reply = asyncio.Event()
        self.applied = asyncio.Event()

    async def write(self, node: str, value: float) -> float:
        back = await super().write(node, value)
        self.applied.set()
        await self.reply.wait()
        return back


async def test_a_write_cancelled_after_it_landed_is_walked_back(tmp_path: Path) -> None:
    """The move to 54 lands, its task is cancelled before the reply: the return finds 54,
    knows it as the agent's, and writes 50 back (status returned, not operator)."""
    gw = SlowReply(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    async with asyncio.timeout(10):
        move = asyncio.ensure_future(guard.write("TIC-101.OP", 54.0))
        await gw.applied.wait()
        move.cancel()
        with pytest.raises(asyncio.CancelledError):
            await move
        assert gw.value == 54.0
        assert guard.owns("TIC-101.OP", 54.0)
        gw.reply.set()
        (out,) = await return_mvs(guard, FakeClock())
    assert out.status is ReturnStatus.RETURNED
    assert gw.value == 50.0


async def test_a_write_cancelled_before_it_landed_is_not_written_twice(tmp_path: Path) -> None:
    """Cancelled before the DCS applied it: the return finds the initial value, which is
    also the agent's, and writes nothing (status returned: it had written)."""

    class NeverSent(FakeGateway):
        async def write(self, node: str, value: float) -> float:
            await asyncio.Event().wait()  # the request never gets out
            raise AssertionError("unreachable")

    gw = NeverSent(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    async with asyncio.timeout(10):
        move = asyncio.ensure_future(guard.write("TIC-101.OP", 54.0))
        await asyncio.sleep(0)  # the write is on its way
        move.cancel()
        with pytest.raises(asyncio.CancelledError):
            await move
        (out,) = await return_mvs(guard, FakeClock())
    assert out.status is ReturnStatus.RETURNED
    assert gw.value == 50.0
    assert gw.writes == []


@pytest.mark.integration
async def test_a_cancel_during_the_return_still_journals_how_the_run_ended(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The run task is cancelled (a service shutting down) while a complete test's OP is
    walked back: the return finishes, shielded, and the journal ends DONE (not fitted,
    the way to fit it said) instead of RETURNING — so no later run is refused for it."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(
            "heater_tic101_open_loop.yaml", max_duration_s=1860.0, run={"baseline_s": 60.0}
        )
        task = asyncio.ensure_future(r.execute(plan, tmp_path))
        real = Guard.write

        async def write(self: Guard, node: str, value: float, *, returning: bool = False) -> Any:
            if returning:
                task.cancel()  # arrives while the shielded return is under way
            return await real(self, node, value, returning=returning)

        monkeypatch.setattr(Guard, "write", write)
        with pytest.raises(asyncio.CancelledError):
            await task
        (run_dir,) = run_dirs(tmp_path)
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
    assert_done_not_fitted(run_dir)
