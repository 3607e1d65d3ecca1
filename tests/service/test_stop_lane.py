"""STOP's own lane: its token check waits neither behind the worker threads every other
request's database read shares, nor behind a database that does not answer.

Every signed-in request reads its token's user from the database in a worker thread of
the event loop's default pool (a handful on a small machine). A few slow reads — a
PostgreSQL under load, a lock — held every one of them, and a STOP queued behind them
for as long as they took. These tests hold that pool (threads waiting on an event, not
sleeps) and then a database that does not answer, and STOP must be answered anyway."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest

import agent.service.routes.deps as deps
from agent.service.users import Role, user_for_token

from ..run.harness import open_loop_plant
from .harness import Api, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

#: More threads than the default pool has on any machine this runs on (its limit is 32).
HELD_THREADS = 40


async def _running(api: Api, who: dict[str, str]) -> str:
    """A run of the heater's plan, under way (its first move made)."""
    await api.approve(who)
    run_id = str((await api.start(who)).json()["id"])
    async with api.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=who) as r:
        async for line in r.aiter_lines():
            if line.startswith("data: ") and '"moves_done": 1' in line:
                break
    return run_id


async def test_a_stop_is_answered_while_every_shared_worker_thread_is_held(
    tmp_path: Path, db_url: str
) -> None:
    """With the default pool's threads all held, STOP is answered (202), and once they
    are let go the run ends ABORTED by the operator with the OP walked back."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        run_id = await _running(api, op)
        loop = asyncio.get_running_loop()
        release = threading.Event()
        held = [loop.run_in_executor(None, release.wait) for _ in range(HELD_THREADS)]
        try:
            async with asyncio.timeout(10):
                r = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
        finally:
            release.set()
            await asyncio.gather(*held)
        assert r.status_code == 202, r.text
        run = await api.stop(run_id, op)
        assert (run["state"], run["cause"]) == ("ABORTED", "operator_abort"), run
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_a_stop_is_answered_when_the_database_does_not(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The database stops answering mid-run: STOP by a token this service verified
    before is answered within its bound (the token's user and role as last read), the
    test stops; a token it never saw is refused (503, saying why and what to do)."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        run_id = await _running(api, op)
        release = threading.Event()
        real = user_for_token

        def hung(session: object, token: str) -> object:
            release.wait()  # the database: no answer
            return real(session, token)  # type: ignore[arg-type]  # the real one's session

        monkeypatch.setattr("agent.service.routes.deps.user_for_token", hung)
        monkeypatch.setattr(deps, "STOP_AUTH_S", 0.1)  # in lockstep the test is short
        try:
            async with asyncio.timeout(10):
                r = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
                stranger = {"Authorization": "Bearer not-a-token-this-service-saw"}
                refused = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=stranger)
        finally:
            release.set()
        assert refused.status_code == 503, refused.text
        assert "put the loop in MAN" in refused.json()["detail"], refused.text
        assert r.status_code == 202, r.text
        monkeypatch.setattr("agent.service.routes.deps.user_for_token", real)
        run = await api.stop(run_id, op)
        assert (run["state"], run["cause"]) == ("ABORTED", "operator_abort"), run
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
