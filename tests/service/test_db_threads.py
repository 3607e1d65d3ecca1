"""The API's database reads keep off the event loop's default thread pool: a secure
connect or reconnect of a run (the way back's too) checks its certificates there
(:mod:`agent.dcs.pki`, :mod:`agent.dcs.security`). Every request with a bearer token,
good or not, read its user through that pool: a slow database and a flood of requests
carrying any token held every thread of it, and a run's reconnect waited behind them."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Any

import pytest

from agent.dcs.pki import APP_URI, ensure_client_certificate
from agent.service.db import DB_THREADS
from agent.service.users import user_for_token

from ..run.harness import open_loop_plant
from .harness import service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]
CONNECT_BOUND_S = 10.0  # wall time a client certificate may take, the pool free (ms idle)


async def test_a_slow_database_and_a_token_flood_leave_a_connects_certificates_alone(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """As many requests with a made-up token as the default pool has threads, each
    reading its user from a database that does not answer: a run's certificate is made
    and checked all the same, within seconds, before the database answers."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        loop = asyncio.get_running_loop()
        # The default pool, as asyncio makes it (the first to_thread call) and as big.
        await asyncio.to_thread(lambda: None)
        threads: int = loop._default_executor._max_workers  # type: ignore[attr-defined]  # asyncio's own
        under_way, release = [0], threading.Event()
        lock, held = threading.Lock(), asyncio.Event()
        enough = min(threads, DB_THREADS)  # the flood's reads under way, each in a thread

        def slow(session: Any, token: str) -> Any:
            with lock:
                under_way[0] += 1
                if under_way[0] == enough:
                    loop.call_soon_threadsafe(held.set)
            release.wait(30)  # a database that does not answer (locked, or far away)
            return user_for_token(session, token)

        monkeypatch.setattr("agent.service.routes.deps.user_for_token", slow)
        flood = [
            asyncio.ensure_future(
                api.http.get("/api/v1/runs", headers={"Authorization": "Bearer made-up"})
            )
            for _ in range(threads)
        ]
        try:
            await asyncio.wait_for(held.wait(), 10)
            made = asyncio.ensure_future(ensure_client_certificate(tmp_path / "pki", APP_URI))
            done, _ = await asyncio.wait({made}, timeout=CONNECT_BOUND_S)
            waited = made not in done
        finally:
            release.set()
        answers = await asyncio.wait_for(asyncio.gather(*flood), 30)
        await asyncio.wait_for(made, 30)
    assert not waited, "the certificate waited behind the flood's database reads"
    assert {r.status_code for r in answers} == {401}
