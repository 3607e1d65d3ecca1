"""The HTTP API (FastAPI), assembled: the routes of each concern
(:mod:`agent.service.routes`) under ``/api/v1``, every route but health authenticated,
every action (every request that changes something, and every sign-in) audited with its
user, and every error answered as one sentence.

Errors are one sentence in ``{"detail": ...}``: 401 wrong or missing credentials, 403
wrong role or no valid approval, 404 unknown plan or run, 409 a lease taken or a start
refused on the plan's last NO-GO gate, 422 a bad
value (the field, the value and why; :mod:`agent.service.inputs`), and audited even on a
read. No stack trace ever reaches a client; the log has it.

Every password (a sign-in, an approval's signature) is checked through
:class:`~agent.service.signin.SignIn`, never in the event loop's default thread pool:
429 a sign-in locked out and 503 the password checks busy (both with ``Retry-After``);
503 a start while the service is stopping.
A STOP of a live run is answered from memory, without the database.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response, status
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from agent.errors import (
    ApprovalError,
    ConfigError,
    GateRefusedError,
    LeaseError,
    ServiceStoppingError,
    SignInLockedError,
    SignInRefusedError,
    StepAgentError,
)
from agent.logs import get_logger
from agent.service.inputs import RefusedInput, StrictRoute, cell, refused_input, validation_failed
from agent.service.plans import UnknownPlanError
from agent.service.routes.approvals import add_approval_routes
from agent.service.routes.audit import add_audit_routes
from agent.service.routes.deps import client_address
from agent.service.routes.discover import add_discover_routes
from agent.service.routes.health import add_health_routes
from agent.service.routes.lockouts import add_lockout_routes
from agent.service.routes.matrix import add_matrix_routes
from agent.service.routes.models import add_model_routes
from agent.service.routes.monitor import add_monitor_routes
from agent.service.routes.page import add_page
from agent.service.routes.plans import add_plan_routes
from agent.service.routes.runs import add_run_routes
from agent.service.routes.schedules import add_schedule_routes
from agent.service.routes.signin import add_signin_routes, signin_gate
from agent.service.routes.site import add_site_routes
from agent.service.routes.users import add_user_routes
from agent.service.seen import SeenTokens
from agent.service.service import Service
from agent.service.signin import SignInLimits
from agent.service.trend import TrendReader

__all__ = ["create_app"]

_log = get_logger(__name__)
Dispatch = Callable[[Request, Callable[[Request], Awaitable[Response]]], Awaitable[Response]]


def create_app(
    service: Service,
    *,
    token_ttl_s: float,
    health: Callable[[], Awaitable[dict[str, Any]]],
    signin: SignInLimits | None = None,
    site_timezone: str = "UTC",
) -> FastAPI:
    """The API of ``service``.

    Parameters
    ----------
    service
        The running service.
    token_ttl_s
        Lifetime of a bearer token, s.
    health
        Says how the database, the scheduler and the DCS are.
    signin
        How password checks are held back (default :class:`SignInLimits`); its pool is
        ``app.state.signin``, closed by whoever serves the app.
    site_timezone
        The site's IANA time zone, as the page shows every time (``GET /api/v1/site``).
    """
    app = FastAPI(
        title="stepagent",
        version="1",
        docs_url=None,  # served from the package (routes/page.py): Swagger UI's own uses a CDN
        openapi_url="/api/v1/openapi.json",
        redoc_url=None,
    )
    app.state.service = service
    app.state.seen = SeenTokens()  # STOP's memory of good tokens (agent.service.seen)
    gate = signin_gate(service, signin or SignInLimits())
    app.state.signin = gate
    trends = TrendReader()  # closed by whoever serves the app, as the sign-in's pool
    app.state.trends = trends
    app.middleware("http")(_audited(service))
    _answer_errors(app)

    # One router for the whole API, its routes in this order: each router included in
    # another is one more level that every request's match walks, STOP's too.
    api = APIRouter(prefix="/api/v1", route_class=StrictRoute)  # NUL, NaN refused (inputs.py)
    add_health_routes(api, service, health)
    add_site_routes(api, service, site_timezone)
    add_signin_routes(api, service, gate, token_ttl_s=token_ttl_s)
    add_plan_routes(api, service)
    add_approval_routes(api, service, gate)
    add_run_routes(api, service, trends)
    add_model_routes(api, service)
    add_matrix_routes(api, service)
    add_monitor_routes(api, service)
    add_schedule_routes(api, service)
    add_discover_routes(api, service)
    add_lockout_routes(api, gate)
    add_user_routes(api)
    add_audit_routes(api, service)
    app.include_router(api)
    add_page(app)
    return app


def _audited(service: Service) -> Dispatch:
    """The middleware that writes each action to the service's audit log."""

    async def audit(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        response = await call_next(request)
        # Every action that changes something, every sign-in, and every request refused
        # as bad input (reads are not actions: 50 pollers would write 50 rows a second
        # and slow every answer). Each text made to fit its column: the row is kept.
        refused = getattr(request.state, "refused", None)
        if request.url.path.startswith("/api/v1/") and (
            request.method != "GET" or refused is not None
        ):
            who = cell(str(getattr(request.state, "user", "-")), 80)
            action = cell(f"{request.method} {request.url.path}", 200)
            if response.status_code in (429, 503):
                # Refused before any work (locked out, the password pool full): a flood's
                # attempts are counted together, not a row each.
                where = cell(f"{who} from {client_address(request)}", 80)
                service.audit.count(where, action, response.status_code)
            else:
                detail = str(refused or getattr(request.state, "audit_detail", ""))
                service.audit.put(who, action, response.status_code, cell(detail, 2000))
        return response

    return audit


def _answer_errors(app: FastAPI) -> None:
    """Each error answered as one sentence with its status (no stack trace)."""
    app.add_exception_handler(RequestValidationError, validation_failed)
    app.add_exception_handler(RefusedInput, refused_input)
    app.add_exception_handler(StarletteHTTPException, _http_refused)
    app.exception_handler(SignInRefusedError)(_signin_refused)
    app.exception_handler(StepAgentError)(_agent_error)
    app.exception_handler(UnknownPlanError)(_unknown_plan)
    app.exception_handler(Exception)(_internal)


def _audit_detail(request: Request, why: str) -> None:
    """The refusal's sentence in the request's audit row (after what the route said of
    the action, if anything): no refused action is audited with an empty detail."""
    said = getattr(request.state, "audit_detail", "")
    request.state.audit_detail = f"{said}: {why}" if said else why


async def _http_refused(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)  # registered for it alone
    _audit_detail(request, str(exc.detail))
    return await http_exception_handler(request, exc)


async def _signin_refused(_request: Request, exc: SignInRefusedError) -> JSONResponse:
    code = (
        status.HTTP_429_TOO_MANY_REQUESTS
        if isinstance(exc, SignInLockedError)
        else status.HTTP_503_SERVICE_UNAVAILABLE
    )
    return JSONResponse(
        {"detail": str(exc)},
        status_code=code,
        headers={"Retry-After": str(max(1, math.ceil(exc.retry_after_s)))},
    )


async def _agent_error(request: Request, exc: StepAgentError) -> JSONResponse:
    code = (
        status.HTTP_409_CONFLICT
        if isinstance(exc, LeaseError | GateRefusedError)
        else status.HTTP_403_FORBIDDEN
        if isinstance(exc, ApprovalError)
        else status.HTTP_422_UNPROCESSABLE_CONTENT
        if isinstance(exc, ConfigError)
        else status.HTTP_503_SERVICE_UNAVAILABLE
        if isinstance(exc, ServiceStoppingError)
        else status.HTTP_502_BAD_GATEWAY
    )
    if isinstance(exc, ConfigError):
        request.state.refused = str(exc)  # bad input: audited with its reason
    _audit_detail(request, str(exc))
    return JSONResponse({"detail": str(exc)}, status_code=code)


async def _unknown_plan(request: Request, exc: UnknownPlanError) -> JSONResponse:
    _audit_detail(request, exc.message)
    return JSONResponse({"detail": exc.message}, status_code=404)


async def _internal(_request: Request, exc: Exception) -> JSONResponse:
    _log.exception("API error", error=type(exc).__name__)
    return JSONResponse({"detail": "internal error: it is in the service's log"}, 500)
