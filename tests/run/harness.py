"""A simulated heater served in lockstep, a client, and a run's clock, for run tests.

Plant time moves only through the run's clock, which advances the plant in-process (so a
scenario can act at exact plant times, and an outage of the server does not stop time).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from agent.dcs.client import DcsClient
from agent.plan import Plan, parse_plan
from agent.run.approval import Approval, approve
from agent.run.clock import LockstepClock
from agent.sim import Mode, Plant, SimServer, load_plant_file

from ..conftest import SERVER_TIMEOUT, free_port

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "config" / "plans"


@dataclass
class Rig:
    """Everything a run test needs, wired together."""

    plant: Plant
    server: SimServer
    dcs: DcsClient
    clock: LockstepClock
    events: list[tuple[float, Callable[[], Awaitable[None]]]] = field(default_factory=list)

    def at(self, t_s: float, action: Callable[[], Awaitable[None]]) -> None:
        """Do ``action`` once plant time (s since the plant's start) reaches ``t_s``."""
        self.events.append((t_s, action))
        self.events.sort(key=lambda e: e[0])

    def plan(self, name: str, **changes: Any) -> Plan:
        """A shipped plan pointed at this server (None security), with top-level changes."""
        data = yaml.safe_load((PLANS / name).read_text())
        data["server"] = {
            "endpoint": self.server.endpoint,
            "policy": "None",
            "mode": "None",
            "username": None,
        }
        for key, value in changes.items():
            if isinstance(value, dict) and isinstance(data.get(key), dict):
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        return parse_plan(data, name)

    def approval(self, plan: Plan) -> Approval:
        """An approval of ``plan`` valid from plant time now."""
        return approve(plan, "test operator", now=self.clock.now())


def open_loop_plant(settle_s: float = 3600.0) -> Plant:
    """The fired heater with TIC-101 in MAN, settled (ready for the open-loop plan)."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(settle_s)
    return plant


def closed_loop_plant(settle_s: float = 3600.0) -> Plant:
    """The fired heater as shipped (TIC-101 in AUTO), settled."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.advance(settle_s)
    return plant


@asynccontextmanager
async def rig(plant: Plant) -> AsyncIterator[Rig]:
    """Serve ``plant`` in lockstep and connect a client; all under timeouts."""
    server = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    async with asyncio.timeout(SERVER_TIMEOUT):
        await server.start()
    box: list[Rig] = []

    async def advance(seconds: float) -> datetime:
        target = plant.t_s + seconds
        r = box[0]
        while r.events and r.events[0][0] <= target:
            t_s, action = r.events.pop(0)
            if t_s > plant.t_s:
                await server.advance(t_s - plant.t_s)
            await action()
        if target > plant.t_s:
            await server.advance(target - plant.t_s)
        return plant.now

    dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=5)
    try:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.connect()
        box.append(Rig(plant, server, dcs, LockstepClock(plant.now, advance)))
        yield box[0]
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.close()
            await server.stop()
