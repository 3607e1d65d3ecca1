"""``/api/v1/discover``: an engineer asks for a plan's history to be searched for
identifiable episodes and each pair fitted over its own (a background job,
:class:`~agent.service.discovery.Discoveries`); anyone signed in follows its progress and
reads its result (``discover.json``); an engineer cancels one.
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Request, status
from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, model_validator

from agent.service.discovery import Discoveries, DiscoveryBusyError, Job
from agent.service.routes.deps import Engineer, Reader
from agent.service.service import Service

__all__ = ["LONGEST_WINDOW", "DiscoverRequest", "add_discover_routes"]

#: The longest window one discovery searches: a year and a day.
LONGEST_WINDOW = timedelta(days=366)
JobId = Annotated[str, Path(pattern="^[0-9a-f]{32}$", description="a discovery's id")]
_Tag = Annotated[str, Field(min_length=1, max_length=200)]


class DiscoverRequest(BaseModel):
    """What to search: a plan's history over a window, for some of its pairs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plan: str = Field(min_length=1, max_length=200)
    start: AwareDatetime
    end: AwareDatetime
    pvs: list[_Tag] = Field(default_factory=list, max_length=200)
    mvs: list[_Tag] = Field(default_factory=list, max_length=200)

    @model_validator(mode="after")
    def _window(self) -> DiscoverRequest:
        if not self.start < self.end:
            raise ValueError(f"start {self.start} must be before end {self.end}")
        if self.end - self.start > LONGEST_WINDOW:
            raise ValueError(
                f"the window {self.end - self.start} is longer than {LONGEST_WINDOW.days} days"
            )
        return self


def add_discover_routes(api: APIRouter, service: Service) -> None:
    """Add the discovery routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its plans and its discoveries).
    """

    def jobs() -> Discoveries:  # at each request: the routes are added before it runs
        return service.discoveries

    @api.post("/discover", status_code=202)
    async def start(request: Request, body: DiscoverRequest, user: Engineer) -> dict[str, Any]:
        """Queue a discovery (202: it runs in the background)."""
        request.state.audit_detail = f"discovery of {body.plan} over {body.start} … {body.end}"
        plan = service.plans.get(body.plan).valid()  # 404 unknown, 422 not valid
        try:
            job = jobs().submit(
                body.plan, plan, body.start, body.end, user.name, pvs=body.pvs, mvs=body.mvs
            )
        except DiscoveryBusyError as exc:
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE, str(exc), headers={"Retry-After": "60"}
            ) from None
        request.state.audit_detail = f"discovery {job.id} of {body.plan} queued by {user.name}"
        return job.to_dict()

    @api.get("/discover")
    async def listed(_user: Reader) -> list[dict[str, Any]]:
        """Every discovery of this instance, the newest first."""
        return [j.to_dict() for j in jobs().all()]

    @api.get("/discover/{job_id}")
    async def one(job_id: JobId, _user: Reader) -> dict[str, Any]:
        """A discovery, and its ``discover.json`` once it is done."""
        job = _found(jobs(), job_id)
        doc = job.to_dict()
        if job.state == "done":
            doc["result"] = await asyncio.to_thread(jobs().result, job_id)
        return doc

    @api.post("/discover/{job_id}/cancel", status_code=202)
    async def cancel(request: Request, job_id: JobId, user: Engineer) -> dict[str, Any]:
        """Cancel a discovery that has not ended (the one running ends at its next read)."""
        _found(jobs(), job_id)
        job = jobs().cancel(job_id)
        request.state.audit_detail = f"discovery {job_id} cancelled by {user.name}"
        return _found(jobs(), job_id).to_dict() if job is not None else {}


def _found(jobs: Discoveries, job_id: str) -> Job:
    job = jobs.get(job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no discovery {job_id}")
    return job
