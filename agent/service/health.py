"""The service's health, kept in the background and answered from memory.

One :class:`HealthWatch` per service holds one OPC UA session to its DCS (connected at
start, reconnected with backoff when lost; asyncua's own watchdog notices a loss) and
pings the database at an interval. ``GET /api/v1/health`` reads what it last saw: a
call costs no session, no handshake and no database round trip, however often it comes.
Nothing in it is on a run's path: runs open their own sessions, and a watch that cannot
connect only says so.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from agent.dcs.client import DcsClient
from agent.errors import StepAgentError
from agent.logs import get_logger
from agent.service.db import Database

__all__ = ["DcsHealth", "HealthWatch"]

_log = get_logger(__name__)


@dataclass(frozen=True)
class DcsHealth:
    """What the watch knows of its DCS session.

    Attributes
    ----------
    connected
        The session is up (``None``: no plan names a DCS, so none is held).
    since
        When it came up or went down (UTC).
    error
        Why it is down, in words (``""`` when up).
    """

    connected: bool | None
    since: datetime | None
    error: str = ""


class HealthWatch:
    """Keeps the service's view of its database and DCS.

    Parameters
    ----------
    db
        The service's database.
    client
        Makes a (not yet connected) client of the DCS, or ``None`` when no valid plan
        names one.
    endpoint
        The DCS endpoint, as shown to a signed-in caller.
    interval_s
        How often the database is pinged, s.
    max_backoff_s
        Longest wait between two connection attempts, s (the first is 1 s, doubling).
    """

    def __init__(
        self,
        db: Database,
        client: Callable[[], DcsClient | None],
        *,
        endpoint: str | None,
        interval_s: float = 5.0,
        max_backoff_s: float = 60.0,
    ) -> None:
        self._db = db
        self._client = client
        self.endpoint = endpoint
        self._interval = interval_s
        self._max_backoff = max_backoff_s
        self.db_ok: bool | None = None
        self.dcs = DcsHealth(connected=None, since=None, error="not connected yet")
        self.sessions_opened = 0  # OPC UA sessions this watch has opened (one per connect)

    @property
    def ok(self) -> bool:
        """The database answers and the DCS session is up (or none is needed)."""
        return bool(self.db_ok) and self.dcs.connected is not False

    async def run(self) -> None:
        """Watch until cancelled."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._watch_db(), name="health: database")
            tg.create_task(self._watch_dcs(), name="health: DCS")

    async def _watch_db(self) -> None:
        while True:
            try:
                self.db_ok = await asyncio.to_thread(self._db.ping)
            except Exception:  # a health watch never ends the service: it says "down"
                _log.exception("health: database ping failed")
                self.db_ok = False
            await asyncio.sleep(self._interval)

    async def _watch_dcs(self) -> None:
        delay = 1.0
        while True:
            client = self._client()
            if client is None:
                self.dcs = DcsHealth(None, None, "no valid plan names a DCS")
                return
            try:
                self.sessions_opened += 1
                await client.connect()
            except Exception as exc:  # refused, unreachable, a bug: said, never fatal
                if not isinstance(exc, StepAgentError):
                    _log.exception("health: DCS connect failed")
                self._down(str(exc) or type(exc).__name__)
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, self._max_backoff)
                continue
            self.dcs = DcsHealth(True, datetime.now(UTC))
            delay = 1.0
            try:
                await client.lost.wait()
                self._down("the connection was lost")
            finally:
                await client.close()  # bounded by the client's own timeout

    def _down(self, why: str) -> None:
        if self.dcs.connected is not False or self.dcs.error != why:
            _log.warning("health: DCS not connected", endpoint=self.endpoint, reason=why)
            self.dcs = DcsHealth(False, datetime.now(UTC), why)

    def details(self) -> dict[str, Any]:
        """The database and DCS parts of a signed-in caller's health report."""
        return {
            "database": {"ok": self.db_ok, "url": self._db.shown},
            "dcs": {
                "endpoint": self.endpoint,
                "connected": self.dcs.connected,
                "since": self.dcs.since.isoformat() if self.dcs.since else None,
                "error": self.dcs.error,
            },
        }
