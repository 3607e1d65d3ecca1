"""Model-quality monitoring in the service (issue 28): the models in use judged on the
routine history read over OPC UA from the simulated heater in lockstep, their verdicts in
the API and the catalog, the changes audited, and a re-test proposed for a drifting MV
that waits for an operator's approval."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
import yaml
from sqlalchemy import select

from agent.identify.models import ProcessModel
from agent.service.model_use import approve_model
from agent.service.schema import AuditRow, ModelRow
from agent.service.users import Role
from agent.sim.pid import Mode

from ..run.harness import open_loop_plant
from .catalog_seed import T0, Fitted, seed_run
from .harness import Api, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

TIC, OP, FEED = "TIC-101.PV", "TIC-101.OP", "FI-102.PV"
# The heater's fuel gain is 2 °C/% with AIC-103 in MAN, 1.6 with it in AUTO (as the plan
# has it): a model of 2 no longer holds for the plant as it runs.
STALE = ProcessModel("fopdt", 2.0, 267.0, 186.0)
FEED_MODEL = ProcessModel("fopdt", -0.5, 120.0, 240.0)


async def _approved(api: Api) -> tuple[int, int]:
    """The two models of TIC-101.PV in the catalog, approved for use; their ids."""

    def seed(session: Any) -> list[int]:
        ids = seed_run(session, "r1", [Fitted(TIC, OP, STALE), Fitted(TIC, FEED, FEED_MODEL)])
        for i in ids:
            row = session.get(ModelRow, i)
            row.doc = {**row.doc, "fit": {**row.doc["fit"], "noise_sd": 0.25}}
            approve_model(session, i, "eng", T0)
        return ids

    op_id, feed_id = await api.served.service.db.run(seed)
    return op_id, feed_id


async def _hour(api: Api, op: float | None) -> None:
    """An hour of plant time: TIC-101.OP moved to ``op`` two minutes in (in MAN)."""
    clock = api.served.service.clock
    plant = api.served.plant
    assert plant is not None
    await clock.sleep_until(clock.now() + _minutes(2))
    if op is not None:
        plant.write("TIC-101.OP", op)
    await clock.sleep_until(clock.now() + _minutes(58))


def _minutes(n: float) -> timedelta:
    return timedelta(minutes=n)


async def test_a_drifting_model_is_flagged_and_a_retest_proposed(
    tmp_path: Path, db_url: str
) -> None:
    """Four hours with an OP move each, judged hour by hour through the API: the stale
    fuel model (2 °C/%, the plant's 1.6) is ``drifting`` after the fourth, the third hour
    in a row to prefer a gain about 0.8-0.9 times its own (the first hour's one move
    leaves it 1.85 ±0.05, not apart from 2 beyond both models' errors: ``holds``); the
    feed's pair, never moved, ``not excited``; both in ``/monitor``, in the catalog's entries
    and in the model matrix's cells; the change audited; a re-test plan for TIC-101
    alone, its prior the model in use, offered as a plan and not started."""
    plant = open_loop_plant(1200.0)
    assert plant.value("AIC-103.MODE") == int(Mode.AUTO)
    async with service(tmp_path, db_url, plant) as api:
        eng = await api.user("eng", Role.ENGINEER)
        op_id, feed_id = await _approved(api)
        r = await api.http.post("/api/v1/monitor/check", headers=eng)
        assert r.status_code == 200, r.text
        seen = []
        for move in (54.0, 47.0, 53.0, 46.0):
            await _hour(api, move)
            r = await api.http.post("/api/v1/monitor/check", headers=eng)
            assert r.status_code == 200, r.text
            seen.append({m["model_id"]: m for m in r.json()["models"]})
        verdicts = [s[op_id]["verdict"] for s in seen]
        assert verdicts == ["holds", "holds", "holds", "drifting"], verdicts
        assert [s[op_id]["check"]["differs"] for s in seen] == [False, True, True, True]
        assert all(s[op_id]["check"]["excited"] for s in seen)
        figure = seen[-1][op_id]["figure"]
        ratio = float(figure.split(" times")[0].rsplit(" ", 1)[1])
        assert 0.7 < ratio < 0.9, figure
        assert all(s[feed_id]["verdict"] == "not excited" for s in seen)
        assert not seen[-1][feed_id]["check"]["excited"]

        body = r.json()
        [retest] = body["retests"]
        assert retest["model_ids"] == [op_id]
        assert "waiting for an operator's approval" in retest["reason"]
        plans = await api.http.get("/api/v1/plans", headers=eng)
        offered = {p["id"]: p for p in plans.json()}
        assert offered[retest["plan"]]["valid"] is True
        path = Path(api.served.service.plans.directory) / f"{retest['plan']}.yaml"
        doc = yaml.safe_load(path.read_text())
        assert [m["tag"] for m in doc["mvs"]] == ["TIC-101"]
        assert doc["mvs"][0]["prior"]["gain"] == 2.0
        runs = await api.http.get("/api/v1/runs", headers=eng)
        assert runs.json() == [] or all(x.get("plan") != retest["plan"] for x in runs.json())

        catalog = await api.http.get("/api/v1/models", params={"current": "true"}, headers=eng)
        by_id = {m["id"]: m for m in catalog.json()}
        assert by_id[op_id]["monitor"]["verdict"] == "drifting"
        assert by_id[feed_id]["monitor"]["verdict"] == "not excited"
        matrix = await api.http.get("/api/v1/matrix", params={"instance": "unit-a"}, headers=eng)
        assert matrix.status_code == 200, matrix.text
        cells = {c["model_id"]: c for c in matrix.json()["cells"]}
        assert cells[op_id]["monitor"]["verdict"] == "drifting"

        await api.served.service.audit.flush()
        rows = await api.served.service.db.run(
            lambda s: [(a.action, a.detail) for a in s.scalars(select(AuditRow))]
        )
        changes = [d for a, d in rows if a == f"model {op_id} verdict"]
        assert len(changes) == 2
        assert "not excited -> holds" in changes[0]
        assert "holds -> drifting" in changes[1]
        assert any(a.startswith("re-test proposed") for a, _ in rows)
        again = await api.http.post("/api/v1/monitor/check", headers=eng)  # no new rows
        assert len(again.json()["retests"]) == 1
