"""Discoveries as the service's background jobs (``/api/v1/discover``): queued by an
engineer, followed to their end, their ``discover.json`` read back; cancelled; refused
with one clear answer when asked wrongly or too often; kept across a restart; and never
in front of STOP."""

from __future__ import annotations

import asyncio
import json
import shutil
import threading
import time
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

import agent.service.discovery as discovery
from agent.service.db import default_url
from agent.service.discovery import JOB_FILE, Job
from agent.service.users import Role
from agent.sim import Plant

from ..history.test_history_fit import TRUE, half_hourly_moves, rig_plant
from ..run.harness import ROOT, open_loop_plant
from .harness import PLAN, Api, config_dir, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    """SQLite alone: a discovery keeps its jobs in its directory, not the database
    (whose backends the other service tests compare)."""
    return default_url(tmp_path)


RIG_PLAN = "pure_deadtime_open_loop"


def _operated_rig(tmp_path: Path) -> tuple[Plant, Path, datetime, datetime]:
    """The pure-deadtime rig in MAN, its OP moved ±3 % by an operator every half hour
    (the first after ten quiet minutes), and a config directory offering its plan; the
    window of those hours."""
    plant = rig_plant(2)
    window = half_hourly_moves(plant)
    config = config_dir(tmp_path)
    shutil.copy(ROOT / "config" / "plans" / f"{RIG_PLAN}.yaml", config / "plans")
    return plant, config, window.start, window.end


async def _ended(
    api: Api, who: dict[str, str], job_id: str, past: tuple[str, ...] = ("queued", "running")
) -> dict[str, Any]:
    """The job once its state is none of ``past`` (polled; the test's own timeout
    bounds it)."""
    while True:
        got = (await api.http.get(f"/api/v1/discover/{job_id}", headers=who)).json()
        if got["state"] not in past:
            return dict(got)
        await asyncio.sleep(0.05)


def _body(start: datetime, end: datetime, **more: Any) -> dict[str, Any]:
    """A discovery of the heater's TIC-101.PV against its OP (``more``: changed)."""
    return {
        "plan": PLAN,
        "start": start.isoformat(),
        "end": end.isoformat(),
        "pvs": ["TIC-101.PV"],
        "mvs": ["TIC-101.OP"],
        **more,
    }


async def test_a_discovery_runs_in_the_background_and_finds_the_rig(
    tmp_path: Path, db_url: str
) -> None:
    """An engineer's POST is 202 at once with the job queued; the job runs to ``done``
    with its progress at 1; its result is the discovery's document, the rig's four OP
    moves kept and its model within 5 % in gain and half a scan in deadtime; the list
    shows it; the audit log says who asked."""
    plant, config, start, end = _operated_rig(tmp_path)
    body = {"plan": RIG_PLAN, "start": start.isoformat(), "end": end.isoformat()}
    async with asyncio.timeout(120), service(tmp_path, db_url, plant, config=config) as api:
        eng = await api.user("eng", Role.ENGINEER)
        asked = await api.http.post("/api/v1/discover", json=body, headers=eng)
        assert asked.status_code == 202, asked.text
        job = asked.json()
        assert job["state"] in ("queued", "running")
        assert job["by"] == "eng"
        done = await _ended(api, eng, job["id"])
        listed = (await api.http.get("/api/v1/discover", headers=eng)).json()
        await api.served.service.audit.flush()
        audit = (await api.http.get("/api/v1/audit", headers=eng)).json()
    assert done["state"] == "done", done
    assert done["fraction"] == 1.0
    [pair] = done["result"]["pairs"]
    assert (pair["pv"], pair["mv"]) == ("TIC-601.PV", "TIC-601.OP")
    assert len(pair["kept"]) == 4
    model = pair["model"]
    assert abs(model["gain"] / TRUE["gain"] - 1.0) < 0.05, model
    assert abs(model["deadtime_s"] - TRUE["deadtime_s"]) < 1.5, model
    assert [j["id"] for j in listed] == [job["id"]]
    assert any(f"discovery {job['id']} of {RIG_PLAN} queued by eng" in r["detail"] for r in audit)


async def test_asked_wrongly_is_one_clear_answer_and_nothing_queued(
    tmp_path: Path, db_url: str
) -> None:
    """An operator may not ask (403); a window the wrong way round, a tag the plan lacks and
    an unknown plan are each one sentence (422, 422, 404); a malformed id is 422 and an
    unknown one 404; nothing was queued."""
    plant = open_loop_plant(600.0)
    t = plant.now
    async with asyncio.timeout(60), service(tmp_path, db_url, plant) as api:
        eng = await api.user("eng", Role.ENGINEER)
        operator = await api.user("op", Role.OPERATOR)
        post = api.http.post
        as_operator = await post(
            "/api/v1/discover", json=_body(t - timedelta(hours=1), t), headers=operator
        )
        backwards = await post(
            "/api/v1/discover", json=_body(t, t - timedelta(hours=1)), headers=eng
        )
        lacking = await post(
            "/api/v1/discover",
            json=_body(t - timedelta(hours=1), t, mvs=["FI-9.PV"]),
            headers=eng,
        )
        unknown = await post(
            "/api/v1/discover",
            json={**_body(t - timedelta(hours=1), t), "plan": "no_such_plan"},
            headers=eng,
        )
        bad_id = await api.http.get("/api/v1/discover/..%2Fetc", headers=eng)
        no_id = await api.http.get(f"/api/v1/discover/{'0' * 32}", headers=eng)
        listed = (await api.http.get("/api/v1/discover", headers=eng)).json()
    assert as_operator.status_code == 403
    assert backwards.status_code == 422
    assert "must be before end" in backwards.json()["detail"]
    assert lacking.status_code == 422
    assert "FI-9.PV" in lacking.json()["detail"]
    assert "not in the plan" in lacking.json()["detail"]
    assert unknown.status_code == 404
    assert bad_id.status_code in (404, 422)
    assert no_id.status_code == 404
    assert listed == []


async def test_a_discovery_is_cancelled_and_waiting_ones_are_bounded(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While one job is held running, up to WAITING more queue and the next is 503 with
    Retry-After; a cancelled queued job never starts; the running one, cancelled, ends
    ``cancelled``."""
    release = asyncio.Event()
    began = asyncio.Event()
    loop = asyncio.get_running_loop()

    async def held(*_args: Any, **_kwargs: Any) -> dict[str, Any]:
        loop.call_soon_threadsafe(began.set)
        await asyncio.sleep(3600)  # until cancelled
        return {}

    monkeypatch.setattr(discovery, "discover", held)
    monkeypatch.setattr(discovery, "WAITING", 2)
    plant = open_loop_plant(600.0)
    t = plant.now
    body = _body(t - timedelta(hours=1), t)
    async with asyncio.timeout(60), service(tmp_path, db_url, plant) as api:
        eng = await api.user("eng", Role.ENGINEER)
        first = (await api.http.post("/api/v1/discover", json=body, headers=eng)).json()
        await began.wait()
        queued = [
            (await api.http.post("/api/v1/discover", json=body, headers=eng)).json()
            for _ in range(2)
        ]
        refused = await api.http.post("/api/v1/discover", json=body, headers=eng)
        gone = await api.http.post(f"/api/v1/discover/{queued[0]['id']}/cancel", headers=eng)
        stopped = await api.http.post(f"/api/v1/discover/{first['id']}/cancel", headers=eng)
        first_end = await _ended(api, eng, first["id"])
        queued_end = await _ended(api, eng, queued[0]["id"])
        for j in queued[1:]:
            await api.http.post(f"/api/v1/discover/{j['id']}/cancel", headers=eng)
        release.set()
    assert refused.status_code == 503
    assert refused.headers["Retry-After"] == "60"
    assert "wait already" in refused.json()["detail"]
    assert gone.status_code == 202
    assert stopped.status_code == 202
    assert first_end["state"] == "cancelled"
    assert queued_end["state"] == "cancelled"
    assert queued_end["doing"] == "cancelled before it began"


async def test_a_job_under_way_at_a_stop_is_interrupted_at_the_next_start(
    tmp_path: Path, db_url: str
) -> None:
    """``job.json`` of a job that was running when the service went is read at the next
    start as ``interrupted`` (its thread went with the process), and listed."""
    where = tmp_path / "unit-a" / "discoveries" / ("a" * 32)
    where.mkdir(parents=True)
    t = datetime.fromisoformat("2026-01-05T00:00:00+00:00")
    job = Job("a" * 32, PLAN, t, t + timedelta(days=1), (), (), "eng", t, state="running")
    (where / JOB_FILE).write_text(json.dumps(job.to_dict()))
    async with asyncio.timeout(60), service(tmp_path, db_url, open_loop_plant(600.0)) as api:
        eng = await api.user("eng", Role.ENGINEER)
        [listed] = (await api.http.get("/api/v1/discover", headers=eng)).json()
    assert listed["id"] == "a" * 32
    assert listed["state"] == "interrupted"
    assert json.loads((where / JOB_FILE).read_text())["state"] == "interrupted"


async def test_stop_answers_while_a_discovery_computes(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A discovery computing in pure Python for seconds in its thread (the interpreter's
    lock held but for its switch interval) does not hold the event loop: a run started
    beside it is stopped at once, its MV back."""
    busy = threading.Event()

    async def computing(*_args: Any, **_kwargs: Any) -> dict[str, Any]:
        busy.set()
        deadline = time.monotonic() + 4.0
        total = 0
        while time.monotonic() < deadline:  # no await: nothing yields the loop
            total += sum(range(1000))
        return {"total": total}

    monkeypatch.setattr(discovery, "discover", computing)
    plant = open_loop_plant(600.0)
    t = plant.now
    async with asyncio.timeout(120), service(tmp_path, db_url, plant) as api:
        eng = await api.user("eng", Role.ENGINEER)
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        run_id = (await api.start(op)).json()["id"]
        asked = await api.http.post(
            "/api/v1/discover", json=_body(t - timedelta(hours=1), t), headers=eng
        )
        assert asked.status_code == 202
        await asyncio.to_thread(busy.wait, 30)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        stopped = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
        answered_s = loop.time() - t0
        job_url = f"/api/v1/discover/{asked.json()['id']}"
        was_busy = (await api.http.get(job_url, headers=eng)).json()
        final = await api.stop(run_id, op)
        await _ended(api, eng, asked.json()["id"])
    assert was_busy["state"] == "running"  # STOP was answered while it computed
    assert stopped.status_code == 202
    assert answered_s < 1.0, answered_s
    assert final["state"] == "ABORTED", final
    assert [r["status"] for r in final["returns"]] in (["returned"], ["unmoved"]), final
