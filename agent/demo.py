"""``stepagent demo``: the whole job on the simulated fired heater, in about a minute.

The heater is served over real OPC UA in-process, in lockstep (plant time moves only when
the run's tasks all wait, so hours pass in seconds). As an operator would, the demo puts
TIC-101 in MAN and lets the heater settle; the agent then runs the pre-test gate, an
open-loop PRBS test on TIC-101.OP, fits and reports; then TIC-101 goes back to AUTO,
settles, and a closed-loop test steps its SP (the model is still PV against OP). Both
run directories are printed with their models beside the plant file's true ones.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from agent.dcs.client import DcsClient
from agent.plan import Plan, load_plan
from agent.run.kernel.approval import ApprovalKeys, approve
from agent.run.record.clock import LockstepClock
from agent.run.runner import Progress, RunOutcome, execute
from agent.sim import Mode, Plant, SimServer, free_loopback_port, load_plant_file

__all__ = ["DemoResult", "run_demo"]

SETTLE_S = 3600.0  # plant time the heater settles before each test, s


@dataclass(frozen=True)
class DemoResult:
    """The demo's two runs."""

    open_loop: RunOutcome
    closed_loop: RunOutcome
    true_models: tuple[dict[str, Any], ...]


def _pointed_at(plan: Plan, endpoint: str) -> Plan:
    """The plan with its server set to the in-process simulation (None security, loopback)."""
    server = plan.server.model_copy(
        update={"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    )
    return plan.model_copy(update={"server": server})


async def run_demo(
    config_dir: Path,
    out: Path,
    *,
    say: Callable[[str], None] = print,
    progress: Callable[[Progress], None] | None = None,
) -> DemoResult:
    """Run both demo tests and write their run directories under ``out``.

    Parameters
    ----------
    config_dir
        The configuration directory (plants and plans).
    out
        Where the run directories go.
    say
        Prints a line for the person watching.
    progress
        Called after every scan of a running test.
    """
    spec = load_plant_file(config_dir / "plants" / "fired_heater.yaml")
    plant = Plant(spec)
    server = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)

    async def advance(seconds: float) -> datetime:
        await server.advance(seconds)
        return plant.now

    plans = config_dir / "plans"
    keys = ApprovalKeys.load_or_create(out / "keys")
    results: list[RunOutcome] = []
    async with server:
        say(f"simulated fired heater served at {server.endpoint} (lockstep, loopback only)")
        dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        async with dcs:
            for name, mode in (
                ("heater_tic101_open_loop.yaml", Mode.MAN),
                ("heater_tic101_closed_loop.yaml", Mode.AUTO),
            ):
                plant.set_mode_as_operator("TIC-101", mode)
                if mode is Mode.AUTO:
                    plant.write("TIC-101.SP", 350.0)  # back to the operating target
                await server.advance(SETTLE_S)
                plan = _pointed_at(load_plan(plans / name), server.endpoint)
                say(f"\n{plan.name}: TIC-101 in {mode.name}, heater settled; gate, test, fit")
                clock = LockstepClock(plant.now, advance)
                approval = approve(plan, "demo operator", keys, now=clock.now())
                outcome = await execute(
                    plan, approval, dcs, clock, out, keys=keys, progress=progress
                )
                results.append(outcome)
                say(f"  {outcome.state}: {outcome.reason}")
                say(f"  run directory: {outcome.run_dir.path}")
    truths = tuple(
        {
            "pv": m.pv,
            "mv": m.mv,
            "gain": m.gain,
            "deadtime_s": m.deadtime_s,
            "lag_s": m.lag_s,
            "conditions": dict(m.conditions),
        }
        for m in spec.true_models
    )
    return DemoResult(results[0], results[1], truths)
