"""Models found by whole step tests through OPC UA, against the plant file's true ones.

Run: ``python -m bench.run_models_bench`` (prints Markdown tables; about two minutes).

Each row is one run of ``stepagent``'s :func:`~agent.run.execute` against the simulated
fired heater served in lockstep: the shipped plan, with AIC-103 in MAN for the TIC-101
tests so that the true TIC-101.PV/OP model is exactly FOPDT (K 2.0 °C/%, θ 267 s,
τ 186 s); with AIC-103.OP moved too, TIC-101.PV/AIC-103.OP is −0.4 °C/%, θ 267 s,
τ 186 s plus the damper's 7 s; with AIC-103 in AUTO its OP moves +1 %/% with TIC-101.OP.
"auto" is the structure BIC chose (what ``models.json`` holds), "fopdt" a refit of the
same run directory with FOPDT forced (``stepagent fit
RUN_DIR --model fopdt``).
"""

from __future__ import annotations

import asyncio
import logging
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from agent.dcs.client import DcsClient
from agent.logs import configure_logging
from agent.plan import parse_plan
from agent.run import ApprovalKeys, LockstepClock, approve, execute
from agent.run.fits.fitting import fit_run
from agent.sim import Mode, Plant, SimServer, free_loopback_port, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
AIC_MAN = {"TIC-101": "MAN", "FIC-101": "CAS", "AIC-103": "MAN"}

KEYS = ApprovalKeys.ephemeral()  # benches sign their own approvals


def heater(modes: dict[str, Mode], settle_s: float = 5400.0) -> Plant:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    for tag, mode in modes.items():
        plant.set_mode_as_operator(tag, mode)
    plant.advance(settle_s)
    return plant


async def run_once(plant: Plant, plan_name: str, runs: Path, **changes: Any) -> tuple[Any, float]:
    """One whole run of a shipped plan against ``plant`` in lockstep, its directory under
    ``runs``: (outcome, wall s)."""
    srv = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)
    data = yaml.safe_load((ROOT / "config" / "plans" / plan_name).read_text())
    data["server"] = {"endpoint": srv.endpoint, "policy": "None", "mode": "None", "username": None}
    data.update(changes)
    plan = parse_plan(data, plan_name)

    async def advance(seconds: float) -> datetime:
        await srv.advance(seconds)
        return plant.now

    async with srv:
        dcs = DcsClient(srv.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        async with dcs:
            clock = LockstepClock(plant.now, advance)
            t0 = time.perf_counter()
            out = await execute(
                plan, approve(plan, "bench", KEYS, now=clock.now()), dcs, clock, runs, keys=KEYS
            )
            return out, time.perf_counter() - t0


async def pure_deadtime_rows(seeds: range) -> list[str]:
    """The pure-deadtime plant (θ 22.7 s, scan 3 s), one run per noise seed: the fitted
    deadtime's error in scans, and whether its 95 % interval holds the truth."""
    rows = []
    for seed in seeds:
        spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
        plant = Plant(spec.model_copy(update={"seed": seed}))
        plant.advance(600.0)
        with tempfile.TemporaryDirectory() as tmp:
            out, wall = await run_once(plant, "pure_deadtime_open_loop.yaml", Path(tmp))
        assert out.models is not None, out.reason
        m = out.models["models"][0]
        lo, hi = m["ci95"]["deadtime_s"]
        err = (m["deadtime_s"] - 22.7) / 3.0
        rows.append(
            f"| {seed} | {m['type']} | {m['gain']:.4f} | {m['deadtime_s']:.2f} [{lo:.2f}, "
            f"{hi:.2f}] | {err:+.3f} | {'yes' if lo <= 22.7 <= hi else 'NO'} | "
            f"{m['lag_s']:.2f} | {wall:.1f} |"
        )
    return rows


async def one(label: str, plant: Plant, plan_name: str, **changes: Any) -> list[str]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out, wall = await run_once(plant, plan_name, Path(tmp), **changes)
        assert out.models is not None, out.reason
        refit = fit_run(out.run_dir, "fopdt")
    for kind, doc in (("auto", out.models), ("fopdt", refit)):
        for m in doc["models"]:
            lo, hi = m["ci95"]["gain"]
            rows.append(
                f"| {label} | {kind} | {m['pv']} / {m['mv']} | {m['type']} | "
                f"{m['gain']:.4g} [{lo:.4g}, {hi:.4g}] | {m['deadtime_s']:.1f} | "
                f"{m['lag_s']:.1f} | {m['grade']} | {wall:.1f} |"
            )
    return rows


async def main() -> None:
    configure_logging("console", "error")
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    rows = await one(
        "open loop (PRBS on OP)",
        heater({"TIC-101": Mode.MAN, "AIC-103": Mode.MAN}),
        "heater_tic101_open_loop.yaml",
        required_modes=AIC_MAN,
    )
    rows += await one(
        "closed loop (steps on SP)",
        heater({"AIC-103": Mode.MAN}),
        "heater_tic101_closed_loop.yaml",
        required_modes={**AIC_MAN, "TIC-101": "AUTO"},
    )
    rows += await one(
        "two MVs (PRBS on both OPs)",
        heater({"TIC-101": Mode.MAN, "AIC-103": Mode.MAN}),
        "heater_two_mv_open_loop.yaml",
    )
    rows += await one(
        "open loop, AIC-103 in AUTO (its OP fitted; true +1 %/%)",
        heater({"TIC-101": Mode.MAN}),
        "heater_tic101_open_loop.yaml",
    )
    rows += await one(
        "FIC-101 secondary (PRBS on SP)",
        heater({"FIC-101": Mode.AUTO}, 600.0),
        "heater_fic101_secondary.yaml",
    )
    print("| test | structure | PV / MV | type | gain [95 %] | deadtime (s) | lag (s) | grade "
          "| run + fit wall (s) |")  # fmt: skip
    print("| --- | --- | --- | --- | ---: | ---: | ---: | --- | ---: |")
    print("\n".join(rows))
    print()
    print("Pure deadtime (config/plants/pure_deadtime.yaml: K 0.8, θ 22.7 s, τ 45 s, scan 3 s)")
    print()
    print("| plant seed | type | gain | deadtime (s) [95 %] | error (scans) | holds truth "
          "| lag (s) | run + fit wall (s) |")  # fmt: skip
    print("| ---: | --- | ---: | ---: | ---: | --- | ---: | ---: |")
    print("\n".join(await pure_deadtime_rows(range(601, 606))))


if __name__ == "__main__":
    asyncio.run(main())
