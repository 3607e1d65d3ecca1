"""A service that fails to start leaves nothing running: the embedded simulation it had
started is stopped (its port and its tasks let go), whatever step failed after it."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from pydantic import SecretStr

from agent.service.db import default_url
from agent.service.server import serving
from agent.settings import Settings
from agent.sim import Plant, SimServer, load_plant_file

from ..run.harness import ROOT
from .harness import config_dir

pytestmark = pytest.mark.asyncio


class _RefusedError(RuntimeError):
    pass


RIG = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))


@pytest.mark.parametrize("failing", ["PlanBook", "Scheduling", "Service"])
async def test_a_failed_start_stops_the_embedded_simulation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    """The plans, the scheduler or the service itself failing to be built: the error
    comes out, and every simulation started was stopped (before the fix, each of the
    three left it serving)."""
    started: list[SimServer] = []
    stopped: list[SimServer] = []
    start, stop = SimServer.start, SimServer.stop

    async def record_start(self: SimServer) -> None:
        started.append(self)
        await start(self)

    async def record_stop(self: SimServer) -> None:
        stopped.append(self)
        await stop(self)

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise _RefusedError(f"{failing} refused")

    monkeypatch.setattr(SimServer, "start", record_start)
    monkeypatch.setattr(SimServer, "stop", record_stop)
    monkeypatch.setattr(f"agent.service.server.{failing}", refuse)
    settings = Settings(
        data_dir=tmp_path / "unit-a",
        config_dir=config_dir(tmp_path),
        database_url=SecretStr(default_url(tmp_path / "db")),
        service_port=0,
        dcs_endpoint=None,
    )
    with pytest.raises(_RefusedError):
        async with (
            asyncio.timeout(60),
            serving(settings, port=0, lockstep=True, plant=RIG),
        ):
            pytest.fail("the service started")
    assert len(started) == 1
    assert stopped == started
