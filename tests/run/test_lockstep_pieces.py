"""Integration: guard, gateway, recorder and the lockstep clock on the simulated heater."""

from __future__ import annotations

import asyncio
from datetime import datetime, timedelta
from pathlib import Path

import pytest
import yaml
from asyncua import ua

from agent.dcs.client import DcsClient
from agent.dcs.gateway import WriteGateway
from agent.identify import fit
from agent.plan import parse_plan
from agent.run import Guard, Journal
from agent.run.record.clock import LockstepClock
from agent.run.record.recorder import Recorder
from agent.sim import Mode, Plant, SimServer, load_plant_file

from ..conftest import free_port

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_a_small_step_test_in_lockstep_recovers_the_gain(tmp_path: Path) -> None:
    """Writer and recorder share plant time; the recorded data fit to the heater's gain."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.write("TIC-101.MODE", float(Mode.MAN))
    plant.write("AIC-103.MODE", float(Mode.MAN))
    plant.advance(600.0)
    srv = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    data = yaml.safe_load((ROOT / "config" / "plans" / "heater_tic101_open_loop.yaml").read_text())
    data["server"] = {"endpoint": srv.endpoint, "policy": "None", "mode": "None", "username": None}
    plan = parse_plan(data, "p")
    async with asyncio.timeout(120), srv:
        client = DcsClient(srv.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        async with client:
            sim = client._require().get_node(ua.NodeId("Simulation", client._ns))

            async def advance(seconds: float) -> datetime:
                await sim.call_method(
                    ua.NodeId("Simulation.Advance", client._ns),
                    ua.Variant(seconds, ua.VariantType.Double),
                )
                return plant.now

            clock = LockstepClock(plant.now, advance)
            guard = Guard(plan, WriteGateway(client), Journal(tmp_path / "journal.jsonl"))
            await guard.start()
            rec = Recorder(tmp_path / "data.csv", ["TIC-101.OP", "TIC-101.PV"])
            t0 = clock.now()

            async def writer() -> None:
                try:
                    for k, op in enumerate([54.0, 46.0, 50.0]):
                        await clock.sleep_until(t0 + timedelta(seconds=60 + 1500 * k))
                        await guard.write("TIC-101.OP", op, returning=op == 50.0)
                finally:
                    await clock.leave()

            async def recorder() -> None:
                try:
                    for k in range(4800 // 6):
                        await clock.sleep_until(t0 + timedelta(seconds=6 * k))
                        rec.record(clock.now(), await client.read(rec.tags))
                finally:
                    await clock.leave()

            clock.join()
            clock.join()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(writer())
                tg.create_task(recorder())
            rec.close()
    df = Recorder.read(tmp_path / "data.csv")
    assert len(df) == 800
    assert (df["time"].diff().dropna() == timedelta(seconds=6)).all()
    result = fit(df["TIC-101.PV"], {"TIC-101.OP": df["TIC-101.OP"]}, 6.0, model="fopdt")
    model = result.paths[0].model
    assert model.gain == pytest.approx(2.0, rel=0.10)
    assert model.deadtime_s == pytest.approx(267.0, rel=0.10)
    assert model.lag_s == pytest.approx(186.0, rel=0.10)
    assert plant.value("TIC-101.OP") == 50.0
