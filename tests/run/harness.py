"""A simulated heater served in lockstep, a client, and a run's clock, for run tests.

Plant time moves only through the run's clock, which advances the plant in-process (so a
scenario can act at exact plant times, and an outage of the server does not stop time).
"""

from __future__ import annotations

import asyncio
import copy
import functools
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from agent.dcs.client import DcsClient
from agent.dcs.connect import ConnectionTiming
from agent.plan import Plan, parse_plan
from agent.run import Journal, RunState
from agent.run.kernel.approval import Approval, ApprovalKeys, approve
from agent.run.record.clock import LockstepClock
from agent.run.record.events import StateEvent
from agent.run.record.rundir import RunDir
from agent.run.runner import RunOutcome, execute
from agent.sim import Mode, Plant, SimServer, load_plant_file
from agent.sim.plantfile import parse_plant

from ..conftest import SERVER_TIMEOUT, free_port
from ..faultproxy import FaultProxy

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "config" / "plans"


def _pointed(name: str, endpoint: str, changes: dict[str, Any]) -> Plan:
    """A shipped plan pointed at ``endpoint`` (None security), with top-level changes."""
    data = yaml.safe_load((PLANS / name).read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_plan(data, name)


def sim_client(
    endpoint: str,
    node_ids: dict[str, str] | None = None,
    *,
    timeout_s: float = 5.0,
    probe_interval_s: float = 5.0,
    session_timeout_s: float = 60.0,
) -> DcsClient:
    """A client (not connected) of a simulated server at ``endpoint``, None security,
    through the tag map ``node_ids``, with the connection's timing."""
    return DcsClient(
        endpoint,
        "urn:stepagent:sim",
        policy="None",
        mode="None",
        node_ids=node_ids,
        timeout_s=timeout_s,
        probe_interval_s=probe_interval_s,
        session_timeout_s=session_timeout_s,
    )


@dataclass
class Rig:
    """Everything a run test needs, wired together."""

    plant: Plant
    server: SimServer
    dcs: DcsClient
    clock: LockstepClock
    keys: ApprovalKeys
    events: list[tuple[float, Callable[[], Awaitable[None]]]] = field(default_factory=list)
    proxy: FaultProxy | None = None  # between the client and the server, when asked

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

    def client_for(self, plan: Plan) -> DcsClient:
        """A client of this server (not connected) through ``plan``'s tag map, as
        ``stepagent run`` builds one for it."""
        return sim_client(self.server.endpoint, plan.tags)

    def plan(self, name: str, **changes: Any) -> Plan:
        """A shipped plan pointed at this server (None security), with top-level changes."""
        return _pointed(name, self.server.endpoint, changes)

    async def execute(self, plan: Plan, runs: Path, **kw: Any) -> RunOutcome:
        """:func:`execute` of ``plan`` on this rig, approved now, run directories in ``runs``."""
        approval = kw.pop("approval", None) or self.approval(plan)
        return await execute(plan, approval, self.dcs, self.clock, runs, keys=self.keys, **kw)

    def approval(self, plan: Plan, valid_for_s: float = 8 * 3600.0) -> Approval:
        """A signed approval of ``plan`` valid from plant time now."""
        return approve(
            plan, "test operator", self.keys, now=self.clock.now(), valid_for_s=valid_for_s
        )


def assert_done_not_fitted(run_dir: Path) -> RunDir:
    """The run's journal ends DONE "not fitted", naming the way to fit it (a complete test
    stopped before its fit); the run directory, for more checks."""
    rd = RunDir(run_dir)
    assert rd.state() is RunState.DONE
    last = Journal.read(rd.journal)[-1]
    assert isinstance(last, StateEvent)
    assert "not fitted" in last.reason
    assert "stepagent fit" in last.reason
    return rd


def run_dirs(runs: Path) -> list[Path]:
    """The run directories under ``runs`` (not the lease table, keys or approvals)."""
    return sorted(p for p in runs.iterdir() if p.is_dir() and (p / "plan.json").exists())


@functools.cache
def _settled(mode: Mode | None, settle_s: float) -> Plant:
    """The fired heater (TIC-101 put in ``mode``, or as shipped) settled for
    ``settle_s``, once per test process: never served, only copied."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    if mode is not None:
        plant.set_mode_as_operator("TIC-101", mode)
    plant.advance(settle_s)
    return plant


def open_loop_plant(settle_s: float = 3600.0) -> Plant:
    """The fired heater with TIC-101 in MAN, settled (ready for the open-loop plan): a
    copy of the one settled first in this process, its noise's generator too, so it goes
    on exactly as a plant settled anew would (0.04 s, against 0.3 s to settle)."""
    return copy.deepcopy(_settled(Mode.MAN, settle_s))


def closed_loop_plant(settle_s: float = 3600.0) -> Plant:
    """The fired heater as shipped (TIC-101 in AUTO), settled (a copy, as
    :func:`open_loop_plant`)."""
    return copy.deepcopy(_settled(None, settle_s))


#: The pure-deadtime rig's true deadtime and lag at 1/32 of its time scale, s.
FAST_THETA_S = 22.7 / 32
FAST_LAG_S = 45.0 / 32


def fast_pure_plant(scan_s: float) -> Plant:
    """The pure-deadtime rig at 1/32 the time scale (θ 0.71 s, τ 1.4 s, step 0.025 s,
    scans of ``scan_s``), for tests on the wall clock."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "pure_deadtime.yaml").read_text())
    data.update(dt_s=0.025, scan_s=scan_s)
    data["signals"][0]["paths"][0]["elements"] = [
        {"gain": 0.8},
        {"deadtime_s": FAST_THETA_S},
        {"lag_s": FAST_LAG_S},
    ]
    data.pop("true_models")
    return Plant(parse_plant(data, "fast pure deadtime"))


def fast_mv(min_hold_s: float) -> dict[str, Any]:
    """The fast plant's MV, TIC-601.OP in MAN, moved by a PRBS of 3 within 40 .. 60."""
    return {
        "tag": "TIC-601",
        "write": "OP",
        "mode": "MAN",
        "low": 40.0,
        "high": 60.0,
        "max_move": 10.0,
        "min_hold_s": min_hold_s,
        "signal": {"kind": "prbs", "amplitude": 3.0},
        "prior": {"gain": 0.8, "deadtime_s": 0.75, "lag_s": 1.4, "noise_sd": 0.05},
    }


@asynccontextmanager
async def rig(
    plant: Plant,
    *,
    node_ids: dict[str, str] | None = None,
    proxied: bool = False,
    timing: ConnectionTiming | None = None,
    **serve: Any,
) -> AsyncIterator[Rig]:
    """Serve ``plant`` in lockstep and connect a client (with the tag map ``node_ids``);
    all under timeouts. ``serve`` goes to the :class:`SimServer` (``float32=...``);
    ``proxied``: the client talks through a :class:`FaultProxy` (``Rig.proxy``), the
    plant still advanced in-process; ``timing`` goes to the client (``timeout_s=1``)."""
    server = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True, **serve)
    async with asyncio.timeout(SERVER_TIMEOUT):
        await server.start()
    proxy = FaultProxy("127.0.0.1", server.port) if proxied else None
    if proxy is not None:
        await proxy.start()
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

    dcs = sim_client(proxy.endpoint if proxy else server.endpoint, node_ids, **(timing or {}))
    try:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.connect()
        keys = ApprovalKeys.ephemeral()
        clock = LockstepClock(plant.now, advance)
        box.append(Rig(plant, server, dcs, clock, keys, proxy=proxy))
        yield box[0]
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.close()
            if proxy is not None:
                await proxy.stop()
            await (box[0].server if box else server).stop()


@dataclass
class WallRig:
    """A free-running heater (real time) and a client: for tests on the wall clock."""

    plant: Plant
    server: SimServer
    dcs: DcsClient
    keys: ApprovalKeys
    writes: asyncio.Queue[tuple[str, float]]  # every client write the plant (now) took
    tg: asyncio.TaskGroup
    clock: asyncio.Task[None] | None = None

    def plan(self, name: str, **changes: Any) -> Plan:
        """A shipped plan pointed at this server (None security), with top-level changes."""
        return _pointed(name, self.server.endpoint, changes)

    def run_free(self) -> None:
        """The served plant's own clock, in real time (one task of the rig's group)."""
        if self.clock is not None:
            self.clock.cancel()
        self.clock = self.tg.create_task(self.server.run_free(0.01))

    async def restart(self, plant: Plant) -> None:
        """The OPC UA server restarts, serving ``plant`` (free-running) on the same port."""
        port = self.server.port
        async with asyncio.timeout(SERVER_TIMEOUT):
            await self.server.stop()
            self.server = SimServer(plant, port=port, allow_insecure=True)
            await self.server.start()
        self.plant = plant
        self.writes = asyncio.Queue()  # from now on, the writes the new plant takes
        _note_writes(plant, self.writes)
        self.run_free()


def _note_writes(plant: Plant, queue: asyncio.Queue[tuple[str, float]]) -> None:
    original = plant.write

    def write(name: str, value: float) -> Any:
        outcome = original(name, value)
        queue.put_nowait((name, value))
        return outcome

    plant.write = write  # type: ignore[method-assign]  # the test watches the plant's writes


@asynccontextmanager
async def wall_rig(plant: Plant) -> AsyncIterator[WallRig]:
    """Serve ``plant`` free-running at real speed and connect a client (all under
    timeouts); the plant's own clock is the only thing that waits in real time."""
    server = SimServer(plant, port=free_port(), allow_insecure=True)
    writes: asyncio.Queue[tuple[str, float]] = asyncio.Queue()
    _note_writes(plant, writes)
    async with asyncio.timeout(SERVER_TIMEOUT):
        await server.start()
    dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=5)
    box: list[WallRig] = []
    try:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.connect()
        async with asyncio.TaskGroup() as tg:
            r = WallRig(plant, server, dcs, ApprovalKeys.ephemeral(), writes, tg)
            box.append(r)
            r.run_free()
            try:
                yield r
            finally:
                assert r.clock is not None
                r.clock.cancel()
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await dcs.close()
            await (box[0].server if box else server).stop()
