"""``GET /api/v1/audit``: the audit log of this instance for its engineers and admins —
who did what, when, with what answer and the detail — newest first, filtered by run and
paged by row id (``before``).

A run's rows are those whose action or detail names its id: its start (the detail names
the run it started: a manual start's, or the scheduler's ``fire of schedule N``), its
STOP (the path names it), the service's own stop of it.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from agent.service.inputs import INT64_MAX
from agent.service.routes.deps import Engineer
from agent.service.schema import AuditRow, iso
from agent.service.service import Service

__all__ = ["MAX_ROWS", "add_audit_routes", "audit_rows"]

MAX_ROWS = 500  # rows one answer may hold

RunId = Annotated[
    str | None,
    Query(pattern=r"^[0-9A-Za-z_-]{1,64}$", description="a run's id: only the rows naming it"),
]
Limit = Annotated[int, Query(ge=1, le=MAX_ROWS, description="rows at most")]
Before = Annotated[
    int | None, Query(ge=1, le=INT64_MAX, description="only rows of a lower id (the next page)")
]


def audit_rows(
    session: Session, instance: str, *, run: str | None, limit: int, before: int | None
) -> list[dict[str, Any]]:
    """The audit rows of ``instance``, newest first: at most ``limit``, of an id below
    ``before`` when given, and only those naming run ``run`` when given."""
    query = select(AuditRow).where(AuditRow.instance == instance)
    if run is not None:
        query = query.where(
            or_(
                AuditRow.action.contains(run, autoescape=True),
                AuditRow.detail.contains(run, autoescape=True),
            )
        )
    if before is not None:
        query = query.where(AuditRow.id < before)
    rows = session.scalars(query.order_by(AuditRow.id.desc()).limit(limit))
    return [
        {
            "id": r.id,
            "at": iso(r.at),
            "user": r.user,
            "action": r.action,
            "status": r.status,
            "detail": r.detail,
        }
        for r in rows
    ]


def add_audit_routes(api: APIRouter, service: Service) -> None:
    """Add the audit route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its instance, its database).
    """

    @api.get("/audit")
    async def audit(
        _user: Engineer, run: RunId = None, limit: Limit = 100, before: Before = None
    ) -> list[dict[str, Any]]:
        return await service.db.run(
            lambda s: audit_rows(s, service.instance, run=run, limit=limit, before=before)
        )
