"""``/api/v1/monitor``: model-quality monitoring — each model in use with its latest
verdict (``holds``, ``drifting`` with its figure, ``not excited``) and the re-tests
proposed; ``POST /api/v1/monitor/check`` judges every model in use on the window ending
now (an engineer's; the hourly job does the same by itself).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.service.model_use import approved_models, pair_text
from agent.service.monitoring import latest_verdicts, monitor_of
from agent.service.routes.deps import Engineer, Reader
from agent.service.schema import RetestRow, iso
from agent.service.service import Service

__all__ = ["add_monitor_routes"]


def add_monitor_routes(api: APIRouter, service: Service) -> None:
    """Add the monitoring routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service.
    """
    db = service.db

    def listed(session: Session) -> dict[str, Any]:
        rows = approved_models(session, service.instance).rows
        latest = latest_verdicts(session, [r.id for r in rows])
        models = [
            {
                "model_id": r.id,
                "pv": r.pv,
                "mv": r.mv,
                "pair": pair_text(r),
                **(latest.get(r.id) or {"verdict": "not judged", "figure": ""}),
            }
            for r in rows
        ]
        retests = [
            {
                "id": t.id,
                "plan": t.plan_id,
                "source_plan": t.source_plan,
                "model_ids": t.model_ids,
                "reason": t.reason,
                "proposed_at": iso(t.proposed_at),
            }
            for t in session.scalars(
                select(RetestRow)
                .where(RetestRow.instance == service.instance)
                .order_by(RetestRow.id)
            )
        ]
        return {"models": models, "retests": retests}

    @api.get("/monitor")
    async def monitored(_user: Reader) -> dict[str, Any]:
        """Each model in use with its latest verdict, and the re-tests proposed."""
        return await db.run(listed)

    @api.post("/monitor/check")
    async def check(request: Request, user: Engineer) -> dict[str, Any]:
        """Judge every model in use on the window ending now."""
        monitor = monitor_of(service.instance)
        if monitor is None:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "monitoring is not running")
        judged = await monitor.check(by=user.name)
        request.state.audit_detail = f"{len(judged)} model(s) judged"
        return await db.run(listed)
