"""The catalogs every instance sharing the database can read: the runs (each a pointer to
its run directory, the audit record on disk) and the models fitted, per CV/MV pair,
newest first, with the change from the previous model of the same pair — what an MPC
engineer pulls, and how they see a model drift.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.plan import Plan
from agent.run.runner import RunOutcome
from agent.service.schema import ModelRow, RunRow, iso

__all__ = ["finish_run", "list_models", "list_runs", "model_dict", "new_run", "run_dict"]


def new_run(
    session: Session, run_id: str, *, instance: str, plan: str, trigger: str, by: str
) -> None:
    """A run asked for (before its directory exists)."""
    session.add(
        RunRow(
            id=run_id,
            instance=instance,
            plan=plan,
            trigger=trigger,
            requested_by=by,
            state="STARTING",
            reason="",
            created_at=datetime.now(UTC),
            returns=[],
            progress={},
        )
    )


def update_run(session: Session, run_id: str, **fields: Any) -> None:
    """Change some fields of a run's entry."""
    row = session.get(RunRow, run_id)
    if row is not None:
        for key, value in fields.items():
            setattr(row, key, value)


def conditions(plan: Plan) -> dict[str, str]:
    """The loops' modes a model was fitted under (the plan's required modes)."""
    return dict(plan.wanted_modes())


def finish_run(session: Session, run_id: str, outcome: RunOutcome, plan: Plan) -> None:
    """How a run ended, and the models it fitted, into the catalogs."""
    row = session.get(RunRow, run_id)
    if row is None:
        return
    row.state = outcome.state.value
    row.reason = outcome.reason
    row.cause = outcome.abort.cause.value if outcome.abort else None
    row.run_dir = str(outcome.run_dir.path)
    row.returns = [r.to_dict() for r in outcome.returns]
    row.ended_at = datetime.now(UTC)
    for m in (outcome.models or {}).get("models", []):
        session.add(
            ModelRow(
                run_id=run_id,
                instance=row.instance,
                pv=str(m["pv"]),
                mv=str(m["mv"]),
                type=str(m["type"]),
                gain=float(m["gain"]),
                deadtime_s=float(m["deadtime_s"]),
                lag_s=float(m.get("lag_s", math.nan)),
                grade=str(m.get("grade", "")),
                conditions=conditions(plan),
                doc=m,
                created_at=datetime.now(UTC),
            )
        )


def run_dict(row: RunRow) -> dict[str, Any]:
    """The API's view of a run."""
    return {
        "id": row.id,
        "instance": row.instance,
        "plan": row.plan,
        "trigger": row.trigger,
        "requested_by": row.requested_by,
        "state": row.state,
        "reason": row.reason,
        "cause": row.cause,
        "run_dir": row.run_dir,
        "created_at": iso(row.created_at),
        "ended_at": iso(row.ended_at),
        "returns": row.returns,
        "progress": row.progress,
    }


def list_runs(session: Session, limit: int = 100) -> list[dict[str, Any]]:
    """Every instance's runs, newest first."""
    rows = session.scalars(select(RunRow).order_by(RunRow.created_at.desc()).limit(limit))
    return [run_dict(r) for r in rows]


def model_dict(row: ModelRow, previous: ModelRow | None) -> dict[str, Any]:
    """A catalog entry: the models.json entry, where it came from, and its drift."""
    drift: dict[str, Any] | None = None
    if previous is not None:
        drift = {
            "previous_id": previous.id,
            "gain_ratio": row.gain / previous.gain if previous.gain else None,
            "deadtime_change_s": row.deadtime_s - previous.deadtime_s,
            "lag_change_s": row.lag_s - previous.lag_s,
        }
    return {
        **row.doc,
        "id": row.id,
        "run_id": row.run_id,
        "instance": row.instance,
        "conditions": row.conditions,
        "fitted_at": iso(row.created_at),
        "drift": drift,
    }


def list_models(
    session: Session, pv: str | None = None, mv: str | None = None, model_id: int | None = None
) -> list[dict[str, Any]]:
    """Models, newest first per pair, each with its drift from the one before it and the
    id of the plan its run tested (``plan``)."""
    query = select(ModelRow).order_by(ModelRow.pv, ModelRow.mv, ModelRow.id)
    if pv is not None:
        query = query.where(ModelRow.pv == pv)
    if mv is not None:
        query = query.where(ModelRow.mv == mv)
    out: list[dict[str, Any]] = []
    previous: dict[tuple[str, str], ModelRow] = {}
    plans = {r.id: r.plan for r in session.execute(select(RunRow.id, RunRow.plan))}
    for row in session.scalars(query):
        entry = {**model_dict(row, previous.get((row.pv, row.mv))), "plan": plans.get(row.run_id)}
        previous[(row.pv, row.mv)] = row
        if model_id is None or row.id == model_id:
            out.append(entry)
    out.sort(key=lambda e: e["id"], reverse=True)
    return out
