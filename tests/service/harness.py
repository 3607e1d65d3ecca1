"""A service in-process on a loopback port, in lockstep with its embedded simulated
heater, driven over HTTP with httpx — on the database of the test's backend."""

from __future__ import annotations

import asyncio
import json
import shutil
import ssl
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import yaml
from pydantic import SecretStr

from agent.service.server import Served, serving
from agent.service.users import Role, add_user
from agent.settings import Settings
from agent.sim import Plant

ROOT = Path(__file__).resolve().parents[2]
PLAN = "heater_tic101_open_loop"
TIMEOUT_S = 120.0  # wall-clock bound of one service test


def config_dir(tmp_path: Path, **changes: Any) -> Path:
    """A config directory whose open-loop plan lasts at most an hour of plant time
    (``changes`` to the plan's top level), so a test runs in seconds."""
    out = tmp_path / "config"
    (out / "plans").mkdir(parents=True, exist_ok=True)
    shutil.copytree(ROOT / "config" / "plants", out / "plants", dirs_exist_ok=True)
    data = yaml.safe_load((ROOT / "config" / "plans" / f"{PLAN}.yaml").read_text())
    data["max_duration_s"] = 3600.0
    data.update(changes)
    (out / "plans" / f"{PLAN}.yaml").write_text(yaml.safe_dump(data))
    return out


@dataclass
class Api:
    """An httpx client of the served API, and the service behind it."""

    served: Served
    http: httpx.AsyncClient
    passwords: dict[str, str] = field(default_factory=dict)  # bearer header -> password

    async def login(self, name: str, password: str) -> dict[str, str]:
        """Headers with a bearer token of ``name``."""
        r = await self.http.post("/api/v1/token", data={"username": name, "password": password})
        assert r.status_code == 200, r.text
        bearer = f"Bearer {r.json()['access_token']}"
        self.passwords[bearer] = password
        return {"Authorization": bearer}

    async def user(self, name: str, role: Role) -> dict[str, str]:
        """A new user of ``role``, signed in."""
        password = f"{name} has a long password"

        def add(session: Any) -> None:
            add_user(session, name, role, password)

        await self.served.service.db.run(add)
        return await self.login(name, password)

    async def approve(self, who: dict[str, str], **body: Any) -> httpx.Response:
        """An approval of the open-loop plan (8 h for a manual trigger by default), signed
        with the approver's password."""
        manual = {} if body.get("scheduled") else {"valid_for_h": 8}
        signed = {"password": self.passwords[who["Authorization"]], **manual, **body}
        return await self.http.post(f"/api/v1/plans/{PLAN}/approvals", json=signed, headers=who)

    async def start(self, who: dict[str, str], plan: str = PLAN) -> httpx.Response:
        """A manual trigger."""
        return await self.http.post("/api/v1/runs", json={"plan": plan}, headers=who)

    async def run(self, run_id: str, who: dict[str, str]) -> dict[str, Any]:
        """A run's catalog entry."""
        r = await self.http.get(f"/api/v1/runs/{run_id}", headers=who)
        assert r.status_code == 200, r.text
        got: dict[str, Any] = r.json()
        return got

    async def stop(self, run_id: str, who: dict[str, str]) -> dict[str, Any]:
        """STOP a run, then follow its stream to the end: the run's catalog entry once the
        stream says it ended (the service writes the entry before it ends the stream)."""
        r = await self.http.post(f"/api/v1/runs/{run_id}/stop", headers=who)
        assert r.status_code in (202, 409), r.text  # 409: it had ended already
        kind, _ = (await asyncio.wait_for(self.events(run_id, who), 120))[-1]
        assert kind == "end"
        return await self.run(run_id, who)

    async def under_way(self, run_id: str, who: dict[str, str]) -> None:
        """Wait until the run is RUNNING (connected, its journal begun: a STOP while it
        still connects ends it with no run directory)."""
        async with self.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=who) as r:
            async for line in r.aiter_lines():
                if line.startswith("data: ") and '"state": "RUNNING"' in line:
                    return
        raise AssertionError(f"run {run_id} ended before it was under way")

    async def events(self, run_id: str, who: dict[str, str]) -> list[tuple[str, dict[str, Any]]]:
        """Every event of a run's stream, until it ends."""
        out: list[tuple[str, dict[str, Any]]] = []
        async with self.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=who) as r:
            assert r.status_code == 200
            kind = ""
            async for line in r.aiter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    out.append((kind, json.loads(line[6:])))
        return out


@asynccontextmanager
async def service(
    tmp_path: Path,
    db_url: str,
    plant: Plant,
    *,
    instance: str = "unit-a",
    config: Path | None = None,
    verify: ssl.SSLContext | bool = True,
    **settings_: Any,
) -> AsyncIterator[Api]:
    """The service on ``db_url``, serving ``plant`` in lockstep, and a client of it
    (``settings_``: more settings, e.g. limits or TLS; ``verify``: the client's TLS
    trust)."""
    settings = Settings(
        data_dir=tmp_path / instance,
        config_dir=config or config_dir(tmp_path),
        database_url=SecretStr(db_url),
        instance=instance,
        service_port=0,
        dcs_endpoint=None,
        **settings_,
    )
    async with (
        asyncio.timeout(TIMEOUT_S),
        serving(settings, port=0, lockstep=True, plant=plant) as served,
        httpx.AsyncClient(base_url=served.url, timeout=60.0, verify=verify) as http,
    ):
        yield Api(served, http)
