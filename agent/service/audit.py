"""The audit log's writer: rows written in batches by a thread of its own, its backlog
bounded, and a flood's refused attempts counted together.

It is not the catalog writer (:class:`agent.service.live.DbWriter`): no request, however
many, queues anything in front of a run's catalog entry, and no audit row waits in the
event loop's default thread pool. Rows beyond :data:`BACKLOG` are dropped and their
number written as one row; refusals that cost nothing to answer (a locked-out sign-in, a
full password pool) are counted per user, action and answer and written as one row
every :data:`COALESCE_S`.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime

from agent.logs import get_logger
from agent.service.db import Database
from agent.service.schema import AuditRow

__all__ = ["BACKLOG", "COALESCE_S", "AuditLog"]

_log = get_logger(__name__)
BACKLOG = 1000  # audit rows that may wait to be written; more are counted, not kept
BATCH = 200  # rows written in one transaction
COALESCE_S = 5.0  # counted refusals are written at most this often, s
MAX_COUNTED = 1000  # (user, action, answer) keys counted apart; more are counted as user "*"


class AuditLog:
    """The audit rows of one service, written off the event loop.

    Parameters
    ----------
    db
        The database.
    instance
        This instance's name (each row's).
    clock
        Monotonic seconds, for :data:`COALESCE_S`.
    """

    def __init__(
        self,
        db: Database,
        instance: str,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._db = db
        self._instance = instance
        self._clock = clock
        self._rows: list[AuditRow] = []
        self._dropped = 0
        self._counted: dict[tuple[str, str, int], tuple[int, datetime]] = {}
        self._wake = asyncio.Event()
        self._closing = False
        self._flushing = False
        self._idle = asyncio.Event()
        self._idle.set()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="audit")

    def put(self, user: str, action: str, status: int, detail: str = "") -> None:
        """An action to audit (returns at once; dropped, and counted, when the backlog
        is full)."""
        if len(self._rows) >= BACKLOG:
            self._dropped += 1
        else:
            self._rows.append(self._row(user, action, status, detail, datetime.now(UTC)))
        self._idle.clear()
        self._wake.set()

    def count(self, user: str, action: str, status: int) -> None:
        """An attempt refused before any work: counted with its like, written together."""
        key = (user, action, status)
        if key not in self._counted and len(self._counted) >= MAX_COUNTED:
            key = ("*", action, status)
        n, first = self._counted.get(key, (0, datetime.now(UTC)))
        self._counted[key] = (n + 1, first)
        self._idle.clear()

    @property
    def backlog(self) -> int:
        """Rows waiting to be written."""
        return len(self._rows)

    def _row(self, user: str, action: str, status: int, detail: str, at: datetime) -> AuditRow:
        return AuditRow(
            at=at,
            instance=self._instance,
            user=user[:80],
            action=action[:200],
            status=status,
            detail=detail,
        )

    def _take_counted(self) -> list[AuditRow]:
        rows = [
            self._row(user, action, status, f"{n} such attempts since {first.isoformat()}", first)
            for (user, action, status), (n, first) in self._counted.items()
        ]
        self._counted.clear()
        if self._dropped:
            rows.append(
                self._row(
                    "-",
                    "audit",
                    0,
                    f"{self._dropped} audit rows dropped: more than {BACKLOG} were waiting",
                    datetime.now(UTC),
                )
            )
            self._dropped = 0
        return rows

    async def run(self) -> None:
        """Write rows until :meth:`close`; a failed batch is logged, not fatal."""
        loop = asyncio.get_running_loop()
        now = self._clock or loop.time
        last_counted = now()
        try:
            while True:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), COALESCE_S)
                self._wake.clear()
                batch, self._rows = self._rows[:BATCH], self._rows[BATCH:]
                if self._closing or self._flushing or now() - last_counted >= COALESCE_S:
                    batch += self._take_counted()
                    last_counted = now()
                if batch:
                    try:
                        await loop.run_in_executor(self._executor, self._write, batch)
                    except Exception:  # the audit log must never stop the service
                        _log.exception("audit rows not written", rows=len(batch))
                if self._rows or ((self._counted or self._dropped) and self._flushing):
                    self._wake.set()
                elif not (self._counted or self._dropped):
                    self._flushing = False
                    self._idle.set()
                    if self._closing:
                        return
                elif self._closing:
                    self._wake.set()
        finally:
            self._idle.set()  # nothing more will be written: no flush waits on it
            self._executor.shutdown(wait=False)

    def _write(self, rows: list[AuditRow]) -> None:
        with self._db.session() as session:
            session.add_all(rows)

    async def flush(self) -> None:
        """Until every row and count so far is written (counts at once, not after
        :data:`COALESCE_S`)."""
        self._flushing = True
        self._wake.set()
        await self._idle.wait()

    def close(self) -> None:
        """End :meth:`run` once what is waiting is written."""
        self._closing = True
        self._wake.set()
