"""Discoveries as the service's background jobs (``POST /api/v1/discover``): a plan's
history searched for identifiable episodes and each pair fitted over its own
(:func:`agent.history.discover.discover`), with its progress to be asked for.

A discovery reads months of history and fits; none of that may hold the service's event
loop, where STOP is answered. Each job runs in a thread of its own with its own event
loop and its own read-only DCS session (it writes nothing to the plant), one job at a
time; up to :data:`WAITING` more wait their turn and beyond that a job is refused at
once. Its directory (``DATA_DIR/discoveries/ID``) holds ``job.json`` (what was asked, by
whom, its state) and what the discovery writes; a job that was under way when the
service stopped is ``interrupted`` at the next start.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from agent.dcs.client import DcsClient
from agent.errors import DataFileError, StepAgentError
from agent.history.discover import DISCOVER_FILE, discover, discovery_pairs
from agent.logs import get_logger
from agent.plan import Plan
from agent.service.workers import Workers

__all__ = ["JOB_FILE", "WAITING", "Discoveries", "DiscoveryBusyError", "Job", "JobState"]

_log = get_logger(__name__)

JOB_FILE = "job.json"
#: Jobs that may wait while one runs.
WAITING = 4
#: How long the service's stop waits for a cancelled job to end, s (after every run's
#: return: it delays only the process's exit).
CLOSE_WAIT_S = 3.0

JobState = Literal["queued", "running", "done", "failed", "cancelled", "interrupted"]
_OVER = ("done", "failed", "cancelled", "interrupted")


class DiscoveryBusyError(StepAgentError):
    """As many discoveries are waiting as may (the caller asks again later)."""


class _CancelledError(Exception):
    """The job was cancelled while it ran (raised from its progress)."""


@dataclass(frozen=True)
class Job:
    """One discovery: what was asked and where it stands.

    Attributes
    ----------
    id
        Its id (32 hex digits), also its directory's name.
    plan
        The plan's id.
    start, end
        The window (UTC).
    pvs, mvs
        The CVs and inputs asked for (empty: all the plan's).
    by
        Who asked.
    created_at
        When it was asked (wall clock, UTC).
    state
        ``queued``, ``running``, ``done``, ``failed``, ``cancelled`` or ``interrupted``.
    fraction
        Of the window searched, 0 … 1.
    doing
        What it is doing now, in words.
    error
        Why it failed (``""`` otherwise).
    ended_at
        When it ended (``None`` while it has not).
    """

    id: str
    plan: str
    start: datetime
    end: datetime
    pvs: tuple[str, ...]
    mvs: tuple[str, ...]
    by: str
    created_at: datetime
    state: JobState = "queued"
    fraction: float = 0.0
    doing: str = "waiting its turn"
    error: str = ""
    ended_at: datetime | None = None

    def to_dict(self) -> dict[str, Any]:
        """As ``job.json`` keeps it and the API shows it."""
        return {
            "id": self.id,
            "plan": self.plan,
            "start": self.start.isoformat(),
            "end": self.end.isoformat(),
            "pvs": list(self.pvs),
            "mvs": list(self.mvs),
            "by": self.by,
            "created_at": self.created_at.isoformat(),
            "state": self.state,
            "fraction": round(self.fraction, 4),
            "doing": self.doing,
            "error": self.error,
            "ended_at": None if self.ended_at is None else self.ended_at.isoformat(),
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Job:
        """A job as :meth:`to_dict` wrote it."""
        ended = doc.get("ended_at")
        return cls(
            str(doc["id"]),
            str(doc["plan"]),
            datetime.fromisoformat(doc["start"]),
            datetime.fromisoformat(doc["end"]),
            tuple(doc.get("pvs", ())),
            tuple(doc.get("mvs", ())),
            str(doc.get("by", "")),
            datetime.fromisoformat(doc["created_at"]),
            doc.get("state", "interrupted"),
            float(doc.get("fraction", 0.0)),
            str(doc.get("doing", "")),
            str(doc.get("error", "")),
            None if ended is None else datetime.fromisoformat(ended),
        )


@dataclass
class _Running:
    """The live handle of the job a thread runs: its loop and task, to cancel it."""

    loop: asyncio.AbstractEventLoop | None = None
    task: asyncio.Task[Any] | None = None
    cancel: threading.Event = field(default_factory=threading.Event)


class Discoveries:
    """The discovery jobs of one instance.

    Parameters
    ----------
    directory
        Where each job's directory goes (``DATA_DIR/discoveries``).
    dcs
        Makes a (not yet connected) client for a plan: each job connects its own.
    """

    def __init__(self, directory: Path, dcs: Callable[[Plan], DcsClient]) -> None:
        self.directory = directory
        self._dcs = dcs
        self._jobs: dict[str, Job] = {}
        self._live: dict[str, _Running] = {}
        self._lock = threading.Lock()
        self._workers = Workers(1, "discovery")
        self._idle = threading.Event()  # no job running
        self._idle.set()
        self._read_kept()

    # ------------------------------------------------------------------ asking
    def submit(
        self,
        plan_id: str,
        plan: Plan,
        start: datetime,
        end: datetime,
        by: str,
        *,
        pvs: Sequence[str] = (),
        mvs: Sequence[str] = (),
    ) -> Job:
        """Queue a discovery of ``plan`` over ``[start, end]``.

        Raises
        ------
        DataFileError
            When ``pvs`` or ``mvs`` names a tag the plan does not have, or the window is
            empty (nothing queued).
        DiscoveryBusyError
            When :data:`WAITING` jobs wait already.
        """
        if end <= start:
            raise DataFileError("discovery", "end", end.isoformat(), "must be after start")
        discovery_pairs(plan, pvs, mvs)  # the tags checked before anything is queued
        with self._lock:
            waiting = sum(j.state == "queued" for j in self._jobs.values())
            if waiting >= WAITING:
                raise DiscoveryBusyError(
                    f"{waiting} discoveries wait already: ask again when one has ended"
                )
            job = Job(
                uuid.uuid4().hex,
                plan_id,
                start,
                end,
                tuple(pvs),
                tuple(mvs),
                by,
                datetime.now(UTC),
            )
            self._jobs[job.id] = job
            self._live[job.id] = _Running()
        self._keep(job)
        self._workers.submit(lambda: self._run(job.id, plan))
        _log.info("discovery queued", job=job.id, plan=plan_id, by=by)
        return job

    def get(self, job_id: str) -> Job | None:
        """The job, or ``None``."""
        with self._lock:
            return self._jobs.get(job_id)

    def all(self) -> list[Job]:
        """Every job, the newest first."""
        with self._lock:
            jobs = list(self._jobs.values())
        return sorted(jobs, key=lambda j: j.created_at, reverse=True)

    def result(self, job_id: str) -> dict[str, Any] | None:
        """A finished job's ``discover.json``, or ``None`` (none written)."""
        path = self.directory / job_id / DISCOVER_FILE
        if not path.is_file():
            return None
        doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return doc

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a job that has not ended (a queued one never starts); the job, or
        ``None`` when there is no such job."""
        with self._lock:
            job, live = self._jobs.get(job_id), self._live.get(job_id)
            if job is None or job.state in _OVER or live is None:
                return job
            live.cancel.set()
            loop, task = live.loop, live.task
        if loop is not None and task is not None:
            with contextlib.suppress(RuntimeError):  # its loop closed as it ended
                loop.call_soon_threadsafe(task.cancel)
        return self.get(job_id)

    def close(self) -> None:
        """Every job cancelled; the one running (cancelled at its next await, its DCS
        session closed) is waited for up to :data:`CLOSE_WAIT_S`, then left to its
        thread (a daemon: the service's exit does not wait longer)."""
        for job in self.all():
            self.cancel(job.id)
        self._workers.shutdown()
        self._idle.wait(CLOSE_WAIT_S)

    # ------------------------------------------------------------------ the thread
    def _run(self, job_id: str, plan: Plan) -> None:
        self._idle.clear()
        try:
            self._run_job(job_id, plan)
        finally:
            self._idle.set()

    def _run_job(self, job_id: str, plan: Plan) -> None:
        job = self._update(job_id)
        live = self._live[job_id]
        if live.cancel.is_set():
            self._update(job_id, state="cancelled", doing="cancelled before it began")
            return
        self._update(job_id, state="running", doing="reading the history")
        try:
            asyncio.run(self._discover(job, plan, live))
        except (asyncio.CancelledError, _CancelledError):
            self._update(job_id, state="cancelled", doing="cancelled")
        except StepAgentError as exc:
            self._update(job_id, state="failed", doing="failed", error=str(exc))
        except Exception as exc:  # a bug in one discovery never reaches the service
            _log.exception("discovery failed", job=job_id)
            self._update(
                job_id, state="failed", doing="failed", error=f"{type(exc).__name__}: {exc}"
            )
        else:
            self._update(job_id, state="done", fraction=1.0, doing="done")

    async def _discover(self, job: Job, plan: Plan, live: _Running) -> None:
        def progress(fraction: float, doing: str) -> None:
            if live.cancel.is_set():
                raise _CancelledError
            self._update(job.id, fraction=fraction, doing=doing)

        async with self._dcs(plan) as dcs:
            # Cancellable from here on, not inside the connection's handshake (which
            # would leave its socket open): a cancel while it connected is seen now.
            with self._lock:
                live.loop, live.task = asyncio.get_running_loop(), asyncio.current_task()
            if live.cancel.is_set():
                raise _CancelledError
            await discover(
                plan,
                dcs,
                job.start,
                job.end,
                self.directory / job.id,
                pvs=job.pvs,
                mvs=job.mvs,
                progress=progress,
                plan_file=job.plan,
            )

    # ------------------------------------------------------------------ keeping
    def _update(self, job_id: str, **changes: Any) -> Job:
        with self._lock:
            job = self._jobs[job_id]
            if changes:
                if changes.get("state") in _OVER:
                    changes["ended_at"] = datetime.now(UTC)
                job = self._jobs[job_id] = replace(job, **changes)
                if job.state in _OVER:
                    self._live.pop(job_id, None)
        if changes.keys() - {"fraction", "doing"}:  # a state's change is kept on disk
            self._keep(job)
        return job

    def _keep(self, job: Job) -> None:
        where = self.directory / job.id
        try:
            where.mkdir(parents=True, exist_ok=True)
            tmp = where / (JOB_FILE + ".tmp")
            tmp.write_text(json.dumps(job.to_dict(), indent=2), encoding="utf-8")
            tmp.replace(where / JOB_FILE)
        except OSError as exc:  # the job goes on; only its record after a restart is lost
            _log.warning("discovery job not kept on disk", job=job.id, error=str(exc))

    def _read_kept(self) -> None:
        """The jobs of earlier starts, from their directories; one that had not ended is
        ``interrupted`` (its thread went with the process)."""
        if not self.directory.is_dir():
            return
        for path in sorted(self.directory.glob(f"*/{JOB_FILE}")):
            try:
                job = Job.from_dict(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError, KeyError, TypeError) as exc:
                _log.warning("discovery job unreadable", path=str(path), error=str(exc))
                continue
            if job.state not in _OVER:
                job = replace(
                    job,
                    state="interrupted",
                    doing="the service stopped while it ran",
                    ended_at=datetime.now(UTC),
                )
                self._keep(job)
            self._jobs[job.id] = job
