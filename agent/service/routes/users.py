"""The API's routes for identity: signing out, and the users an admin keeps.

``POST /api/v1/token/revoke`` signs the caller out (the token is refused from then on).
An admin lists, adds and removes users, changes a role and sets a password under
``/api/v1/users``; each such action is audited (with what changed, never a password).
A removed user's tokens, and every token of a user given a new password, are refused
at once; a changed role counts from the user's next request.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field, SecretStr
from sqlalchemy.orm import Session

from agent.service.routes.deps import ADMIN, bearer, current_user, role
from agent.service.users import (
    LastAdminError,
    Role,
    UnknownUserError,
    User,
    add_user,
    list_users,
    remove_user,
    revoke_token,
    set_password,
    set_role,
)

__all__ = ["add_user_routes"]


class NewUser(BaseModel):
    """A user to add."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=80)
    role: Role
    password: SecretStr


class RoleChange(BaseModel):
    """A user's new role."""

    model_config = ConfigDict(extra="forbid")

    role: Role


class PasswordChange(BaseModel):
    """A user's new password."""

    model_config = ConfigDict(extra="forbid")

    password: SecretStr


def add_user_routes(api: APIRouter) -> None:
    """Add the identity routes to ``api`` (the API's router, under its prefix): signing
    out needs a signed-in user (401 without one), the users' routes an admin (403
    otherwise)."""
    admins = [Depends(role(ADMIN))]

    async def db_run(request: Request, work: Callable[[Session], Any]) -> Any:
        try:
            return await request.app.state.service.db.run(work)
        except UnknownUserError as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no user {exc.value!r}") from None
        except LastAdminError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None

    @api.post("/token/revoke", status_code=204, dependencies=[Depends(current_user)])
    async def sign_out(request: Request, token: Annotated[str | None, Depends(bearer)]) -> Response:
        assert token is not None  # current_user refused a request without one
        await db_run(request, lambda s: revoke_token(s, token))
        request.app.state.seen.forget(token)
        return Response(status_code=204)

    @api.get("/users", dependencies=admins)
    async def users(request: Request) -> list[dict[str, object]]:
        entries = await db_run(request, list_users)
        return [e.to_dict() for e in entries]

    @api.post("/users", status_code=201, dependencies=admins)
    async def add(request: Request, body: NewUser) -> dict[str, str]:
        added: User = await db_run(
            request, lambda s: add_user(s, body.name, body.role, body.password.get_secret_value())
        )
        request.state.audit_detail = f"added {added.name!r} as {added.role.value}"
        return {"name": added.name, "role": added.role.value}

    @api.delete("/users/{name}", status_code=204, dependencies=admins)
    async def remove(request: Request, name: str) -> Response:
        await db_run(request, lambda s: remove_user(s, name))
        request.app.state.seen.forget_user(name)
        request.state.audit_detail = f"removed {name!r}"
        return Response(status_code=204)

    @api.put("/users/{name}/role", dependencies=admins)
    async def change_role(request: Request, name: str, body: RoleChange) -> dict[str, str]:
        changed: User = await db_run(request, lambda s: set_role(s, name, body.role))
        request.app.state.seen.forget_user(name)
        request.state.audit_detail = f"{changed.name!r} is now {changed.role.value}"
        return {"name": changed.name, "role": changed.role.value}

    @api.put("/users/{name}/password", status_code=204, dependencies=admins)
    async def change_password(request: Request, name: str, body: PasswordChange) -> Response:
        await db_run(request, lambda s: set_password(s, name, body.password.get_secret_value()))
        request.app.state.seen.forget_user(name)
        request.state.audit_detail = f"new password for {name!r}, signed out everywhere"
        return Response(status_code=204)
