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
import functools
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

from agent.history.discover import discover
from agent.history.window import RecordedHistory
from agent.plan import Plan, load_plan
from agent.records import TimeSlice
from agent.sim import Plant, parse_plant
from agent.sim.equivalent import equivalent
from agent.sim.recording import record_scans

pytestmark = pytest.mark.asyncio

ROOT = Path(__file__).resolve().parents[2]
SCAN_S = 6.0


@functools.cache
def _truth(dt_s: float) -> dict[str, tuple[float, float]]:
    """Gain and deadtime of each input's truth, the plant at a ``dt_s`` step: the FOPDT
    that fits the plant's own answer to a step best, with AIC-103 in AUTO
    (:func:`~agent.sim.equivalent.equivalent`). The OP's: 1.599 °C/% at
    269.4 s at the 1 s step, 271.5 s at 3 s (its fuel path alone, 1.6 at 267 s, is not a
    first order's response through FIC-101's loop and the O2 trim). The feed's: its path,
    -0.5 at 120 s, FI-102 showing each step routine operation makes in the plant step it
    is made."""
    spec = _heater(1, {}, "MAN", dt_s).spec
    modes = {"TIC-101": "MAN", "AIC-103": "AUTO"}
    op = equivalent(spec, "TIC-101.PV", "TIC-101.OP", modes, step=5.0).model
    feed = equivalent(
        spec, "TIC-101.PV", "FI-102.PV", modes, step=5.0, disturbance="feed_flow"
    ).model
    return {"TIC-101.OP": (op.gain, op.deadtime_s), "FI-102.PV": (feed.gain, feed.deadtime_s)}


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


def _record(plant: Plant, hours: float, plans: list[Plan], held: bool = True) -> pd.DataFrame:
    """``hours`` of the plant recorded at the scan; with ``held``, each OP and DV also as
    the plant saw it between scans, as a history stored each plant step gives it
    (:class:`~agent.records.HeldMeans`; the last row's NaN, its scan not run)."""
    tags = list(dict.fromkeys(t for p in plans for t in p.recorded_tags()))
    dvs = {d for p in plans for d in p.dvs}
    ops = [t for t in tags if held and (t.endswith(".OP") or t in dvs)]
    return record_scans(plant, hours * 3600.0, tags, SCAN_S, held=ops)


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
    pair: dict[str, Any],
    dt_s: float,
    *,
    gain_interval: bool = True,
    deadtime_scans: float = 0.5,
    late_s: float = 0.0,
) -> None:
    """Within 5 % in gain and ``deadtime_scans`` scans in deadtime of the truth at the
    plant's ``dt_s`` step (shorter by ``late_s`` where its input is read that much late),
    the deadtime's interval (and with ``gain_interval`` the gain's) holding it."""
    m = pair["model"]
    gain, theta = _truth(dt_s)[pair["mv"]]
    theta -= late_s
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
    of TIC-101.PV's models found open-loop within 5 % in gain, the OP's within half a
    scan in deadtime, its interval holding the truth, the feed's within a scan;
    AIC-103.OP, moved only by its controller as the fuel changes the O2, refused every
    time as feedback, saying what it answers and which SP step would identify it.

    The OP's gain comes out about 1 % low (seed 3: 1.584 [1.568, 1.600] for 1.599; seeds
    3-6: 1.583-1.592), its interval the noise's alone, not the structure's: the FOPDT
    describes the plant's response to 0.3 % of its size. The feed: 121.8 s [117.7, 125.9]
    for 120, its gain 2 % low (-0.490 [-0.4998, -0.481]). On this seed's windows the
    noise-free plant gives -0.4943, and -0.5012 with AIC-103 in MAN: the OP's response,
    no first order's under the O2 trim, leaks into the feed's path in their joint fit over
    short episodes (on seed 6's windows, nine noise draws: -0.498 ±0.009, every interval
    holding -0.5)."""
    routine = {
        "moves": [{"loop": "TIC-101", "per_day": 48, "op_step": [2.0, 5.0]}],
        "feeds": [{"disturbance": "feed_flow", "per_day": 24, "step": [4.0, 10.0], "band": 20}],
    }
    opened, o2 = _plan("heater_tic101_open_loop"), _plan("heater_aic103_closed_loop")
    frame = _record(_heater(3, routine, "MAN"), 8.0, [opened, o2])
    found = await _discover(opened, frame, tmp_path / "open", pvs=["TIC-101.PV"])
    _assert_found(found["TIC-101.OP"], 3.0, gain_interval=False)
    _assert_found(found["FI-102.PV"], 3.0, gain_interval=False)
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
    _assert_found(found["FI-102.PV"], 3.0, deadtime_scans=1.0)


async def test_sp_moves_and_feed_steps_in_auto_give_the_op_and_the_feed(tmp_path: Path) -> None:
    """Twelve hours in AUTO (the plant at a 1 s step), the operators moving TIC-101's SP
    and the feed stepping: the OP's answers (closed-loop, the feed fitted beside them)
    and the feed's effect (its episodes fitted with the SP-moved ones, which tell the
    OP's path from it) found within 5 % in gain and half a scan in deadtime, the
    intervals holding the truth.

    The OP, moved by its controller every second, is fitted as its mean over each scan:
    268.7 s [263.7, 273.6] for 269.4 (read at the scan and held, as before, 271.5 s for
    the path's 267, and a day of the bench's routine a scan short: 260.9 s). The gain is
    not bounded above: 1.599 [1.591, open], a lag of hours with a larger gain fitting
    these twelve hours as well (the model says so, ``gain-undetermined``)."""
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
    _assert_found(found["TIC-101.OP"], 1.0)
    _assert_found(found["FI-102.PV"], 1.0)
    assert "pinned_by" in found["FI-102.PV"]


async def test_two_small_moves_of_the_op_are_graded_d(tmp_path: Path) -> None:
    """Two OP moves of 0.1 % in MAN (0.16 °C on the PV, under its noise of 0.25 °C):
    kept, fitted, graded D, and the pair says how many such moves would identify its
    gain."""
    plant = _heater(3, {}, "MAN")
    opened = _plan("heater_tic101_open_loop")
    # (Each move written at a part's last row, the OP read at the scans: a part's last
    # row has no mean over a scan it did not run.)
    parts = [_record(plant, 0.3, [opened], held=False)]
    for op in (50.1, 50.0):
        plant.write("TIC-101.OP", op)
        parts.append(_record(plant, 0.6, [opened], held=False))
    frame = pd.concat(parts, ignore_index=True)
    [pair] = (
        await _discover(opened, frame, tmp_path, pvs=["TIC-101.PV"], mvs=["TIC-101.OP"])
    ).values()
    assert len(pair["kept"]) == 2
    assert pair["model"]["grade"] == "D"
    assert "not identifiable from this window" in pair["excitation"]["needs"]


@pytest.fixture(scope="module")
def feed_steps_in_man() -> pd.DataFrame:
    """Four hours and a half of the heater with TIC-101 in MAN and its OP still, the feed
    stepped by 8 m³/h and back, twice, an hour apart (4 °C on the outlet, its noise
    0.25 °C): episodes of the feed alone, no MV moved. Each step is made at a scan's
    instant, after its reading, between two plant steps: FI-102 shows it a plant step
    (3 s) later, mid-scan, where the DV's alignment places a change seen between two
    scans, and the feed's deadtime from its reading is 117 s (records joined end to end
    have no mean over the scan of a part's last row: read at the scans)."""
    plant = _heater(3, {}, "MAN")
    opened = _plan("heater_tic101_open_loop")
    parts = [_record(plant, 0.4, [opened], held=False)]
    for step in (8.0, -8.0, 8.0, -8.0):
        plant.inject_disturbance("feed_flow", step)
        parts.append(_record(plant, 1.0, [opened], held=False))
    return pd.concat(parts, ignore_index=True)


async def test_a_history_fit_where_only_the_feed_moved_gives_the_feed_s_model(
    feed_steps_in_man: pd.DataFrame, tmp_path: Path
) -> None:
    """A window of history in which only a DV moved (the feed, TIC-101 in MAN with its OP
    still) is an identification experiment for the DV's model, the feedforward one an
    MPC needs: fitted, within 5 % in gain and half a scan in deadtime, its intervals
    holding the truth; the OP that stood still is no input.

    Here -0.4999 [-0.503, -0.497] and 118.2 s [111.9, 124.6] for -0.5 at 117 s (the
    feed's path, 120 s, less the plant step by which FI-102 shows these steps)."""
    frame = feed_steps_in_man
    opened = _plan("heater_tic101_open_loop")
    window = TimeSlice(
        frame["time"].iloc[0].to_pydatetime(), frame["time"].iloc[-1].to_pydatetime()
    )
    history = RecordedHistory(opened, frame, {})
    async with asyncio.timeout(120):
        doc = await history.fit([window], tmp_path, pvs=["TIC-101.PV"], mvs=[])
    assert doc["run"]["inputs"] == []
    assert doc["run"]["dvs"] == ["FI-102.PV"]
    [model] = doc["models"]
    assert (model["mv"], model["input"]) == ("FI-102.PV", "dv")
    _assert_found({"mv": "FI-102.PV", "model": model}, 3.0, late_s=3.0)
    assert (tmp_path / "models.json").is_file()
    assert (tmp_path / "report.png").is_file()


async def test_discover_fits_an_episode_of_the_feed_alone(
    feed_steps_in_man: pd.DataFrame, tmp_path: Path
) -> None:
    """``discover`` keeps the feed's steps in MAN as episodes of TIC-101.PV / FI-102.PV
    and reports the feed's model from them, though no MV moved (the routine week's
    open-loop plan said "not fitted: no MV moved during the recorded test"); the still
    OP is not identifiable.

    Fitted over the episodes alone (33 min each) the deadtime is less well determined
    than over the whole window: 121.5 s [113.5, 129.6] here for 117."""
    opened = _plan("heater_tic101_open_loop")
    found = await _discover(opened, feed_steps_in_man, tmp_path, pvs=["TIC-101.PV"])
    feed = found["FI-102.PV"]
    assert "not fitted" not in feed["fit"], feed["fit"]
    assert len(feed["kept"]) == 4, feed
    _assert_found(feed, 3.0, deadtime_scans=1.0, late_s=3.0)
    assert "model" not in found["TIC-101.OP"]
