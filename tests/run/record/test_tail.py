"""data.csv past the test: the return walk (``return`` rows) and, after a complete test,
the settle after it (``after`` rows) — recorded beside the way back, never in its way."""

from __future__ import annotations

import asyncio
import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest

from agent.run import ReturnStatus, RunState
from agent.run.record.recorder import Recorder
from agent.signals.plan_design import design_plan
from agent.sim import Plant, load_plant_file

from ..faulting import now, run_with_faults
from ..harness import ROOT, assert_done_not_fitted, rig, run_dirs

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PLAN = "pure_deadtime_open_loop.yaml"  # the rig whose fit takes a second
SCAN_S = 3.0


def pure_plant() -> Plant:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))
    plant.advance(600.0)
    return plant


async def test_a_complete_test_records_its_return_and_the_settle_after_it(
    tmp_path: Path,
) -> None:
    """Baseline, test, then ``after`` rows for one settling time (the plan's default) on
    the same scan grid with no gap, the OP in force back at its initial value; the fit
    uses them (its record ends with the data)."""
    plant = pure_plant()
    op0 = plant.value("TIC-601.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    df = Recorder.read(out.run_dir.data)
    steps = df["time"].diff().dt.total_seconds().to_numpy()[1:]
    assert np.all(steps == SCAN_S)  # one grid from the baseline to the last row
    assert list(dict.fromkeys(df["phase"])) in (
        ["baseline", "test", "after"],
        ["baseline", "test", "return", "after"],
    )
    after = df[df["phase"] == "after"]
    assert len(after) * SCAN_S >= plan.after_duration_s()
    assert (after["TIC-601.OP"] == op0).all()
    assert (after["TIC-601.PV.status"] == "Good").all()
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    assert doc["run"]["end"] == df["time"].iloc[-1].isoformat()


async def test_an_aborted_test_records_its_return_and_no_settle(tmp_path: Path) -> None:
    """An operator abort: the rows go on through the walk back (the OP in force at its
    initial value from the return's write on), and stop there — no settle is waited for
    after an abort."""
    stop = asyncio.Event()
    f = await run_with_faults(tmp_path, lambda r: [(0.0, now(stop.set))], stop=stop)
    assert f.out.state is RunState.ABORTED
    df = f.data()
    assert "after" not in set(df["phase"])
    returning = df[df["phase"] == "return"]
    assert len(returning) >= 1
    assert returning["TIC-101.OP"].iloc[-1] == pytest.approx(f.op0)
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_disk_that_fills_as_the_return_begins_does_not_stop_the_return(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """data.csv refuses every row from the moment the return is recorded: the walk, the
    settle and the fit go on (the fit on the rows already on disk), the run ends DONE."""
    real = Recorder.set_phase

    def fills(self: Recorder, phase: str) -> None:
        real(self, phase)

        def full(*_args: object) -> None:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(self, "record", full)
        monkeypatch.setattr(self, "gap", full)

    monkeypatch.setattr(Recorder, "set_phase", fills)
    plant = pure_plant()
    op0 = plant.value("TIC-601.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        out = await r.execute(r.plan(PLAN), tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    assert plant.value("TIC-601.OP") == pytest.approx(op0)
    assert set(Recorder.read(out.run_dir.data)["phase"]) <= {"baseline", "test"}


async def test_a_stop_during_the_settle_ends_it_and_the_test_is_still_fitted(
    tmp_path: Path,
) -> None:
    """The operator stops the run while it records the settle after a complete test:
    the settle ends at once, the models are fitted on what was recorded, DONE."""
    plant = pure_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN, run={"after_s": 3600.0})
        # The test's length: the plan's baseline, then the designed schedule.
        (design,) = design_plan(plan, bases={"TIC-601.OP": plant.value("TIC-601.OP")})
        ends = plant.t_s + plan.baseline_duration_s() + design.schedule.duration_s
        r.at(ends + 600.0, now(stop.set))
        out = await r.execute(plan, tmp_path, stop=stop)
    assert out.state is RunState.DONE, out.reason
    assert out.models is not None
    after = Recorder.read(out.run_dir.data)["phase"] == "after"
    assert 0 < after.sum() * SCAN_S <= 600.0 + 2 * SCAN_S


async def test_a_cancel_during_the_settle_ends_the_run_done_and_not_fitted(
    tmp_path: Path,
) -> None:
    """The run task is cancelled (a service shutting down) while it records the settle
    after a complete test: the journal ends DONE "not fitted" with the way to fit it —
    never FITTING, which no later run would take up — and the data so far are kept."""
    plant = pure_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN, run={"after_s": 3600.0})
        (design,) = design_plan(plan, bases={"TIC-601.OP": plant.value("TIC-601.OP")})
        ends = plant.t_s + plan.baseline_duration_s() + design.schedule.duration_s
        task = asyncio.ensure_future(r.execute(plan, tmp_path))
        r.at(ends + 300.0, now(task.cancel))
        with pytest.raises(asyncio.CancelledError):
            await task
    (run_dir,) = run_dirs(tmp_path)
    rd = assert_done_not_fitted(run_dir)
    assert (Recorder.read(rd.data)["phase"] == "after").sum() >= 300.0 / SCAN_S - 2


async def test_an_operator_move_during_the_settle_ends_the_record_the_fit_takes(
    tmp_path: Path,
) -> None:
    """The operator moves the OP during the settle, when no monitor watches: the OP in
    force (the agent's) no longer matches the plant's, so the fit's record ends before
    that row; the model is still the process's (gain 0.8)."""
    plant = pure_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        (design,) = design_plan(plan, bases={"TIC-601.OP": plant.value("TIC-601.OP")})
        ends = plant.t_s + plan.baseline_duration_s() + design.schedule.duration_s

        async def operator() -> None:
            await r.server.operator_write("TIC-601.OP", 57.0)

        r.at(ends + 60.0, operator)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    df = Recorder.read(out.run_dir.data)
    moved = df[(df["phase"] == "after") & (df["TIC-601.OP.read"] == 57.0)]
    assert len(moved) > 0
    doc = json.loads((out.run_dir.path / "models.json").read_text())
    assert doc["run"]["end"] < moved["time"].iloc[0].isoformat()
    assert doc["models"][0]["gain"] == pytest.approx(0.8, rel=0.02)
