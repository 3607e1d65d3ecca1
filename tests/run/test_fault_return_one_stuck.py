"""Fault: one MV's way back cannot go on (its loop's mode reads Bad), another's can.

The MVs are walked back in plan order; an MV whose step cannot be taken now is tried
again after a wait. That wait must not hold the other MVs: each is walked back while
the stuck one waits, and only the stuck one is left ``pending`` at the time bound.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from agent.run import AbortCause, ReturnStatus, RunState
from agent.sim.pid import Mode

from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_an_mv_whose_loop_reads_bad_does_not_hold_the_others_way_back(
    tmp_path: Path,
) -> None:
    """The two-MV plan (no DCS watchdog to fall back on), 20 min into the test
    TIC-101.MODE goes Bad for good: the test ends ``bad_quality``; TIC-101.OP cannot be
    written (its mode unknown) and is left ``pending`` at the return's 2 s, while
    AIC-103.OP, whose loop reads good, is walked back. Before, the walk retried
    TIC-101.OP until the time bound and never tried AIC-103.OP: both ``pending``, the
    damper left where the test had moved it."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    async with asyncio.timeout(90), rig(plant) as r:
        plan = r.plan(
            "heater_two_mv_open_loop.yaml", run={"heartbeat": None, "return_timeout_s": 2.0}
        )
        before = {n: plant.value(n) for n in ("TIC-101.OP", "AIC-103.OP")}
        at_fault: dict[str, float] = {}

        async def bad() -> None:
            at_fault.update({n: plant.value(n) for n in before})
            await r.server._m_status("TIC-101.MODE", False)

        r.at(plant.t_s + plan.baseline_duration_s() + 1200.0, bad)
        out = await r.execute(plan, tmp_path)
    assert at_fault, "the fault did not come"
    assert abs(at_fault["AIC-103.OP"] - before["AIC-103.OP"]) > 1.0, "AIC-103.OP not moved"
    assert out.abort is not None
    assert out.abort.cause is AbortCause.BAD_QUALITY, out.reason
    assert out.state is RunState.RETURN_PENDING, out.reason
    status = {o.node: o.status for o in out.returns}
    assert status == {"TIC-101.OP": ReturnStatus.PENDING, "AIC-103.OP": ReturnStatus.RETURNED}
    assert plant.value("AIC-103.OP") == pytest.approx(before["AIC-103.OP"])
