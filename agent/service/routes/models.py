"""``/api/v1/models``: the model catalog for MPC tools, filtered by PV and MV, and one
model by its id.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, status

from agent.service.catalog import list_models
from agent.service.inputs import Id
from agent.service.plans import titled
from agent.service.routes.deps import Reader
from agent.service.service import Service

__all__ = ["add_model_routes"]


def _conditions(given: list[str]) -> dict[str, str]:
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
    ) -> list[dict[str, Any]]:
        held = _conditions(condition or [])
        models = await db.run(lambda s: list_models(s, pv, mv, instance=instance, conditions=held))
        return titled(models, service.plans.titles())

    @api.get("/models/{model_id}")
    async def model(model_id: Id, _user: Reader) -> dict[str, Any]:
        found = await db.run(lambda s: list_models(s, model_id=model_id))
        if not found:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no model {model_id}")
        return titled(found, service.plans.titles())[0]
