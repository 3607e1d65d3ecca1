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
from agent.run.approval import Approval, ApprovalKeys, approve
from agent.run.clock import LockstepClock
from agent.run.runner import RunOutcome, execute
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
    keys: ApprovalKeys
    events: list[tuple[float, Callable[[], Awaitable[None]]]] = field(default_factory=list)

    async def restart(self, plant: Plant | None = None) -> None:
        """The OPC UA server restarts: it stops (every session dropped) and a new server
        comes up on the same port, serving ``plant`` — by default the same plant (the
        DCS kept its state; only its OPC UA server restarted)."""
        port, new_plant = self.server.port, plant or self.plant
        async with asyncio.timeout(SERVER_TIMEOUT):
            await self.server.stop()
            server = SimServer(new_plant, port=port, lockstep=True, allow_insecure=True)
            await server.start()
        self.server, self.plant = server, new_plant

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

    async def execute(self, plan: Plan, runs: Path, **kw: Any) -> RunOutcome:
        """:func:`execute` of ``plan`` on this rig, approved now, run directories in ``runs``."""
        approval = kw.pop("approval", None) or self.approval(plan)
        return await execute(plan, approval, self.dcs, self.clock, runs, keys=self.keys, **kw)

    def approval(self, plan: Plan, valid_for_s: float = 8 * 3600.0) -> Approval:
        """A signed approval of ``plan`` valid from plant time now."""
        return approve(
            plan, "test operator", self.keys, now=self.clock.now(), valid_for_s=valid_for_s
        )


def run_dirs(runs: Path) -> list[Path]:
    """The run directories under ``runs`` (not the lease table, keys or approvals)."""
    return sorted(p for p in runs.iterdir() if p.is_dir() and (p / "plan.json").exists())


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
async def rig(plant: Plant, **serve: Any) -> AsyncIterator[Rig]:
    """Serve ``plant`` in lockstep and connect a client; all under timeouts. ``serve``
    goes to the :class:`SimServer` (``float32=...``)."""
    server = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True, **serve)
    async with asyncio.timeout(SERVER_TIMEOUT):
        await server.start()
    box: list[Rig] = []

    async def advance(seconds: float) -> datetime:
        r = box[0]
        target = r.plant.t_s + seconds
        while r.events and r.events[0][0] <= target:
            t_s, action = r.events.pop(0)
            if t_s > r.plant.t_s:
                await r.server.advance(t_s - r.plant.t_s)
            await action()
        if target > r.plant.t_s:
            await r.server.advance(target - r.plant.t_s)
        return r.plant.now

    dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=5)
    try:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.connect()
        keys = ApprovalKeys.ephemeral()
        box.append(Rig(plant, server, dcs, LockstepClock(plant.now, advance), keys))
        yield box[0]
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.close()
            await (box[0].server if box else server).stop()
