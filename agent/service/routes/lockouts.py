"""``/api/v1/lockouts``: an admin lists the sign-in limiter's lockouts and lifts one, of
a user or of an address.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Response, status

from agent.service.routes.deps import Admin
from agent.service.signin import SignIn

__all__ = ["add_lockout_routes"]


def add_lockout_routes(api: APIRouter, gate: SignIn) -> None:
    """Add the lockout routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    gate
        The sign-in gate whose limiter keeps the lockouts.
    """

    @api.get("/lockouts")
    async def lockouts(_user: Admin) -> list[dict[str, object]]:
        return [lock.to_dict() for lock in gate.limiter.lockouts()]

    @api.delete("/lockouts/users/{name}", status_code=204)
    async def lift_user(name: str, _user: Admin) -> Response:
        if not gate.limiter.lift("user", name):
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"user {name!r} is not locked out")
        return Response(status_code=204)

    @api.delete("/lockouts/addresses/{address}", status_code=204)
    async def lift_address(address: str, _user: Admin) -> Response:
        if not gate.limiter.lift("address", address):
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"address {address} is not locked out")
        return Response(status_code=204)
