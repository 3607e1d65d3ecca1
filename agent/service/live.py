"""A run the service is running now, as the API sees it: its stop switch, its events for
the subscribers of ``/runs/{id}/events``, and its catalog entry kept up to date.

The run tells the service of its directory, states and progress from inside its own
tasks; none of that may wait on the database. Catalog updates therefore go through one
:class:`DbWriter` task that applies them in order in a thread of its own (not the event
loop's default pool, not the audit log's: nothing a request sends queues in front of a
run's end), and events go to each subscriber's queue at once (a slow subscriber loses old
progress, never a state). The writer's backlog is bounded: past :data:`BACKLOG` updates
waiting, a progress update is dropped (the next one says more); a state or a run's end
is never dropped.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy.orm import Session

from agent.logs import get_logger
from agent.run.kernel.stopswitch import StopSwitch
from agent.run.parts.moves import Move
from agent.run.record.rundir import RunDir
from agent.run.record.runstate import FINAL, RunState
from agent.run.runner import Progress
from agent.service.catalog import update_run
from agent.service.db import Database

__all__ = ["DbWriter", "LiveRun"]

_log = get_logger(__name__)
PROGRESS_EVERY_S = 2.0  # wall time between progress writes to the catalog, s
QUEUE_LIMIT = 200  # events a subscriber may fall behind before old progress is dropped
BACKLOG = 1000  # catalog updates waiting past which a progress update is dropped


class DbWriter:
    """Applies catalog updates in order, in a thread of its own (one task of the service)."""

    def __init__(self, db: Database) -> None:
        self._db = db
        self._queue: asyncio.Queue[Callable[[Session], None] | None] = asyncio.Queue()
        self._stopped = asyncio.Event()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="catalog")
        self.dropped = 0  #: progress updates dropped on a full backlog

    def put(self, work: Callable[[Session], None], *, droppable: bool = False) -> None:
        """Queue an update (returns at once); a ``droppable`` one (progress) is dropped
        when :data:`BACKLOG` updates are waiting already."""
        if droppable and self._queue.qsize() >= BACKLOG:
            self.dropped += 1
            return
        self._queue.put_nowait(work)

    def _apply(self, work: Callable[[Session], None]) -> None:
        with self._db.session() as session:
            work(session)

    async def flush(self) -> None:
        """Wait until every update queued so far is applied, or until the writer has
        stopped (closed or cancelled: then nothing more will be applied)."""
        joined = asyncio.ensure_future(self._queue.join())
        stopped = asyncio.ensure_future(self._stopped.wait())
        try:
            await asyncio.wait({joined, stopped}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            joined.cancel()
            stopped.cancel()

    async def run(self) -> None:
        """Apply updates until :meth:`close`; a failed update is logged, not fatal."""
        loop = asyncio.get_running_loop()
        try:
            while (work := await self._queue.get()) is not None:
                try:
                    await loop.run_in_executor(self._executor, self._apply, work)
                except Exception:  # a catalog update must never stop the service's runs
                    _log.exception("catalog update failed")
                finally:
                    self._queue.task_done()
            self._queue.task_done()
        finally:
            self._stopped.set()
            self._executor.shutdown(wait=False)

    def close(self) -> None:
        """End :meth:`run` once what is queued is applied."""
        self._queue.put_nowait(None)


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _soft_dict(soft: tuple[float | None, float | None] | None) -> dict[str, float | None]:
    lo, hi = soft if soft is not None else (None, None)
    return {"soft_low": lo, "soft_high": hi}


def _move_dict(move: Move | None, started_at: datetime | None) -> dict[str, Any] | None:
    """A move as JSON, with its plant time (ISO 8601) beside its seconds from the start."""
    if move is None:
        return None
    when = started_at + timedelta(seconds=move.t_s) if started_at is not None else None
    return {**asdict(move), "time": when.isoformat() if when is not None else None}


def progress_dict(p: Progress) -> dict[str, Any]:
    """A progress line as JSON: times (``now`` and ``started_at``: plant time, ISO 8601,
    in ``zone``), moves (the last made and the next designed, each with its plant
    time), every MV and CV against its limits (a CV's soft limits too, ``null`` where it
    has none), and the latest refit of the data so far (``model``: a plan with
    ``stop_when``)."""
    d = asdict(p)
    d["last_move"] = _move_dict(p.last_move, p.started_at)
    d["next_move"] = _move_dict(p.next_move, p.started_at)
    d["now"] = p.now.isoformat() if p.now is not None else None
    d["started_at"] = p.started_at.isoformat() if p.started_at is not None else None
    d["zone"] = "UTC"  # the plant's clock, as the run records it
    d["mvs"] = [{"tag": t, "value": v, "low": lo, "high": hi} for t, v, lo, hi in p.mvs]
    d["cvs"] = [
        {"tag": t, "value": v, "low": lo, "high": hi, **_soft_dict(p.soft.get(t))}
        for t, v, lo, hi in p.cvs
    ]
    del d["soft"]  # in each CV's entry
    d["model"] = p.model.to_dict() if p.model is not None else None  # the latest refit's
    return dict(_jsonable(d))


class LiveRun:
    """One run in progress: an observer of the runner, a source of events.

    Parameters
    ----------
    run_id
        The catalog id.
    plan
        The plan's id.
    writer
        The catalog writer.
    """

    def __init__(self, run_id: str, plan: str, writer: DbWriter) -> None:
        self.id = run_id
        self.plan = plan
        self.stop = StopSwitch()
        self.state = "STARTING"
        self.reason = ""  # the state's summary, as the run said it (a new subscriber's too)
        self.run_dir: RunDir | None = None
        self._writer = writer
        self._queues: set[asyncio.Queue[dict[str, Any] | None]] = set()
        self._last_write = -math.inf
        self._unwritten: dict[str, Any] | None = None  # the latest progress, not in the catalog
        self.ended = asyncio.Event()
        self._end: dict[str, Any] | None = None  # the last event, once the run is over

    # ------------------------------------------------------------ the runner's observer
    def created(self, rd: RunDir) -> None:
        """The run directory exists."""
        self.run_dir = rd
        path = str(rd.path)
        self._writer.put(lambda s: update_run(s, self.id, run_dir=path))

    def state_changed(self, state: RunState, reason: str) -> None:
        """The run entered ``state``: to the catalog (the latest progress first, when the
        catalog's is older: an ended run's entry says where it ended) and every
        subscriber."""
        self.state = state.value
        self.reason = reason
        latest, self._unwritten = self._unwritten, None
        if latest is not None:  # where the test got to, as the run's entry keeps it from now on
            self._writer.put(lambda s: update_run(s, self.id, progress=latest))
        self._writer.put(lambda s: update_run(s, self.id, state=state.value, reason=reason))
        self._send({"event": "state", "state": state.value, "reason": reason})

    def progress(self, p: Progress) -> None:
        """A scan: to every subscriber; to the catalog every few seconds."""
        d = progress_dict(p)
        self._send({"event": "progress", **d}, droppable=True)
        now = time.monotonic()
        self._unwritten = d
        if now - self._last_write >= PROGRESS_EVERY_S or p.remaining_s == 0:
            self._last_write, self._unwritten = now, None
            self._writer.put(lambda s: update_run(s, self.id, progress=d), droppable=True)

    # ------------------------------------------------------------ subscribers
    def _send(self, event: dict[str, Any], *, droppable: bool = False) -> None:
        for q in list(self._queues):
            if droppable and q.qsize() >= QUEUE_LIMIT:
                continue  # this subscriber is behind: skip a progress line, never a state
            q.put_nowait(event)

    def finish(self, summary: dict[str, Any]) -> None:
        """The run is over: the last event, then the end of every stream (a stream that
        subscribes later gets the last event alone)."""
        self._end = {"event": "end", **summary}
        self.state = summary.get("state", self.state)
        self.reason = summary.get("reason", self.reason)
        self._send(self._end)
        for q in list(self._queues):
            q.put_nowait(None)
        self.ended.set()

    async def events(self) -> AsyncIterator[dict[str, Any]]:
        """This run's events from now until it ends; its last event alone once it is over
        (a stream the API opened while the run was live, and began after it ended)."""
        if self._end is not None:
            yield self._end
            return
        q: asyncio.Queue[dict[str, Any] | None] = asyncio.Queue()
        self._queues.add(q)
        try:
            q.put_nowait({"event": "state", "state": self.state, "reason": self.reason})
            while (event := await q.get()) is not None:
                yield event
        finally:
            self._queues.discard(q)

    @property
    def end(self) -> dict[str, Any] | None:
        """The run's end as its streams got it (``None`` while it runs): its state,
        reason, cause and returns."""
        return None if self._end is None else {k: v for k, v in self._end.items() if k != "event"}

    @property
    def over(self) -> bool:
        """The run reached a final state (or ended without one)."""
        return self.ended.is_set() or self.state in {s.value for s in FINAL}
