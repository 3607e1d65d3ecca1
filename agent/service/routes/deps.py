"""Who sends a request: its bearer token's user, from the database on every request, and
the role a route needs (401 without a valid token, 403 with the wrong role).

STOP's own (:func:`stop_operator`) reads the database on STOP's lane, for at most
:data:`STOP_AUTH_S`, and when it cannot answer goes by the tokens this service has lately
seen good (:mod:`agent.service.seen`): a STOP waits on nothing else a request does.

Shared by every route module, as ``app/api/deps.py`` is in FastAPI's full-stack template.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy.exc import SQLAlchemyError

from agent.logs import get_logger
from agent.service.seen import SEEN_FOR_S, SeenTokens
from agent.service.service import Service
from agent.service.users import Role, User, user_for_token

__all__ = [
    "ADMIN",
    "ENGINEER",
    "GATE",
    "OPERATE",
    "READ",
    "STOP_AUTH_S",
    "Admin",
    "Engineer",
    "Gatekeeper",
    "Operator",
    "Reader",
    "StopOperator",
    "bearer",
    "client_address",
    "current_user",
    "role",
    "stop_operator",
    "user_of",
]

READ = frozenset(Role)
OPERATE = frozenset({Role.OPERATOR, Role.ADMIN})
GATE = frozenset({Role.OPERATOR, Role.ENGINEER, Role.ADMIN})
ENGINEER = frozenset({Role.ENGINEER, Role.ADMIN})
ADMIN = frozenset({Role.ADMIN})

bearer = OAuth2PasswordBearer(tokenUrl="/api/v1/token", auto_error=False)
_log = get_logger(__name__)

#: How long a STOP waits for the database to say whose token it is, s.
STOP_AUTH_S = 2.0


def _not_signed_in() -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED,
        "not signed in, or the token has expired",
        headers={"WWW-Authenticate": "Bearer"},
    )


def _allowed(user: User, allowed: frozenset[Role]) -> User:
    """``user``, if their role is one of ``allowed`` (else 403)."""
    if user.role not in allowed:
        names = ", ".join(sorted(r.value for r in allowed))
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, f"{user.name} is a {user.role}: this needs {names}"
        )
    return user


async def user_of(service: Service, token: str) -> User | None:
    """The token's user, from the database on every request: a token expired, revoked
    or of a removed user is refused at once, and a changed role counts at once."""
    return await service.db.run(lambda s: user_for_token(s, token))


async def current_user(request: Request, token: Annotated[str | None, Depends(bearer)]) -> User:
    """The user of the request's bearer token (401 without a valid one)."""
    service: Service = request.app.state.service
    user = await user_of(service, token) if token else None
    if user is None or token is None:
        raise _not_signed_in()
    seen: SeenTokens = request.app.state.seen
    seen.note(token, user)
    request.state.user = user.name
    return user


async def stop_operator(request: Request, token: Annotated[str | None, Depends(bearer)]) -> User:
    """The operator (or admin) sending a STOP: their token read on STOP's lane, within
    :data:`STOP_AUTH_S`; when the database cannot answer, the token as this service last
    saw it good (within :data:`~agent.service.seen.SEEN_FOR_S`), else 503 saying what
    to do instead."""
    if not token:
        raise _not_signed_in()
    service: Service = request.app.state.service
    seen: SeenTokens = request.app.state.seen
    try:
        user = await service.db.run_reserved(lambda s: user_for_token(s, token), STOP_AUTH_S)
    except (TimeoutError, SQLAlchemyError) as exc:
        user = seen.recall(token)
        if user is None:
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                "STOP cannot be checked: the database does not answer and this service "
                f"has not seen this token good in the last {SEEN_FOR_S / 60:.0f} min; stop "
                "the test at the DCS instead: put the loop in MAN (the agent sees it, ends "
                "the test and writes nothing the operator took)",
            ) from None
        _log.warning(
            "STOP judged by the token as last seen: the database did not answer",
            user=user.name,
            reason=type(exc).__name__,
        )
    else:
        if user is None:
            raise _not_signed_in()
        seen.note(token, user)
    request.state.user = user.name
    return _allowed(user, OPERATE)


def role(allowed: frozenset[Role]) -> Callable[..., Awaitable[User]]:
    """A dependency: the signed-in user, if their role is one of ``allowed`` (else 403)."""

    async def check(user: Annotated[User, Depends(current_user)]) -> User:
        return _allowed(user, allowed)

    return check


Reader = Annotated[User, Depends(role(READ))]
Operator = Annotated[User, Depends(role(OPERATE))]
Gatekeeper = Annotated[User, Depends(role(GATE))]
Engineer = Annotated[User, Depends(role(ENGINEER))]
Admin = Annotated[User, Depends(role(ADMIN))]
StopOperator = Annotated[User, Depends(stop_operator)]


def client_address(request: Request) -> str:
    """The client's address (the proxy's, behind one)."""
    return request.client.host if request.client is not None else "-"
