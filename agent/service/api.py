"""The HTTP API (FastAPI): every route but health authenticated, every action (every
request that changes something, and every sign-in) audited with its user.

Errors are one sentence in ``{"detail": ...}``: 401 wrong or missing credentials, 403
wrong role or no valid approval, 404 unknown plan or run, 409 a lease taken, 422 a bad
value (the field, the value and why; :mod:`agent.service.inputs`), and audited even on a
read. No stack trace ever reaches a client; the log has it.

Every password (a sign-in, an approval's signature) is checked through
:class:`~agent.service.signin.SignIn`, never in the event loop's default thread pool:
429 a sign-in locked out and 503 the password checks busy (both with ``Retry-After``).
A STOP of a live run is answered from memory, without the database.
"""

from __future__ import annotations

import json
import math
import mimetypes
import os
import stat
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from datetime import datetime, timedelta
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse
from fastapi.security import OAuth2PasswordBearer, OAuth2PasswordRequestForm
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator
from sqlalchemy import select
from sqlalchemy.orm import Session
from swagger_ui_bundle import swagger_ui_path

from agent.errors import (
    ApprovalError,
    ConfigError,
    LeaseError,
    SignInLockedError,
    SignInRefusedError,
    StepAgentError,
)
from agent.logs import get_logger
from agent.service.approvals import approval_dict, grant
from agent.service.catalog import list_models, list_runs, run_dict
from agent.service.inputs import (
    Id,
    RefusedInput,
    StrictRoute,
    cell,
    refused_input,
    validation_failed,
)
from agent.service.plans import PlanEntry, UnknownPlanError
from agent.service.schema import ApprovalRow, RunRow, ScheduleRow, iso
from agent.service.service import Service
from agent.service.signin import Lockout, SignIn, SignInLimits
from agent.service.users import Role, User, authenticate, issue_token, user_for_token
from agent.service.users_api import users_router
from agent.service.windows import ScheduleSpec

__all__ = ["RUN_FILES", "create_app"]

_log = get_logger(__name__)
RUN_FILES = frozenset(
    {
        "models.json",
        "step_responses.csv",
        "report.png",
        "summary.txt",
        "data.csv",
        "journal.jsonl",
        "plan.json",
        "approval.json",
        "precheck.json",
        "schedule.json",
        "tags.json",
    }
)
WEB = Path(__file__).with_name("web")  # the operator's page: plain HTML, CSS and JS
# The security headers of every response (the page's too) are set around the whole app:
# agent.service.surface. The API docs' Swagger UI is served from its package, not a CDN.
DOCS_ASSETS = Path(str(swagger_ui_path))
READ = frozenset(Role)
OPERATE = frozenset({Role.OPERATOR, Role.ADMIN})
GATE = frozenset({Role.OPERATOR, Role.ENGINEER, Role.ADMIN})
ENGINEER = frozenset({Role.ENGINEER, Role.ADMIN})
ADMIN = frozenset({Role.ADMIN})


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


class RunRequest(BaseModel):
    """A manual trigger."""

    model_config = ConfigDict(extra="forbid")

    plan: str = Field(min_length=1, max_length=120)


def _plan_dict(entry: PlanEntry) -> dict[str, Any]:
    """A plan's envelope in plain words, for people and MPC engineers alike."""
    if entry.plan is None:
        return {"id": entry.id, "valid": False, "error": entry.error}
    plan = entry.plan
    return {
        "id": entry.id,
        "valid": True,
        "name": plan.name,
        "description": plan.description,
        "file_sha256": entry.file_sha256,
        "endpoint": plan.server.endpoint,
        "mvs": [
            {
                "node": mv.node,
                "mode": mv.mode,
                "low": mv.low,
                "high": mv.high,
                "max_move": mv.max_move,
                "signal": mv.signal.kind,
                "amplitude": mv.signal.amplitude,
            }
            for mv in plan.mvs
        ],
        "cvs": [
            {
                "tag": c.tag,
                "low": c.low,
                "high": c.high,
                "soft_low": c.soft_low,
                "soft_high": c.soft_high,
            }
            for c in plan.cvs
        ],
        "scan_s": plan.scan_s,
        "max_duration_s": plan.max_duration_s,
        # when it may end early (or go on past its planned end, up to its max_duration_s)
        "stop_when": plan.stop_when.model_dump() if plan.stop_when is not None else None,
    }


_oauth2 = OAuth2PasswordBearer(tokenUrl="/api/v1/token", auto_error=False)


async def _user_of(service: Service, token: str) -> User | None:
    """The token's user, from the database on every request: a token expired, revoked
    or of a removed user is refused at once, and a changed role counts at once."""
    return await service.db.run(lambda s: user_for_token(s, token))


async def current_user(request: Request, token: Annotated[str | None, Depends(_oauth2)]) -> User:
    """The user of the request's bearer token (401 without a valid one)."""
    service: Service = request.app.state.service
    user = await _user_of(service, token) if token else None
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
Health = Callable[[], Awaitable[dict[str, Any]]]


def _address(request: Request) -> str:
    """The client's address (the proxy's, behind one)."""
    return request.client.host if request.client is not None else "-"


def create_app(
    service: Service,
    *,
    token_ttl_s: float,
    health: Callable[[], Awaitable[dict[str, Any]]],
    signin: SignInLimits | None = None,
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
    """
    app = FastAPI(
        title="stepagent",
        version="1",
        docs_url=None,  # served below, from the package (Swagger UI's own page uses a CDN)
        openapi_url="/api/v1/openapi.json",
        redoc_url=None,
    )
    db = service.db
    app.state.service = service

    def lockout_started(lock: Lockout, name: str, address: str) -> None:
        service.audit.put(
            name,
            f"lockout of {lock.kind} {lock.key}",
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"{lock.failures} failed attempts (the last of {name!r} from {address}); "
            f"locked {lock.remaining_s:.0f} s",
        )

    gate = SignIn(signin or SignInLimits(), on_lockout=lockout_started)
    app.state.signin = gate

    @app.middleware("http")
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
                where = cell(f"{who} from {_address(request)}", 80)
                service.audit.count(where, action, response.status_code)
            else:
                detail = str(refused or getattr(request.state, "audit_detail", ""))
                service.audit.put(who, action, response.status_code, cell(detail, 2000))
        return response

    app.add_exception_handler(RequestValidationError, validation_failed)
    app.add_exception_handler(RefusedInput, refused_input)

    @app.exception_handler(SignInRefusedError)
    async def signin_refused(_request: Request, exc: SignInRefusedError) -> JSONResponse:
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

    @app.exception_handler(StepAgentError)
    async def agent_error(request: Request, exc: StepAgentError) -> JSONResponse:
        code = (
            status.HTTP_409_CONFLICT
            if isinstance(exc, LeaseError)
            else status.HTTP_403_FORBIDDEN
            if isinstance(exc, ApprovalError)
            else status.HTTP_422_UNPROCESSABLE_CONTENT
            if isinstance(exc, ConfigError)
            else status.HTTP_502_BAD_GATEWAY
        )
        if isinstance(exc, ConfigError):
            request.state.refused = str(exc)  # bad input: audited with its reason
        return JSONResponse({"detail": str(exc)}, status_code=code)

    @app.exception_handler(UnknownPlanError)
    async def unknown_plan(_request: Request, exc: UnknownPlanError) -> JSONResponse:
        return JSONResponse({"detail": f"no plan {exc.args[0]!r} here"}, status_code=404)

    @app.exception_handler(Exception)
    async def internal(_request: Request, exc: Exception) -> JSONResponse:
        _log.exception("API error", error=type(exc).__name__)
        return JSONResponse({"detail": "internal error: it is in the service's log"}, 500)

    api = APIRouter(prefix="/api/v1", route_class=StrictRoute)

    @api.get("/health")
    async def get_health(
        request: Request, token: Annotated[str | None, Depends(_oauth2)]
    ) -> dict[str, Any]:
        report = await health()  # from memory: no session, no query (agent.service.health)
        if token is None or await _user_of(service, token) is None:
            return {"status": report["status"]}  # the rest is for the signed-in
        return report

    @api.post("/token")
    async def token(
        request: Request, form: Annotated[OAuth2PasswordRequestForm, Depends()]
    ) -> dict[str, str]:
        request.state.user = form.username

        def login() -> tuple[str, User] | None:  # in the password pool's thread
            with db.session() as session:
                user = authenticate(session, form.username, form.password)
                return None if user is None else (issue_token(session, user, token_ttl_s), user)

        got = await gate.attempt(form.username, _address(request), login)
        if got is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "wrong user or password",
                headers={"WWW-Authenticate": "Bearer"},
            )
        return {"access_token": got[0], "token_type": "bearer", "role": got[1].role.value}

    @api.get("/plans")
    async def get_plans(_user: Reader) -> list[dict[str, Any]]:
        return [
            {**_plan_dict(e), "last_check": service.last_checks.get(e.id)}
            for e in service.plans.all()
        ]

    @api.get("/plans/{plan_id}")
    async def get_plan(plan_id: str, _user: Reader) -> dict[str, Any]:
        entry = service.plans.get(plan_id)
        approvals = await db.run(
            lambda s: [
                approval_dict(r)
                for r in s.scalars(
                    select(ApprovalRow)
                    .where(ApprovalRow.plan == plan_id, ApprovalRow.instance == service.instance)
                    .order_by(ApprovalRow.id.desc())
                    .limit(20)
                )
            ]
        )
        return {**_plan_dict(entry), "approvals": approvals}

    @api.post("/plans/{plan_id}/check")
    async def check(plan_id: str, _user: Gatekeeper) -> dict[str, Any]:
        return await service.check(plan_id)

    @api.post("/plans/{plan_id}/approvals", status_code=201)
    async def approve(
        request: Request, plan_id: str, body: ApprovalRequest, user: Operator
    ) -> dict[str, Any]:
        entry = service.plans.get(plan_id)
        now = service.clock.now()

        def signature() -> User | None:  # in the password pool's thread, as a sign-in
            with db.session() as session:
                return authenticate(session, user.name, body.password.get_secret_value())

        signer = await gate.attempt(user.name, _address(request), signature)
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

        return await db.run(sign)

    @api.post("/runs", status_code=202)
    async def start(body: RunRequest, user: Operator) -> dict[str, str]:
        run_id = await service.start_run(body.plan, user.name)
        return {"id": run_id}

    @api.get("/runs")
    async def get_runs(_user: Reader, limit: int = 100) -> list[dict[str, Any]]:
        return await db.run(lambda s: list_runs(s, min(max(limit, 1), 1000)))

    async def _run(run_id: str) -> dict[str, Any]:
        got = await db.run(lambda s: (lambda r: run_dict(r) if r else None)(s.get(RunRow, run_id)))
        if got is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id!r}")
        live = service.live.get(run_id)
        got["live"] = live is not None
        if live is not None:
            got["state"] = live.state
        return got

    @api.get("/runs/{run_id}")
    async def get_run(run_id: str, _user: Reader) -> dict[str, Any]:
        return await _run(run_id)

    @api.post("/runs/{run_id}/stop", status_code=202)
    async def stop(request: Request, run_id: str, user: Operator) -> dict[str, Any]:
        request.state.audit_detail = f"STOP of run {run_id} by {user.name}"
        if service.stop_run(run_id, user.name):  # a live run: from memory, no database
            return {"id": run_id, "stopping": True}
        run = await _run(run_id)  # 404 for no such run
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"run {run_id} is not running ({run['state']})"
        )

    @api.get("/runs/{run_id}/events")
    async def events(run_id: str, _user: Reader) -> StreamingResponse:
        run = await _run(run_id)
        live = service.live.get(run_id)

        async def stream() -> AsyncIterator[str]:
            if live is None:
                yield _sse(
                    "end",
                    {"state": run["state"], "reason": run["reason"], "returns": run["returns"]},
                )
                return
            async for event in live.events():  # one dict for every subscriber: not changed
                yield _sse(event["event"], {k: v for k, v in event.items() if k != "event"})

        return StreamingResponse(stream(), media_type="text/event-stream")

    @api.get("/runs/{run_id}/files/{name}")
    async def run_file(run_id: str, name: str, _user: Reader) -> StreamingResponse:
        run = await _run(run_id)
        if name not in RUN_FILES:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"{name!r} is not a run file")
        if not run["run_dir"]:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run_id} has no directory")
        own = service.parts.runs_dir if run["instance"] == service.instance else None
        fd = _open_run_file(Path(run["run_dir"]), name, own)
        if fd is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run_id} has no {name}")
        return _file_response(fd, name)

    @api.get("/models")
    async def models(
        _user: Reader, pv: str | None = None, mv: str | None = None
    ) -> list[dict[str, Any]]:
        return await db.run(lambda s: list_models(s, pv, mv))

    @api.get("/models/{model_id}")
    async def model(model_id: Id, _user: Reader) -> dict[str, Any]:
        found = await db.run(lambda s: list_models(s, model_id=model_id))
        if not found:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no model {model_id}")
        return found[0]

    @api.get("/schedules")
    async def schedules(_user: Reader) -> list[dict[str, Any]]:
        return await db.run(
            lambda s: [
                _schedule_dict(r, service)
                for r in s.scalars(
                    select(ScheduleRow).where(ScheduleRow.instance == service.instance)
                )
            ]
        )

    @api.post("/schedules", status_code=201)
    async def add_schedule(body: ScheduleSpec, user: Engineer) -> dict[str, Any]:
        service.plans.get(body.plan)  # 404 for a plan not offered here
        return await service.add_schedule(body, user.name)

    @api.delete("/schedules/{schedule_id}", status_code=204)
    async def remove_schedule(schedule_id: Id, _user: Engineer) -> Response:
        if not await service.remove_schedule(schedule_id):
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no schedule {schedule_id}")
        return Response(status_code=204)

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

    api.include_router(users_router(signed_in=current_user, admin=role(frozenset({Role.ADMIN}))))
    app.include_router(api)

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(WEB / "index.html")

    @app.get("/api/v1/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return HTMLResponse((WEB / "docs.html").read_text(encoding="utf-8"))

    app.mount("/api/v1/docs/assets", StaticFiles(directory=DOCS_ASSETS), name="docs")
    app.mount("/web", StaticFiles(directory=WEB), name="web")
    return app


def _schedule_dict(row: ScheduleRow, service: Service) -> dict[str, Any]:
    # A disabled row's spec may be anything its writer stored: shown as it is.
    spec = row.spec if isinstance(row.spec, dict) else {"spec": row.spec}
    return {
        **spec,
        "id": row.id,
        "plan": row.plan,
        "created_by": row.created_by,
        "last_fire_at": iso(row.last_fire_at),
        "last_result": row.last_result,
        "next_fire_at": service.next_fire(row.id),
        "disabled_reason": row.disabled_reason,
    }


def _sse(kind: str, data: dict[str, Any]) -> str:
    return f"event: {kind}\ndata: {json.dumps(data, default=str)}\n\n"


def _open_run_file(run_dir: Path, name: str, own_runs: Path | None) -> int | None:
    """A run file opened for reading without following a symlink, neither the file's nor
    the run directory's; ``None`` when it is not a regular file there. ``own_runs``: the
    runs folder a run of this instance must be in (its directory's real parent)."""
    try:
        if own_runs is not None and os.path.realpath(run_dir.parent) != os.path.realpath(own_runs):
            return None
        folder = os.open(run_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK, dir_fd=folder)
    except OSError:  # missing, or a symlink (ELOOP)
        return None
    finally:
        os.close(folder)
    if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or device planted there
        os.close(fd)
        return None
    return fd


def _file_response(fd: int, name: str) -> StreamingResponse:
    """The open file ``fd``, streamed from a worker thread, closed at its end."""
    size = os.fstat(fd).st_size
    opened = os.fdopen(fd, "rb")

    def chunks() -> Iterator[bytes]:
        with opened as f:
            while chunk := f.read(64 * 1024):
                yield chunk

    kind = mimetypes.guess_type(name)[0] or "application/octet-stream"
    return StreamingResponse(chunks(), media_type=kind, headers={"content-length": str(size)})
