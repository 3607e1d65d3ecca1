"""Fault: recovery and the DCS watchdog after the world moved on — a later run armed it
again, or the DCS restarted from its defaults since the run died.

Recovery disarms only a watchdog that still shows the dead run's own count, and judges a
restart as a restart (the MV's state unknown, not the operator's)."""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest

from agent.dcs.client import DcsClient
from agent.errors import LeaseError
from agent.run import ReturnStatus, WatchdogFate, recover
from agent.sim import Plant, load_plant_file
from agent.sim.watchdog import WatchdogState

from .deadrun import dead_run
from .harness import ROOT, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_recovering_an_older_run_leaves_a_later_runs_watchdog_alone(
    tmp_path: Path,
) -> None:
    """Run A dies with the watchdog armed, which trips and puts the OP back; another
    agent's run (its own data directory) re-arms it with a count of its own and is
    mid-test. Recovering A finds its OP already back and does not touch the watchdog,
    which no longer shows A's count."""
    plant = open_loop_plant()
    async with asyncio.timeout(90), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        a = await dead_run(r, tmp_path, plan)
        await r.clock.sleep_until(r.clock.now() + timedelta(seconds=120))  # it trips
        assert plant.watchdog is not None
        assert plant.watchdog.state is WatchdogState.TRIPPED
        await r.server.operator_write("WATCHDOG.COUNT", 57.0)  # the other agent arms it
        rec = await recover(a.rd, r.dcs, r.clock, r.keys)
        after = (WatchdogState(plant.watchdog.state), plant.watchdog.count)
    assert after == (WatchdogState.ARMED, 57)
    assert [x.status for x in rec.returns] == [ReturnStatus.ALREADY_BACK]
    assert rec.watchdog is WatchdogFate.NOT_OURS


async def test_an_agent_killed_between_journalling_a_count_and_sending_it_is_recovered_whole(
    tmp_path: Path,
) -> None:
    """The count is journalled before it is sent: killed in between, the journal says 2
    and the DCS still shows 1, which is the dead run's too. Recovery returns the OP and
    disarms the watchdog, so the next run can start (CI saw it refused as "armed by
    another agent")."""
    plant = open_loop_plant()
    async with asyncio.timeout(90), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan, died_sending_a_count=True)
        assert plant.watchdog is not None
        assert plant.watchdog.count == 1
        rec = await recover(dead.rd, r.dcs, r.clock, r.keys)
        after = WatchdogState(plant.watchdog.state)
        op = plant.value("TIC-101.OP")
    assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED]
    assert op == pytest.approx(dead.initial)
    assert rec.watchdog is WatchdogFate.DISARMED
    assert after is WatchdogState.IDLE


async def test_a_new_run_sharing_the_watchdog_of_an_unreturned_run_is_refused(
    tmp_path: Path,
) -> None:
    """An unfinished run that left the watchdog armed holds it: a new run of another MV
    behind the same watchdog is refused until that run is recovered."""
    plant = open_loop_plant()
    async with asyncio.timeout(90), rig(plant) as r:
        dead = await dead_run(r, tmp_path, r.plan("heater_tic101_open_loop.yaml"))
        await r.clock.sleep_until(r.clock.now() + timedelta(seconds=120))  # it trips
        other = r.plan("heater_fic101_secondary.yaml")
        with pytest.raises(LeaseError, match=r"WATCHDOG\.COUNT: run .* did not finish"):
            await r.execute(other, tmp_path)
        await recover(dead.rd, r.dcs, r.clock, r.keys)


async def test_recovery_after_a_restart_to_defaults_does_not_blame_the_operator(
    tmp_path: Path,
) -> None:
    """The agent dies mid-test; the DCS then restarts from its defaults (TIC-101 in
    AUTO); a new agent process recovers the run: its state is reported unknown (not the
    operator's), and the restarted server's watchdog is not written."""
    plant = open_loop_plant()
    async with asyncio.timeout(90), rig(plant) as r:
        dead = await dead_run(r, tmp_path, r.plan("heater_tic101_open_loop.yaml"))
        fresh = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
        fresh.advance(r.plant.t_s - 34.0)
        await r.restart(fresh)
        counts: list[float] = []
        original = fresh.write

        def write(name: str, value: float) -> Any:
            if name == "WATCHDOG.COUNT":
                counts.append(value)
            return original(name, value)

        fresh.write = write  # type: ignore[method-assign]  # the test watches the plant
        dcs = DcsClient(
            r.server.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=5
        )
        await dcs.connect()  # the recovering agent: a new process, a new session
        try:
            rec = await recover(dead.rd, dcs, r.clock, r.keys)
        finally:
            await dcs.close()
    assert [x.status for x in rec.returns] == [ReturnStatus.UNKNOWN]
    assert "restarted" in rec.returns[0].message
    assert counts == []
    assert rec.watchdog is WatchdogFate.NOT_OURS
