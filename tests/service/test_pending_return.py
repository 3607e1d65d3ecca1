"""A return the service could not finish keeps its MVs from every instance.

Two service instances on one database and one DCS each see only their own run
directories. A run of unit-a whose return did not finish (RETURN_PENDING: the OP may
still be where the test left it) gave its leases back when it ended, so unit-b could
start a test of the same OP, take the displaced value for its value before the test and
return the OP there. Its database leases are now kept until the run is recovered.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.dcs.client import DcsClient
from agent.errors import LeaseError
from agent.run import RunDir, RunState, recover
from agent.run.runner import lease_keys
from agent.service.leases import DbLeases
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import PLAN, config_dir, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_a_return_left_pending_keeps_its_mv_from_every_instance_until_recovered(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """After the first move the DCS answers every TIC-101.OP write with a service fault
    and applies none: the test runs out, its return cannot finish, the run ends
    RETURN_PENDING with the OP moved. Its MV's lease stays in the database: another
    instance is refused it, and so is a new run here. Once the run is recovered (the DCS
    takes writes again; ``stepagent recover`` on this machine can take the run's file
    lease), the next start gives the kept lease back and runs. A recovery on the
    service's start that cannot finish its return either holds the lease again."""
    original = UaClient.write
    refusing = [False]

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        if params.NodesToWrite[0].NodeId.Identifier == "TIC-101.OP":
            if refusing[0]:
                raise uaerrors.BadTooManyOperations()
            refusing[0] = True  # this one, the first move, lands
        answer: list[ua.StatusCode] = await original(self, params)
        return answer

    monkeypatch.setattr(UaClient, "write", write)
    config = config_dir(tmp_path, run={"heartbeat": None, "return_timeout_s": 2.0})
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant, config=config) as a:
        op = await a.user("op", Role.OPERATOR)
        assert (await a.approve(op)).status_code == 201
        run_id = (await a.start(op)).json()["id"]
        kind, _ = (await asyncio.wait_for(a.events(run_id, op), 120))[-1]
        assert kind == "end"
        entry = await a.run(run_id, op)
        assert entry["state"] == RunState.RETURN_PENDING.value, entry["reason"]
        assert plant.value("TIC-101.OP") != pytest.approx(op0)
        svc = a.served.service
        plan = svc.plans.get(PLAN).plan
        assert plan is not None
        keys = lease_keys(plan)
        with (
            pytest.raises(LeaseError, match="its return pending"),
            DbLeases(svc.db, "unit-b").hold(keys, "unit-b's run of the same OP"),
        ):
            pass
        assert (await a.approve(op)).status_code == 201
        refused = await a.start(op)
        assert refused.status_code == 409, refused.text
        assert "its return pending" in refused.json()["detail"]

        # The service started again (its leases cleared) while the DCS still refuses:
        # the recovery's own return does not finish either, and the lease is held again.
        lines = await svc.recover_unfinished()
        assert lines == [f"recovered {Path(entry['run_dir']).name}: RETURN_PENDING"], lines
        with (
            pytest.raises(LeaseError, match="its return pending"),
            DbLeases(svc.db, "unit-b").hold(keys, "unit-b's run of the same OP"),
        ):
            pass

        refusing[0] = False
        monkeypatch.setattr(UaClient, "write", original)
        assert a.served.sim is not None
        dcs = DcsClient(
            a.served.sim.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=5
        )
        await dcs.connect()
        try:
            rd = RunDir(Path(entry["run_dir"]))
            rec = await recover(rd, dcs, svc.clock, svc.parts.keys)
        finally:
            await dcs.close()
        assert rec.state is RunState.ABORTED
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
        again = await a.start(op)
        assert again.status_code == 202, again.text
        await a.under_way(again.json()["id"], op)  # stopped before, it ends with nothing moved
        ended = await a.stop(again.json()["id"], op)
        assert [r["status"] for r in ended["returns"]] in (["returned"], ["unmoved"]), ended
        assert not [k for k, holder, _ in DbLeases(svc.db, "unit-a").held() if "pending" in holder]
