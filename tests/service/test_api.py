"""The service over HTTP against its embedded heater in lockstep, on SQLite and on
PostgreSQL: sign in, approve, trigger, watch the events to the end, fetch the models;
stop a test mid-way (the MV returned); refusals by lease, approval and role."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from sqlalchemy import func, select

from agent.run.record.events import StateEvent
from agent.run.record.journal import Journal
from agent.service.db import Database
from agent.service.schema import AuditRow, RunRow
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import PLAN, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def aborted(run_dir: Path) -> tuple[str, str]:
    """The cause and reason of a run's ABORTED, as its journal records them."""
    (end,) = [
        e
        for e in Journal.read(run_dir / "journal.jsonl")
        if isinstance(e, StateEvent) and e.state.value == "ABORTED"
    ]
    return str(end.extra.get("cause")), end.reason


async def test_the_whole_job_over_http(tmp_path: Path, db_url: str) -> None:
    """An operator approves the open-loop plan and starts it; the events stream goes
    through RUNNING to DONE (for two subscribers at once); the run, its models.json and
    the catalog's model (gain within 10 % of the plant's 1.6 °C/% with AIC-103 in AUTO)
    are served; the OP is back."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        r = await api.http.post(
            f"/api/v1/plans/{PLAN}/approvals",
            json={"valid_for_h": 8, "password": "op has a long password"},
            headers=op,
        )
        assert r.status_code == 201, r.text
        assert r.json()["approved_by"] == "op"
        r = await api.http.post("/api/v1/runs", json={"plan": PLAN}, headers=op)
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]
        events, again = await asyncio.gather(api.events(run_id, op), api.events(run_id, op))
        assert again[-1] == events[-1]  # two subscribers both get the whole stream
        states = [e["state"] for kind, e in events if kind == "state"]
        assert "RUNNING" in states
        assert any(kind == "progress" for kind, _ in events)
        kind, last = events[-1]
        assert (kind, last["state"]) == ("end", "DONE"), last
        run = await api.run(run_id, op)
        assert run["state"] == "DONE"
        assert [x["status"] for x in run["returns"]] == ["returned"]
        models = (await api.http.get(f"/api/v1/runs/{run_id}/files/models.json", headers=op)).json()
        assert models["schema"] == "stepagent.models/2"
        catalog = (
            await api.http.get(
                "/api/v1/models", params={"pv": "TIC-101.PV", "mv": "TIC-101.OP"}, headers=op
            )
        ).json()
        assert catalog[0]["run_id"] == run_id
        assert catalog[0]["gain"] == pytest.approx(1.6, rel=0.10)  # AIC-103 in AUTO
        assert catalog[0]["test"] == "open-loop"  # TIC-101 in MAN: the test's own loop
        assert catalog[0]["conditions"]["AIC-103"] == "AUTO"
        assert catalog[0]["conditions"]["AIC-103.KC"] == "0.5"  # its tuning, as read
        assert catalog[0]["drift"] is None  # the first model of the pair
        single = (await api.http.get(f"/api/v1/models/{catalog[0]['id']}", headers=op)).json()
        assert single["gain"] == catalog[0]["gain"]
        # The catalog filtered by instance and by the loops' modes a model holds for.
        for params, n in (
            ({"instance": "unit-a"}, len(catalog)),
            ({"instance": "unit-b"}, 0),
            ({"condition": "AIC-103=AUTO"}, len(catalog)),
            ({"condition": "AIC-103=MAN"}, 0),
        ):
            pair = {"pv": "TIC-101.PV", "mv": "TIC-101.OP", **params}
            r = await api.http.get("/api/v1/models", params=pair, headers=op)
            assert (r.status_code, len(r.json())) == (200, n), (params, r.text)
        bad = await api.http.get("/api/v1/models", params={"condition": "AIC-103"}, headers=op)
        assert bad.status_code == 422, bad.text
        assert "LOOP=MODE" in bad.text, bad.text
        # The run's model matrix: its fitted model's curve at the scan, with its band
        # (from the covariance models.json carries), as the export writes it.
        r = await api.http.get("/api/v1/matrix", params={"run": run_id}, headers=op)
        assert r.status_code == 200, r.text
        cell = next(c for c in r.json()["cells"] if c["independent"] == "TIC-101.OP")
        assert cell["model_id"] == catalog[0]["id"]
        assert cell["response"][-1] == pytest.approx(catalog[0]["gain"])
        assert cell["low"] is not None
        assert cell["low"][-1] < cell["response"][-1] < cell["high"][-1]
        assert models["models"][0]["covariance"]["parameters"]
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_stop_mid_test_returns_the_mv(tmp_path: Path, db_url: str) -> None:
    """STOP once the test is under way: the run ends ABORTED (operator abort) with the
    OP walked back, and a second approval is not needed to know it."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        async with api.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=op) as r:
            async for line in r.aiter_lines():
                if line.startswith("data: ") and '"moves_done": 3' in line:
                    break  # three moves made
        r = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op)
        assert r.status_code == 202, r.text
        kind, end = (await asyncio.wait_for(api.events(run_id, op), 120))[-1]
        assert (kind, end["state"]) == ("end", "ABORTED"), end
        run = await api.run(run_id, op)
        assert run["state"] == "ABORTED", run
        assert run["cause"] == "operator_abort", (run, end)
        assert [x["status"] for x in run["returns"]] == ["returned"]
        assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_a_stop_says_who_in_the_run_and_the_audit(tmp_path: Path, db_url: str) -> None:
    """An operator's STOP: the catalog entry and the journal's ABORTED say
    ``operator_abort``, STOP by that operator; its audit row carries the operator's name
    and what was stopped."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        await api.under_way(run_id, op)  # its journal begun, to say who stopped it
        run = await api.stop(run_id, op)
        assert (run["state"], run["cause"], run["reason"]) == (
            "ABORTED",
            "operator_abort",
            "STOP by op",
        ), run
        assert aborted(Path(run["run_dir"])) == ("operator_abort", "STOP by op")
        await api.served.service.audit.flush()
        rows = await api.served.service.db.run(
            lambda s: [
                (r.user, r.status, r.detail)
                for r in s.scalars(select(AuditRow).where(AuditRow.action.endswith("/stop")))
            ]
        )
        assert rows == [("op", 202, f"STOP of run {run_id} by op")]


async def test_the_service_stopping_ends_a_test_as_service_stopped(
    tmp_path: Path, db_url: str
) -> None:
    """The service stopping with a test under way: the test ends ``service_stopped`` (not
    an operator's abort) with the OP walked back, in its catalog entry and its journal,
    and the audit log has the service's row for it."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, db_url, plant) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        async with api.http.stream("GET", f"/api/v1/runs/{run_id}/events", headers=op) as r:
            async for line in r.aiter_lines():
                if line.startswith("data: ") and '"moves_done": 2' in line:
                    break  # two moves made
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    again = Database(db_url)
    try:
        with again.session() as s:
            row = s.get(RunRow, run_id)
            assert row is not None
            assert (row.state, row.cause, row.reason) == (
                "ABORTED",
                "service_stopped",
                "the service is stopping",
            )
            assert row.run_dir is not None
            assert aborted(Path(row.run_dir)) == ("service_stopped", "the service is stopping")
            audit = [
                (a.user, a.action, a.detail)
                for a in s.scalars(select(AuditRow).where(AuditRow.user == "service"))
            ]
        assert audit == [
            ("service", f"stop run {run_id}", "the service is stopping: service_stopped")
        ]
    finally:
        again.close()


async def test_refusals_say_why_with_the_right_status(tmp_path: Path, db_url: str) -> None:
    """401 without a token or with a wrong password; 403 for a viewer approving and for
    a run with no approval; 404 for an unknown plan; 409 for a run whose MV another run
    holds; 422 naming the field of a bad body."""
    plant = open_loop_plant()
    async with service(tmp_path, db_url, plant) as api:
        http = api.http
        assert (await http.get("/api/v1/runs")).status_code == 401
        bad = await http.post("/api/v1/token", data={"username": "admin", "password": "nope"})
        assert bad.status_code == 401
        assert "wrong user or password" in bad.json()["detail"]
        viewer = await api.user("view", Role.VIEWER)
        op = await api.user("op", Role.OPERATOR)
        r = await api.approve(viewer)
        assert r.status_code == 403
        assert "needs admin, operator" in r.json()["detail"]
        r = await api.approve(op, password="view has a long password")  # not the signer's
        assert r.status_code == 401
        assert r.json()["detail"] == "the password is not op's: the approval was not signed"
        r = await http.post(f"/api/v1/plans/{PLAN}/approvals", json={"valid_for_h": 8}, headers=op)
        assert r.status_code == 422
        assert "password" in r.text
        r = await api.start(op)
        assert r.status_code == 403
        assert "no valid approval" in r.json()["detail"]
        r = await api.start(op, "no_such_plan")
        assert r.status_code == 404
        r = await api.approve(op, valid_for_h=-1)
        assert r.status_code == 422
        assert r.json()["detail"] == "valid_for_h = -1: Input should be greater than 0"
        assert r.json()["errors"][0]["loc"] == ["body", "valid_for_h"]
        for _ in range(2):
            await api.approve(op)
        first = await api.start(op)
        assert first.status_code == 202
        second = await api.start(op)
        assert second.status_code == 409, second.text
        assert "TIC-101.OP is held by run" in second.json()["detail"]
        await http.post(f"/api/v1/runs/{first.json()['id']}/stop", headers=op)
        audit = await api.served.service.db.run(
            lambda s: s.scalar(select(func.count()).select_from(AuditRow))
        )
        assert audit is not None
        assert audit > 5
