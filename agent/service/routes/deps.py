"""Who sends a request: its bearer token's user, from the database on every request, and
the role a route needs (401 without a valid token, 403 with the wrong role).

Shared by every route module, as ``app/api/deps.py`` is in FastAPI's full-stack template.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer

from agent.service.service import Service
from agent.service.users import Role, User, user_for_token

__all__ = [
    "ADMIN",
    "ENGINEER",
    "GATE",
    "OPERATE",
    "READ",
    "Admin",
    "Engineer",
    "Gatekeeper",
    "Operator",
    "Reader",
    "bearer",
    "client_address",
    "current_user",
    "role",
    "user_of",
]

READ = frozenset(Role)
OPERATE = frozenset({Role.OPERATOR, Role.ADMIN})
GATE = frozenset({Role.OPERATOR, Role.ENGINEER, Role.ADMIN})
ENGINEER = frozenset({Role.ENGINEER, Role.ADMIN})
ADMIN = frozenset({Role.ADMIN})

bearer = OAuth2PasswordBearer(tokenUrl="/api/v1/token", auto_error=False)


async def user_of(service: Service, token: str) -> User | None:
    """The token's user, from the database on every request: a token expired, revoked
    or of a removed user is refused at once, and a changed role counts at once."""
    return await service.db.run(lambda s: user_for_token(s, token))


async def current_user(request: Request, token: Annotated[str | None, Depends(bearer)]) -> User:
    """The user of the request's bearer token (401 without a valid one)."""
    service: Service = request.app.state.service
    user = await user_of(service, token) if token else None
    if user is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "not signed in, or the token has expired",
            headers={"WWW-Authenticate": "Bearer"},
        )
    request.state.user = user.name
    return user


def role(allowed: frozenset[Role]) -> Callable[..., Awaitable[User]]:
    """A dependency: the signed-in user, if their role is one of ``allowed`` (else 403)."""

    async def check(user: Annotated[User, Depends(current_user)]) -> User:
        if user.role not in allowed:
            names = ", ".join(sorted(r.value for r in allowed))
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, f"{user.name} is a {user.role}: this needs {names}"
            )
        return user

    return check


Reader = Annotated[User, Depends(role(READ))]
Operator = Annotated[User, Depends(role(OPERATE))]
Gatekeeper = Annotated[User, Depends(role(GATE))]
Engineer = Annotated[User, Depends(role(ENGINEER))]
Admin = Annotated[User, Depends(role(ADMIN))]


def client_address(request: Request) -> str:
    """The client's address (the proxy's, behind one)."""
    return request.client.host if request.client is not None else "-"
