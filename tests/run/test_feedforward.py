"""DVs that moved during a test are fitted jointly with the MVs: feedforward models, and
MV models the disturbance does not bias; a DV that stood still is left out."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from agent.identify import fit
from agent.run import RunState
from agent.run.fits.planfit import dv_moved
from agent.run.fits.sampled import input_record, with_sampling_time
from agent.sim import Mode, Plant
from agent.sim.plantfile import parse_plant

from .harness import ROOT, open_loop_plant, rig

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


def test_a_noise_free_dv_moved_when_it_stepped_at_all() -> None:
    """A DV with no noise (the heater's feed read off a noise-free indicator, or stored
    by exception), stepping 4-10 m3/h within a band of 20: moved, though it never moved
    by five of its smallest steps (the floor of a quantised one, which took the steps
    for its quantum and left the feed out of every fit); held still: not moved."""
    x = np.full(4800, 120.0)
    for k, step in ((600, 8.0), (1500, -4.2), (2400, 9.5), (3300, -10.0), (4200, 6.0)):
        x[k:] += step
    assert dv_moved(x)
    assert dv_moved(x[1000:2000])  # one step of 4.2 in an episode's window
    assert not dv_moved(np.full(4800, 120.0))


SCAN_S, FEED_DEADTIME_S = 6.0, 120.0


def _feed_record(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The heater's outlet temperature and FI-102 over 2 h at a 6 s scan, its OPs held
    (TIC-101 and AIC-103 in MAN), the feed stepped ±15 m3/h four times, each at a whole
    second drawn within its scan (the plant's step is 1 s); noise and times seeded."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "fired_heater.yaml").read_text())
    plant = Plant(parse_plant({**data, "seed": seed}))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(600.0)
    rng = np.random.default_rng(seed)
    steps = {k: (step, float(rng.integers(0, 6))) for k, step in ((150, 15.0), (400, -15.0))}
    steps |= {k: (step, float(rng.integers(0, 6))) for k, step in ((650, 15.0), (900, -15.0))}
    pv, feed = [], []
    for k in range(1200):
        pv.append(plant.value("TIC-101.PV"))
        feed.append(plant.value("FI-102.PV"))
        step, within = steps.get(k, (0.0, 0.0))
        plant.advance(within)
        if step:
            plant.inject_disturbance("feed_flow", step)
        plant.advance(SCAN_S - within)
    return np.array(pv), np.array(feed)


def test_a_sampled_dvs_deadtime_is_unbiased_and_its_interval_covers_the_truth() -> None:
    """FI-102 → outlet temperature (true deadtime 120 s) over ten seeds: aligned as
    sampled, the deadtimes' mean is within a quarter scan of 120 s (119.5; held, each
    change up to a scan late, it was 116.3), and the intervals, widened by where in its
    scan each change happened, hold 120 s at the rate they state (95 %: at least nine
    of ten; the fit's own held it in eight, missing by up to 0.3 s)."""
    deadtimes, covered = [], 0
    for seed in range(11, 21):
        pv, feed = _feed_record(seed)
        rows = [(0, len(pv))]
        inputs = {"FI-102.PV": input_record(pd.Series(feed), True, rows)}
        got = fit(pv, inputs, SCAN_S, model="fopdt")
        (path,) = with_sampling_time(got, {"FI-102.PV"}, SCAN_S).paths
        assert path.model.gain == pytest.approx(-0.5, rel=0.02)
        lo, hi = path.ci95["deadtime_s"]
        covered += lo <= FEED_DEADTIME_S <= hi
        deadtimes.append(path.model.deadtime_s)
    assert abs(np.mean(deadtimes) - FEED_DEADTIME_S) <= 0.25 * SCAN_S, deadtimes
    assert covered >= 9, (covered, deadtimes)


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
