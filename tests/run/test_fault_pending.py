"""Fault: a return that cannot finish — the DCS unreachable past the return's time bound,
with no DCS watchdog to fall back on.

The run is left RETURN_PENDING (not a final FAILED): no new run may move that MV until
it is recovered, and ``recover`` — once the DCS answers again — walks the MV back and
closes the run.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from agent.errors import LeaseError
from agent.run import AbortCause, ReturnStatus, RunDir, RunState, recover

from .faulting import FAULT_AFTER_S
from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_an_unfinished_return_is_pending_and_recovered_later(tmp_path: Path) -> None:
    """The server goes away for good mid-test: after the connection is lost for 30 s the
    return tries for its 2 s (wall) and gives up — RETURN_PENDING, the OP still moved;
    a new run of the MV is refused; when the server is back, recover returns the OP."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(90), rig(plant) as r:
        plan = r.plan(
            "heater_tic101_open_loop.yaml", run={"heartbeat": None, "return_timeout_s": 2.0}
        )
        r.at(plant.t_s + FAULT_AFTER_S, r.server.network_down)
        out = await r.execute(plan, tmp_path)
        assert out.abort is not None
        assert out.abort.cause is AbortCause.CONNECTION_LOST
        assert out.state is RunState.RETURN_PENDING, out.reason
        assert [x.status for x in out.returns] == [ReturnStatus.PENDING]
        assert plant.value("TIC-101.OP") != pytest.approx(op0)
        assert RunDir.unfinished(tmp_path) == [out.run_dir]
        await r.server.network_up()
        await r.dcs.reconnect(attempts=3, first_delay_s=0.1)
        with pytest.raises(LeaseError, match="did not finish its return"):
            await r.execute(plan, tmp_path)
        rec = await recover(out.run_dir, r.dcs, r.clock, r.keys)
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
    assert rec.died_in is RunState.RETURN_PENDING
    assert rec.state is RunState.ABORTED
    assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED]
    assert RunDir.unfinished(tmp_path) == []
