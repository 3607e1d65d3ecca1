"""Several units on one PostgreSQL: two service instances, each with its own simulated
heater, share the catalog — each lists the other's runs — and the lease table, where a
lease one instance holds is refused to the other."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.errors import LeaseError, SettingsError
from agent.run.runner import lease_keys
from agent.service.leases import DbLeases
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .conftest import postgres_schema_url
from .harness import PLAN, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.fixture
def pg_url() -> Iterator[str]:
    """One PostgreSQL schema for both instances."""
    yield from postgres_schema_url()


async def test_two_units_share_one_catalog_and_never_one_lease(tmp_path: Path, pg_url: str) -> None:
    """unit-a and unit-b each start a test of their own heater; both runs appear in both
    instances' /runs; while unit-a's run holds TIC-101.OP of its DCS, unit-b cannot take
    that lease; both stop through their returns."""
    async with (
        service(tmp_path / "a", pg_url, open_loop_plant(), instance="unit-a") as a,
        service(tmp_path / "b", pg_url, open_loop_plant(), instance="unit-b") as b,
    ):
        op_a = await a.user("op-a", Role.OPERATOR)
        op_b = await b.login("op-a", "op-a has a long password")  # the users are shared
        await a.approve(op_a)
        await b.approve(op_b)
        run_a = (await a.start(op_a)).json()["id"]
        run_b = (await b.start(op_b)).json()["id"]
        for api, who in ((a, op_a), (b, op_b)):
            runs = {r["id"]: r for r in (await api.http.get("/api/v1/runs", headers=who)).json()}
            assert runs[run_a]["instance"] == "unit-a"
            assert runs[run_b]["instance"] == "unit-b"
        entry = a.served.service.plans.get(PLAN)
        assert entry.plan is not None
        keys = lease_keys(entry.plan)
        with (
            pytest.raises(LeaseError, match="on instance 'unit-a'"),
            DbLeases(b.served.service.db, "unit-b").hold(keys, "unit-b trying unit-a's MV"),
        ):
            pass
        for api, who, run_id in ((a, op_a, run_a), (b, op_b, run_b)):
            await api.under_way(run_id, who)  # stopped before, it ends with nothing moved
            ended = await api.stop(run_id, who)
            assert [r["status"] for r in ended["returns"]] in (["returned"], ["unmoved"]), ended


async def test_one_process_per_instance_name(tmp_path: Path, db_url: str) -> None:
    """A second service of the same instance on the same database is refused in one line
    (its lock is held), and starts once the first has stopped."""
    async with service(tmp_path, db_url, open_loop_plant(), instance="unit-a"):
        with pytest.raises(SettingsError, match="another stepagent serve runs this instance"):
            async with service(tmp_path, db_url, open_loop_plant(), instance="unit-a"):
                pass
    async with service(tmp_path, db_url, open_loop_plant(), instance="unit-a") as again:
        assert again.served.service.instance == "unit-a"
