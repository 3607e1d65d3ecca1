"""DVs that moved during a test are fitted jointly with the MVs: feedforward models, and
MV models the disturbance does not bias; a DV that stood still is left out."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.run import RunState
from agent.run.fits.planfit import dv_moved
from agent.sim import Mode

from .harness import open_loop_plant, rig

AIC_MAN = {"TIC-101": "MAN", "FIC-101": "CAS", "AIC-103": "MAN"}


def test_a_dv_moved_when_it_stepped_beyond_its_noise() -> None:
    """Noise of 0.3 around a constant, or a quantised steady value: still; a step of
    17 noise sds: moved; a step of 3: still (not enough to fit a model on)."""
    rng = np.random.default_rng(1)
    x = 120.0 + 0.3 * rng.standard_normal(3000)
    assert not dv_moved(x)
    assert not dv_moved(np.round(x))
    stepped = x.copy()
    stepped[1500:] += 5.0
    assert dv_moved(stepped)
    small = x.copy()
    small[1500:] += 1.0
    assert not dv_moved(small)


def _model(doc: dict[str, Any], pv: str, mv: str) -> dict[str, Any]:
    found: dict[str, Any] = next(m for m in doc["models"] if m["pv"] == pv and m["mv"] == mv)
    return found


@pytest.mark.asyncio
@pytest.mark.integration
async def test_a_feed_step_during_the_test_gives_a_feedforward_model(tmp_path: Path) -> None:
    """The heater's feed steps +15 then −15 m3/h during the open-loop test: FI-102.PV is
    fitted beside TIC-101.OP, the feed's model is −0.5 °C per m3/h (θ 120 s, τ 240 s)
    marked as a DV's, and the OP's gain stays 2.0."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan(
            "heater_tic101_open_loop.yaml", required_modes=AIC_MAN, max_duration_s=10800.0
        )
        start = plant.t_s + plan.baseline_duration_s()

        def feed(step: float) -> Any:
            async def act() -> None:
                r.plant.inject_disturbance("feed_flow", step)

            return act

        r.at(start + 2500.0, feed(15.0))
        r.at(start + 5500.0, feed(-15.0))
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    assert doc["run"]["dvs"] == ["FI-102.PV"]
    ff = _model(doc, "TIC-101.PV", "FI-102.PV")
    assert ff["input"] == "dv"
    assert ff["gain"] == pytest.approx(-0.5, rel=0.10)
    # FI-102 is sampled at the scan, not held over it: aligned as sampled, its deadtime
    # is within a quarter scan of the true 120 s (held, it came out 3 s short).
    assert ff["deadtime_s"] == pytest.approx(120.0, abs=0.25 * plan.scan_s)
    lo, hi = ff["ci95"]["deadtime_s"]
    assert lo <= 120.0 <= hi
    op = _model(doc, "TIC-101.PV", "TIC-101.OP")
    assert op["input"] == "mv"
    assert op["gain"] == pytest.approx(2.0, rel=0.03)
