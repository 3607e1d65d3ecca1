"""``/api/v1/schedules``: the schedules of this instance, each with when it fires next;
an engineer adds one (for a plan offered here) or removes one.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Response, status
from sqlalchemy import select

from agent.service.inputs import Id
from agent.service.plans import titled
from agent.service.routes.deps import Engineer, Reader
from agent.service.schema import ScheduleRow, iso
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
                _schedule_dict(r, service)
                for r in s.scalars(
                    select(ScheduleRow).where(ScheduleRow.instance == service.instance)
                )
            ]
        )
        return titled(listed, service.plans.titles())

    @api.post("/schedules", status_code=201)
    async def add_schedule(body: ScheduleSpec, user: Engineer) -> dict[str, Any]:
        service.plans.get(body.plan)  # 404 for a plan not offered here
        return await service.add_schedule(body, user.name)

    @api.delete("/schedules/{schedule_id}", status_code=204)
    async def remove_schedule(schedule_id: Id, _user: Engineer) -> Response:
        if not await service.remove_schedule(schedule_id):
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
        "next_fire_at": service.next_fire(row.id),
        "disabled_reason": row.disabled_reason,
    }
