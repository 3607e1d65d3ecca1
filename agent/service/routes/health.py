"""``GET /api/v1/health``: the whole report for the signed-in, only its ``status`` for
anyone else; answered from memory (:mod:`agent.service.health`), no session, no query.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request

from agent.service.routes.deps import bearer, user_of
from agent.service.service import Service

__all__ = ["Health", "add_health_routes"]

Health = Callable[[], Awaitable[dict[str, Any]]]


def add_health_routes(api: APIRouter, service: Service, health: Health) -> None:
    """Add the health route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (whose database says who a token's user is).
    health
        Says how the database, the scheduler and the DCS are.
    """

    @api.get("/health")
    async def get_health(
        request: Request, token: Annotated[str | None, Depends(bearer)]
    ) -> dict[str, Any]:
        report = await health()  # from memory: no session, no query (agent.service.health)
        if token is None or await user_of(service, token) is None:
            return {"status": report["status"]}  # the rest is for the signed-in
        return report
