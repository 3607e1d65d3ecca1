"""Soft CV limits through OPC UA in lockstep: a CV that would cross its hard limit (and
abort the test) is held inside by holding or reversing the designed moves, each noted;
the test completes, the MV returned, its models warned that the signal was changed."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.run import Journal, RunState
from agent.run.kernel.returning import ReturnStatus
from agent.run.record.events import ReliefEvent
from agent.run.record.recorder import Recorder
from agent.run.runner import RunOutcome
from agent.sim import Plant
from agent.sim.plantfile import parse_plant

from .harness import ROOT, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PURE = ROOT / "config" / "plants" / "pure_deadtime.yaml"
# The PV sits at 60.1 and the PRBS (±3 % OP, gain 0.8) swings it ±2.4: inside 63.5 with
# the gate's margin. Ten minutes into the test the pipe's surroundings warm it by 1.5
# (a disturbance the plan does not know), and the PRBS's high side then crosses 63.5.
HARD_HIGH = 63.5
SOFT_HIGH = 62.5
WARMING = 1.5


def _plant() -> Plant:
    data = yaml.safe_load(PURE.read_text())
    data["disturbances"] = [{"name": "surroundings", "base": 0.0, "units": "degC"}]
    data["signals"][0]["paths"].append(
        {"from": "surroundings", "elements": [{"gain": 1.0}, {"lag_s": 60.0}]}
    )
    plant = Plant(parse_plant(data, "pure_deadtime with surroundings"))
    plant.advance(600.0)
    return plant


async def _run(tmp: Path, cv: dict[str, Any]) -> RunOutcome:
    plant = _plant()
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan("pure_deadtime_open_loop.yaml", cvs=[cv], max_duration_s=3600.0)

        async def warm() -> None:
            plant.inject_disturbance("surroundings", WARMING)

        r.at(plant.t_s + plan.baseline_duration_s() + 600.0, warm)
        return await r.execute(plan, tmp)


async def test_a_soft_limit_keeps_inside_a_cv_a_hard_limit_would_have_aborted_on(
    tmp_path: Path,
) -> None:
    """Hard high 63.5 alone: once the surroundings warm the pipe, the PRBS drives
    TIC-601.PV past it and the test aborts (MV returned). With a soft high of 62.5
    beside it: while the PV (or its prediction one deadtime ahead) is above 62.5 the
    OP's moves up are held and its high level reversed, the PV never reaches 63.5, the
    test completes DONE, every relief is journalled, and the model warns of them."""
    hard = {"tag": "TIC-601.PV", "low": 50.0, "high": HARD_HIGH}
    aborted = await _run(tmp_path / "hard", hard)
    assert aborted.state is RunState.ABORTED, aborted.reason
    assert aborted.abort is not None
    assert aborted.abort.cause.value == "cv_limit"
    assert [r.status for r in aborted.returns] == [ReturnStatus.RETURNED]

    out = await _run(tmp_path / "soft", {**hard, "soft_high": SOFT_HIGH})
    assert out.state is RunState.DONE, out.reason
    assert [r.status for r in out.returns] == [ReturnStatus.RETURNED]
    df = Recorder.read(out.run_dir.data)
    pv = df["TIC-601.PV"].to_numpy()
    assert pv.max() < HARD_HIGH
    reliefs = [e for e in Journal.read(out.run_dir.journal) if isinstance(e, ReliefEvent)]
    assert reliefs
    assert all(e.cv == "TIC-601.PV" and e.side == "high" for e in reliefs)
    # Only the high side was relieved: moves up held, the high level reversed to low.
    assert all(e.asked > 50.0 for e in reliefs)
    assert all(math.isnan(e.made) or e.made < 50.0 for e in reliefs)
    assert all(max(e.value, e.predicted) > SOFT_HIGH for e in reliefs)
    assert any(not math.isnan(e.made) for e in reliefs)  # the high level reversed
    # The OP is never above its base while a relief of it stands (a held move is not in
    # the data; a reversal is the row's value).
    times = {e.t.isoformat() for e in reliefs}
    at_relief = df[df["time"].map(lambda t: t.isoformat() in times)]
    assert (at_relief["TIC-601.OP"] < 50.0).all()
    run = json.loads((out.run_dir.path / "models.json").read_text())
    written = run["run"]["signal_as_written"]
    counts = written["mvs"]["TIC-601.OP"]
    assert counts["held"] + counts["reversed"] == len(reliefs)
    (model,) = run["models"]
    codes = [w["code"] for w in model["warnings"]]
    assert "soft-limit-relief" in codes
    assert "soft-limit-relief" in (out.run_dir.path / "summary.txt").read_text()
