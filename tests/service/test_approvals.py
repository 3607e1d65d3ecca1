"""The service's approvals carry signed state, on both backends: each run's use of one
is a signed record, so an edited run count revives nothing; ``approved_at`` is when it
was signed; a standing approval reaches at most as far as the admin's settings allow."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
import yaml
from sqlalchemy import select, update

from agent.service.schema import ApprovalRow, SpendRow
from agent.service.users import Role
from agent.settings import load_settings

from ..run.harness import open_loop_plant
from .harness import PLAN, config_dir, service


@pytest.mark.asyncio
@pytest.mark.integration
async def test_a_database_edit_of_the_run_count_revives_no_spent_approval(
    tmp_path: Path, db_url: str
) -> None:
    """A manual approval spent by one run stays spent after ``runs_used`` is set back to
    0 and ``max_runs`` to 5 in the database; a spend record altered by hand refuses its
    approval; the run directory keeps the signed record of its run."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        approval = (await api.approve(op)).json()
        first = await api.start(op)
        assert first.status_code == 202, first.text
        await api.under_way(first.json()["id"], op)  # its run directory made
        run = await api.stop(first.json()["id"], op)
        assert (Path(run["run_dir"]) / "spend.json").is_file()
        db = api.served.service.db
        await db.run(
            lambda s: s.execute(
                update(ApprovalRow)
                .where(ApprovalRow.id == approval["id"])
                .values(runs_used=0, max_runs=5)
            )
        )
        again = await api.start(op)
        assert again.status_code == 403, again.text
        assert f"approval {approval['id']} is spent (1 of 1 runs)" in again.json()["detail"]

        await db.run(
            lambda s: s.execute(
                update(SpendRow).where(SpendRow.approval_id == approval["id"]).values(n=0)
            )
        )
        again = await api.start(op)
        assert again.status_code == 403
        assert "was altered" in again.json()["detail"]
        spends = await db.run(lambda s: s.scalars(select(SpendRow)).all())
        assert [s.run_id for s in spends] == [first.json()["id"]]


@pytest.mark.asyncio
@pytest.mark.integration
async def test_a_standing_approval_is_signed_when_signed_and_bounded(
    tmp_path: Path, db_url: str
) -> None:
    """``approved_at`` is the service's time of signing, not the client's ``from``; a
    span past 31 days, more than 100 runs, a start over 31 days ahead, or
    0001-01-02 … 9999-12-30 with 10,000 runs is refused with one sentence, nothing kept."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        now = api.served.service.clock.now()

        def standing(start: str, until: str, runs: int) -> dict[str, object]:
            return {"scheduled": True, "from": start, "until": until, "max_runs": runs}

        def iso(days: float) -> str:
            return (now + timedelta(days=days)).isoformat()

        r = await api.approve(op, **standing(iso(-1), iso(29), 100))
        assert r.status_code == 201, r.text
        got = r.json()
        assert got["approved_at"] == now.isoformat()
        assert got["from"] == (now - timedelta(days=1)).isoformat()
        assert (got["max_runs"], got["runs_used"]) == (100, 0)
        refused = {
            "may last at most 31 days (STEPAGENT_STANDING_MAX_DAYS), not 32 days": standing(
                iso(0), iso(32), 3
            ),
            "may cover at most 100 runs (STEPAGENT_STANDING_MAX_RUNS), not 101": standing(
                iso(0), iso(2), 101
            ),
            "may begin at most 31 days (STEPAGENT_STANDING_MAX_DAYS) after it is signed": standing(
                iso(40), iso(41), 3
            ),
            "may last at most 31 days": standing(
                "0001-01-02T00:00:00+00:00", "9999-12-30T00:00:00+00:00", 10_000
            ),
        }
        for why, body in refused.items():
            r = await api.approve(op, **body)
            assert r.status_code == 403, (why, r.text)
            assert why in r.json()["detail"]
        kept = await api.served.service.db.run(lambda s: s.scalars(select(ApprovalRow)).all())
        assert len(kept) == 1


def test_the_standing_approval_bounds_are_admin_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """``STEPAGENT_STANDING_MAX_DAYS`` and ``_RUNS`` set the bounds (31 and 100 unset)."""
    monkeypatch.delenv("STEPAGENT_STANDING_MAX_DAYS", raising=False)
    monkeypatch.delenv("STEPAGENT_STANDING_MAX_RUNS", raising=False)
    unset = load_settings()
    assert (unset.standing_max_days, unset.standing_max_runs) == (31.0, 100)
    monkeypatch.setenv("STEPAGENT_STANDING_MAX_DAYS", "7")
    monkeypatch.setenv("STEPAGENT_STANDING_MAX_RUNS", "20")
    assert (load_settings().standing_max_days, load_settings().standing_max_runs) == (7.0, 20)


@pytest.mark.asyncio
@pytest.mark.integration
async def test_an_approval_survives_a_restart_of_a_lockstep_service(
    tmp_path: Path, db_url: str
) -> None:
    """An approval signed before a restart (same data directory, the embedded simulation
    on a new random port) still starts a run; a limit changed in the plan file voids it."""
    config = config_dir(tmp_path)
    async with service(tmp_path, db_url, open_loop_plant(), config=config) as api:
        op = await api.user("op", Role.OPERATOR)
        assert (await api.approve(op)).status_code == 201
        named = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()["endpoint"]
        port = api.served.sim.endpoint if api.served.sim else ""
    async with service(tmp_path, db_url, open_loop_plant(), config=config) as api:
        op = await api.login("op", "op has a long password")
        assert api.served.sim is not None
        assert api.served.sim.endpoint != port  # a new port
        again = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()
        assert again["endpoint"] == named  # the plan names the plant, not the port
        started = await api.start(op)
        assert started.status_code == 202, started.text
        await api.stop(started.json()["id"], op)

        plan_file = config / "plans" / f"{PLAN}.yaml"
        data = yaml.safe_load(plan_file.read_text())
        data["mvs"][0]["high"] = data["mvs"][0]["high"] - 1.0
        plan_file.write_text(yaml.safe_dump(data))
        refused = await api.start(op)
        assert refused.status_code == 403, refused.text
        assert "another version of the plan file" in refused.json()["detail"]
