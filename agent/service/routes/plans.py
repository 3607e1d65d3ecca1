"""``/api/v1/plans``: the plans offered here, each with its envelope in plain words, its
last pre-test check and its latest approvals; ``POST …/check`` runs the gate now.

Each MV and CV carries its engineering ``units`` as the DCS publishes them, from the
tag metadata the last check of any plan read (``None`` until a check has read them):
units are static facts of a tag, so they are remembered, not read again on every
listing (a listing opens no session with the DCS).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter, Request
from sqlalchemy import select

from agent.service.approvals import approval_dict
from agent.service.plans import PlanEntry
from agent.service.routes.deps import Gatekeeper, Reader
from agent.service.schema import ApprovalRow
from agent.service.service import Service

__all__ = ["add_plan_routes"]


def _plan_dict(entry: PlanEntry, units: dict[str, str]) -> dict[str, Any]:
    """A plan's envelope in plain words, for people and MPC engineers alike (``units``:
    the engineering units of the tags known so far)."""
    if entry.plan is None:
        return {"id": entry.id, "valid": False, "error": entry.error}
    plan = entry.plan
    return {
        "id": entry.id,
        "valid": True,
        "name": plan.name,
        "description": plan.description,
        "file_sha256": entry.file_sha256,
        "endpoint": plan.server.endpoint,
        "mvs": [
            {
                "node": mv.node,
                "units": units.get(mv.node),
                "mode": mv.mode,
                "low": mv.low,
                "high": mv.high,
                "max_move": mv.max_move,
                "signal": mv.signal.kind,
                "amplitude": mv.signal.amplitude,
            }
            for mv in plan.mvs
        ],
        "cvs": [
            {
                "tag": c.tag,
                "units": units.get(c.tag),
                "low": c.low,
                "high": c.high,
                "soft_low": c.soft_low,
                "soft_high": c.soft_high,
            }
            for c in plan.cvs
        ],
        "scan_s": plan.scan_s,
        "max_duration_s": plan.max_duration_s,
        # when it may end early (or go on past its planned end, up to its max_duration_s)
        "stop_when": plan.stop_when.model_dump() if plan.stop_when is not None else None,
    }


def add_plan_routes(api: APIRouter, service: Service) -> None:
    """Add the plan routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its plans, their last checks, the approvals' database).
    """
    db = service.db
    units: dict[str, str] = {}  # tag -> its engineering units, as the last check read them

    def aged(report: dict[str, Any] | None) -> dict[str, Any] | None:
        """A last gate report with its age on the plant's clock, s (the page's clock may
        not be the plant's)."""
        if report is None:
            return None
        at = datetime.fromisoformat(report["checked_at"])
        return {**report, "age_s": (service.clock.now() - at).total_seconds()}

    @api.get("/plans")
    async def get_plans(_user: Reader) -> list[dict[str, Any]]:
        return [
            {**_plan_dict(e, units), "last_check": aged(service.last_checks.get(e.id))}
            for e in service.plans.all()
        ]

    @api.get("/plans/{plan_id}")
    async def get_plan(plan_id: str, _user: Reader) -> dict[str, Any]:
        entry = service.plans.get(plan_id)
        approvals = await db.run(
            lambda s: [
                approval_dict(r)
                for r in s.scalars(
                    select(ApprovalRow)
                    .where(ApprovalRow.plan == plan_id, ApprovalRow.instance == service.instance)
                    .order_by(ApprovalRow.id.desc())
                    .limit(20)
                )
            ]
        )
        return {**_plan_dict(entry, units), "approvals": approvals}

    @api.post("/plans/{plan_id}/check")
    async def check(request: Request, plan_id: str, user: Gatekeeper) -> dict[str, Any]:
        request.state.audit_detail = f"check of {plan_id} by {user.name}"
        report = await service.check(plan_id)
        units.update(report.get("units") or {})
        request.state.audit_detail = f"check of {plan_id} by {user.name}: {report['verdict']}"
        return report
