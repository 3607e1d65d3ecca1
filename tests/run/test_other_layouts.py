"""Whole runs against DCS layouts other than the simulation's own: Fieldbus (DeltaV
style) blocks with target and actual mode bits, and a loop with only an OP."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
import yaml

from agent.plan import parse_plan
from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.recorder import Recorder
from agent.sim import Mode, Plant, load_plant_file

from .harness import ROOT, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

AIC_MAN = {"TIC-101": "MAN", "FIC-101": "CAS", "AIC-103": "MAN"}
FIELDBUS_PLAN = ROOT / "config" / "plans" / "fieldbus_tic101_open_loop.yaml"
#: The plan's tag map: what the client of a Fieldbus DCS is built with (dcs_client does).
FIELDBUS_TAGS: dict[str, str] = yaml.safe_load(FIELDBUS_PLAN.read_text())["tags"]


async def test_a_fieldbus_layout_runs_the_whole_test(tmp_path: Path) -> None:
    """The heater served as TAG/OUT.CV with MODE.TARGET/MODE.ACTUAL bits: the Fieldbus
    plan's test runs to DONE, the OP goes back, both mode nodes are recorded (MAN = 16)."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("AIC-103", Mode.MAN)
    plant.advance(1800.0)
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(180), rig(plant, layout="fieldbus", node_ids=FIELDBUS_TAGS) as r:
        plan = r.plan("fieldbus_tic101_open_loop.yaml", required_modes=AIC_MAN)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    assert plant.value("TIC-101.OP") == pytest.approx(op0, abs=1e-9)
    df = Recorder.read(out.run_dir.data)
    assert set(df["TIC-101.MODE"]) == {16.0}
    assert set(df["TIC-101.MODE_TARGET"]) == {16.0}
    assert set(df["FIC-101.MODE"]) == {4.0}  # CAS
    model = json.loads((out.run_dir.path / "models.json").read_text())["models"][0]
    assert model["gain"] == pytest.approx(2.0, rel=0.1)


async def test_the_operator_taking_a_fieldbus_loop_to_auto_ends_the_test(tmp_path: Path) -> None:
    """The operator puts TIC-101 in AUTO (its target, then its actual, reads bit 8): the
    test ends as a mode change, naming the mode, and the agent does not write the OP."""
    plant = open_loop_plant()
    async with asyncio.timeout(180), rig(plant, layout="fieldbus", node_ids=FIELDBUS_TAGS) as r:
        plan = r.plan("fieldbus_tic101_open_loop.yaml", run={"baseline_s": 60.0})

        async def to_auto() -> None:
            r.plant.set_mode_as_operator("TIC-101", Mode.AUTO)

        r.at(plant.t_s + 600.0, to_auto)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED
    assert "TIC-101 went to AUTO; the plan needs MAN" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]


async def test_a_loop_with_only_an_op_is_a_valid_mv(tmp_path: Path) -> None:
    """A DCS whose TIC-601 has no SP and no mode node (a hand controller): the plan says
    so (``absent: [SP, MODE]``), nothing reads those nodes, and the test runs to DONE.
    Without the loop map the run was refused on TIC-601.SP (BadNodeIdUnknown)."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))
    plant.advance(600.0)
    async with asyncio.timeout(120), rig(plant, omit={"TIC-601.SP", "TIC-601.MODE"}) as r:
        data = yaml.safe_load(
            (ROOT / "config" / "plans" / "pure_deadtime_open_loop.yaml").read_text()
        )
        data.pop("required_modes")  # nothing could check it: the plan may not ask for it
        data["loops"] = {"TIC-601": {"absent": ["SP", "MODE"]}}
        data["server"] = r.plan("pure_deadtime_open_loop.yaml").server.model_dump(mode="json")
        plan = parse_plan(data, "an OP-only loop")
        assert plan.recorded_tags() == ["TIC-601.PV", "TIC-601.OP"]
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert out.reason == "1 model written"  # one pair: not "1 models written"
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    model = json.loads((out.run_dir.path / "models.json").read_text())["models"][0]
    assert abs(model["deadtime_s"] - 22.7) < 0.3
