"""The service as a process: killed (SIGKILL) mid-test and started again, its first act
is to recover the dead run — the OP walked back — before anything else; SIGTERM stops a
running test through its return before the process exits. The simulated heater is served
here in lockstep; the service drives its clock over OPC UA (``serve --lockstep``)."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml

from agent.run.record.runstate import FINAL
from agent.sim import free_loopback_port

from ..run.harness import ROOT, open_loop_plant, rig
from .harness import PLAN

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]
DONE_STATES = {s.value for s in FINAL}
POLL_S = 0.05  # how often the test asks the service (a poll, not a timing)
#: How long one request to the service's process may take, s: a sign-in hashes at the
#: service's own argon2 cost, which took over httpx's default 5 s on a machine at a load
#: of 6 (the test's own timeout bounds the whole).
HTTP_TIMEOUT_S = 30.0


def plan_dir(tmp_path: Path, endpoint: str) -> Path:
    """A config directory whose open-loop plan names the test's server."""
    out = tmp_path / "config"
    (out / "plans").mkdir(parents=True)
    data = yaml.safe_load((ROOT / "config" / "plans" / f"{PLAN}.yaml").read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    (out / "plans" / f"{PLAN}.yaml").write_text(yaml.safe_dump(data))
    return out


class ServiceProcess:
    """`stepagent serve --lockstep` as a child process, and an HTTP client of it."""

    def __init__(self, tmp_path: Path, db_url: str, endpoint: str) -> None:
        self.port = free_loopback_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "STEPAGENT_DATA_DIR": str(tmp_path / "data"),
            "STEPAGENT_CONFIG_DIR": str(plan_dir(tmp_path, endpoint)),
            "STEPAGENT_DATABASE_URL": db_url,
            "STEPAGENT_INSTANCE": "unit-a",
            "STEPAGENT_DCS_ENDPOINT": endpoint,
            "STEPAGENT_LOG_LEVEL": "warning",
        }
        self.log = tmp_path / "service.log"
        self.proc: asyncio.subprocess.Process | None = None

    async def cli(self, *args: str, stdin: str = "") -> int:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "agent.cli",
            *args,
            env=self.env,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.DEVNULL,
        )
        await proc.communicate(stdin.encode())
        return proc.returncode or 0

    async def start(self) -> None:
        with self.log.open("ab") as log:
            self.proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "agent.cli",
                "serve",
                "--lockstep",
                "--port",
                str(self.port),
                env=self.env,
                stdout=log,
                stderr=log,
            )
        async with httpx.AsyncClient(base_url=self.url, timeout=HTTP_TIMEOUT_S) as http:
            while True:
                try:
                    if (await http.get("/api/v1/health")).status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                assert self.proc.returncode is None, self.log.read_text()
                await asyncio.sleep(POLL_S)

    async def kill(self) -> None:
        """End the process if it is still there (a failed test never leaves it)."""
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()
            await self.proc.wait()

    async def token(self, name: str, password: str) -> dict[str, str]:
        async with httpx.AsyncClient(base_url=self.url, timeout=HTTP_TIMEOUT_S) as http:
            r = await http.post("/api/v1/token", data={"username": name, "password": password})
            assert r.status_code == 200, r.text
            return {"Authorization": f"Bearer {r.json()['access_token']}"}


async def moves(http: httpx.AsyncClient, run_id: str, n: int) -> dict[str, Any]:
    """Poll a run until it has made ``n`` moves (or ended); its catalog entry."""
    while True:
        run: dict[str, Any] = (await http.get(f"/api/v1/runs/{run_id}")).json()
        if run["progress"].get("moves_done", 0) >= n or run["state"] in DONE_STATES:
            return run
        await asyncio.sleep(POLL_S)


async def test_a_service_killed_mid_test_recovers_the_run_first(
    tmp_path: Path, db_url: str
) -> None:
    """Approve and start over HTTP, SIGKILL the service after three moves, start it
    again: it recovers the run (OP back) before it answers, the catalog says so; then
    SIGTERM stops a second test through its return (OP back again)."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with AsyncExitStack() as stack, asyncio.timeout(150), rig(plant) as r:
        svc = ServiceProcess(tmp_path, db_url, r.server.endpoint)
        stack.push_async_callback(svc.kill)
        added = await svc.cli("users", "add", "op", "--role", "operator", stdin="op's password\n")
        assert added == 0
        await svc.start()
        op = await svc.token("op", "op's password")
        async with httpx.AsyncClient(base_url=svc.url, headers=op, timeout=HTTP_TIMEOUT_S) as http:
            approval = await http.post(
                f"/api/v1/plans/{PLAN}/approvals",
                json={"valid_for_h": 8, "password": "op's password"},
            )
            assert approval.status_code == 201
            run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
            assert (await moves(http, run_id, 3))["state"] == "RUNNING"
        assert svc.proc is not None
        svc.proc.send_signal(signal.SIGKILL)
        await svc.proc.wait()
        assert plant.value("TIC-101.OP") != pytest.approx(op0)
        await svc.start()  # recovery comes first: health answers only after it
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
        op = await svc.token("op", "op's password")
        async with httpx.AsyncClient(base_url=svc.url, headers=op, timeout=HTTP_TIMEOUT_S) as http:
            run = (await http.get(f"/api/v1/runs/{run_id}")).json()
        assert run["state"] == "ABORTED", run
        assert run["reason"] == "recovered on start"
        assert run["returns"][0]["status"] == "returned"
        svc.proc.send_signal(signal.SIGTERM)
        assert await svc.proc.wait() == 0, svc.log.read_text()


async def test_sigterm_stops_a_running_test_through_its_return(tmp_path: Path, db_url: str) -> None:
    """SIGTERM to the service mid-test: the test is stopped as ``service_stopped`` (not an
    operator's abort), the OP walked back, the catalog says so, and the process exits 0."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with AsyncExitStack() as stack, asyncio.timeout(120), rig(plant) as r:
        svc = ServiceProcess(tmp_path, db_url, r.server.endpoint)
        stack.push_async_callback(svc.kill)
        assert (
            await svc.cli("users", "add", "op", "--role", "operator", stdin="a long passphrase\n")
            == 0
        )
        await svc.start()
        op = await svc.token("op", "a long passphrase")
        async with httpx.AsyncClient(base_url=svc.url, headers=op, timeout=HTTP_TIMEOUT_S) as http:
            signed = {"valid_for_h": 8, "password": "a long passphrase"}
            await http.post(f"/api/v1/plans/{PLAN}/approvals", json=signed)
            run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
            assert (await moves(http, run_id, 2))["state"] == "RUNNING"
        assert svc.proc is not None
        svc.proc.send_signal(signal.SIGTERM)
        assert await svc.proc.wait() == 0, svc.log.read_text()
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
        await svc.start()
        op = await svc.token("op", "a long passphrase")
        async with httpx.AsyncClient(base_url=svc.url, headers=op, timeout=HTTP_TIMEOUT_S) as http:
            run = (await http.get(f"/api/v1/runs/{run_id}")).json()
        svc.proc.send_signal(signal.SIGTERM)
        await svc.proc.wait()
    assert run["state"] == "ABORTED", run
    assert (run["cause"], run["reason"]) == ("service_stopped", "the service is stopping")
    assert run["returns"][0]["status"] == "returned"
