"""The API the operator's console needs (issue 26): the site's time zone; the audit log
for engineers and admins (filtered by run, paged, a refused signature's row saying why);
a plan's tags with their engineering units once a check has read them; a plan's standing
approvals a schedule may still use. Roles other than those named are refused (403)."""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path

import pytest
from pydantic import ValidationError

from agent.run.record.runstate import RunState
from agent.service.db import default_url
from agent.service.live import LiveRun
from agent.service.users import Role
from agent.settings import Settings

from ..run.harness import open_loop_plant
from .harness import PLAN, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_the_site_zone_is_the_settings_and_a_bad_zone_is_refused(tmp_path: Path) -> None:
    """``GET /site`` says the configured zone to the signed-in (401 otherwise); a zone
    that is not an IANA name is refused at the settings, naming it."""
    db = default_url(tmp_path / "db")
    async with service(tmp_path, db, open_loop_plant(), site_timezone="Europe/Amsterdam") as api:
        view = await api.user("view", Role.VIEWER)
        assert (await api.http.get("/api/v1/site")).status_code == 401
        site = (await api.http.get("/api/v1/site", headers=view)).json()
        assert site == {"timezone": "Europe/Amsterdam", "instance": "unit-a"}
    assert Settings(site_timezone="Asia/Kolkata").site_timezone == "Asia/Kolkata"
    assert Settings().site_timezone == "UTC"
    with pytest.raises(ValidationError, match="'Mars/Olympus' is not an IANA time zone"):
        Settings(site_timezone="Mars/Olympus")


async def test_the_audit_log_by_run_for_engineers_with_every_refusal_said(
    tmp_path: Path,
) -> None:
    """A wrong signature, a good one, a start and a STOP: the engineer and the admin read
    them newest first (an operator and a viewer are refused); the refused signature's row
    says why; filtered by the run, only that run's start and STOP; paged by ``before``."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        admin = await api.user("adm", Role.ADMIN)
        view = await api.user("view", Role.VIEWER)
        wrong = {"password": "not my password", "valid_for_h": 1}
        refused = await api.http.post(f"/api/v1/plans/{PLAN}/approvals", json=wrong, headers=op)
        assert refused.status_code == 401
        assert (await api.approve(op)).status_code == 201
        run_id = (await api.start(op)).json()["id"]
        await api.stop(run_id, op)
        await api.served.service.audit.flush()

        for who in (op, view):
            answer = await api.http.get("/api/v1/audit", headers=who)
            assert answer.status_code == 403, answer.text
        rows = (await api.http.get("/api/v1/audit", headers=eng)).json()
        assert rows == (await api.http.get("/api/v1/audit", headers=admin)).json()
        assert [r["id"] for r in rows] == sorted((r["id"] for r in rows), reverse=True)
        approvals = [r for r in rows if r["action"] == f"POST /api/v1/plans/{PLAN}/approvals"]
        assert [r["status"] for r in approvals] == [201, 401]
        assert approvals[1]["user"] == "op"
        assert approvals[1]["detail"] == "the password is not op's: the approval was not signed"
        assert approvals[0]["detail"].startswith("approval 1 (manual) of heater_tic101_open_loop")

        mine = (await api.http.get(f"/api/v1/audit?run={run_id}", headers=eng)).json()
        assert [r["action"] for r in mine] == [
            f"POST /api/v1/runs/{run_id}/stop",
            "POST /api/v1/runs",
        ]
        assert mine[1]["detail"] == f"run {run_id} of {PLAN} started by op"
        assert mine[0]["detail"] == f"STOP of run {run_id} by op"
        assert all(r["at"].endswith("+00:00") for r in mine)
        older = await api.http.get(f"/api/v1/audit?limit=2&before={rows[0]['id']}", headers=eng)
        assert [r["id"] for r in older.json()] == [r["id"] for r in rows[1:3]]
        bad = await api.http.get("/api/v1/audit?run=x%25y", headers=eng)
        assert bad.status_code == 422, bad.text


async def test_units_come_with_a_check_and_standing_approvals_are_listed(
    tmp_path: Path,
) -> None:
    """Before any check a plan's tags have no units; the check reads them (the heater's
    outlet in °C, its OP in %) and the plans listing carries them. The standing approvals
    offered to a schedule: of this plan, not manual, not expired — for engineers only."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        (plan,) = (await api.http.get("/api/v1/plans", headers=op)).json()
        assert plan["mvs"][0]["units"] is None
        report = (await api.http.post(f"/api/v1/plans/{PLAN}/check", headers=op)).json()
        assert report["units"]["TIC-101.PV"] == "°C"
        assert report["units"]["TIC-101.OP"] == "%"
        (plan,) = (await api.http.get("/api/v1/plans", headers=op)).json()
        assert plan["mvs"][0]["node"] == "TIC-101.OP"
        assert plan["mvs"][0]["units"] == "%"
        assert {c["tag"]: c["units"] for c in plan["cvs"]}["TIC-101.PV"] == "°C"

        now = api.served.service.clock.now()
        assert (await api.approve(op)).status_code == 201  # manual: not offered
        for hours in (-1.0, 48.0):  # one already ended, one open for two days
            days = {"from": (now - timedelta(days=3)).isoformat()}
            until = (now + timedelta(hours=hours)).isoformat()
            made = await api.approve(op, scheduled=True, until=until, max_runs=2, **days)
            assert made.status_code == 201, made.text
        path = f"/api/v1/plans/{PLAN}/approvals/standing"
        assert (await api.http.get(path, headers=op)).status_code == 403
        (usable,) = (await api.http.get(path, headers=eng)).json()
        assert usable["id"] == made.json()["id"]
        assert usable["kind"] == "standing"
        assert usable["runs_left"] == 2
        missing = await api.http.get("/api/v1/plans/no_such_plan/approvals/standing", headers=eng)
        assert missing.status_code == 404


class _Writer:
    """A catalog writer that keeps nothing (a LiveRun's updates are not under test)."""

    def put(self, _work: object, droppable: bool = False) -> None:
        del _work, droppable


async def test_a_new_subscriber_gets_the_state_with_its_summary() -> None:
    """A page opened (or reloaded) mid-run subscribes: its first event is the state with
    the run's own summary of it, not an empty one (the state line lost it on a reload)."""
    live = LiveRun("r1", PLAN, _Writer())  # type: ignore[arg-type]  # put() alone is used
    live.state_changed(RunState.RUNNING, "8 moves over 0.77 h")
    got = []
    async with asyncio.timeout(5):
        async for event in live.events():
            got.append(event)
            break
    assert got == [{"event": "state", "state": "RUNNING", "reason": "8 moves over 0.77 h"}]


async def test_a_stream_begun_after_the_run_ended_gets_its_end_and_closes() -> None:
    """The API takes the live run, then its stream begins: a run STOPped while it
    connected can end in between. That stream gets the run's last event and ends (it
    waited for an end already sent: the harness's STOP read timed out at 60 s)."""
    live = LiveRun("r1", PLAN, _Writer())  # type: ignore[arg-type]  # put() alone is used
    stream = live.events()  # taken while live, begun after the end
    live.finish({"state": "ABORTED", "reason": "STOP by op", "returns": []})
    async with asyncio.timeout(5):
        got = [event async for event in stream]
    assert got == [{"event": "end", "state": "ABORTED", "reason": "STOP by op", "returns": []}]
