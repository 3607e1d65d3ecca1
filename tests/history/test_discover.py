"""``discover``: a plan's models found in routine history read over OPC UA Historical
Access a chunk at a time, each pair fitted over its kept episodes alone (issue 28).

The plant is the pure-deadtime rig (FOPDT, gain 0.8, deadtime 22.7 s, lag 45 s, 3 s
scan) operated for a day as an operator would: an OP move now and then in MAN, and once
the loop put in AUTO for a while, moved then too (refused: not the plan's mode)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from agent.errors import DataFileError
from agent.history.discover import DISCOVER_FILE, _fit_pair, discover, discovery_pairs
from agent.history.episodes import Episode, PairSpec
from agent.history.window import HistoryRecords
from agent.plan import load_plan
from agent.records import TimeSlice
from agent.sim import Mode

from ..run.harness import ROOT, rig
from .test_history_fit import PLAN, TRUE, half_hourly_moves, rig_plant

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

SCAN_S = 3.0


async def test_discover_fits_the_rig_from_its_routine_day(tmp_path: Path) -> None:
    """OP moves an hour apart in MAN, with the loop in AUTO for two hours (its SP moved):
    each OP move an episode at its instant, except the one at the window's very start (no
    steady time before it) and the one whose steady time was still in AUTO; the stretches
    in AUTO refused for the mode, said so; the model of the kept ones within 5 % in gain
    and half a scan in deadtime, its intervals holding the truth. Read in chunks of 2 h,
    each episode is found once. (Seeds 1-6: deadtime 22.66-22.85 s, mean 22.74; the gain's
    interval held 0.8 each time, the deadtime's five times in six.)"""
    plant = rig_plant(1)
    rng = np.random.default_rng(1)
    start = plant.now
    written = []
    for k in range(14):
        if k == 6:
            plant.set_mode_as_operator("TIC-601", Mode.AUTO)
        if k == 8:
            plant.set_mode_as_operator("TIC-601", Mode.MAN)
        if k in (6, 7):
            plant.write("TIC-601.SP", plant.value("TIC-601.SP") + float(rng.choice([-2.0, 2.0])))
        else:
            plant.write("TIC-601.OP", 50.0 + float(rng.uniform(2.0, 4.0)) * (1 if k % 2 else -1))
            written.append(plant.now.isoformat())
        plant.advance(3600.0)
    end = plant.now
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan(PLAN)
        doc = await discover(plan, r.dcs, start, end, tmp_path, chunk_s=7200.0)
    [pair] = doc["pairs"]
    assert (pair["pv"], pair["mv"]) == ("TIC-601.PV", "TIC-601.OP")
    kept_moves = [m["time"] for e in pair["kept"] for m in e["moves"]]
    assert kept_moves == written[1:6] + written[7:]  # not the window's first, nor k = 8
    assert all(e["kind"] == "open-loop" for e in pair["kept"])
    modes = [x for x in pair["refused"] if x["code"] == "mode"]
    assert modes, pair["refused"]
    assert all("TIC-601 not in MAN" in x["why"] for x in modes)
    m = pair["model"]
    assert abs(m["gain"] / TRUE["gain"] - 1.0) < 0.05
    assert abs(m["deadtime_s"] - TRUE["deadtime_s"]) < 0.5 * SCAN_S
    for name, value in TRUE.items():
        lo, hi = m["ci95"][name]
        assert lo <= value <= hi, (name, lo, hi)
    x = pair["excitation"]
    assert x["moves"] == 10
    assert x["needs"] is None
    assert 0 < x["gain_ci95_rel_bound"] <= 1.2 * m["gain_ci95_rel"]  # the bound, near it
    on_disk = json.loads((tmp_path / DISCOVER_FILE).read_text())
    assert on_disk["pairs"][0]["kept"] == pair["kept"]
    assert (tmp_path / pair["fit"] / "models.json").is_file()


async def test_a_pair_with_two_small_moves_is_graded_d_and_says_what_it_needs(
    tmp_path: Path,
) -> None:
    """Two OP moves of 0.1 % (a PV effect of 1.6 noise SDs): kept, fitted, graded D, and
    the pair says how many such moves (or how much larger) would identify its gain."""
    plant = rig_plant(1)
    start = plant.now
    plant.advance(600.0)
    for op in (50.1, 50.0):
        plant.write("TIC-601.OP", op)
        plant.advance(1800.0)
    async with asyncio.timeout(120), rig(plant) as r:
        doc = await discover(r.plan(PLAN), r.dcs, start, plant.now, tmp_path, plan_file="p.yaml")
    [pair] = doc["pairs"]
    assert len(pair["kept"]) == 2
    assert pair["model"]["grade"] == "D"
    x = pair["excitation"]
    assert x["effect_sd"] < 2.0
    assert "not identifiable from this window" in x["needs"]
    assert "stepagent design p.yaml" in x["needs"]


async def test_a_pair_never_moved_is_not_identifiable(tmp_path: Path) -> None:
    """Two quiet hours: no model, and the pair says why (nothing moved beyond its noise)."""
    plant = rig_plant(3)
    start = plant.now
    plant.advance(7200.0)
    async with asyncio.timeout(120), rig(plant) as r:
        doc = await discover(r.plan(PLAN), r.dcs, start, plant.now, tmp_path)
    [pair] = doc["pairs"]
    assert "model" not in pair
    assert "never moved by more than 5 noise SDs" in pair["not_identifiable"]


async def test_a_tag_the_plan_lacks_is_one_clear_message(tmp_path: Path) -> None:
    """--mv naming what the plan does not have: the flag, the tag, what it has."""
    plant = rig_plant(3)
    async with asyncio.timeout(120), rig(plant) as r:
        with pytest.raises(DataFileError, match=r"--mv.*FI-9\.PV.*not in the plan"):
            discovery_pairs(r.plan(PLAN), mvs=["FI-9.PV"])


async def test_stepagent_discover_on_the_command_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stepagent discover PLAN --start --end --out DIR``: the pairs in words (episodes
    kept, refusals by code, the model), the files in DIR; ``--json`` prints discover.json;
    a window the wrong way round is one sentence and exit status 2."""
    from agent.cli import main

    plant = rig_plant(2)
    moved = half_hourly_moves(plant)
    start, end = moved.start, moved.end
    async with asyncio.timeout(180), rig(plant) as r:
        plan = yaml.safe_load((ROOT / "config" / "plans" / PLAN).read_text())
        plan["server"] = {"endpoint": r.server.endpoint, "policy": "None", "mode": "None"}
        plan["server"]["username"] = None
        path = tmp_path / "plan.yaml"
        path.write_text(yaml.safe_dump(plan))
        monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
        window = ("--start", start.isoformat(), "--end", end.isoformat())
        args = ["discover", str(path), *window, "--out", str(tmp_path / "d")]
        code = await asyncio.to_thread(main, args)
        words = capsys.readouterr()
        as_json = await asyncio.to_thread(main, [*args, "--json"])
        printed = capsys.readouterr()
        assert as_json == 0, printed.err
        doc = json.loads(printed.out.strip().splitlines()[-1])
        backwards = ("--start", end.isoformat(), "--end", start.isoformat())
        wrong = await asyncio.to_thread(main, ["discover", str(path), *backwards])
        refused = capsys.readouterr().err.strip().splitlines()
    assert code == 0, words.err
    assert as_json == 0
    assert "TIC-601.PV against TIC-601.OP: 4 episodes kept, refused: none" in words.out
    gain = doc["pairs"][0]["model"]["gain"]
    assert abs(gain / TRUE["gain"] - 1.0) < 0.05
    assert f"fopdt: gain {gain:.4g}, deadtime" in words.out
    assert "searching history: 100 %" in words.err
    assert len(doc["pairs"][0]["kept"]) == 4
    assert (tmp_path / "d" / DISCOVER_FILE).is_file()
    assert wrong == 2
    assert "--end" in refused[-1]
    assert "must be after --start" in refused[-1]


async def test_an_mv_moved_by_its_sp_is_fitted_by_its_op_under_feedback() -> None:
    """A plan that moves TIC-101 by its SP (kept in AUTO) discovers TIC-101.PV against
    TIC-101.OP with the SP as the feedback's cause; the open-loop plan's pair has none."""
    closed = load_plan(ROOT / "config" / "plans" / "heater_tic101_closed_loop.yaml")
    opened = load_plan(ROOT / "config" / "plans" / "heater_tic101_open_loop.yaml")
    [pair] = discovery_pairs(closed, pvs=["TIC-101.PV"], mvs=["TIC-101.OP"])
    assert pair.feedback_of == "TIC-101.SP"
    [dv] = discovery_pairs(closed, pvs=["TIC-101.PV"], mvs=["FI-102.PV"])
    assert dv.feedback_of is None
    [free] = discovery_pairs(opened, pvs=["TIC-101.PV"], mvs=["TIC-101.OP"])
    assert free.feedback_of is None


async def test_sp_steps_in_auto_are_closed_loop_episodes_of_the_op(tmp_path: Path) -> None:
    """The rig in AUTO, its SP stepped ±2 °C every half hour: each step an episode of
    TIC-601.PV against TIC-601.OP (closed-loop, caused by the SP), the model of the OP's
    answers within 5 % of the open-loop gain with its interval holding it; the OP's
    moves are never taken as the operator's (no open-loop episode)."""
    plant = rig_plant(4)
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    plant.advance(600.0)
    start = plant.now
    plant.advance(600.0)
    for k in range(4):
        plant.write("TIC-601.SP", 62.0 if k % 2 == 0 else 58.0)
        plant.advance(1800.0)
    mv = {
        "tag": "TIC-601",
        "write": "SP",
        "mode": "AUTO",
        "low": 40.0,
        "high": 80.0,
        "max_move": 5.0,
        "min_hold_s": 300.0,
        "signal": {"kind": "steps", "amplitude": 2.0},
        "prior": {"gain": 0.8, "deadtime_s": 22.0, "lag_s": 45.0, "noise_sd": 0.05},
    }
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan(PLAN, mvs=[mv], required_modes={"TIC-601": "AUTO"})
        doc = await discover(plan, r.dcs, start, plant.now, tmp_path)
    [pair] = doc["pairs"]
    assert (pair["pv"], pair["mv"]) == ("TIC-601.PV", "TIC-601.OP")
    assert len(pair["kept"]) == 4, pair["refused"]
    assert {e["kind"] for e in pair["kept"]} == {"closed-loop"}
    assert all(e["caused_by"] == ["TIC-601.SP"] for e in pair["kept"])
    m = pair["model"]
    assert abs(m["gain"] / TRUE["gain"] - 1.0) < 0.05, m
    lo, hi = m["ci95"]["gain"]
    assert lo <= TRUE["gain"] <= hi


async def test_a_pair_whose_input_the_fit_left_out_says_why(tmp_path: Path) -> None:
    """A pair's fit that gives the other inputs' models but not its own (its input did
    not move within a good stretch of its episodes, the DV beside it did: a history fit
    of the DV alone) names the pair's missing model and why, not only the directory."""
    pair = PairSpec("TIC-601.PV", "TIC-601.OP", ("FI-9.PV",), 600.0)
    t = pd.Timestamp("2026-01-05T06:00:00Z")
    kept = [Episode(pair.pv, pair.mv, t, t + pd.Timedelta(hours=1), (), "open-loop", ("FI-9.PV",))]

    class OfTheDvAlone:
        async def read(self, start: datetime, end: datetime) -> HistoryRecords:
            raise AssertionError("not read")

        async def fit(
            self, windows: Sequence[TimeSlice], out: Path, *, pvs: Sequence[str], mvs: Sequence[str]
        ) -> dict[str, Any]:
            model = {"pv": "TIC-601.PV", "mv": "FI-9.PV", "gain": -0.5}
            return {"run": {"inputs": [], "dvs": ["FI-9.PV"], "not_fitted": []}, "models": [model]}

    model, fit = await _fit_pair(OfTheDvAlone(), pair, kept, tmp_path, {})
    assert model is None
    assert fit == (
        "TIC-601.PV-TIC-601.OP: no model of TIC-601.PV against TIC-601.OP: TIC-601.OP did not "
        "move within a good stretch of its episodes"
    )
