"""Models from the historian (``stepagent fit --history``) and from several runs merged.

The history is the simulated plant's own archive, served over OPC UA HistoryRead; the
plant is driven here directly (the test is the operator moving the OP), so its true model
is known exactly: the pure-deadtime rig, FOPDT with a deadtime of 22.7 s on a 3 s scan.
"""

from __future__ import annotations

import asyncio
import json
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.errors import DataFileError
from agent.history.window import HISTORY_CHUNK_ROWS, fit_history, read_history
from agent.records import Samples, TimeSlice, held_column
from agent.run import RunState
from agent.run.fits.fitting import fit_runs
from agent.run.record.rundir import RunDir
from agent.sim import Mode, Plant, load_plant_file
from agent.sim.compression import CompressionSpec

from ..run.harness import ROOT, rig, run_dirs

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PLAN = "pure_deadtime_open_loop.yaml"
TRUE = {"gain": 0.8, "deadtime_s": 22.7, "lag_s": 45.0}


def rig_plant(seed: int, compressed: dict[str, CompressionSpec] | None = None) -> Plant:
    """The pure-deadtime rig with its noise seeded, archives compressed as asked, settled."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    plant = Plant(spec.model_copy(update={"seed": seed}))
    for tag, compression in (compressed or {}).items():
        plant.set_compression(tag, compression)
    plant.advance(600.0)
    return plant


def operate(plant: Plant, rng: np.random.Generator, moves: int) -> TimeSlice:
    """The OP moved ±3 % ``moves`` times, each held 9, 30 or 60 s (seeded), as an operator
    would; the window of the moves."""
    start = plant.now
    for _ in range(moves):
        plant.write("TIC-601.OP", 50.0 + 3.0 * float(rng.choice([-1.0, 1.0])))
        plant.advance(float(rng.choice([9.0, 30.0, 60.0])))
    return TimeSlice(start, plant.now)


def half_hourly_moves(plant: Plant) -> TimeSlice:
    """Ten quiet minutes, then the rig's OP moved ±3 % by an operator every half hour, four
    times (a routine day's stretch); the window of those hours."""
    start = plant.now
    plant.advance(600.0)
    for k in range(4):
        plant.write("TIC-601.OP", 53.0 if k % 2 == 0 else 47.0)
        plant.advance(1800.0)
    return TimeSlice(start, plant.now)


def driven_plant(moves: int = 400, seed: int = 1) -> tuple[Plant, datetime, datetime]:
    """The rig operated for ``moves`` moves; the window of the moves. (The plant's noise
    is seeded with ``seed`` too: over twelve seeds the fitted deadtime's 95 % interval
    held 22.7 s each time, mean error −0.007 s.)"""
    plant = rig_plant(seed)
    window = operate(plant, np.random.default_rng(seed), moves)
    return plant, window.start, window.end


def model_of(doc: dict[str, Any], pv: str = "TIC-601.PV") -> dict[str, Any]:
    found: dict[str, Any] = next(m for m in doc["models"] if m["pv"] == pv)
    return found


async def test_the_pure_deadtime_plant_is_fitted_from_its_history(tmp_path: Path) -> None:
    """A window of the archive through HistoryRead, in chunks: the true model to a
    fraction of a scan, its interval holding it. A historian that stamped a written OP
    at the next scan (the archive this simulation kept before) gave 19.76 s [19.72,
    19.79]: the one-scan error a plant and a recorder sharing one convention hide."""
    plant, start, end = driven_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        seen: list[float] = []
        doc = await fit_history(
            plan,
            r.dcs,
            [TimeSlice(start, end)],
            tmp_path / "fit",
            progress=lambda f, _: seen.append(f),
        )
    m = model_of(doc)
    assert m["type"] == "fopdt"
    assert abs(float(m["deadtime_s"]) - TRUE["deadtime_s"]) < 0.1  # 3 % of a scan
    ci = m["ci95"]
    assert isinstance(ci, dict)
    for name, value in TRUE.items():
        lo, hi = ci[name]
        assert lo <= value <= hi, (name, lo, hi)
    assert seen
    assert seen[-1] == pytest.approx(1.0)
    run = doc["run"]
    assert isinstance(run, dict)
    assert run["source"] == "history"
    assert len(run["segments"]) == 1
    assert (tmp_path / "fit" / "report.png").is_file()
    assert "TIC-601.PV against TIC-601.OP" in (tmp_path / "fit" / "summary.txt").read_text()


@pytest.mark.parametrize("model", ["fopdt", "auto"])
async def test_moves_at_any_instant_stored_faster_than_the_scan_give_the_deadtime(
    tmp_path: Path, model: str
) -> None:
    """An operator's moves at any half second, the rig's historian storing every half
    second, the plan's scan 3 s: the PV read at each scan's instant and the OP as its
    mean over the scan give the rig's FOPDT, its deadtime to a tenth of a second and
    every interval holding the truth. (The PV read as the last stored value within half
    a scan after the instant, the OP as its reading there, as before: 21.5 s [21.4,
    21.7], short by more than a third of a scan.) Chosen freely, the structure is the
    FOPDT too, graded A: a second order with a lag of 0.16 s and a lead of 1.3 s fits
    the record better (BIC 12.8), with a deadtime of 23.8 s, but under half a scan
    those terms only say where in its scan the OP moved."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    plant = Plant(spec.model_copy(update={"seed": 7, "scan_s": 0.5}))
    plant.advance(600.0)
    rng = np.random.default_rng(7)
    start = plant.now
    for _ in range(300):
        plant.write("TIC-601.OP", 50.0 + 3.0 * float(rng.choice([-1.0, 1.0])))
        plant.advance(0.5 * float(rng.integers(18, 120)))
    async with asyncio.timeout(120), rig(plant) as r:
        window = [TimeSlice(start, plant.now)]
        doc = await fit_history(r.plan(PLAN), r.dcs, window, tmp_path, model=model)
    m = model_of(doc)
    assert m["type"] == "fopdt"
    assert abs(float(m["deadtime_s"]) - TRUE["deadtime_s"]) < 0.1, m["deadtime_s"]
    for name, value in TRUE.items():
        lo, hi = m["ci95"][name]
        assert lo <= value <= hi, (name, lo, hi)
    if model == "auto":
        assert m["grade"] == "A", m["warnings"]


@pytest.mark.parametrize(("store_s", "dv_held"), [(1.0, True), (6.0, False)])
async def test_each_op_and_each_densely_stored_dv_is_read_as_its_scan_mean(
    store_s: float, dv_held: bool
) -> None:
    """The heater's history on its plan's 6 s scan: each OP has its mean over the scan
    beside its reading, stored each second or each scan; the feed's indicator (a DV)
    only when stored at least twice a scan: one stored once a scan stays sampled (the
    fit places its changes mid-scan)."""
    spec = load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml")
    plant = Plant(spec.model_copy(update={"scan_s": store_s}))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(600.0)
    start = plant.now
    plant.advance(40.0)
    plant.write("TIC-101.OP", 55.0)  # 40 s in: two thirds into the scan from 36 s
    plant.advance(200.0)
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        frame = (await read_history(plan, r.dcs, start, plant.now)).frame
    op, mean = frame["TIC-101.OP"].to_numpy(), frame[held_column("TIC-101.OP")].to_numpy()
    before = op[5]
    assert list(op[5:8]) == [before, before, 55.0]  # the value in force at 30, 36, 42 s
    assert mean[5] == pytest.approx(before)
    # (the write stored at its instant either way, as a DCS historian stamps a change)
    assert mean[6] == pytest.approx(before + (55.0 - before) * 2.0 / 6.0)
    assert mean[7] == pytest.approx(55.0)
    assert (held_column("FI-102.PV") in frame) is dv_held


async def test_history_is_read_in_bounded_chunks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each read asks for at most the chunk's length, with both bounds, and the grid is
    the same as one read of the whole window gives."""
    plant, start, end = driven_plant(moves=60)
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        whole = await read_history(plan, r.dcs, start, end)
        asked: list[tuple[datetime, datetime]] = []
        history = r.dcs.history_samples

        async def spy(tag: str, a: datetime, b: datetime) -> Samples:
            asked.append((a, b))
            return await history(tag, a, b)

        monkeypatch.setattr(r.dcs, "history_samples", spy)
        monkeypatch.setattr("agent.history.window.HISTORY_CHUNK_ROWS", 100)
        chunked = await read_history(plan, r.dcs, start, end)
    assert HISTORY_CHUNK_ROWS >= 10_000  # the default reads days at a time per tag
    assert max((b - a).total_seconds() for a, b in asked) <= 100 * plan.scan_s
    assert len(asked) > len(plan.recorded_tags())
    for col in whole.frame.columns:
        if col != "time":
            np.testing.assert_array_equal(chunked.frame[col], whole.frame[col])


async def test_compressed_history_is_refused_or_fitted_with_a_warning(tmp_path: Path) -> None:
    """The PV archived with compression on: refused in one line naming the tag; with
    ``allow_compressed`` fitted, and every model of that PV says so (models.json and
    summary.txt)."""
    plant = rig_plant(1, {"TIC-601.PV": CompressionSpec(True, 0.05, 0.2)})
    window = operate(plant, np.random.default_rng(2), 200)
    start, end = window.start, window.end
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        with pytest.raises(DataFileError, match=r"TIC-601\.PV.*compress.*--allow-compressed"):
            await fit_history(plan, r.dcs, [TimeSlice(start, end)], tmp_path / "refused")
        assert not (tmp_path / "refused").exists()  # nothing half-written
        doc = await fit_history(
            plan, r.dcs, [TimeSlice(start, end)], tmp_path / "fit", allow_compressed=True
        )
    m = model_of(doc)
    warnings = m["warnings"]
    assert isinstance(warnings, list)
    assert any(
        w["code"] == "compressed-history" and w["message"].startswith("TIC-601.PV")
        for w in warnings
    )
    assert m["grade"] in ("C", "D")  # the distortion is not in its intervals
    assert "compressed-history" in (tmp_path / "fit" / "summary.txt").read_text()


async def test_a_mode_change_a_bad_stretch_and_an_excluded_slice_are_left_out(
    tmp_path: Path,
) -> None:
    """In the window: the PV bad for 5 min and stuck for a while (neither fitted, the
    model's state carried across), the loop in AUTO for 10 min (the rows before and after
    are two segments), and a slice excluded by hand. The segments are used, the model is
    still the true one, ``run.unused`` says what was left out and why, and the model
    warns of the stuck PV."""
    plant = rig_plant(3)
    start = plant.now
    rng = np.random.default_rng(3)
    operate(plant, rng, 120)
    plant.set_bad("TIC-601.PV", True)
    operate(plant, rng, 10)
    plant.set_bad("TIC-601.PV", False)
    operate(plant, rng, 30)
    plant.freeze("TIC-601.PV", True)
    operate(plant, rng, 15)
    plant.freeze("TIC-601.PV", False)
    operate(plant, rng, 30)
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    plant.advance(600.0)
    plant.set_mode_as_operator("TIC-601", Mode.MAN)
    operate(plant, rng, 120)
    cut = operate(plant, rng, 20)
    operate(plant, rng, 40)
    end = plant.now
    async with asyncio.timeout(120), rig(plant) as r:
        doc = await fit_history(
            r.plan(PLAN), r.dcs, [TimeSlice(start, end)], tmp_path / "fit", excluded=[cut]
        )
    run = doc["run"]
    assert isinstance(run, dict)
    assert len(run["segments"]) == 3  # before AUTO, between AUTO and the cut, after it
    reasons = [u["reason"] for u in run["unused"]]
    assert "TIC-601 not in MAN" in reasons
    assert "excluded by hand" in reasons
    m = model_of(doc)
    assert abs(float(m["deadtime_s"]) - TRUE["deadtime_s"]) < 0.3
    assert float(m["gain"]) == pytest.approx(TRUE["gain"], rel=0.01)
    fitted = m["fit"]
    assert isinstance(fitted, dict)
    used = sum(s["rows"] for s in run["segments"])
    assert fitted["n_samples"] < used  # the bad PV and the segments' lead-ins not fitted
    summary = (tmp_path / "fit" / "summary.txt").read_text()
    assert "fitted in 3 segment(s); not used:" in summary
    assert "scans TIC-601 not in MAN" in summary
    (stuck,) = [w for w in m["warnings"] if w["code"] == "frozen-pv"]
    assert stuck["numbers"]["scans"] > 100  # 15 moves of 9-60 s, at 3 s


async def test_two_runs_merged_give_one_model_with_a_tighter_interval(tmp_path: Path) -> None:
    """Two tests of the rig, on one plant an hour apart, fitted as one: the same model,
    the gain's and deadtime's intervals narrower than either run's own."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    plant = Plant(spec)
    plant.advance(600.0)
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan(PLAN, max_duration_s=3600.0)
        first = await r.execute(plan, tmp_path / "runs")
        assert first.state is RunState.DONE, first.reason
        await r.clock.sleep_until(r.clock.now() + timedelta(hours=1))
        second = await r.execute(plan, tmp_path / "runs")
        assert second.state is RunState.DONE, second.reason
    dirs = [RunDir(p) for p in run_dirs(tmp_path / "runs")]
    assert len(dirs) == 2
    doc = fit_runs(dirs, tmp_path / "merged")
    merged = model_of(doc)
    assert abs(float(merged["deadtime_s"]) - TRUE["deadtime_s"]) < 0.3
    run = doc["run"]
    assert isinstance(run, dict)
    assert run["runs"] == [d.path.name for d in dirs]
    assert len(run["segments"]) == 2
    assert [u["reason"] for u in run["unused"]] == ["between two runs"]
    ci = merged["ci95"]
    assert isinstance(ci, dict)
    for d in dirs:
        own = model_of(json.loads((d.path / "models.json").read_text()))
        own_ci = own["ci95"]
        assert isinstance(own_ci, dict)
        for name in ("gain", "deadtime_s"):
            assert ci[name][1] - ci[name][0] < own_ci[name][1] - own_ci[name][0], name


async def test_stepagent_fit_history_on_the_command_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stepagent fit --history PLAN --start --end --out DIR --json`` against a served
    plant: one JSON document on stdout, the files in DIR, progress on stderr."""
    import yaml

    from agent.cli import main

    plant, start, end = driven_plant(moves=150)
    async with asyncio.timeout(120), rig(plant) as r:
        plan = yaml.safe_load((ROOT / "config" / "plans" / PLAN).read_text())
        plan["server"] = {"endpoint": r.server.endpoint, "policy": "None", "mode": "None"}
        plan["server"]["username"] = None
        path = tmp_path / "plan.yaml"
        path.write_text(yaml.safe_dump(plan))
        monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
        args = [
            *("fit", "--history", str(path), "--start", start.isoformat()),
            *("--end", end.isoformat(), "--out", str(tmp_path / "fit"), "--json"),
        ]
        code = await asyncio.to_thread(main, args)
        out = capsys.readouterr()
        wrong = await asyncio.to_thread(main, [*args, "--pv", "TIC-999.PV"])
        refused = capsys.readouterr().err.strip().splitlines()
    assert code == 0, out.err
    # The JSON document is the command's one line on stdout (the lines before it are the
    # served plant's own log, which this test's process logs before the command runs).
    doc = json.loads(out.out.strip().splitlines()[-1])
    assert abs(model_of(doc)["deadtime_s"] - TRUE["deadtime_s"]) < 0.3
    assert "reading history: 100 %" in out.err
    assert (tmp_path / "fit" / "models.json").is_file()
    assert wrong == 2
    assert "--pv = 'TIC-999.PV': not one the plan fits here (it fits TIC-601.PV)" in refused[-1]


async def test_two_windows_of_history_are_one_fit(tmp_path: Path) -> None:
    """Two windows with an hour between them (the loop in AUTO then, so not one window
    minus a slice): one fit, a segment each, ``between two windows`` in ``run.unused``,
    the gain's interval narrower than the first window's alone."""
    plant = rig_plant(4)
    rng = np.random.default_rng(4)
    first = operate(plant, rng, 150)
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    plant.advance(3600.0)
    plant.set_mode_as_operator("TIC-601", Mode.MAN)
    second = operate(plant, rng, 150)
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan(PLAN)
        both = await fit_history(plan, r.dcs, [first, second], tmp_path / "both")
        one = await fit_history(plan, r.dcs, [first], tmp_path / "one")
    run = both["run"]
    assert len(run["windows"]) == 2
    assert len(run["segments"]) == 2
    # (and the first window's last scan, the instant the loop went to AUTO)
    assert [u["reason"] for u in run["unused"]] == ["TIC-601 not in MAN", "between two windows"]
    m, alone = model_of(both), model_of(one)
    assert abs(m["deadtime_s"] - TRUE["deadtime_s"]) < 0.3
    width = m["ci95"]["gain"][1] - m["ci95"]["gain"][0]
    assert width < alone["ci95"]["gain"][1] - alone["ci95"]["gain"][0]


async def test_a_mode_stored_on_change_is_read_as_steps_not_refused(tmp_path: Path) -> None:
    """A mode node archived only when it changes (compression on: far-apart points) is
    a step signal the archive holds exactly: read as steps, not refused as compressed."""
    plant = rig_plant(5, {"TIC-601.MODE": CompressionSpec(True, 0.5, 0.5)})
    window = operate(plant, np.random.default_rng(5), 150)
    async with asyncio.timeout(120), rig(plant) as r:
        doc = await fit_history(r.plan(PLAN), r.dcs, [window], tmp_path)
    m = model_of(doc)
    assert not any(w["code"] == "compressed-history" for w in m["warnings"])
    assert doc["run"]["unused"] == []  # the mode known (MAN) on every row
    assert abs(m["deadtime_s"] - TRUE["deadtime_s"]) < 0.3
