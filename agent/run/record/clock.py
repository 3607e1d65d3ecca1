"""The run's clock: the wall clock on a plant, the simulation's in lockstep.

A run's tasks (writer, recorder, monitor, heartbeat) each wait for their next time with
``await clock.sleep_until(t)``. On a plant that is real waiting. In lockstep, plant time
moves only when the agent advances the simulation, so :class:`LockstepClock` waits until
every task of the run is waiting, then advances the simulation to the earliest time any
of them asked for and wakes those whose time has come — a four-hour test runs in seconds,
and the same way every time.
"""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Protocol

from agent.run.record.shield import shielded

__all__ = ["Clock", "LockstepClock", "WallClock"]

ADVANCE_TIMEOUT_S = 60.0  # wall-clock bound of one advance of the simulation, s


class Clock(Protocol):
    """What the run needs of time."""

    def now(self) -> datetime:
        """The present, UTC."""
        ...

    async def sleep_until(self, when: datetime) -> None:
        """Return once ``when`` has come."""
        ...

    def join(self) -> None:
        """A task of the run starts taking part in the clock."""
        ...

    async def leave(self) -> None:
        """A task of the run stops taking part."""
        ...


class WallClock:
    """Real time (UTC)."""

    def now(self) -> datetime:
        """The present, UTC."""
        return datetime.now(UTC)

    async def sleep_until(self, when: datetime) -> None:
        """Sleep until ``when`` (at once when it has passed)."""
        delay = (when - self.now()).total_seconds()
        if delay > 0:
            await asyncio.sleep(delay)

    def join(self) -> None:
        """Nothing to do: real time moves by itself."""

    async def leave(self) -> None:
        """Nothing to do: real time moves by itself."""


class LockstepClock:
    """Plant time that moves when every participant waits.

    The last participant to start waiting advances the simulation itself, inside its own
    ``sleep_until`` (no task of the clock's own), so a failed advance raises in a task of
    the run's task group, which then cancels the others.

    Parameters
    ----------
    start
        Plant time now (UTC), e.g. the simulation's ``SimTime``.
    advance
        Advances the simulation by a number of seconds and returns the new plant time
        (``Simulation.Advance`` over OPC UA, or the plant itself in-process).
    """

    def __init__(self, start: datetime, advance: Callable[[float], Awaitable[datetime]]) -> None:
        self._now = start
        self._advance = advance
        self._participants = 0
        self._waiting: dict[int, datetime] = {}
        self._seq = itertools.count()
        self._cond = asyncio.Condition()

    def now(self) -> datetime:
        """Plant time, UTC."""
        return self._now

    def join(self) -> None:
        """A task of the run takes part. Join every task before any of them waits, or
        the first to wait would move plant time on without the others."""
        self._participants += 1

    async def leave(self) -> None:
        """A task of the run is done: the others no longer wait for it."""
        async with self._cond:
            self._participants -= 1
            self._cond.notify_all()

    async def _step(self, target: datetime) -> None:
        self._now = await self._advance((target - self._now).total_seconds())

    async def sleep_until(self, when: datetime) -> None:
        """Wait for plant time ``when``; the last waiter advances the simulation."""
        if when <= self._now:
            return
        token = next(self._seq)
        async with self._cond:
            self._waiting[token] = when
            self._cond.notify_all()
            try:
                while self._now < when:
                    # Only waits still in the future count: a task whose time has come
                    # must run and ask again before plant time may move on.
                    pending = [t for t in self._waiting.values() if t > self._now]
                    if len(pending) >= self._participants:
                        target = min(pending)
                        # Shielded: a sibling's abort must not cut an advance in half
                        # (the plant stepped but its new values not all published), and
                        # the clock must know where the plant is when it completes.
                        await shielded(self._step(target), ADVANCE_TIMEOUT_S)
                        self._cond.notify_all()
                    else:
                        await self._cond.wait()
            finally:
                del self._waiting[token]
