"""A loop the test keeps in AUTO: its OP is recorded and fitted (what an MPC needs), and
its PV's model says its steady-state gain is 0 instead of being graded."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from agent.run import RunState

from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def _model(doc: dict[str, Any], pv: str) -> dict[str, Any]:
    found: dict[str, Any] = next(m for m in doc["models"] if m["pv"] == pv)
    return found


def _block(summary: str, head: str) -> str:
    """One model's lines in summary.txt: its head line and the indented lines under it."""
    lines = summary.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(head))
    end = next((i for i in range(start + 1, len(lines)) if not lines[i].startswith("  ")), None)
    return "\n".join(lines[start:end])


async def test_the_op_of_a_loop_in_auto_is_fitted_and_its_pv_not_graded(tmp_path: Path) -> None:
    """Open loop on TIC-101.OP with AIC-103 (O2 trim) in AUTO, as shipped: AIC-103.OP
    against TIC-101.OP has the true gain +1 %/% (0.1 t/h fuel per %, 0.8 % O2 per t/h,
    0.08 % O2 per % air); AIC-103.PV's model expects gain 0 and carries no grade."""
    plant = open_loop_plant()
    plant_op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", max_duration_s=10800.0)  # 5-bit PRBS
        assert "AIC-103.OP" in plan.recorded_tags()
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    assert doc["run"]["state"] == "DONE"
    op = _model(doc, "AIC-103.OP")
    assert op["mv"] == "TIC-101.OP"
    assert op["gain"] == pytest.approx(1.0, rel=0.10)
    assert op["grade"] in ("A", "B")
    pv = _model(doc, "AIC-103.PV")
    assert pv["expected_gain"] == 0.0
    assert pv["grade"] == "-"
    assert any(
        w["code"] == "controlled-pv" and w["message"].startswith("AIC-103 is in AUTO")
        for w in pv["warnings"]
    )
    # summary.txt says what models.json says (it printed a grade D for this model).
    summary = (out.run_dir.path / "summary.txt").read_text()
    block = _block(summary, "AIC-103.PV against TIC-101.OP")
    assert "grade -" in block
    assert "controlled-pv: AIC-103 is in AUTO" in block
    tic = _model(doc, "TIC-101.PV")
    assert tic["grade"] != "-"
    # What an MPC engineer needs beside the parameters.
    assert tic["units"] == {"pv": "°C", "mv": "%"}
    # What it holds for: its test's kind, the other loops' modes and, read at the start
    # and checked at the end, the tuning of those in AUTO or CAS (the plant file's).
    assert tic["test"] == "open-loop"
    assert tic["conditions"] == {"FIC-101": "CAS", "AIC-103": "AUTO"}
    assert tic["tuning"] == {
        "FIC-101": {"KC": 0.8, "TI": 5.0, "TD": 0.0},
        "AIC-103": {"KC": 0.5, "TI": 40.0, "TD": 0.0},
    }
    assert not [w for w in tic["warnings"] if w["code"].startswith("tuning")]
    assert tic["operating_point"]["from"] == "baseline"
    assert tic["operating_point"]["mv"] == pytest.approx(plant_op0)
    assert tic["coefficients"] == math.ceil(tic["settling_time_s"] / 6.0)
    # Every column as long as the slowest used curve, held at its gain past its own
    # settling; the controlled PV's ungraded curve zeroed, and its header says why.
    steps = pd.read_csv(out.run_dir.path / "step_responses.csv", index_col=0, dtype=str)
    head, body = steps.iloc[:12], steps.iloc[12:].astype(float)
    assert body.notna().all().all()
    assert body["TIC-101.PV/TIC-101.OP"].iloc[-1] == tic["gain"]
    assert len(body) >= tic["coefficients"]
    o2 = "AIC-103.PV/TIC-101.OP"
    assert (head.loc["include", o2], head.loc["reason", o2]) == ("0", "ungraded (-)")
    assert (body[o2] == 0.0).all()
