"""A loop far slower than its test (issue: "confidently wrong on a slow loop").

The slow reactor's PIC-701 (16 h open-loop lag, PI in AUTO) tested for 6 h by SP moves,
through OPC UA in lockstep (and the settle recorded after the return): the record holds
the start of the process's response, not its steady state, and the model must say so —
an open gain interval holding the truth, grade D, and what would determine the gain.
The vented reactor (a fast part and a 16 h mode, issue 27 item 10) tested for 8 h in
closed loop: the first order fits the fast part, and the slow mode must still leave the
gain open.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agent.identify import fit
from agent.run import RunState
from agent.sim import Plant, load_plant_file

from .harness import ROOT, rig

SLOW = ROOT / "config" / "plants" / "slow_reactor.yaml"
VENTED = ROOT / "config" / "plants" / "vented_reactor.yaml"
TRUE_GAIN, TRUE_LAG_S = -18.7, 57600.0


def _closed_loop_record(hours: float, scan_s: float) -> tuple[np.ndarray, np.ndarray]:
    """PIC-701's PV and OP on the vented reactor, its SP stepped ±5 kPa about 1500 at
    random every 10 min (seeded) for ``hours``, sampled every ``scan_s`` in lockstep."""
    plant = Plant(load_plant_file(VENTED))
    plant.advance(1800.0)
    signs = np.random.default_rng(3).choice([-1.0, 1.0], size=int(hours * 6) + 1)
    pv, op = [], []
    for k in range(round(hours * 3600.0 / scan_s)):
        t = k * scan_s
        if t >= 1800.0 and t % 600.0 == 0.0:
            plant.write("PIC-701.SP", 1500.0 + 5.0 * signs[int(t // 600.0)])
        pv.append(plant.value("PIC-701.PV"))
        op.append(plant.value("PIC-701.OP"))
        plant.advance(scan_s)
    return np.array(pv), np.array(op)


def test_an_eight_hour_closed_loop_test_leaves_a_hidden_slow_modes_gain_open() -> None:
    """The first order fits the fast part (about -6 kPa/%, lag 20 min; it was reported
    so, its interval tight and grade B); the slow mode's gain, -18.7 in all, is
    undetermined: the interval open below (null in models.json), grade D."""
    pv, op = _closed_loop_record(8.0, 10.0)
    result = fit(pv, {"PIC-701.OP": op}, 10.0, pv="PIC-701.PV", model="fopdt")
    (path,) = result.paths
    assert -8.0 < path.model.gain < -4.0, path.model  # the fast part
    lo, hi = path.ci95["gain"]
    assert lo == -np.inf, (lo, hi)  # open below: a slower mode, a larger gain
    assert hi >= TRUE_GAIN
    assert path.grade == "D"
    (why,) = [w for w in path.warnings if w.code == "gain-undetermined"]
    assert why.numbers["gain_with_slow_lag"] < path.model.gain
    assert why.numbers["slow_lag_s"] >= 2 * 8 * 3600.0
    (entry,) = result.to_dict()["models"]
    assert entry["ci95"]["gain"][0] is None
    assert entry["grade"] == "D"


@pytest.mark.asyncio
@pytest.mark.integration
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


def test_a_loop_s_op_under_pi_is_no_slow_mode() -> None:
    """The heater's AIC-103.OP against TIC-101.OP (the O2 trim in AUTO, a PI answering
    each fuel move within minutes; the first 50 min of an adaptive test through the
    service, tests/identify/data): no first order, so a second order with a lead fits it
    better at any slow lag too, but one whose lags stay within the record fits better
    still. Its gain stays determined: it was left open, grade D, and the adaptive test
    never ended on its models."""
    data = pd.read_csv(ROOT / "tests" / "identify" / "data" / "o2_trim_op_under_pi.csv")
    op, fuel = data["AIC-103.OP"].to_numpy(float), data["TIC-101.OP"].to_numpy(float)
    result = fit(op, {"TIC-101.OP": fuel}, 6.0, pv="AIC-103.OP", model="fopdt")
    (path,) = result.paths
    assert not [w for w in path.warnings if w.code == "gain-undetermined"], path.warnings
    lo, hi = path.ci95["gain"]
    assert np.isfinite(lo)
    assert np.isfinite(hi)
    assert lo < 1.0 < hi  # the trim's true 10 % of air per t/h, at 0.1 t/h per % of OP
