"""``discover`` on the simulated fired heater in routine operation (issue 28's done-when):
TIC-101.PV against TIC-101.OP and FI-102.PV found within 5 % in gain and half a scan in
deadtime, their intervals holding the truth; AIC-103's damper, moved only by its O2
controller, refused as feedback with why; a pair with two small moves graded D.

A month in lockstep takes minutes (``python -m bench.routine_heater_bench --days 30``);
each test here takes a window of the routine built to hold what its claim needs, at a 3 s
plant step (``tests/history/heater_month.py``'s), recorded straight off the plant at the
plans' 6 s scan and discovered from that record
(:class:`~agent.history.window.RecordedHistory`).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

from agent.history.discover import discover
from agent.history.window import RecordedHistory
from agent.plan import Plan, load_plan
from agent.sim import Plant, parse_plant
from agent.sim.recording import record_scans

pytestmark = pytest.mark.asyncio

ROOT = Path(__file__).resolve().parents[2]
SCAN_S = 6.0
#: The truth with AIC-103 in AUTO (the plant file's, King Fig. 2.11).
TRUTH = {"TIC-101.OP": (1.6, 267.0), "FI-102.PV": (-0.5, 120.0)}


def _plan(name: str) -> Plan:
    return load_plan(ROOT / "config" / "plans" / f"{name}.yaml")


def _heater(seed: int, routine: dict[str, Any], mode: str = "AUTO", dt_s: float = 3.0) -> Plant:
    """The fired heater at a ``dt_s`` step with ``routine``, TIC-101 starting in ``mode``."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "fired_heater.yaml").read_text())
    data.update(dt_s=dt_s, scan_s=dt_s, seed=seed, routine=routine)
    for loop in data["loops"]:
        if loop["tag"] == "TIC-101":
            loop["mode"] = mode
    return Plant(parse_plant(data, "routine heater"))


def _record(plant: Plant, hours: float, plans: list[Plan]) -> pd.DataFrame:
    tags = list(dict.fromkeys(t for p in plans for t in p.recorded_tags()))
    return record_scans(plant, hours * 3600.0, tags, SCAN_S)


async def _discover(
    plan: Plan, frame: pd.DataFrame, out: Path, **only: list[str]
) -> dict[str, dict[str, Any]]:
    """Every pair of ``plan`` discovered over ``frame``, by its input."""
    start, end = frame["time"].iloc[0], frame["time"].iloc[-1]
    history = RecordedHistory(plan, frame, {})
    async with asyncio.timeout(120):
        doc = await discover(plan, None, start, end, out, history=history, **only)  # type: ignore[arg-type]  # pvs, mvs
    return {p["mv"]: p for p in doc["pairs"] if p["pv"] == "TIC-101.PV"}


def _assert_found(
    pair: dict[str, Any], *, gain_interval: bool = True, deadtime_scans: float = 0.5
) -> None:
    """Within 5 % in gain and ``deadtime_scans`` scans in deadtime, the deadtime's interval
    (and with ``gain_interval`` the gain's) holding the truth."""
    m = pair["model"]
    gain, theta = TRUTH[pair["mv"]]
    assert abs(m["gain"] / gain - 1.0) < 0.05, m
    assert abs(m["deadtime_s"] - theta) < deadtime_scans * SCAN_S, m
    held = [("gain", gain)] if gain_interval else []
    for name, value in [*held, ("deadtime_s", theta)]:
        lo, hi = m["ci95"][name]  # None: open (the data do not bound it)
        assert lo is None or lo <= value, (pair["mv"], name, lo, hi)
        assert hi is None or value <= hi, (pair["mv"], name, lo, hi)


async def test_a_spell_in_man_gives_the_op_and_the_feed_and_refuses_the_o2_damper(
    tmp_path: Path,
) -> None:
    """Eight hours in MAN, the operators moving TIC-101.OP and the feed stepping: both
    of TIC-101.PV's models found open-loop, within 5 % in gain and half a scan in
    deadtime, the intervals holding the truth but for the OP's gain; AIC-103.OP, moved
    only by its controller as the fuel changes the O2, refused every time as feedback,
    saying what it answers and which SP step would identify it.

    The OP's FOPDT gain comes out about 1 % low (seeds 1-4: -0.9, -0.7, -1.0, -1.1 %),
    its interval ±0.5-1 % holding 1.6 on one seed of four: the O2 trim answers each
    move of fuel through its own loop, later than the fuel acts, so the response is not
    a first order's, and the interval is the noise's alone (seed 3: 1.583 [1.567,
    1.599])."""
    routine = {
        "moves": [{"loop": "TIC-101", "per_day": 48, "op_step": [2.0, 5.0]}],
        "feeds": [{"disturbance": "feed_flow", "per_day": 24, "step": [4.0, 10.0], "band": 20}],
    }
    opened, o2 = _plan("heater_tic101_open_loop"), _plan("heater_aic103_closed_loop")
    frame = _record(_heater(3, routine, "MAN"), 8.0, [opened, o2])
    found = await _discover(opened, frame, tmp_path / "open", pvs=["TIC-101.PV"])
    _assert_found(found["TIC-101.OP"], gain_interval=False)
    _assert_found(found["FI-102.PV"])
    damper = (await _discover(o2, frame, tmp_path / "o2", pvs=["TIC-101.PV"], mvs=["AIC-103.OP"]))[
        "AIC-103.OP"
    ]
    assert damper["kept"] == []
    assert "model" not in damper
    # Refused as feedback, or before that for the PV not steady before it.
    assert {r["code"] for r in damper["refused"]} == {"feedback", "not-steady"}
    why = next(r["why"] for r in damper["refused"] if r["code"] == "feedback")
    assert "AIC-103.OP moved by its controller only" in why
    assert "(it answers AIC-103.PV, not TIC-101.PV)" in why
    assert "no step of AIC-103.SP to identify it from" in why


async def test_three_short_episodes_of_the_feed_beside_the_op_give_the_feed(
    tmp_path: Path,
) -> None:
    """The spell in MAN of seed 2: the feed's three episodes (one cut by the record's
    start), the OP moving in each, fitted jointly. The single-path starts took each
    input's response for the other's, and the fit stopped where the paths cancel: the
    feed 3.61 at 424 s FOPDT, or integrating (0.003 at 236 s) by the structure's choice,
    its residual SD 0.28-0.32 °C for the PV's noise of 0.25. From the joint grid's start:
    -0.491 at 123 s, its residual SD 0.240.

    A deadtime within a scan: with the plant's 3 s step under the 6 s scan, half the
    feed's changes fall on a sample, which a DV read as sampled places half a scan early,
    and the fit's deadtime on noise-free data is 121.5 s for 120."""
    routine = {
        "moves": [{"loop": "TIC-101", "per_day": 48, "op_step": [2.0, 5.0]}],
        "feeds": [{"disturbance": "feed_flow", "per_day": 24, "step": [4.0, 10.0], "band": 20}],
    }
    opened = _plan("heater_tic101_open_loop")
    frame = _record(_heater(2, routine, "MAN"), 8.0, [opened])
    found = await _discover(opened, frame, tmp_path, pvs=["TIC-101.PV"], mvs=["FI-102.PV"])
    assert found["FI-102.PV"]["model"]["type"] == "fopdt"
    _assert_found(found["FI-102.PV"], deadtime_scans=1.0)


async def test_sp_moves_and_feed_steps_in_auto_give_the_op_and_the_feed(tmp_path: Path) -> None:
    """Twelve hours in AUTO (the plant at a 1 s step), the operators moving TIC-101's SP
    and the feed stepping: the OP's answers (closed-loop, the feed fitted beside them)
    and the feed's effect (its episodes fitted with the SP-moved ones, which tell the
    OP's path from it) found within 5 % in gain, the intervals holding the truth.

    The OP's deadtime is not within half a scan here: 271.5 s for 267 (its interval
    ±8 s): under feedback the OP moves smoothly after each SP step and the deadtime is
    less well determined than from an operator's steps (a day of the bench's routine at
    the 1 s step: 266.7 s [258.7, 274.7]). Nor is the gain bounded above: 1.595
    [1.587, open], a lag of 14.6 h with a gain of 2.31 fitting these twelve hours as
    well (the model says so, ``gain-undetermined``)."""
    routine = {
        "moves": [{"loop": "TIC-101", "per_day": 32, "sp_step": [2.0, 6.0], "sp_band": 12}],
        "feeds": [{"disturbance": "feed_flow", "per_day": 16, "step": [4.0, 10.0], "band": 20}],
    }
    closed = _plan("heater_tic101_closed_loop")
    # At the plant's 1 s step (its controllers' as the bench's): at 3 s the OP would
    # change only twice a scan, and read as sampled its deadtime would be 1.5 s long.
    frame = _record(_heater(3, routine, dt_s=1.0), 12.0, [closed])
    found = await _discover(closed, frame, tmp_path)
    assert {e["kind"] for e in found["TIC-101.OP"]["kept"]} == {"closed-loop"}
    _assert_found(found["TIC-101.OP"], deadtime_scans=1.0)
    _assert_found(found["FI-102.PV"])
    assert "pinned_by" in found["FI-102.PV"]


async def test_two_small_moves_of_the_op_are_graded_d(tmp_path: Path) -> None:
    """Two OP moves of 0.1 % in MAN (0.16 °C on the PV, under its noise of 0.25 °C):
    kept, fitted, graded D, and the pair says how many such moves would identify its
    gain."""
    plant = _heater(3, {}, "MAN")
    opened = _plan("heater_tic101_open_loop")
    parts = [_record(plant, 0.3, [opened])]
    for op in (50.1, 50.0):
        plant.write("TIC-101.OP", op)
        parts.append(_record(plant, 0.6, [opened]))
    frame = pd.concat(parts, ignore_index=True)
    [pair] = (
        await _discover(opened, frame, tmp_path, pvs=["TIC-101.PV"], mvs=["TIC-101.OP"])
    ).values()
    assert len(pair["kept"]) == 2
    assert pair["model"]["grade"] == "D"
    assert "not identifiable from this window" in pair["excitation"]["needs"]
