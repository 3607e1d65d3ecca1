"""A loop far slower than its test (issue: "confidently wrong on a slow loop").

The slow reactor's PIC-701 (16 h open-loop lag, PI in AUTO) tested for 6 h by SP moves,
through OPC UA in lockstep (and the settle recorded after the return): the record holds
the start of the process's response, not its steady state, and the model must say so —
an open gain interval holding the truth, grade D, and what would determine the gain.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from agent.run import RunState
from agent.sim import Plant, load_plant_file

from .harness import ROOT, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

SLOW = ROOT / "config" / "plants" / "slow_reactor.yaml"
TRUE_GAIN, TRUE_LAG_S = -18.7, 57600.0


async def test_a_six_hour_test_of_a_sixteen_hour_loop_leaves_its_gain_open(
    tmp_path: Path,
) -> None:
    plant = Plant(load_plant_file(SLOW))
    plant.advance(600.0)
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan("slow_reactor_closed_loop.yaml")
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    (m,) = [m for m in doc["models"] if m["pv"] == "PIC-701.PV" and m["mv"] == "PIC-701.OP"]
    lo, hi = m["ci95"]["gain"]
    assert lo is None, (m["gain"], lo, hi)  # open below: a slower process, a larger gain
    assert hi is not None
    assert hi >= TRUE_GAIN  # the truth inside
    assert m["ci95"]["lag_s"][1] is None  # and the lag open above
    assert m["grade"] == "D", m
    (why,) = [w for w in m["warnings"] if w["code"] == "gain-undetermined"]
    assert "open-loop step held until the PV settles" in why["message"]
    # What the record does determine: the initial slope K/τ, to within a factor 2.
    slope = why["numbers"]["initial_slope_per_s"]
    assert 0.5 < slope / (TRUE_GAIN / TRUE_LAG_S) < 2.0, slope
