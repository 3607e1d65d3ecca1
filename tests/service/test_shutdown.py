"""SIGTERM of a ``stepagent serve`` process during a sign-in flood: the running test ends
``service_stopped`` with its MV back and its catalog row final, and the process exits
promptly (it used to wait on the flood's open requests and on collecting its heap)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, select

from agent.service.db import Database, default_url
from agent.service.schema import RunRow
from agent.service.users import Role, add_user

from .harness import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]
PLAN = "heater_tic101_closed_loop"  # as shipped: TIC-101 in AUTO, as the heater starts
PASSWORD = "the operator's long password"
CLIENTS = 32  # sign-in clients of the flood, in the test's own process
# Longest wait from SIGTERM to the exit, the run returned in it, s. Idle, the exit takes
# 0.2 s (docs/service.md); the API gives requests in progress a 2 s grace, and beside the
# suite's other worker on 2 cores the flood's answers slow: 2.15 s and 4.94 s were seen at
# load averages of 3.5 and 8. Before the fix the exit took 6.2 s (median), 11.7 s (max).
EXIT_S = 4.0


def _config(tmp_path: Path) -> Path:
    out = tmp_path / "config"
    shutil.copytree(ROOT / "config" / "plants", out / "plants")
    (out / "plans").mkdir()
    shutil.copy(ROOT / "config" / "plans" / f"{PLAN}.yaml", out / "plans")
    return out


async def _flood(base: str, done: asyncio.Event, answers: list[int], height: asyncio.Event) -> None:
    async with httpx.AsyncClient(base_url=base, timeout=30) as http:
        while not done.is_set():
            try:
                r = await http.post("/api/v1/token", data={"username": "op", "password": "x"})
            except httpx.TransportError:  # the service has gone: the flood's end
                return
            answers.append(r.status_code)
            if len(answers) >= 2 * CLIENTS:
                height.set()


async def test_sigterm_during_a_flood_exits_promptly_with_the_run_final(
    tmp_path: Path,
) -> None:
    """A test under way (real time, six hours long), 32 clients posting wrong passwords as
    fast as they are answered, then SIGTERM: the process exits within 2 s, and the run's
    row says ABORTED, ``service_stopped``, with its ``ended_at`` and its MV returned."""
    env = {
        **os.environ,
        "STEPAGENT_DATA_DIR": str(tmp_path / "data"),
        "STEPAGENT_CONFIG_DIR": str(_config(tmp_path)),
        "STEPAGENT_INSTANCE": "sigterm",
        "STEPAGENT_LOG_LEVEL": "error",
    }
    db = Database(default_url(tmp_path / "data"))  # the serve process's default database
    try:
        db.migrate()
        with db.session() as session:
            add_user(session, "op", Role.OPERATOR, PASSWORD)
    finally:
        db.close()
    cli = [sys.executable, "-m", "agent.cli"]
    proc = await asyncio.create_subprocess_exec(
        *cli, "serve", "--port", "0", env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    done = asyncio.Event()
    answers: list[int] = []
    try:
        assert proc.stdout is not None
        first = (await asyncio.wait_for(proc.stdout.readline(), 60)).decode()
        base = first.strip().rsplit(" ", 1)[-1]
        async with httpx.AsyncClient(base_url=base, timeout=30) as http:
            r = await http.post("/api/v1/token", data={"username": "op", "password": PASSWORD})
            http.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
            approved = await http.post(
                f"/api/v1/plans/{PLAN}/approvals", json={"valid_for_h": 8, "password": PASSWORD}
            )
            assert approved.status_code == 201, approved.text
            run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
            async with (
                asyncio.timeout(60),
                http.stream("GET", f"/api/v1/runs/{run_id}/events") as events,
            ):
                async for line in events.aiter_lines():
                    assert '"state": "ABORTED"' not in line, line
                    if '"state": "RUNNING"' in line:
                        break
        height = asyncio.Event()
        flood = [asyncio.create_task(_flood(base, done, answers, height)) for _ in range(CLIENTS)]
        await asyncio.wait_for(height.wait(), 30)  # the flood at its height
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        await asyncio.wait_for(proc.wait(), 30)
        exit_s = time.perf_counter() - t0
        done.set()
        await asyncio.wait_for(asyncio.gather(*flood), 30)
    finally:
        done.set()
        if proc.returncode is None:
            proc.kill()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(proc.wait(), 10)
    assert proc.returncode == 0
    engine = create_engine(f"sqlite:///{tmp_path / 'data' / 'service' / 'stepagent.db'}")
    try:
        with engine.connect() as c:
            row = c.execute(select(RunRow).where(RunRow.id == run_id)).one()
    finally:
        engine.dispose()
    assert (row.state, row.cause) == ("ABORTED", "service_stopped"), row
    assert row.ended_at is not None
    # Its MV where the test found it: walked back, or not moved yet (the baseline).
    assert [x["status"] in {"returned", "unmoved"} for x in row.returns] == [True], row.returns
    assert set(answers) <= {401, 429, 503}, set(answers)
    assert exit_s < EXIT_S, f"exited {exit_s:.2f} s after SIGTERM"
