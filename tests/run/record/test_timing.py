"""Time alignment: row k of data.csv holds the MV in force over [t_k, t_k+1), so a pure
deadtime is found to a fraction of a scan (through OPC UA, lockstep and wall clock)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.run import RunState, WallClock, approve, execute
from agent.run.record.recorder import Recorder
from agent.sim import Plant, load_plant_file

from ..harness import FAST_THETA_S, ROOT, fast_mv, fast_pure_plant, rig, wall_rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PURE = ROOT / "config" / "plants" / "pure_deadtime.yaml"
THETA_S, SCAN_S = 22.7, 3.0


def _model(run_dir: Path) -> dict[str, Any]:
    doc = json.loads((run_dir / "models.json").read_text())
    model: dict[str, Any] = doc["models"][0]
    return model


async def test_a_pure_deadtime_is_found_to_a_tenth_of_a_scan_in_lockstep(tmp_path: Path) -> None:
    """PRBS on TIC-601.OP (θ 22.7 s, scan 3 s): the deadtime within 0.1 scan, its
    interval holding the truth, and each move in the row of the scan it was written at."""
    plant = Plant(load_plant_file(PURE))
    plant.advance(600.0)
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("pure_deadtime_open_loop.yaml")
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    m = _model(out.run_dir.path)
    assert m["type"] == "fopdt"
    assert abs(m["deadtime_s"] - THETA_S) < 0.1 * SCAN_S, m["deadtime_s"]
    lo, hi = m["ci95"]["deadtime_s"]
    assert lo <= THETA_S <= hi, (lo, hi)
    assert m["gain"] == pytest.approx(0.8, rel=0.01)
    assert m["lag_s"] == pytest.approx(45.0, rel=0.05)
    # Every move in the row of the scan it was written at; the baseline before it.
    schedule = json.loads((out.run_dir.path / "schedule.json").read_text())["TIC-601.OP"]
    df = Recorder.read(out.run_dir.data)
    t_s = (df["time"] - df["time"].iloc[0]).dt.total_seconds().to_numpy() - schedule["starts_at_s"]
    index = np.searchsorted(schedule["times_s"], t_s + 1e-9, side="right") - 1
    held = np.where(index >= 0, np.asarray(schedule["values"])[np.clip(index, 0, None)], 50.0)
    recorded = df["TIC-601.OP"].to_numpy()
    in_test = t_s < schedule["duration_s"] - 1e-9
    assert np.array_equal(recorded[in_test], held[in_test]), np.nonzero(recorded != held)[0][:5]
    # From the test's end: the return (one step, within max_move) and the settle after it.
    assert np.all(recorded[~in_test] == 50.0)
    baseline = df["phase"] == "baseline"
    assert baseline.sum() * SCAN_S >= 22.7 + 4 * 45.0  # one settling time of the prior
    assert set(df["phase"][~baseline]) <= {"test", "return", "after"}
    after = df["phase"] == "after"
    assert after.sum() * SCAN_S >= 22.7 + 4 * 45.0  # the last moves settled, in the data
    assert list(df["phase"][after.idxmax() :].unique()) == ["after"]  # and at the end
    first = int(np.argmax(~baseline.to_numpy()))
    # The scan of the first move read the value before it: the in-force column is what
    # the plant had over that scan, not what the read happened to see.
    assert df["TIC-601.OP.read"].iloc[first] == 50.0
    assert df["TIC-601.OP"].iloc[first] == schedule["values"][0] != 50.0


async def test_a_pure_deadtime_is_found_to_a_fraction_of_a_scan_on_the_wall_clock(
    tmp_path: Path,
) -> None:
    """The same on the wall clock, the plant running free in real time and the reads and
    writes racing each other: the deadtime within 0.25 scan (here 0.25 s), so the
    alignment does not rest on the lockstep clock's ordering."""
    plant = fast_pure_plant(0.25)
    plant.advance(30.0)
    async with asyncio.timeout(120), wall_rig(plant) as r:
        mv = fast_mv(0.5)
        plan = r.plan(
            "pure_deadtime_open_loop.yaml",
            mvs=[mv],
            scan_s=0.25,
            max_duration_s=30.0,
            checks={"window_s": 10.0},
            run={"baseline_s": 3.0},
        )
        clock = WallClock()
        approval = approve(plan, "test operator", r.keys, now=clock.now())
        out = await execute(plan, approval, r.dcs, clock, tmp_path, keys=r.keys)
    assert out.state is RunState.DONE, out.reason
    m = _model(out.run_dir.path)
    assert abs(m["deadtime_s"] - FAST_THETA_S) < 0.25 * 0.25, m["deadtime_s"]
    assert m["gain"] == pytest.approx(0.8, rel=0.05)
