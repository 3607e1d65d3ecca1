"""Fault: a run is recovered through a connection with another plan's tag map.

Two units on one site-wide OPC UA server call their loops by the same logical names, and
each plan's tag map points them at that unit's nodes. ``stepagent run`` of the unit-2
plan first recovers the unfinished runs of its server, through the client it built for
the unit-2 plan. Read through that map, unit 1's TIC-101.OP and TIC-101.MODE are another
loop's nodes: the walk took the loop "in CAS" for the operator's, wrote nothing, closed
the run ABORTED and disarmed the watchdog, leaving unit 1's OP displaced with nothing to
put it back. Such a run is now left alone by that client and recovered through a client
of its own plan.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
import yaml

from agent.errors import GuardRefusedError
from agent.plan import Plan, parse_plan
from agent.run import ReturnStatus, RunState, recover, recover_all
from agent.sim.watchdog import WatchdogState

from .deadrun import dead_run
from .harness import PLANS, Rig, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def _unit2(r: Rig) -> Plan:
    """The open-loop plan of 'unit 2': TIC-101's parameters mapped onto the served
    heater's FIC-101 nodes (the other unit's loop)."""
    data = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    data["server"] = {
        "endpoint": r.server.endpoint,
        "policy": "None",
        "mode": "None",
        "username": None,
    }
    data["name"] = "unit 2 heater outlet"
    data["tags"] = {f"TIC-101.{p}": f"FIC-101.{p}" for p in ("OP", "PV", "SP", "MODE")}
    return parse_plan(data, "unit 2")


async def test_a_run_is_recovered_through_its_own_tag_map_not_another_plans(
    tmp_path: Path,
) -> None:
    """Unit 1's run died with TIC-101.OP at 54 and the watchdog armed. The unit-2 client
    leaves it alone (nothing read or written, the run unfinished, the watchdog armed) and
    says why; a client of its own plan then walks the OP back."""
    plant = open_loop_plant()
    async with asyncio.timeout(60), rig(plant) as r:
        unit1 = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, unit1)
        other = r.client_for(_unit2(r))
        await other.connect()
        try:
            scan = await recover_all(tmp_path, other, r.clock, r.keys)
            with pytest.raises(GuardRefusedError, match="maps its tags onto other nodes"):
                await recover(dead.rd, other, r.clock, r.keys)
        finally:
            await other.close()
        assert scan.recovered == ()
        assert [rd.path for rd in scan.mapped_otherwise] == [dead.rd.path]
        assert "maps its tags onto other nodes" in scan.skipped[0][1]
        assert dead.rd.state() is RunState.RUNNING
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.moved_to)
        assert r.plant.value("WATCHDOG.STATE") == WatchdogState.ARMED  # not disarmed

        own = r.client_for(unit1)
        await own.connect()
        try:
            rec = await recover(dead.rd, own, r.clock, r.keys)
        finally:
            await own.close()
        assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED]
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.initial)
