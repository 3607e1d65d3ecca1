"""Fault: two plans name the same DCS node under different logical tags.

A plan's tag map (``tags``) says which NodeId each logical tag is (a Fieldbus DCS's
``TIC-101/OUT.CV``, a numeric NodeId, ...), so two plans written for the same loop may
call its OP by different logical names. The leases (:func:`~agent.run.runner.lease_keys`)
and the check for a run that did not finish its return (``admission._unreturned``) compared
the logical names: plan B's run took plan A's displaced OP as its value before the test,
moved it and returned it there. Both now compare the node the names map to
(:func:`~agent.run.runner.plan_node`).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.errors import LeaseError
from agent.plan import parse_plan
from agent.run import ReturnStatus, RunState
from agent.run.runner import execute, lease_keys, plan_node

from .faulting import FAULT_AFTER_S
from .harness import PLANS, open_loop_plant, rig, run_dirs

ALIAS = "HTR-TIC"  # plan B's logical name of the loop the served heater calls TIC-101


def aliased(endpoint: str) -> dict[str, Any]:
    """The shipped open-loop plan with TIC-101 called HTR-TIC, its tag map pointing each
    HTR-TIC parameter at the TIC-101 node (no DCS watchdog, a 2 s return)."""
    data: dict[str, Any] = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    data["name"] = "heater outlet, plan B"
    data["run"] = {"heartbeat": None, "return_timeout_s": 2.0}
    data["mvs"][0]["tag"] = ALIAS
    for cv in data["cvs"]:
        cv["tag"] = cv["tag"].replace("TIC-101", ALIAS)
    data["loops"] = {ALIAS: data["loops"]["TIC-101"]}
    data["required_modes"] = {
        (ALIAS if k == "TIC-101" else k): v for k, v in data["required_modes"].items()
    }
    data["tags"] = {f"{ALIAS}.{p}": f"TIC-101.{p}" for p in ("OP", "PV", "SP", "MODE")}
    return data


@pytest.mark.asyncio
@pytest.mark.integration
async def test_a_plan_naming_the_mv_otherwise_is_refused_while_a_return_of_it_is_pending(
    tmp_path: Path,
) -> None:
    """Plan A's run (TIC-101.OP) loses the DCS mid-test and its return cannot finish:
    RETURN_PENDING, the OP still moved. A new run of plan A in the same data directory is
    refused ("did not finish its return"), and so is a run of plan B — the same OP node,
    called HTR-TIC.OP in its tag map — before it reads or writes anything."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(110), rig(plant) as r:
        plan_a = r.plan(
            "heater_tic101_open_loop.yaml", run={"heartbeat": None, "return_timeout_s": 2.0}
        )
        plan_b = parse_plan(aliased(r.server.endpoint), "plan B")
        r.at(plant.t_s + plan_a.baseline_duration_s() + FAULT_AFTER_S, r.server.network_down)
        a = await r.execute(plan_a, tmp_path)
        assert a.state is RunState.RETURN_PENDING, a.reason
        assert [x.status for x in a.returns] == [ReturnStatus.PENDING]
        displaced = plant.value("TIC-101.OP")
        assert displaced != pytest.approx(op0)
        await r.server.network_up()
        await r.dcs.reconnect(attempts=3, first_delay_s=0.1)
        with pytest.raises(LeaseError, match="did not finish its return"):
            await r.execute(plan_a, tmp_path)
        dcs_b = r.client_for(plan_b)
        await dcs_b.connect()
        stop = asyncio.Event()

        async def press() -> None:
            stop.set()

        r.at(r.plant.t_s + plan_b.baseline_duration_s() + 600.0, press)
        try:
            with pytest.raises(LeaseError, match=rf"{ALIAS}\.OP: run .* did not finish"):
                await execute(
                    plan_b, r.approval(plan_b), dcs_b, r.clock, tmp_path, keys=r.keys, stop=stop
                )
        finally:
            await dcs_b.close()
    assert len(run_dirs(tmp_path)) == 1  # plan B's run never started
    assert plant.value("TIC-101.OP") == pytest.approx(displaced)  # left for the recovery


def test_two_plans_naming_one_node_otherwise_need_the_same_lease() -> None:
    """The lease of an MV is its node's, whatever the plan calls it: plan B's HTR-TIC.OP
    (mapped onto TIC-101.OP) and plan A's TIC-101.OP are one lease, and so is a NodeId
    written in full; another node is another lease."""
    endpoint = "opc.tcp://127.0.0.1:4840/stepagent/sim"
    data = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    data["server"]["endpoint"] = endpoint
    plan_a = parse_plan(data, "plan A")
    plan_b = parse_plan(aliased(endpoint), "plan B")
    assert lease_keys(plan_b)[0] == lease_keys(plan_a)[0]
    full = aliased(endpoint) | {"tags": {f"{ALIAS}.OP": "ns=2;s=TIC-101.OP"}}
    assert lease_keys(parse_plan(full, "plan C"))[0] != lease_keys(plan_a)[0]
    assert plan_node(parse_plan(full, "plan C"), f"{ALIAS}.OP") == "ns=2;s=TIC-101.OP"
