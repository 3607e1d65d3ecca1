"""A run's STOP and its end, as the operator sees them, around the run's edges.

A STOP while a run is still connecting to the DCS ends it there, at once. A run's stop
switch was first watched once the run had connected and passed its admission: a DCS
that takes the connection but does not answer (a gateway hung, a firewall dropping the
replies) held a STOP, answered 202, for the connect's whole bound, and the run then
ended FAILED "cannot connect", not ABORTED by the operator; a service stopping waited
for it the same way.

A run that ends while its catalog entry is read (a page subscribing to its events, or
reloading it) is shown as it ended: the read began while it was live and answered after
its end, and the stream's end said the state the read began with (RUNNING, no return).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import threading
from pathlib import Path
from typing import Any

import pytest

from agent.dcs.client import DcsClient
from agent.dcs.connect import connection_timing
from agent.plan import Plan
from agent.service.catalog import run_dict
from agent.service.db import Database
from agent.service.schema import RunRow
from agent.service.users import Role
from agent.sim import NAMESPACE_URI

from ..dcs.silent import Silent
from ..run.harness import open_loop_plant
from .harness import TIMEOUT_S, Api, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

STOP_BOUND_S = 5.0  # wall time a STOP may take to end a connecting run (the connect's: 20 s)


def _runs_to(api: Api, endpoint: str) -> None:
    """The service's runs connect to ``endpoint`` (its health watch, to its simulation)."""
    svc = api.served.service

    def dcs(plan: Plan) -> DcsClient:
        return DcsClient(
            endpoint,
            NAMESPACE_URI,
            policy="None",
            mode="None",
            node_ids=plan.tags,
            **connection_timing(plan),
        )

    svc.parts = dataclasses.replace(svc.parts, dcs=dcs)


async def _stopped(api: Api, run_id: str, who: dict[str, str]) -> dict[str, Any]:
    """The run's ``end`` event, on its stream opened before its STOP (as the page has it)."""
    async with api.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=who) as r:
        kind = ""
        async for line in r.aiter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: ") and kind == "state":
                assert json.loads(line[6:])["state"] == "STARTING", line
                stop = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=who)
                assert stop.status_code == 202, stop.text
            elif line.startswith("data: ") and kind == "end":
                got: dict[str, Any] = json.loads(line[6:])
                return got
    raise AssertionError("the stream ended without an end event")


async def test_a_stop_while_the_run_connects_ends_it_at_once(tmp_path: Path, db_url: str) -> None:
    """STOP while the DCS has not answered the connect: the run ends within seconds,
    ABORTED by the operator, its connection let go, nothing moved."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with (
        asyncio.timeout(TIMEOUT_S),
        Silent() as silent,
        service(tmp_path, db_url, plant) as api,
    ):
        _runs_to(api, silent.endpoint)
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        await asyncio.wait_for(silent.accepted.wait(), 10)  # connecting, not answered
        end = await asyncio.wait_for(_stopped(api, run_id, op), STOP_BOUND_S)
        assert end["state"] == "ABORTED", end
        run = await api.run(run_id, op)
        assert (run["state"], run["cause"], run["reason"]) == (
            "ABORTED",
            "operator_abort",
            "STOP by op",
        ), run
        assert [(r["node"], r["status"]) for r in run["returns"]] == [("TIC-101.OP", "unmoved")]
        assert run["run_dir"] is None, run  # nothing was read: no run directory
        await asyncio.wait_for(silent.closed.wait(), STOP_BOUND_S)
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_the_service_stopping_while_a_run_connects_ends_it_at_once(
    tmp_path: Path, db_url: str
) -> None:
    """The service stopped while a run's DCS has not answered its connect: it stops within
    seconds, the run ABORTED ``service_stopped`` in the catalog."""
    async with (
        asyncio.timeout(TIMEOUT_S),
        Silent() as silent,
        contextlib.AsyncExitStack() as stack,
    ):
        api = await stack.enter_async_context(service(tmp_path, db_url, open_loop_plant()))
        _runs_to(api, silent.endpoint)
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        await asyncio.wait_for(silent.accepted.wait(), 10)
        async with asyncio.timeout(STOP_BOUND_S):
            await stack.aclose()  # the service stopped
    again = Database(db_url)
    try:
        with again.session() as s:
            row = s.get(RunRow, run_id)
            assert row is not None
            assert (row.state, row.cause) == ("ABORTED", "service_stopped"), row.reason
    finally:
        again.close()


async def test_a_run_ending_while_its_entry_is_read_is_shown_as_it_ended(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A page subscribing (or reloading) as the run ends: the catalog read began while
    the run was live and answered after it ended; the stream's end and the run's entry
    say ABORTED with the return, not the state the read began with."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        await api.under_way(run_id, op)
        live = api.served.service.live[run_id]
        read, release = threading.Event(), threading.Event()
        real = run_dict  # as the runs' routes call it

        def slow(row: RunRow) -> dict[str, Any]:
            got = real(row)  # the row as read, the run still live
            read.set()
            release.wait(10)  # a busy database: the answer comes after the run's end
            return got

        monkeypatch.setattr("agent.service.routes.runs.run_dict", slow)
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(30):
                stream = asyncio.ensure_future(api.events(run_id, op))
                entry = asyncio.ensure_future(api.http.get(f"/api/v1/runs/{run_id}", headers=op))
                assert await loop.run_in_executor(None, read.wait, 10)
                r = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
                assert r.status_code == 202, r.text
                await live.ended.wait()
                release.set()
                kind, end = (await stream)[-1]
                got = (await entry).json()
        finally:
            release.set()
        monkeypatch.setattr("agent.service.routes.runs.run_dict", real)
        assert (kind, end["state"]) == ("end", "ABORTED"), end
        assert [x["status"] for x in end["returns"]] in (["returned"], ["unmoved"]), end
        assert (got["state"], got["live"], got["cause"]) == ("ABORTED", False, "operator_abort")
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
