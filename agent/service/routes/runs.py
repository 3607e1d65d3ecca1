"""``/api/v1/runs``: a manual trigger, the runs in the catalog, one run (live or not),
its STOP, its events as they happen, its files and its trend (read by a
:class:`~agent.service.trend.TrendReader`, never in the event loop).

A STOP of a live run is answered from memory, without the database: nothing but its
token's check stands in front of it (the admission keeps it places of its own:
:mod:`agent.service.admission`). A run file is opened without following a symlink and
only when it is a regular file in the run's own directory.
"""

from __future__ import annotations

import json
import mimetypes
import os
import stat
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

from agent.errors import DataFileError
from agent.records.downsample import MAX_WIDTH
from agent.service.catalog import list_runs, run_dict
from agent.service.plans import titled
from agent.service.routes.deps import Operator, Reader, StopOperator
from agent.service.schema import RunRow
from agent.service.service import Service
from agent.service.trend import TrendFiles, TrendReader, empty_trend

__all__ = ["FILE_ORDER", "RUN_FILES", "TREND_WIDTH", "RunRequest", "add_run_routes"]

TREND_WIDTH = 800  # pixel columns of a trend when the page does not say

#: A run directory's files as the page offers them: results first, then the record.
FILE_ORDER = (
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
)
RUN_FILES = frozenset(FILE_ORDER)


class RunRequest(BaseModel):
    """A manual trigger."""

    model_config = ConfigDict(extra="forbid")

    plan: str = Field(min_length=1, max_length=120)


def add_run_routes(api: APIRouter, service: Service, trends: TrendReader) -> None:
    """Add the run routes to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its live runs, the catalog's database, its runs folder).
    trends
        Reads the runs' trends.
    """
    db = service.db

    @api.post("/runs", status_code=202)
    async def start(request: Request, body: RunRequest, user: Operator) -> dict[str, str]:
        request.state.audit_detail = f"start of {body.plan} by {user.name}"
        run_id = await service.start_run(body.plan, user.name)
        request.state.audit_detail = f"run {run_id} of {body.plan} started by {user.name}"
        return {"id": run_id}

    @api.get("/runs")
    async def get_runs(_user: Reader, limit: int = 100) -> list[dict[str, Any]]:
        runs = await db.run(lambda s: list_runs(s, min(max(limit, 1), 1000)))
        return titled(runs, service.plans.titles())

    async def _run(run_id: str) -> dict[str, Any]:
        got = await _entry(service, run_id)
        if got is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id!r}")
        live = service.live.get(run_id)
        got["live"] = live is not None
        if live is not None:
            got["state"] = live.state
        if live is not None and live.end is not None:  # ended, its entry not yet written
            got.update(live.end, live=False)
        return got

    @api.get("/runs/{run_id}")
    async def get_run(run_id: str, _user: Reader) -> dict[str, Any]:
        return titled([await _run(run_id)], service.plans.titles())[0]

    @api.post("/runs/{run_id}/stop", status_code=202)
    async def stop(request: Request, run_id: str, user: StopOperator) -> dict[str, Any]:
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

    @api.get("/runs/{run_id}/files")
    async def run_files(run_id: str, _user: Reader) -> list[dict[str, Any]]:
        """The run's files there are (an aborted run's data and journal too), in
        :data:`FILE_ORDER`, each with its size in bytes."""
        run = await _run(run_id)
        own = service.parts.runs_dir if run["instance"] == service.instance else None
        return _present(run["run_dir"], own)

    _add_trend_route(api, service, trends, _run)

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
        return _file_response(fd, name, f"{run_id}-{name}")


async def _entry(service: Service, run_id: str) -> dict[str, Any] | None:
    """A run's catalog entry (``None``: no such run). A run that ended while its entry was
    read is read again: its final entry is written before it stops being live, and the
    first read may be from before its end (a stream's end would say RUNNING, no return).
    """

    def read(session: Session) -> dict[str, Any] | None:
        row = session.get(RunRow, run_id)
        return run_dict(row) if row is not None else None

    was_live = run_id in service.live
    got = await service.db.run(read)
    if was_live and run_id not in service.live:
        got = await service.db.run(read)
    return got


def _add_trend_route(
    api: APIRouter,
    service: Service,
    trends: TrendReader,
    find: Callable[[str], Awaitable[dict[str, Any]]],
) -> None:
    """``GET /runs/{id}/trend`` (``find``: a run's catalog entry, or 404)."""

    @api.get("/runs/{run_id}/trend")
    async def trend(run_id: str, _user: Reader, width: int = Query(TREND_WIDTH)) -> dict[str, Any]:
        """The run's recorded series from its first row (the baseline's start) to its
        last, ``width`` pixel columns wide (:mod:`agent.service.trend`)."""
        if not 1 <= width <= MAX_WIDTH:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT,
                f"width {width}: a trend is 1 .. {MAX_WIDTH} pixel columns wide",
            )
        run = await find(run_id)
        if not run["run_dir"]:  # starting: nothing recorded yet
            return {"id": run_id, "state": run["state"], **empty_trend()}
        if trends.busy:
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                "the service is reading other trends: try again in a few seconds",
            )
        own = service.parts.runs_dir if run["instance"] == service.instance else None
        rd = Path(run["run_dir"])
        names = ("data.csv", "journal.jsonl", "plan.json", "tags.json")
        files = TrendFiles(*(_open_run_file(rd, n, own) for n in names))
        try:
            got = await trends.read(files, width)
        except DataFileError as exc:
            raise HTTPException(
                status.HTTP_500_INTERNAL_SERVER_ERROR, f"run {run_id}'s record: {exc}"
            ) from None
        return {"id": run_id, "state": run["state"], **got}


def _sse(kind: str, data: dict[str, Any]) -> str:
    return f"event: {kind}\ndata: {json.dumps(data, default=str)}\n\n"


def _present(run_dir: str | None, own_runs: Path | None) -> list[dict[str, Any]]:
    """The run files there are in ``run_dir``, in :data:`FILE_ORDER`, with their sizes."""
    out: list[dict[str, Any]] = []
    if not run_dir:
        return out
    for name in FILE_ORDER:
        fd = _open_run_file(Path(run_dir), name, own_runs)
        if fd is not None:
            try:
                out.append({"name": name, "bytes": os.fstat(fd).st_size})
            finally:
                os.close(fd)
    return out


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


def _file_response(fd: int, name: str, saved_as: str) -> StreamingResponse:
    """The open file ``fd``, streamed from a worker thread, closed at its end; saved as
    ``saved_as`` (the run's id before the file's name: many runs' files in one folder)."""
    size = os.fstat(fd).st_size
    opened = os.fdopen(fd, "rb")

    def chunks() -> Iterator[bytes]:
        with opened as f:
            while chunk := f.read(64 * 1024):
                yield chunk

    kind = mimetypes.guess_type(name)[0] or "application/octet-stream"
    headers = {
        "content-length": str(size),
        "content-disposition": f'inline; filename="{saved_as}"',
    }
    return StreamingResponse(chunks(), media_type=kind, headers=headers)
