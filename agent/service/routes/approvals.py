"""``POST /api/v1/plans/{id}/approvals``: an operator approves a plan, for a manual
trigger or standing for schedules, signed with their own password entered again (checked
through the sign-in gate, as a sign-in: the signature is no second oracle).

``GET /api/v1/plans/{id}/approvals/standing``: the plan's standing approvals a schedule
may still use (of its file as it is now, not expired, runs left), for the schedule form.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.service.approvals import approval_dict, grant, runs_left
from agent.service.routes.deps import Engineer, Operator, client_address
from agent.service.schema import ApprovalRow, as_utc
from agent.service.service import Service
from agent.service.signin import SignIn
from agent.service.users import User, authenticate

__all__ = ["ApprovalRequest", "add_approval_routes"]


class ApprovalRequest(BaseModel):
    """An approval: for a manual trigger (``valid_for_h``), or standing for schedules."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    password: SecretStr = Field(
        description="the approver's own password, entered again: the electronic signature"
    )
    valid_for_h: float | None = Field(default=None, gt=0.0, le=168.0)
    scheduled: bool = False
    valid_from: datetime | None = Field(default=None, alias="from")
    until: datetime | None = None
    max_runs: int = Field(default=1, ge=1, le=10_000)

    @model_validator(mode="after")
    def _shape(self) -> ApprovalRequest:
        if self.scheduled:
            if self.valid_from is None or self.until is None:
                raise ValueError("a standing approval needs 'from' and 'until'")
            if self.valid_from.tzinfo is None or self.until.tzinfo is None:
                raise ValueError("give 'from' and 'until' with their time zone")
        elif self.valid_for_h is None:
            raise ValueError("give valid_for_h (hours) for a manual trigger")
        return self


def add_approval_routes(api: APIRouter, service: Service, gate: SignIn) -> None:
    """Add the approval route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its plans, clock, keys, approval limits and database).
    gate
        The sign-in gate the signature is checked through.
    """
    db = service.db

    @api.get("/plans/{plan_id}/approvals/standing")
    async def standing(plan_id: str, _user: Engineer) -> list[dict[str, Any]]:
        entry = service.plans.get(plan_id)  # 404 for a plan not offered here
        now = service.clock.now()

        def usable(session: Session) -> list[dict[str, Any]]:
            rows = session.scalars(
                select(ApprovalRow)
                .where(
                    ApprovalRow.plan == plan_id,
                    ApprovalRow.instance == service.instance,
                    ApprovalRow.kind == "standing",
                )
                .order_by(ApprovalRow.id.desc())
            )
            out = []
            for row in rows:
                got = approval_dict(row)
                left = runs_left(row, service.parts.keys)
                if got["plan_file_sha256"] != entry.file_sha256 or left <= 0:
                    continue  # of the file as it was, or spent
                if as_utc(row.valid_until) <= now:
                    continue  # expired
                out.append({**got, "runs_left": left})
            return out

        return await db.run(usable)

    @api.post("/plans/{plan_id}/approvals", status_code=201)
    async def approve(
        request: Request, plan_id: str, body: ApprovalRequest, user: Operator
    ) -> dict[str, Any]:
        entry = service.plans.get(plan_id)
        now = service.clock.now()

        def signature() -> User | None:  # in the password pool's thread, as a sign-in
            with db.session() as session:
                return authenticate(session, user.name, body.password.get_secret_value())

        signer = await gate.attempt(user.name, client_address(request), signature)
        if signer is None or signer.id != user.id:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                f"the password is not {user.name}'s: the approval was not signed",
            )

        if body.scheduled:
            assert body.valid_from is not None  # validated
            assert body.until is not None
            start, until, runs = body.valid_from, body.until, body.max_runs
        else:
            assert body.valid_for_h is not None  # validated
            start, until, runs = now, now + timedelta(hours=body.valid_for_h), 1

        def sign(session: Session) -> dict[str, Any]:
            row = grant(
                session,
                entry,
                user.name,
                service.parts.keys,
                instance=service.instance,
                now=now,
                valid_from=start,
                valid_until=until,
                max_runs=runs,
                standing=body.scheduled,
                limits=service.parts.approval_limits,
            )
            return approval_dict(row)

        got = await db.run(sign)
        request.state.audit_detail = (
            f"approval {got['id']} ({got['kind']}) of {plan_id} signed by {user.name}, "
            f"valid {got['from']} until {got['until']}, {got['max_runs']} run(s)"
        )
        return got
