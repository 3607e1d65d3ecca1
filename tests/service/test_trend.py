"""A run's trend over the API: its recorded series from the baseline's start, live and
once aborted, each with its role, units and limits, the moves and the return marked, in
plant time with the zone said; one clear 404 and 422; and the reading, however slow,
never in front of STOP."""

from __future__ import annotations

import asyncio
import csv
import json
import threading
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

import agent.service.api as service_api
import agent.service.trend as trend
from agent.service.db import default_url
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import Api, config_dir, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def _running(api: Api, who: dict[str, str], moves: int) -> str:
    """A run of the heater's plan with ``moves`` moves made."""
    assert (await api.approve(who)).status_code == 201
    run_id = str((await api.start(who)).json()["id"])
    async with asyncio.timeout(60):
        async with api.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=who) as r:
            async for line in r.aiter_lines():
                if line.startswith("data: ") and f'"moves_done": {moves}' in line:
                    break
    return run_id


async def _trend(api: Api, run_id: str, who: dict[str, str], width: int = 200) -> dict[str, Any]:
    r = await api.http.get(f"/api/v1/runs/{run_id}/trend?width={width}", headers=who)
    assert r.status_code == 200, r.text
    got: dict[str, Any] = r.json()
    return got


def _planned(run_dir: str) -> list[float]:
    """The designed writes' times of the run's one MV, s from its first row."""
    (sch,) = json.loads((Path(run_dir) / "schedule.json").read_text()).values()
    out: list[float] = []
    level = sch["base"]
    for t, v in zip(sch["times_s"], sch["values"], strict=True):
        if v != level:
            out.append(sch["starts_at_s"] + t)
            level = v
    return out


def _first_row(run_dir: str) -> dict[str, str]:
    with (Path(run_dir) / "data.csv").open(encoding="utf-8") as f:
        return next(csv.DictReader(f))


async def test_a_runs_trend_live_and_after_its_stop(tmp_path: Path) -> None:
    """Mid-run: the rows so far from the baseline's first scan, each series with its
    role, units and limits, the moves made. After STOP: ABORTED, the same start, the
    writes back marked as the return, with its plant time and seconds."""
    long = config_dir(tmp_path, max_duration_s=21600.0)  # it cannot end before its STOP
    async with service(
        tmp_path, default_url(tmp_path / "db"), open_loop_plant(), config=long
    ) as api:
        op = await api.user("op", Role.OPERATOR)
        run_id = await _running(api, op, 2)
        live = await _trend(api, run_id, op)
        run = await api.run(run_id, op)
        first = _first_row(run["run_dir"])
        assert (live["start"], live["t_s"][0]) == (first["time"], 0.0)
        assert (live["zone"], live["clock"]) == ("UTC", "plant")
        assert live["state"] == "RUNNING"
        assert live["rows"] > 100
        assert len(live["t_s"]) <= 2 * 200
        by_tag = {s["tag"]: s for s in live["series"]}
        mv = by_tag["TIC-101.OP"]
        assert (mv["role"], mv["units"], mv["low"], mv["high"]) == ("MV", "%", 40.0, 60.0)
        pv = by_tag["TIC-101.PV"]
        assert (pv["role"], pv["units"], pv["low"], pv["high"]) == ("CV", "°C", 320.0, 380.0)
        assert by_tag["FI-102.PV"]["role"] == "DV"
        assert all(len(s["values"]) == len(live["t_s"]) for s in live["series"])
        assert [m["returning"] for m in live["moves"]] == [False, False]
        assert live["phases"][0]["phase"] == "baseline"
        assert live["return"] is None
        # what happens next: the designed move after those made, in plant time
        progress = (await api.run(run_id, op))["progress"]
        planned = _planned(run["run_dir"])
        t_s = planned[progress["moves_done"]]
        assert progress["next_move"]["t_s"] == pytest.approx(t_s)
        when = datetime.fromisoformat(first["time"]) + timedelta(seconds=t_s)
        assert datetime.fromisoformat(progress["next_move"]["time"]) == when
        assert progress["started_at"] == first["time"]

        ended = await api.stop(run_id, op)
        done = await _trend(api, run_id, op)
        made = [m for m in done["moves"] if not m["returning"]]
        # the run's entry keeps where the test ended, not a progress up to 2 s older
        assert ended["progress"]["last_move"]["time"] == made[-1]["time"]
        assert ended["progress"]["moves_done"] == len(made)
        assert done["state"] == "ABORTED"
        assert (done["start"], done["t_s"][0]) == (first["time"], 0.0)
        back = [m for m in done["moves"] if m["returning"]]
        assert len(back) == 1
        assert back[0]["value"] == pytest.approx(float(first["TIC-101.OP"]))
        assert done["return"]["from_s"] == pytest.approx(back[0]["t_s"])
        assert done["return"]["from"].endswith("+00:00")


async def test_a_bad_run_or_width_is_one_clear_answer(tmp_path: Path) -> None:
    """No such run: 404 naming it. A width of 0, of 5000, or not a number: 422."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        view = await api.user("view", Role.VIEWER)
        r = await api.http.get("/api/v1/runs/nope/trend", headers=view)
        assert (r.status_code, r.json()["detail"]) == (404, "no run 'nope'")
        for width in ("0", "5000"):
            r = await api.http.get(f"/api/v1/runs/nope/trend?width={width}", headers=view)
            assert r.status_code == 422
            assert r.json()["detail"] == f"width {width}: a trend is 1 .. 4000 pixel columns wide"
        r = await api.http.get("/api/v1/runs/nope/trend?width=wide", headers=view)
        assert r.status_code == 422
        assert "width" in str(r.json()["detail"])


async def test_trends_read_slowly_never_hold_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every trend read held in its thread (a huge file): more are refused (503, in
    words) rather than queued, the health answers and STOP is answered at once; once
    let go, the reads are answered and the run is ABORTED with the OP walked back."""
    release = threading.Event()
    real = trend.read_trend

    def held(files: trend.TrendFiles, width: int) -> dict[str, Any]:
        release.wait(60)
        return real(files, width)

    under_way = 0
    all_in = asyncio.Event()

    class Counted(trend.TrendReader):
        async def read(self, files: trend.TrendFiles, width: int) -> dict[str, Any]:
            nonlocal under_way
            under_way += 1
            if under_way == self.WAITING:
                all_in.set()
            return await super().read(files, width)

    monkeypatch.setattr(trend, "read_trend", held)
    monkeypatch.setattr(service_api, "TrendReader", Counted)
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        op = await api.user("op", Role.OPERATOR)
        run_id = await _running(api, op, 1)
        url = f"/api/v1/runs/{run_id}/trend"
        reads = [
            asyncio.ensure_future(api.http.get(url, headers=op))
            for _ in range(trend.TrendReader.WAITING)
        ]
        try:
            async with asyncio.timeout(20):
                await all_in.wait()
                refused = await api.http.get(url, headers=op)
                health = await api.http.get("/api/v1/health")
                stop = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
        finally:
            release.set()
        assert refused.status_code == 503
        assert "try again in a few seconds" in refused.json()["detail"]
        assert health.status_code == 200
        assert stop.status_code == 202, stop.text
        async with asyncio.timeout(60):
            answered = await asyncio.gather(*reads)
        assert [r.status_code for r in answered] == [200] * len(reads)
        run = await api.stop(run_id, op)
        assert (run["state"], run["cause"]) == ("ABORTED", "operator_abort")
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
