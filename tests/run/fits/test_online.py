"""Online identification in a run (a plan's stop_when), through OPC UA in lockstep: a test
ends early once its models are good enough, runs to its planned end (or on into its
extension) when they are not, says so per pair, and returns its MVs either way."""

from __future__ import annotations

import asyncio
import json
import time
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.run import Journal, RunState
from agent.run.fits.online import judge
from agent.run.kernel.returning import ReturnStatus
from agent.run.record.events import ModelEvent, StateEvent
from agent.run.record.recorder import Recorder
from agent.run.runner import RunOutcome
from agent.run.tasks import FIT_ALLOWANCE_S
from agent.sim import Plant, load_plant_file

from ..harness import ROOT, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PURE = ROOT / "config" / "plants" / "pure_deadtime.yaml"
PLAN = "pure_deadtime_open_loop.yaml"
SCAN_S = 3.0


async def _run(tmp: Path, stop: dict[str, Any], **changes: Any) -> RunOutcome:
    """The pure-deadtime rig's open-loop plan with ``stop_when`` = ``stop``."""
    plant = Plant(load_plant_file(PURE))
    plant.advance(600.0)
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan(PLAN, stop_when=stop, **changes)
        return await r.execute(plan, tmp)


def _until(verdict: ModelEvent) -> str:
    """The instant a journalled verdict's rows end before: its refit took the data one
    scan before the instant the data were taken, 60 s before the verdict."""
    return (verdict.t - timedelta(seconds=60.0 + SCAN_S)).isoformat()


def _verdicts(out: RunOutcome) -> list[ModelEvent]:
    return [e for e in Journal.read(out.run_dir.journal) if isinstance(e, ModelEvent)]


def _returning(out: RunOutcome) -> StateEvent:
    return next(
        e
        for e in Journal.read(out.run_dir.journal)
        if isinstance(e, StateEvent) and e.state is RunState.RETURNING
    )


def _run_doc(out: RunOutcome) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((out.run_dir.path / "models.json").read_text())
    return dict(doc["run"])


def _test_s(out: RunOutcome) -> float:
    df = Recorder.read(out.run_dir.data)
    return float((df["phase"] == "test").sum()) * SCAN_S


def _planned_test_s(out: RunOutcome) -> float:
    schedule = json.loads((out.run_dir.path / "schedule.json").read_text())
    return float(schedule["TIC-601.OP"]["duration_s"])


def _assert_returned(out: RunOutcome) -> None:
    assert [r.status for r in out.returns] == [ReturnStatus.RETURNED]
    df = Recorder.read(out.run_dir.data)
    assert df["TIC-601.OP"].iloc[-1] == 50.0  # back where it was, and recorded so


async def test_good_enough_models_end_the_test_early_the_same_way_every_time(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Gain to ±5 %, response to ±25 %: the rig's low noise meets that once one PRBS
    period has been played (31.5 min of the 63 planned). The test ends DONE with
    ``ended: sufficient`` in the journal and models.json, its MV returned, the final
    fit holding the true process. Run twice — the second time with every refit slowed
    by a quarter of a second of wall time, so that it is still running when plant time
    reaches its verdict's instant — the refits, the last move and the data are the same
    to the byte."""
    import agent.run.fits.online as online

    stop = {"gain_ci95_rel": 0.05, "dynamics_ci95_rel": 0.25, "refit_every_s": 300.0}
    first = await _run(tmp_path / "a", stop)
    fast = online.judge

    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(0.25)  # in the worker thread: plant time may not wait for it
        return fast(*args, **kwargs)

    monkeypatch.setattr(online, "judge", slow)
    second = await _run(tmp_path / "b", stop)
    for out in (first, second):
        assert out.state is RunState.DONE, out.reason
        _assert_returned(out)
        ending = _returning(out)
        assert ending.extra["ended"] == "sufficient"
        assert "models sufficient" in ending.reason
        run = _run_doc(out)
        assert run["ended"] == "sufficient"
        assert run["stop_when"]["met"] is True
        verdicts = _verdicts(out)
        assert verdicts[-1].sufficient
        assert not any(v.sufficient for v in verdicts[:-1])
        # Ended on the verdict of the refit taken as soon as one signal period was in
        # the data (not at the next 5-min instant), well before the planned end.
        period = _planned_test_s(out) / 2
        assert verdicts[-2].tested_s < period <= verdicts[-1].tested_s < period + SCAN_S
        # the refit taken a scan after the period's rows, its verdict an allowance
        # later, the writer's stop at its next scan, and that scan's row
        assert _test_s(out) == period + FIT_ALLOWANCE_S + 3 * SCAN_S
        assert _test_s(out) < 0.7 * _planned_test_s(out)
        m = json.loads((out.run_dir.path / "models.json").read_text())["models"][0]
        lo, hi = m["ci95"]["gain"]
        assert lo <= 0.8 <= hi
        assert m["deadtime_s"] == pytest.approx(22.7, abs=0.3)
        assert "ended early: the models were good enough" in (
            (out.run_dir.path / "summary.txt").read_text()
        )
    # Lockstep: each verdict at the same plant instant, from the same rows, the same way.
    a, b = _verdicts(first), _verdicts(second)
    assert [(v.t, v.tested_s, v.sufficient, v.reason, v.pairs) for v in a] == [
        (v.t, v.tested_s, v.sufficient, v.reason, v.pairs) for v in b
    ]
    assert first.run_dir.data.read_bytes() == second.run_dir.data.read_bytes()
    # The verdict that ended the test is a cold fit's: refitting the same rows warm from
    # the verdict before it says sufficient, and the cold confirmation is what came out.
    rd = first.run_dir
    plan, meta, data = rd.plan(), rd.read_json("tags.json"), rd.data.read_bytes()
    schedule = json.loads((rd.path / "schedule.json").read_text())["TIC-601.OP"]
    kw: dict[str, Any] = {
        "planned_s": schedule["duration_s"],
        "periods_s": {"TIC-601.OP": schedule["duration_s"] / 2},
    }
    last, before = a[-1], a[-2]
    earlier = judge(plan, data, meta, datetime.fromisoformat(_until(before)), **kw)
    assert earlier.warm is False
    assert earlier.fitted is not None
    again = judge(plan, data, meta, datetime.fromisoformat(_until(last)), warm=earlier.fitted, **kw)
    assert again.verdict.sufficient
    assert again.warm is False  # confirmed cold
    assert [p.to_dict() for p in again.verdict.pairs] == last.pairs


async def test_a_target_not_met_runs_to_the_planned_end_and_says_which_pair_is_short(
    tmp_path: Path,
) -> None:
    """Gain to ±0.1 %, far beyond an hour of this test: it runs its whole schedule, ends
    DONE with ``ended: planned_end``, and the journal and models.json name the pair and
    the figure that was short."""
    stop = {"gain_ci95_rel": 0.001, "refit_every_s": 600.0}
    out = await _run(tmp_path, stop, max_duration_s=3600.0)
    assert out.state is RunState.DONE, out.reason
    _assert_returned(out)
    assert _test_s(out) == pytest.approx(_planned_test_s(out), abs=SCAN_S)
    ending = _returning(out)
    assert ending.extra["ended"] == "planned_end"
    assert "target not met" in ending.reason
    assert "TIC-601.PV/TIC-601.OP: gain ±" in ending.reason
    run = _run_doc(out)
    assert run["ended"] == "planned_end"
    assert run["stop_when"]["met"] is False
    (pair,) = run["stop_when"]["pairs"]
    assert pair["met"] is False
    assert pair["gain_ci95_rel"] > 0.001
    assert "> ±0.1 %" in pair["short"]
    assert all(not v.sufficient for v in _verdicts(out))


async def test_an_extension_plays_the_signal_again_until_the_target_is_met(
    tmp_path: Path,
) -> None:
    """Gain to ±0.35 %: not met at the planned end, so the test goes on (up to 2.5 h),
    its PRBS played again from the start, and ends as soon as a refit meets it."""
    stop = {"gain_ci95_rel": 0.0035, "refit_every_s": 600.0, "max_duration_s": 9000.0}
    out = await _run(tmp_path, stop)
    assert out.state is RunState.DONE, out.reason
    _assert_returned(out)
    planned = _planned_test_s(out)
    tested = _test_s(out)
    assert planned < tested < 9000.0 - 600.0
    assert _returning(out).extra["ended"] == "sufficient"
    # Past the planned end, the MV follows the schedule played again from its start.
    schedule = json.loads((out.run_dir.path / "schedule.json").read_text())["TIC-601.OP"]
    assert schedule["extends_to_s"] == pytest.approx(9000.0 - schedule["starts_at_s"], abs=SCAN_S)
    df = Recorder.read(out.run_dir.data)
    t_s = (df["time"] - df["time"].iloc[0]).dt.total_seconds().to_numpy()
    t_s = t_s - schedule["starts_at_s"]
    test = (df["phase"] == "test").to_numpy()
    cycle = np.mod(t_s, schedule["duration_s"])
    index = np.searchsorted(schedule["times_s"], cycle + 1e-9, side="right") - 1
    expected = np.asarray(schedule["values"])[index]
    # (the scan the test ended at holds the return's first write, in force over it)
    later = test & (t_s >= planned) & (t_s < t_s[test].max())
    assert later.sum() > 100
    assert np.array_equal(df["TIC-601.OP"].to_numpy()[later], expected[later])


async def test_a_refit_that_fails_never_ends_the_test(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every refit raising (a bug in the fit): the test runs to its planned end as a test
    without stop_when would, DONE with its models, the journal saying no refit gave a
    verdict."""
    import agent.run.fits.online as online

    def broken(*_: Any, **__: Any) -> Any:
        raise FloatingPointError("the refit's bug")

    monkeypatch.setattr(online, "judge", broken)
    out = await _run(
        tmp_path, {"gain_ci95_rel": 0.5, "refit_every_s": 600.0}, max_duration_s=3600.0
    )
    assert out.state is RunState.DONE, out.reason
    _assert_returned(out)
    assert _test_s(out) == pytest.approx(_planned_test_s(out), abs=SCAN_S)
    ending = _returning(out)
    assert ending.extra["ended"] == "planned_end"
    assert "no refit had a verdict yet" in ending.reason
    assert _verdicts(out) == []


async def test_an_operator_stop_while_refitting_aborts_and_returns(tmp_path: Path) -> None:
    """The stop event set while the identifier waits on a refit: ABORTED (not DONE, not
    sufficient), the MV returned."""
    plant = Plant(load_plant_file(PURE))
    plant.advance(600.0)
    stop_event = asyncio.Event()
    async with asyncio.timeout(240), rig(plant) as r:
        plan = r.plan(PLAN, stop_when={"gain_ci95_rel": 0.001, "refit_every_s": 300.0})
        start = plant.t_s
        # Between a refit's data being taken (baseline + 300 s) and its verdict (+60 s).
        when = start + plan.baseline_duration_s() + 330.0

        async def press() -> None:
            stop_event.set()

        r.at(when, press)
        out = await r.execute(plan, tmp_path, stop=stop_event)
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause.value == "operator_abort"
    _assert_returned(out)
    assert "ended" not in _returning(out).extra


def _gbn_mvs() -> list[dict[str, Any]]:
    import yaml

    data = yaml.safe_load((ROOT / "config" / "plans" / PLAN).read_text())
    for mv in data["mvs"]:
        mv["signal"].update({"kind": "gbn"})
    return list(data["mvs"])


async def test_a_test_counting_its_return_stops_sooner_and_its_final_fit_meets_the_target(
    tmp_path: Path,
) -> None:
    """The rig's GBN, gain to ±10 %, response to ±25 %, refit every minute. Counting
    the return and its settle (the default), the test stops as soon as the record it
    will leave is predicted to meet the target, before one settling time of test; on the
    data so far alone (count_return false) it waits for one settling time. Both end DONE
    ``sufficient`` with the MV returned; the settle is recorded whole after the return,
    and the fit of the whole record meets the target itself, its gain interval holding
    the true gain."""
    stop = {"gain_ci95_rel": 0.10, "dynamics_ci95_rel": 0.25, "refit_every_s": 60.0}
    counted = await _run(tmp_path / "a", stop, mvs=_gbn_mvs())
    alone = await _run(tmp_path / "b", stop | {"count_return": False}, mvs=_gbn_mvs())
    settle_s = 22.7 + 4 * 45.0
    for out in (counted, alone):
        assert out.state is RunState.DONE, out.reason
        _assert_returned(out)
        assert _returning(out).extra["ended"] == "sufficient"
        run = _run_doc(out)
        assert run["stop_when"]["met"] is True, json.dumps(run["stop_when"])
        m = json.loads((out.run_dir.path / "models.json").read_text())["models"][0]
        lo, hi = m["ci95"]["gain"]
        assert lo <= 0.8 <= hi
        df = Recorder.read(out.run_dir.data)
        after = float((df["phase"] == "after").sum()) * SCAN_S
        assert after == pytest.approx(out.run_dir.plan().after_duration_s(), abs=SCAN_S)
    assert _test_s(counted) < settle_s < _test_s(alone)
    last = _verdicts(counted)[-1]
    assert last.sufficient
    assert "and the return with its settle" in last.reason
    (pair,) = last.pairs
    assert pair["gain_ci95_rel_after_return"] < pair["gain_ci95_rel"]
    assert pair["gain_ci95_rel_after_return"] <= 0.10
    assert _verdicts(alone)[-1].pairs[0]["gain_ci95_rel_after_return"] is None
