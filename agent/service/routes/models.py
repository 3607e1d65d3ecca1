"""``/api/v1/models``: the model catalog for MPC tools, filtered by PV, MV, instance,
conditions and each pair's current model; one model by its id; an engineer's approval of
a model for use, and its withdrawal (audited: who, when, which model superseded).
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, status
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from agent.service.catalog import list_models
from agent.service.inputs import Id
from agent.service.model_use import UseChange, approve_model, withdraw_model
from agent.service.monitoring import latest_verdicts
from agent.service.plans import titled
from agent.service.routes.deps import Engineer, Reader
from agent.service.service import Service

__all__ = ["add_model_routes", "conditions_of"]


def conditions_of(given: list[str]) -> dict[str, str]:
    """``["AIC-103=AUTO", ...]`` as ``{loop: mode}`` (422 naming the one that is not)."""
    out: dict[str, str] = {}
    for text in given:
        loop, sep, mode = text.partition("=")
        if not sep or not loop.strip() or not mode.strip():
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT,
                f"condition = {text!r}: not LOOP=MODE (e.g. AIC-103=AUTO)",
            )
        out[loop.strip()] = mode.strip()
    return out


def add_model_routes(api: APIRouter, service: Service) -> None:
    """Add the model routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (the catalog's database).
    """
    db = service.db

    @api.get("/models")
    async def models(
        _user: Reader,
        pv: str | None = None,
        mv: str | None = None,
        instance: str | None = None,
        condition: Annotated[list[str] | None, Query()] = None,
        current: bool = False,
    ) -> list[dict[str, Any]]:
        held = conditions_of(condition or [])

        def listed(s: Session) -> list[dict[str, Any]]:
            found = list_models(s, pv, mv, instance=instance, conditions=held, current=current)
            verdicts = latest_verdicts(s, [int(m["id"]) for m in found])
            return [{**m, "monitor": verdicts.get(int(m["id"]))} for m in found]

        return titled(await db.run(listed), service.plans.titles())

    async def one(model_id: int) -> dict[str, Any]:
        found = await db.run(lambda s: list_models(s, model_id=model_id))
        if not found:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no model {model_id}")
        return titled(found, service.plans.titles())[0]

    @api.get("/models/{model_id}")
    async def model(model_id: Id, _user: Reader) -> dict[str, Any]:
        return await one(model_id)

    async def change(
        request: Request,
        model_id: int,
        work: Callable[[Session, int, str, datetime], UseChange | None],
        by: str,
    ) -> dict[str, Any]:
        try:
            done = await db.run(lambda s: work(s, model_id, by, datetime.now(UTC)))
        except IntegrityError:  # another engineer's approval of the pair, committed first
            request.state.audit_detail = f"model {model_id}: the pair changed meanwhile"
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                f"model {model_id}: another model of its pair was approved at the same "
                "time; look again and approve the one to use",
            ) from None
        if done is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no model {model_id}")
        request.state.audit_detail = done.detail
        if done.refused is not None:
            raise HTTPException(status.HTTP_409_CONFLICT, done.detail)
        return await one(model_id)

    @api.post("/models/{model_id}/approve")
    async def approve(request: Request, model_id: Id, user: Engineer) -> dict[str, Any]:
        """Approve a model for use: its pair's current model (the previous one superseded)."""
        return await change(request, model_id, approve_model, user.name)

    @api.post("/models/{model_id}/withdraw")
    async def withdraw(request: Request, model_id: Id, user: Engineer) -> dict[str, Any]:
        """Withdraw a model's approval: its pair has no current model until another is."""
        return await change(request, model_id, withdraw_model, user.name)
