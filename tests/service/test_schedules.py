"""Schedules over the API: an engineer adds one under an operator's standing approval; a
fire inside its window starts a test, one outside it does not (and says why); the
scheduler keeps the job in the service's own database; removal takes the job away.

The scheduler says when to look; the service judges against plant time (the lockstep
clock), so the fires are driven here at chosen plant times, deterministically."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import insert, inspect

from agent.service.db import Database
from agent.service.schema import ScheduleRow
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import PLAN, Api, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def window(api: Api, start_h: float, end_h: float) -> dict[str, Any]:
    """A window from ``start_h`` to ``end_h`` hours after plant time now, every day."""
    now = api.served.service.clock.now()
    start = (now + timedelta(hours=start_h)).strftime("%H:%M")
    end = (now + timedelta(hours=end_h)).strftime("%H:%M")
    days = ["mon", "tue", "wed", "thu", "fri", "sat", "sun"]
    return {"days": days, "start": start, "end": end}


async def test_a_schedule_fires_inside_its_window_and_not_outside(
    tmp_path: Path, db_url: str
) -> None:
    """Inside a window that can hold the one-hour test: a run starts under the standing
    approval (one of its runs spent). A window that opens in three hours: not started,
    the reason recorded, no run. An operator cannot add schedules; removing one works."""
    plant = open_loop_plant()
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        now = api.served.service.clock.now()
        r = await api.approve(
            op,
            scheduled=True,
            **{"from": (now - timedelta(hours=1)).isoformat()},
            until=(now + timedelta(days=2)).isoformat(),
            max_runs=3,
        )
        assert r.status_code == 201, r.text
        standing = r.json()
        assert standing["kind"] == "standing"
        body = {
            "plan": PLAN,
            "trigger": {"every_s": 3600},
            "windows": [window(api, -0.5, 1.5)],
            "approval_id": standing["id"],
        }
        assert (await api.http.post("/api/v1/schedules", json=body, headers=op)).status_code == 403
        inside = await api.http.post("/api/v1/schedules", json=body, headers=eng)
        assert inside.status_code == 201, inside.text
        assert inside.json()["next_fire_at"] is not None
        later = await api.http.post(
            "/api/v1/schedules", json={**body, "windows": [window(api, 3.0, 5.0)]}, headers=eng
        )
        assert later.status_code == 201

        run_id = await api.served.service.schedules.fire(inside.json()["id"])
        assert run_id is not None
        assert await api.served.service.schedules.fire(later.json()["id"]) is None

        listed = {s["id"]: s for s in (await api.http.get("/api/v1/schedules", headers=eng)).json()}
        assert listed[inside.json()["id"]]["last_result"] == f"started run {run_id}"
        assert "outside every window" in listed[later.json()["id"]]["last_result"]
        last_run = listed[inside.json()["id"]]["last_run"]  # the last result, as a run
        assert last_run["id"] == run_id
        assert last_run["state"] in {"STARTING", "PRECHECK", "APPROVED", "RUNNING"}
        assert listed[later.json()["id"]]["last_run"] is None
        run = await api.run(run_id, op)
        assert run["trigger"] == f"schedule {inside.json()['id']}"
        assert run["requested_by"] == "scheduler"
        plan = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()
        (spent,) = [a for a in plan["approvals"] if a["id"] == standing["id"]]
        assert spent["runs_used"] == 1
        tables = inspect(api.served.service.db.engine).get_table_names()
        assert "apscheduler_jobs_unit_a" in tables

        gone = await api.http.delete(f"/api/v1/schedules/{later.json()['id']}", headers=eng)
        assert gone.status_code == 204
        left = (await api.http.get("/api/v1/schedules", headers=eng)).json()
        assert [s["id"] for s in left] == [inside.json()["id"]]
        await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)


async def test_a_schedule_needs_a_standing_approval_of_its_plan(
    tmp_path: Path, db_url: str
) -> None:
    """A schedule naming a manual approval is refused (403), naming it."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        manual = (await api.approve(op)).json()
        body = {
            "plan": PLAN,
            "trigger": {"cron": "0 9 * * mon-fri"},
            "windows": [{"start": "09:00", "end": "15:00"}],
            "approval_id": manual["id"],
        }
        r = await api.http.post("/api/v1/schedules", json=body, headers=eng)
        assert r.status_code == 403
        assert "not a standing approval" in r.json()["detail"]


async def standing(api: Api, op: dict[str, str]) -> int:
    """A standing approval of the plan for two days, by ``op``: its id."""
    now = api.served.service.clock.now()
    r = await api.approve(
        op,
        scheduled=True,
        **{"from": (now - timedelta(hours=1)).isoformat()},
        until=(now + timedelta(days=2)).isoformat(),
        max_runs=3,
    )
    assert r.status_code == 201, r.text
    approval_id: int = r.json()["id"]
    return approval_id


async def test_a_schedule_that_cannot_fire_is_refused_and_nothing_is_kept(
    tmp_path: Path, db_url: str
) -> None:
    """Under a valid standing approval, a cron APScheduler cannot build, one that never
    fires, an interval of 1e300 s or Infinity, a window of no days: each 422 naming the
    field, and no schedule is kept (none listed, no job)."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        body = {
            "plan": PLAN,
            "trigger": {"cron": "0 9 * * mon-fri"},
            "windows": [{"start": "09:00", "end": "15:00"}],
            "approval_id": await standing(api, op),
        }
        bad: list[tuple[dict[str, Any], str]] = [
            ({"trigger": {"cron": "99 99 99 99 99"}}, "trigger.cron"),
            ({"trigger": {"cron": "a b c d e"}}, "trigger.cron"),
            ({"trigger": {"cron": "0 0 31 2 *"}}, "never fires"),
            ({"trigger": {"every_s": 1e300}}, "trigger.every_s"),
            ({"windows": [{"days": [], "start": "09:00", "end": "15:00"}]}, "at least one day"),
        ]
        for change, says in bad:
            r = await api.http.post("/api/v1/schedules", json=body | change, headers=eng)
            assert r.status_code == 422, (change, r.text)
            assert says in r.json()["detail"], r.text
        raw = '{"plan": "%s", "trigger": {"every_s": Infinity}, "windows": [], "approval_id": 1}'
        r = await api.http.post(
            "/api/v1/schedules",
            content=raw % PLAN,
            headers={**eng, "Content-Type": "application/json"},
        )
        assert r.status_code == 422, r.text
        assert (await api.http.get("/api/v1/schedules", headers=eng)).json() == []
        assert api.served.service.schedules.scheduling is not None
        jobs = api.served.service.schedules.scheduling.scheduler.get_jobs()
        assert [j for j in jobs if j.id != "monitoring"] == []  # the monitoring's own stays


async def test_a_stored_schedule_that_no_longer_validates_is_disabled_at_start(
    tmp_path: Path, db_url: str
) -> None:
    """Rows put in by SQL (a cron of 99s, an interval of 1e300 s, a spec that is not an
    object) do not stop the service starting: each is listed disabled with its reason
    and no next fire, and a fire of one starts nothing; the valid one beside them is
    scheduled."""
    good = {
        "plan": PLAN,
        "trigger": {"cron": "0 9 * * mon-fri"},
        "windows": [{"start": "09:00", "end": "15:00"}],
        "approval_id": 1,
    }
    specs: list[Any] = [
        good,
        good | {"trigger": {"cron": "99 99 99 99 99"}},
        good | {"trigger": {"every_s": 1e300}},
        ["not", "a", "schedule"],
    ]
    db = Database(db_url)
    db.migrate()
    with db.session() as session:
        for spec in specs:
            session.execute(
                insert(ScheduleRow).values(
                    instance="unit-a",
                    plan=PLAN,
                    spec=spec,
                    created_by="sql",
                    created_at=datetime.now(UTC),
                    last_result="",
                )
            )
    db.close()
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        eng = await api.user("eng", Role.ENGINEER)
        listed = (await api.http.get("/api/v1/schedules", headers=eng)).json()
        by_id = {s["id"]: s for s in listed}
        assert sorted(by_id) == [1, 2, 3, 4]
        assert by_id[1]["disabled_reason"] is None
        assert by_id[1]["next_fire_at"] is not None
        assert "trigger.cron = '99 99 99 99 99'" in by_id[2]["disabled_reason"]
        assert "trigger.every_s = 1e+300" in by_id[3]["disabled_reason"]
        assert "Input should be a valid dictionary" in by_id[4]["disabled_reason"]
        assert by_id[4]["spec"] == ["not", "a", "schedule"]
        for schedule_id in (2, 3, 4):
            assert by_id[schedule_id]["next_fire_at"] is None
            assert await api.served.service.schedules.fire(schedule_id) is None


async def test_a_schedule_fires_after_a_no_go_its_own_gate_decides(
    tmp_path: Path, db_url: str
) -> None:
    """A NO-GO last check (an operator's, or a run's gate at its start) refuses a manual
    start, but not a schedule's fire: unattended, nothing would ever check the plant
    again, and the schedule would never try again; its run checks the plant afresh at
    its start (and aborts with nothing moved if it is still NO-GO)."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        body = {
            "plan": PLAN,
            "trigger": {"every_s": 3600},
            "windows": [window(api, -0.5, 1.5)],
            "approval_id": await standing(api, op),
        }
        made = await api.http.post("/api/v1/schedules", json=body, headers=eng)
        assert made.status_code == 201, made.text
        now = api.served.service.clock.now()
        stale = {"verdict": "NO-GO", "checked_at": now.isoformat(), "results": []}
        api.served.service.last_checks[PLAN] = stale
        manual = await api.http.post("/api/v1/runs", json={"plan": PLAN}, headers=op)
        assert manual.status_code == 409, manual.text
        run_id = await api.served.service.schedules.fire(made.json()["id"])
        assert run_id is not None
        await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
