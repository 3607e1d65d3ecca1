"""``/api/v1/schedules``: the schedules of this instance, each with when it fires next
and its last result (``last_run``: the id and state of the last run it started); an
engineer adds one (for a plan offered here) or removes one.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.service.inputs import Id
from agent.service.plans import titled
from agent.service.routes.deps import Engineer, Reader
from agent.service.schema import RunRow, ScheduleRow, iso
from agent.service.service import Service
from agent.service.windows import ScheduleSpec

__all__ = ["add_schedule_routes"]


def add_schedule_routes(api: APIRouter, service: Service) -> None:
    """Add the schedule routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its plans, its scheduler's next fires, its database).
    """
    db = service.db

    @api.get("/schedules")
    async def schedules(_user: Reader) -> list[dict[str, Any]]:
        listed = await db.run(
            lambda s: [
                {**_schedule_dict(r, service), "last_run": _last_run(s, r)}
                for r in s.scalars(
                    select(ScheduleRow).where(ScheduleRow.instance == service.instance)
                )
            ]
        )
        return titled(listed, service.plans.titles())

    @api.post("/schedules", status_code=201)
    async def add_schedule(request: Request, body: ScheduleSpec, user: Engineer) -> dict[str, Any]:
        request.state.audit_detail = f"schedule of {body.plan} under approval {body.approval_id}"
        service.plans.get(body.plan)  # 404 for a plan not offered here
        got = await service.schedules.add(body, user.name)
        request.state.audit_detail = (
            f"schedule {got.get('id')} of {body.plan} under approval {body.approval_id} "
            f"added by {user.name}"
        )
        return got

    @api.delete("/schedules/{schedule_id}", status_code=204)
    async def remove_schedule(request: Request, schedule_id: Id, user: Engineer) -> Response:
        request.state.audit_detail = f"schedule {schedule_id} removed by {user.name}"
        if not await service.schedules.remove(schedule_id):
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no schedule {schedule_id}")
        return Response(status_code=204)


def _schedule_dict(row: ScheduleRow, service: Service) -> dict[str, Any]:
    # A disabled row's spec may be anything its writer stored: shown as it is.
    spec = row.spec if isinstance(row.spec, dict) else {"spec": row.spec}
    return {
        **spec,
        "id": row.id,
        "plan": row.plan,
        "created_by": row.created_by,
        "last_fire_at": iso(row.last_fire_at),
        "last_result": row.last_result,
        "next_fire_at": service.schedules.next_fire(row.id),
        "disabled_reason": row.disabled_reason,
    }


def _last_run(session: Session, row: ScheduleRow) -> dict[str, Any] | None:
    """The last run schedule ``row`` started: its id, state and when (``None``: none yet)."""
    run = session.scalars(
        select(RunRow)
        .where(RunRow.instance == row.instance, RunRow.trigger == f"schedule {row.id}")
        .order_by(RunRow.created_at.desc())
        .limit(1)
    ).first()
    if run is None:
        return None
    return {"id": run.id, "state": run.state, "created_at": iso(run.created_at)}
