"""Fault: recovery handed a run directory it should not trust.

Recovery acts only on runs this agent created under a genuine approval, never walks to
an initial value outside the plan's limits or the instrument's range, and disarms the
DCS watchdog only when the run's own journal armed it. Whatever it will not trust is set
aside with one line, and the other runs are recovered all the same.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import replace
from pathlib import Path

import pytest

from agent.dcs.client import DcsClient
from agent.run import ApprovalKeys, ReturnStatus, RunDir, RunState, recover, recover_all
from agent.run.kernel.approval import Approval, content_hash, plan_hash
from agent.run.kernel.lease import LeaseTable
from agent.run.record.events import HeartbeatEvent, IntentEvent
from agent.run.record.journal import Journal
from agent.sim.watchdog import WatchdogState

from .deadrun import dead_run
from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def agent_writes(rd: RunDir) -> list[object]:
    """MV writes and watchdog counts the journal holds (the dead agent's included)."""
    return [e for e in Journal.read(rd.journal) if isinstance(e, IntentEvent | HeartbeatEvent)]


async def test_an_initial_value_outside_the_approved_limits_is_not_walked_to(
    tmp_path: Path,
) -> None:
    """A journal claiming TIC-101.OP was 75 before the test (the plan allows 40 .. 60):
    recovery does not write it, says why, leaves the watchdog armed and the run FAILED."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan, initial=75.0)
        before = agent_writes(dead.rd)
        rec = await recover(dead.rd, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.moved_to)
        assert r.plant.watchdog is not None
        assert r.plant.watchdog.state is WatchdogState.ARMED
    assert [x.status for x in rec.returns] == [ReturnStatus.REFUSED]
    assert "outside the approved 40 .. 60" in rec.returns[0].message
    assert rec.state is RunState.FAILED
    assert agent_writes(dead.rd) == before


async def test_an_initial_value_outside_the_instrument_range_is_not_walked_to(
    tmp_path: Path,
) -> None:
    """A plan whose limits reach below the OP's range (0 .. 100 %), and a journal saying
    the OP was -5: not written, the instrument range named."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan(
            "heater_tic101_open_loop.yaml",
            mvs=[
                {
                    **r.plan("heater_tic101_open_loop.yaml").mvs[0].model_dump(),
                    "low": -10.0,
                }
            ],
        )
        dead = await dead_run(r, tmp_path, plan, initial=-5.0)
        rec = await recover(dead.rd, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.moved_to)
    assert [x.status for x in rec.returns] == [ReturnStatus.REFUSED]
    assert "instrument range 0 .. 100" in rec.returns[0].message


@pytest.mark.parametrize("forged", ["missing", "another key"])
async def test_a_run_without_a_genuine_approval_is_set_aside_untouched(
    tmp_path: Path, forged: str
) -> None:
    """No approval.json, or one signed by another agent: set aside (SET_ASIDE says why),
    nothing written, the watchdog left as it is — and a genuine dead run beside it is
    still recovered."""
    async with asyncio.timeout(90), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        planted = await dead_run(
            r,
            tmp_path / "planted",
            plan,
            approved=forged != "missing",
            keys=ApprovalKeys.ephemeral() if forged == "another key" else None,
        )
        scan = await recover_all(tmp_path / "planted", r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(planted.moved_to)
        assert r.plant.watchdog is not None
        assert r.plant.watchdog.state is WatchdogState.ARMED
        genuine = await dead_run(r, tmp_path / "planted", plan, moved_to=56.0, arm=False)
        second = await recover_all(tmp_path / "planted", r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(genuine.initial)
    assert [rd for rd, _ in scan.set_aside] == [planted.rd]
    assert scan.recovered == ()
    assert planted.rd.set_aside_file.is_file()
    assert "approval" in planted.rd.set_aside_file.read_text()
    assert [x.run_dir for x in second.recovered] == [genuine.rd]  # the planted one not again
    assert second.set_aside == ()


async def test_a_directory_with_only_a_plan_is_left_alone(tmp_path: Path) -> None:
    """plan.json and nothing else (no journal: nothing was ever written from it): not
    recovered, and the watchdog another agent armed is not disarmed."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        RunDir.create(tmp_path, plan, r.clock.now())
        await r.server.operator_write("WATCHDOG.COUNT", 7.0)  # another agent's watchdog
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.watchdog is not None
        assert r.plant.watchdog.state is WatchdogState.ARMED
        assert r.plant.watchdog.count == 7
    assert scan.recovered == ()
    assert scan.set_aside == ()


async def test_a_run_whose_mv_another_recovery_holds_is_left_for_later(tmp_path: Path) -> None:
    """Another recovery holds the MV's lease: this one does not touch the run."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan)
        from agent.run.runner import lease_keys

        with LeaseTable(tmp_path / ".leases").hold(lease_keys(plan), "another recovery"):
            scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.moved_to)
    assert scan.recovered == ()
    ((rd, why),) = scan.skipped
    assert rd == dead.rd
    assert "another recovery" in why


async def test_a_connection_dropped_as_recovery_starts_leaves_the_run_for_later(
    tmp_path: Path,
) -> None:
    """The DCS goes away just as recovery begins: the run is left for a later try (one
    line), not a traceback, and nothing is set aside."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        dead = await dead_run(r, tmp_path, r.plan("heater_tic101_open_loop.yaml"))
        dcs = DcsClient(
            r.server.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=2
        )
        await dcs.connect()
        await r.server.network_down()
        try:
            scan = await recover_all(tmp_path, dcs, r.clock, r.keys)
        finally:
            await r.server.network_up()
            await dcs.close()
    ((rd, why),) = scan.skipped
    assert rd == dead.rd
    assert "could not be reached" in why
    assert scan.set_aside == ()


async def test_a_run_left_by_the_previous_version_is_still_recovered(tmp_path: Path) -> None:
    """A run directory written before plans gained ``mode_coding``, ``loops``,
    ``run.baseline_s`` and ``prior.pv``: its approval hashed that shorter content. Recovery
    checks the hash of plan.json as written, so the OP is walked back; re-dumping the
    re-parsed plan (new defaults and all) gave another hash and set the run aside, its MV
    displaced, after every upgrade."""
    async with asyncio.timeout(90), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan)
        path = dead.rd.path / "plan.json"
        old = json.loads(path.read_text())
        for key in ("mode_coding", "loops"):
            old.pop(key)
        old["modes"] = {"MAN": 0, "AUTO": 1, "CAS": 2}
        old["run"].pop("baseline_s")
        for mv in old["mvs"]:
            mv["prior"].pop("pv")
        path.write_text(json.dumps(old))
        approval = Approval.load(dead.rd.path / "approval.json")
        unsigned = replace(approval, plan_sha256=content_hash(old), signature="")
        # As the previous version signed it: over that content's hash.
        payload = unsigned._payload()  # the bytes an approval's signature covers
        replace(unsigned, signature=r.keys.sign(payload)).save(dead.rd.path / "approval.json")
        assert plan_hash(dead.rd.plan()) != content_hash(old)  # the trap: a re-dump differs
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.initial)
    assert scan.set_aside == ()
    assert [x.run_dir for x in scan.recovered] == [dead.rd]
