"""A run's start racing the service's stop, and what a run that never touched the plant
costs its approval.

A start whose approval and catalog entry were being written when the service began to
stop came back after the service's ``stop_all`` had looked at its live runs: the run then
started unstopped. Its HTTP request is given a grace after the runs are stopped, and a
schedule's fire is a task of the scheduler's that its shutdown does not wait for, so such
a run could begin after the service's last ``stop_all``: the API gone, nothing left to
STOP it, the service waiting on it to its planned end, its catalog writer closed.
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.errors import ServiceStoppingError
from agent.service.approvals import runs_left, take
from agent.service.catalog import finish_run
from agent.service.schema import ApprovalRow, RunRow
from agent.service.service import Service
from agent.service.users import Role

from ..dcs.silent import Silent
from ..run.harness import open_loop_plant
from .harness import PLAN, TIMEOUT_S, service
from .test_stop_starting import _runs_to, _stopped

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]
WHY = "the service is stopping"
END_BOUND_S = 30.0  # wall time from a STOP to its end on the stream, the catalog stuck


async def _left(svc: Service) -> list[int]:
    """Runs left of each approval of the service."""

    def read(session: Session) -> list[int]:
        rows = session.scalars(select(ApprovalRow).order_by(ApprovalRow.id))
        return [runs_left(row, svc.parts.keys) for row in rows]

    return await svc.db.run(read)


async def _states(svc: Service) -> list[tuple[str, str | None]]:
    """Every run's catalog state and cause."""

    def read(session: Session) -> list[tuple[str, str | None]]:
        return [(r.state, r.cause) for r in session.scalars(select(RunRow))]

    return await svc.db.run(read)


async def test_a_start_in_its_transaction_when_the_service_stops_is_refused(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The service begins to stop while a start's approval is being spent: ``stop_all``
    waits for that start, which is refused (nothing spent, no catalog entry); no run
    is left live, unstopped, once ``stop_all`` returns."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        svc = api.served.service
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        inside, release = threading.Event(), threading.Event()
        real = take  # as the service calls it

        def slow_take(*args: Any, **kwargs: Any) -> Any:
            inside.set()
            release.wait(10)  # a busy database: the spend commits after the stop began
            return real(*args, **kwargs)

        monkeypatch.setattr("agent.service.service.take", slow_take)
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(30):
                start = asyncio.ensure_future(svc.start_run(PLAN, "op"))
                assert await loop.run_in_executor(None, inside.wait, 10)
                stopping = asyncio.ensure_future(svc.stop_all(WHY))
                await asyncio.sleep(0.05)
                waited = not stopping.done()
                release.set()
                await stopping
                left_live = [(r.id[:8], r.stop.is_set()) for r in svc.live.values()]
                (started,) = await asyncio.gather(start, return_exceptions=True)
        finally:
            release.set()
        assert waited, "stop_all returned with a start in its transaction"
        assert left_live == [], "a run live, unstopped, after stop_all: (id, stopped)"
        assert isinstance(started, ServiceStoppingError), started
        assert await _left(svc) == [1]
        assert await _states(svc) == []


async def test_a_start_committed_as_the_service_stops_ends_stopped(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The service begins to stop just after a start's approval and entry are written,
    before the run is live: the run ends at once ``service_stopped``, unmoved, and
    ``stop_all`` waits for that end; its approval's run is given back."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        svc = api.served.service
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        real_run = svc.db.run
        stopping: list[asyncio.Future[None]] = []

        async def run_then_stop(work: Callable[[Session], Any]) -> Any:
            got = await real_run(work)
            if getattr(work, "__name__", "") == "begin":  # the start's transaction
                stopping.append(asyncio.ensure_future(svc.stop_all(WHY)))
                await asyncio.sleep(0)  # stop_all looks at the live runs now
            return got

        monkeypatch.setattr(svc.db, "run", run_then_stop)
        async with asyncio.timeout(30):
            run_id = await svc.start_run(PLAN, "op")
            live = svc.live.get(run_id)
            await stopping[0]
        monkeypatch.setattr(svc.db, "run", real_run)
        assert live is not None
        assert live.stop.abort is not None, "the run started after stop_all had looked"
        assert live.ended.is_set(), "stop_all returned before the run ended"
        assert svc.live == {}
        row = await api.run(run_id, op)
        assert (row["state"], row["cause"]) == ("ABORTED", "service_stopped"), row
        assert [r["status"] for r in row["returns"]] == ["unmoved"], row
        assert await _left(svc) == [1]  # it never touched the plant: its run given back
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_a_run_stopped_while_it_connects_gives_its_approvals_run_back(
    tmp_path: Path, db_url: str
) -> None:
    """An operator's STOP while the DCS has not answered the connect: the run touched
    nothing, so the one run of its manual approval is given back (listed 0 used) and the
    next start under it is let in."""
    async with (
        asyncio.timeout(TIMEOUT_S),
        Silent() as silent,
        service(tmp_path, db_url, open_loop_plant()) as api,
    ):
        svc = api.served.service
        real_dcs = svc.parts.dcs
        _runs_to(api, silent.endpoint)
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        run_id = (await api.start(op)).json()["id"]
        await asyncio.wait_for(silent.accepted.wait(), 10)  # connecting, not answered
        end = await asyncio.wait_for(_stopped(api, run_id, op), 10)
        assert (end["state"], end["cause"]) == ("ABORTED", "operator_abort"), end
        plan = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()
        assert [a["runs_used"] for a in plan["approvals"]] == [0], plan["approvals"]
        svc.parts = dataclasses.replace(svc.parts, dcs=real_dcs)
        again = await api.start(op)
        assert again.status_code == 202, again.text
        await api.under_way(again.json()["id"], op)
        await api.stop(again.json()["id"], op)
        assert await _left(svc) == [0]  # a run that connected keeps its spend


async def test_a_stop_as_the_runs_entry_is_written_stops_the_run(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The run's catalog entry is written (a schedule's run shows in the list) and the
    start has not yet come back from the database: the run reads live, and a STOP then is
    answered 202 and ends it, not 409 "not running (STARTING)" while it goes on to start
    (and the page, reading it not live, showed it ended STARTING)."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        svc = api.served.service
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        real_run = svc.db.run
        seen: dict[str, Any] = {}

        async def run_then_stop(work: Callable[[Session], Any]) -> Any:
            got = await real_run(work)
            if getattr(work, "__name__", "") == "begin":  # committed, the start not back
                (run_id,) = await real_run(lambda s: list(s.scalars(select(RunRow.id))))
                seen["entry"] = await api.run(run_id, op)
                seen["stop"] = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
            return got

        monkeypatch.setattr(svc.db, "run", run_then_stop)
        async with asyncio.timeout(30):
            run_id = await svc.start_run(PLAN, "op")
            monkeypatch.setattr(svc.db, "run", real_run)
            end = await api.stop(run_id, op)  # its stream to the end, then its entry
        assert seen["stop"].status_code == 202, seen["stop"].text
        assert (seen["entry"]["state"], seen["entry"]["live"]) == ("STARTING", True)
        assert (end["state"], end["cause"], end["reason"]) == (
            "ABORTED",
            "operator_abort",
            "STOP by op",
        ), end
        assert [r["status"] for r in end["returns"]] == ["unmoved"], end
        assert await _left(svc) == [1]
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_a_runs_end_reaches_its_stream_while_the_database_is_slow(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The catalog's write of a STOPped run's end does not answer (a database locked or
    far away): the run's stream gets its end, and the run reads ended (its end's state,
    cause and return), within seconds; the service's stop does not wait on the write's
    backlog to return; the entry is final once the database answers."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        svc = api.served.service
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        run_id = (await api.start(op)).json()["id"]
        await api.under_way(run_id, op)
        release = threading.Event()

        def slow_finish(*args: Any) -> None:
            release.wait(60)  # the database does not answer
            finish_run(*args)

        monkeypatch.setattr("agent.service.service.finish_run", slow_finish)
        try:
            async with asyncio.timeout(END_BOUND_S):
                stop = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
                assert stop.status_code == 202, stop.text
                kind, end = (await api.events(run_id, op))[-1]
                shown = await api.run(run_id, op)
                again = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
                await svc.stop_all(WHY)  # every run ended: it returns
        finally:
            release.set()
        assert (kind, end["state"], end["cause"]) == ("end", "ABORTED", "operator_abort"), end
        assert (shown["state"], shown["live"], shown["cause"]) == (
            "ABORTED",
            False,
            "operator_abort",
        ), shown
        assert [r["status"] for r in shown["returns"]] in (["returned"], ["unmoved"]), shown
        assert again.status_code == 409, again.text  # ended: not "stopping" again
        assert "is not running (ABORTED)" in again.json()["detail"]
        await asyncio.wait_for(svc.writer.flush(), 30)  # the database answers again
        assert (await _states(svc)) == [("ABORTED", "operator_abort")]
