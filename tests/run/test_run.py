"""Integration: whole step tests against the simulated heater in lockstep."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from agent.run import Journal, ReturnStatus, RunDir, RunState
from agent.run.record.events import IntentEvent, StateEvent
from agent.run.record.recorder import Recorder
from agent.sim import Mode
from agent.sim.watchdog import WatchdogState

from .harness import closed_loop_plant, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

RUN_FILES = {
    "plan.json",
    "approval.json",
    "precheck.json",
    "tags.json",
    "schedule.json",
    "journal.jsonl",
    "data.csv",
    "models.json",
    "step_responses.csv",
    "report.png",
    "summary.txt",
}
AIC_MAN = {"TIC-101": "MAN", "FIC-101": "CAS", "AIC-103": "MAN"}


def _states(rd: RunDir) -> list[str]:
    return [r.state.value for r in Journal.read(rd.journal) if isinstance(r, StateEvent)]


def _model(doc: dict[str, Any], pv: str) -> dict[str, Any]:
    models = doc["models"]
    assert isinstance(models, list)
    model: dict[str, Any] = next(m for m in models if m["pv"] == pv)
    return model


async def test_open_loop_test_recovers_the_true_model(tmp_path: Path) -> None:
    """A full PRBS test on TIC-101.OP finds K 2.0, θ 267 s, τ 186 s within 10 %."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", required_modes=AIC_MAN)
        op0 = plant.value("TIC-101.OP")
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert _states(out.run_dir) == [
        "PRECHECK", "APPROVED", "RUNNING", "RETURNING", "FITTING", "DONE",
    ]  # fmt: skip
    assert {p.name for p in out.run_dir.path.iterdir()} >= RUN_FILES
    # Readiness: the watchdog armed and the state before the test recorded, then moves.
    events = [x.kind for x in Journal.read(out.run_dir.journal)]
    assert events.index("heartbeat") < events.index("intent")
    first = Recorder.read(out.run_dir.data).iloc[0]
    assert first["TIC-101.OP"] == pytest.approx(op0)
    # Each value carries the DCS's source timestamp (plant time), not the agent's clock.
    assert first["TIC-101.PV.source_time"] == first["time"].isoformat()
    assert [ro.status for ro in out.returns] == [ReturnStatus.RETURNED]
    assert plant.value("TIC-101.OP") == pytest.approx(op0, abs=1e-9)
    assert plant.watchdog is not None
    assert plant.watchdog.state is WatchdogState.IDLE
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    assert doc["schema"] == "stepagent.models/2"
    m = _model(doc, "TIC-101.PV")
    assert m["mv"] == "TIC-101.OP"
    assert m["gain"] == pytest.approx(2.0, rel=0.10)
    assert m["deadtime_s"] == pytest.approx(267.0, rel=0.10)
    assert m["lag_s"] == pytest.approx(186.0, rel=0.10)
    assert m["gain_fraction"] == pytest.approx(1.0, rel=0.10)  # 2 degC/% over 0-200 degC
    # The cascade: TIC-101.OP sets FIC-101.SP at 0.1 t/h per % (its 0-10 t/h range), so
    # the MPC's model against that SP is 2.0 / 0.1 = 20 degC per t/h (the plant's path).
    sec = m["secondary"]
    assert sec["sp"] == "FIC-101.SP"
    assert sec["sp_per_op"] == pytest.approx(0.1, rel=1e-3)
    assert sec["gain_per_sp"] == pytest.approx(20.0, rel=0.10)
    assert m["grade"] in ("A", "B")
    lo, hi = m["ci95"]["gain"]
    assert lo < m["gain"] < hi


async def test_closed_loop_test_fits_pv_against_op_not_sp(tmp_path: Path) -> None:
    """SP steps with TIC-101 in AUTO: the model is PV against OP (gain 2), not PV/SP (≈1)."""
    plant = closed_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan(
            "heater_tic101_closed_loop.yaml",
            required_modes={"TIC-101": "AUTO", "FIC-101": "CAS", "AIC-103": "MAN"},
        )
        sp0 = plant.value("TIC-101.SP")
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert plant.value("TIC-101.SP") == pytest.approx(sp0)
    doc = out.models
    assert doc is not None
    m = _model(doc, "TIC-101.PV")
    assert m["mv"] == "TIC-101.OP"
    assert m["gain"] == pytest.approx(2.0, rel=0.10)
    assert m["deadtime_s"] == pytest.approx(267.0, rel=0.10)
    # TIC-101 in AUTO is the test's kind, not a condition: its conditions are an
    # open-loop test's of the same process.
    assert m["test"] == "closed-loop"
    assert m["conditions"] == {"FIC-101": "CAS", "AIC-103": "MAN"}
    assert m["tuning"] == {"FIC-101": {"KC": 0.8, "TI": 5.0, "TD": 0.0}}
    # In AUTO the OP moves every scan, and the cascade's conversion is still found: the
    # OP's 0-100 % onto FIC-101's 0-10 t/h is 0.1 t/h per %.
    sec = m["secondary"]
    assert sec["sp"] == "FIC-101.SP"
    assert sec["sp_per_op"] == pytest.approx(0.1, rel=0.01)
    assert sec["gain_per_sp"] == pytest.approx(20.0, rel=0.10)


async def test_cascade_secondary_test_works(tmp_path: Path) -> None:
    """FIC-101 out of cascade, its SP moved by a PRBS: the fuel valve's gain is found."""
    plant = closed_loop_plant()
    plant.set_mode_as_operator("FIC-101", Mode.AUTO)
    plant.advance(600.0)
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_fic101_secondary.yaml")
        sp0 = plant.value("FIC-101.SP")
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert plant.value("FIC-101.SP") == pytest.approx(sp0)
    assert out.models is not None
    m = _model(out.models, "FIC-101.PV")
    assert m["mv"] == "FIC-101.OP"
    assert m["gain"] == pytest.approx(0.1, rel=0.10)


async def test_an_approval_that_ends_before_the_test_would_is_refused(tmp_path: Path) -> None:
    """Approved for one hour, a 4.4-hour test does not start: ABORTED, nothing written."""
    plant = open_loop_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        short = r.approval(plan, valid_for_s=3600.0)
        op0 = plant.value("TIC-101.OP")
        out = await r.execute(plan, tmp_path, approval=short)
    assert out.state is RunState.ABORTED
    assert "approve it for longer" in out.reason
    assert not [x for x in Journal.read(out.run_dir.journal) if isinstance(x, IntentEvent)]
    assert plant.value("TIC-101.OP") == op0


async def test_two_mvs_moved_together_are_fitted_jointly_and_both_returned(
    tmp_path: Path,
) -> None:
    """The shipped two-MV plan: TIC-101.OP and AIC-103.OP (both MAN) by uncorrelated PRBS;
    each path's gain within 10 % of the plant's (2 and -0.4 °C/%), both OPs returned."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_two_mv_open_loop.yaml")
        before = {n: plant.value(n) for n in ("TIC-101.OP", "AIC-103.OP")}
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED] * 2
    for node, value in before.items():
        assert plant.value(node) == pytest.approx(value)
    assert out.models is not None
    tic = {m["mv"]: m for m in out.models["models"] if m["pv"] == "TIC-101.PV"}
    assert tic["TIC-101.OP"]["gain"] == pytest.approx(2.0, rel=0.10)
    assert tic["AIC-103.OP"]["gain"] == pytest.approx(-0.4, rel=0.10)
    assert tic["AIC-103.OP"]["deadtime_s"] == pytest.approx(267.0, rel=0.10)
