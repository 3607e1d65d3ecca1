"""The catalogs every instance sharing the database can read: the runs (each a pointer to
its run directory, the audit record on disk) and the models fitted, per CV/MV pair,
newest first, with the change from the previous model of the same pair — what an MPC
engineer pulls, and how they see a model drift.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.plan import Plan
from agent.run.runner import RunOutcome
from agent.service.loop_compare import open_loop_checks
from agent.service.model_use import use_fields
from agent.service.schema import ModelRow, RunRow, iso

__all__ = [
    "catalog_entries",
    "finish_run",
    "list_models",
    "list_runs",
    "model_dict",
    "new_run",
    "run_dict",
    "unlike",
]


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


def conditions(model: Mapping[str, Any], plan: Plan) -> dict[str, str]:
    """What a model holds for, as the catalog compares and filters it: the modes of the
    loops it depends on (not its MV's own loop, whose mode is the model's ``test``) and
    the tuning read of those kept in AUTO or CAS (``"AIC-103.KC": "0.5"``). A model of
    a run made before models said so: the plan's modes."""
    held = model.get("conditions")
    if held is None:
        return dict(plan.wanted_modes())
    out = {str(loop): str(mode) for loop, mode in held.items()}
    for loop, params in (model.get("tuning") or {}).items():
        for p, v in params.items() if isinstance(params, Mapping) else ():
            if isinstance(v, int | float):
                out[f"{loop}.{p}"] = f"{v:g}"
    return out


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
                conditions=conditions(m, plan),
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


def unlike(row: ModelRow, other: ModelRow) -> list[str]:
    """What makes ``row`` unlike ``other``, an earlier model of its pair, in words: its
    instance, its structure, or the modes of the loops it holds for (empty: alike, so
    the one's drift from the other means the process changed)."""
    out: list[str] = []
    if row.instance != other.instance:
        out.append(f"instance {other.instance} -> {row.instance}")
    if row.type != other.type:
        out.append(f"structure {other.type} -> {row.type}")
    now, then = row.conditions or {}, other.conditions or {}
    changed = sorted(k for k in set(now) | set(then) if now.get(k) != then.get(k))
    if changed:
        shown = ", ".join(f"{k} {then.get(k, '-')} -> {now.get(k, '-')}" for k in changed)
        out.append(f"conditions {shown}")
    return out


def model_dict(
    row: ModelRow, alike: ModelRow | None, previous: ModelRow | None = None
) -> dict[str, Any]:
    """A catalog entry: the models.json entry, where it came from, and its drift.

    Parameters
    ----------
    row
        The model.
    alike
        The newest earlier model of its pair with the same instance, structure and
        conditions: the one its drift is from (``None``: no drift to say).
    previous
        The newest earlier model of its pair whatever it is: when it is unlike ``row``,
        the entry says what differs (``unlike_previous``), so a change of conditions is
        not read as the process drifting.
    """
    drift: dict[str, Any] | None = None
    if alike is not None:
        drift = {
            "previous_id": alike.id,
            "gain_ratio": row.gain / alike.gain if alike.gain else None,
            "deadtime_change_s": row.deadtime_s - alike.deadtime_s,
            "lag_change_s": row.lag_s - alike.lag_s,
        }
    differs = unlike(row, previous) if previous is not None else []
    return {
        **row.doc,
        "id": row.id,
        "run_id": row.run_id,
        "instance": row.instance,
        "conditions": row.conditions,
        "fitted_at": iso(row.created_at),
        **use_fields(row),
        "drift": drift,
        "unlike_previous": (
            {"previous_id": previous.id, "differs": differs}
            if previous is not None and differs
            else None
        ),
    }


def catalog_entries(
    rows: Iterable[ModelRow],
    *,
    instance: str | None = None,
    conditions: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Catalog entries of ``rows`` (oldest first within each pair), newest first: each
    one's drift from the newest earlier model alike it (:func:`unlike`), and those of
    ``instance`` whose conditions include ``conditions`` kept."""
    out: list[dict[str, Any]] = []
    earlier: dict[tuple[str, str], list[ModelRow]] = {}
    for row in rows:
        before = earlier.setdefault((row.pv, row.mv), [])
        alike = next((r for r in reversed(before) if not unlike(row, r)), None)
        entry = model_dict(row, alike, before[-1] if before else None)
        before.append(row)
        if instance is not None and row.instance != instance:
            continue
        held = row.conditions or {}
        if any(held.get(k) != v for k, v in (conditions or {}).items()):
            continue
        out.append(entry)
    out.sort(key=lambda e: e["id"], reverse=True)
    return out


def list_models(
    session: Session,
    pv: str | None = None,
    mv: str | None = None,
    model_id: int | None = None,
    *,
    instance: str | None = None,
    conditions: Mapping[str, str] | None = None,
    current: bool = False,
) -> list[dict[str, Any]]:
    """Models, newest first per pair, each with its drift from the newest earlier one
    alike it (same instance, structure and conditions), the id of the plan its run
    tested (``plan``) and, closed-loop, whether its intervals miss the open-loop model
    of its pair (``open_loop``); narrowed to one model, a pair, an instance, conditions
    (``{loop: mode}``) or each pair's current model (``current``) when given."""
    query = select(ModelRow).order_by(ModelRow.pv, ModelRow.mv, ModelRow.id)
    if pv is not None:
        query = query.where(ModelRow.pv == pv)
    if mv is not None:
        query = query.where(ModelRow.mv == mv)
    plans = {r.id: r.plan for r in session.execute(select(RunRow.id, RunRow.plan))}
    rows = list(session.scalars(query))
    entries = catalog_entries(rows, instance=instance, conditions=conditions)
    against = open_loop_checks(rows)
    return [
        {**e, "plan": plans.get(e["run_id"]), "open_loop": against.get(e["id"])}
        for e in entries
        if (model_id is None or e["id"] == model_id) and (e["current"] or not current)
    ]
