"""``POST /api/v1/token``: a sign-in, its password checked through the sign-in gate
(:class:`~agent.service.signin.SignIn`, never the event loop's default thread pool), and
the gate itself, whose lockouts are audited as they start.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordRequestForm

from agent.service.routes.deps import client_address
from agent.service.service import Service
from agent.service.signin import Lockout, SignIn, SignInLimits
from agent.service.users import User, authenticate, issue_token

__all__ = ["add_signin_routes", "signin_gate"]


def signin_gate(service: Service, limits: SignInLimits) -> SignIn:
    """The gate every password passes (a sign-in, an approval's signature), each
    lockout audited as it starts.

    Parameters
    ----------
    service
        The running service (its audit log).
    limits
        How password checks are held back.
    """

    def lockout_started(lock: Lockout, name: str, address: str) -> None:
        service.audit.put(
            name,
            f"lockout of {lock.kind} {lock.key}",
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"{lock.failures} failed attempts (the last of {name!r} from {address}); "
            f"locked {lock.remaining_s:.0f} s",
        )

    return SignIn(limits, on_lockout=lockout_started)


def add_signin_routes(
    api: APIRouter, service: Service, gate: SignIn, *, token_ttl_s: float
) -> None:
    """Add the sign-in route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its database).
    gate
        The sign-in gate the password is checked through.
    token_ttl_s
        Lifetime of a bearer token, s.
    """
    db = service.db

    @api.post("/token")
    async def token(
        request: Request, form: Annotated[OAuth2PasswordRequestForm, Depends()]
    ) -> dict[str, str]:
        request.state.user = form.username

        def login() -> tuple[str, User] | None:  # in the password pool's thread
            with db.session() as session:
                user = authenticate(session, form.username, form.password)
                return None if user is None else (issue_token(session, user, token_ttl_s), user)

        got = await gate.attempt(form.username, client_address(request), login)
        if got is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "wrong user or password",
                headers={"WWW-Authenticate": "Bearer"},
            )
        return {"access_token": got[0], "token_type": "bearer", "role": got[1].role.value}
