"""Models approved for use, over HTTP on SQLite and PostgreSQL: an engineer approves a
model (audited: who, when, what it superseded), one current model per pair (PV, input,
instance, conditions), withdrawal; other roles refused, an unknown model 404; the model
matrix of a run and of the approved models, each cell zeroed by the export's rules."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import select

from agent.identify.models import ProcessModel
from agent.service.schema import AuditRow
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .catalog_seed import HEATER, Fitted, seed_run
from .harness import Api, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

TIC, OP, O2 = "TIC-101.PV", "TIC-101.OP", "AIC-103.PV"
FOPDT = ProcessModel("fopdt", 2.0, 60.0, 90.0)
NEWER = ProcessModel("fopdt", 2.1, 60.0, 95.0)
O2_D = ProcessModel("fopdt", -0.05, 30.0, 400.0)


async def _seeded(api: Api) -> tuple[int, int, int, int]:
    """Run r1 (TIC and a grade-D O2 model), run r2 (TIC again, and TIC with AIC-103 in
    MAN: another pair): the ids (tic1, o2, tic2, tic_man)."""

    def seed(session: Any) -> list[int]:
        first = seed_run(session, "r1", [Fitted(TIC, OP, FOPDT), Fitted(O2, OP, O2_D, "D")])
        man = {**HEATER, "AIC-103": "MAN"}
        second = seed_run(
            session, "r2", [Fitted(TIC, OP, NEWER), Fitted(TIC, OP, NEWER, conditions=man)], hour=1
        )
        return first + second

    tic1, o2, tic2, tic_man = await api.served.service.db.run(seed)
    return tic1, o2, tic2, tic_man


async def _current(api: Api, who: dict[str, str]) -> list[int]:
    r = await api.http.get("/api/v1/models", params={"current": "true"}, headers=who)
    assert r.status_code == 200, r.text
    return sorted(m["id"] for m in r.json())


async def _post(api: Api, who: dict[str, str], model: int, what: str) -> httpx.Response:
    return await api.http.post(f"/api/v1/models/{model}/{what}", headers=who)


async def test_an_engineer_approves_one_current_model_per_pair(tmp_path: Path, db_url: str) -> None:
    """Approving a model makes it its pair's current one (who and when in its JSON) and
    supersedes the previous one; a model of other conditions is a pair of its own; an
    operator is refused 403, an unknown model 404, approving the current one again or
    withdrawing twice 409; each approval is in the audit log with what it superseded."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        eng = await api.user("eng", Role.ENGINEER)
        op = await api.user("op", Role.OPERATOR)
        tic1, _o2, tic2, tic_man = await _seeded(api)
        assert (await _post(api, op, tic1, "approve")).status_code == 403
        assert (await _post(api, eng, 999, "approve")).status_code == 404
        assert await _current(api, op) == []

        r = await _post(api, eng, tic1, "approve")
        assert r.status_code == 200, r.text
        got = r.json()
        assert (got["approved"], got["current"], got["approved_by"]) == (True, True, "eng")
        assert got["approved_at"].endswith("+00:00")
        assert await _current(api, op) == [tic1]

        assert (await _post(api, eng, tic2, "approve")).status_code == 200
        assert await _current(api, op) == [tic2]  # the newer supersedes the first
        first = (await api.http.get(f"/api/v1/models/{tic1}", headers=op)).json()
        assert (first["approved"], first["current"]) == (True, False)
        assert (await _post(api, eng, tic_man, "approve")).status_code == 200
        assert await _current(api, op) == sorted([tic2, tic_man])  # AIC-103 MAN: its own pair
        again = await _post(api, eng, tic2, "approve")
        assert again.status_code == 409
        assert "already the current model" in again.json()["detail"]

        r = await _post(api, eng, tic2, "withdraw")
        assert r.status_code == 200, r.text
        assert (r.json()["current"], r.json()["approved"], r.json()["withdrawn_by"]) == (
            False,
            False,
            "eng",
        )
        assert await _current(api, op) == [tic_man]
        assert (await _post(api, eng, tic2, "withdraw")).status_code == 409
        assert (await _post(api, op, tic_man, "withdraw")).status_code == 403

        await api.served.service.audit.flush()
        rows = await api.served.service.db.run(
            lambda s: [
                (r.user, r.status, r.detail)
                for r in s.scalars(
                    select(AuditRow).where(AuditRow.action == f"POST /api/v1/models/{tic2}/approve")
                )
            ]
        )
    assert rows[0][:2] == ("eng", 200)
    assert f"model {tic2} ({TIC}/{OP} on unit-a" in rows[0][2]
    assert rows[0][2].endswith(f"supersedes model {tic1}")
    assert rows[1][:2] == ("eng", 409)


async def test_the_matrix_of_a_run_and_of_the_approved_models(tmp_path: Path, db_url: str) -> None:
    """A run's matrix: per cell the exported curve at the matrix's interval with its band,
    gain and units, deadtime, grade, its model and run; the grade-D cell zeroed (all
    zeros, gain 0, the fitted gain kept, why said). The instance's matrix has only the
    approved models and names the pairs left out."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        eng = await api.user("eng", Role.ENGINEER)
        tic1, o2, _tic2, _man = await _seeded(api)
        r = await api.http.get("/api/v1/matrix", params={"run": "r1"}, headers=eng)
        assert r.status_code == 200, r.text
        m = r.json()
        assert [c["tag"] for c in m["cvs"]] == [TIC, O2]
        assert m["independents"] == [{"tag": OP, "role": "mv", "units": "%"}]
        assert m["interval_s"] == 6.0
        used, zeroed = m["cells"]
        assert (used["model_id"], used["run_id"], used["include"], used["grade"]) == (
            tic1,
            "r1",
            True,
            "A",
        )
        assert (used["gain"], used["gain_units"], used["deadtime_s"]) == (2.0, "degC/%", 60.0)
        n = m["n_coefficients"]
        assert len(used["response"]) == len(used["low"]) == len(used["high"]) == n
        assert used["response"][-1] == 2.0  # held at the gain, as exported
        assert used["response"][9] == 0.0  # inside the 60 s deadtime
        mid = n // 4
        assert used["low"][mid] < used["response"][mid] < used["high"][mid]
        assert (zeroed["model_id"], zeroed["include"], zeroed["reason"]) == (o2, False, "grade D")
        assert (zeroed["gain"], zeroed["fitted_gain"], zeroed["low"]) == (0.0, -0.05, None)
        assert set(zeroed["response"]) == {0.0}

        none = await api.http.get("/api/v1/matrix", params={"instance": "unit-a"}, headers=eng)
        assert none.status_code == 404
        assert (await _post(api, eng, tic1, "approve")).status_code == 200
        r = await api.http.get("/api/v1/matrix", params={"instance": "unit-a"}, headers=eng)
        assert r.status_code == 200, r.text
        m = r.json()
        assert [(c["cv"], c["model_id"]) for c in m["cells"]] == [(TIC, tic1)]
        assert any(
            line.startswith(f"{O2}/{OP}: no current approved model") for line in m["left_out"]
        )
        bad = await api.http.get("/api/v1/matrix", headers=eng)
        assert bad.status_code == 422
        unknown = await api.http.get("/api/v1/matrix", params={"run": "nope"}, headers=eng)
        assert unknown.status_code == 404
