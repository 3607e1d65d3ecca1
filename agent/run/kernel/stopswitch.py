"""A run's stop switch: set by whoever ends a test early, saying who and why, so that the
run's record (its journal, the service's catalog, the operator's page) names the cause.

An operator's STOP (the API, Ctrl-C) is ``operator_abort`` with the operator's name; the
service stopping (SIGTERM) is ``service_stopped``. The first word wins: a STOP that comes
while the service is already stopping does not rename the cause. Setting it returns at
once; nothing on the way to the return waits on it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any, Literal, TypeVar

from agent.run.kernel.monitor import Abort, AbortCause

__all__ = ["StopSwitch", "abort_of", "unless_stopped"]

T = TypeVar("T")

OPERATOR = "operator abort"  # what a plain stop event (no switch) stands for


class StopSwitch(asyncio.Event):
    """An ``asyncio.Event`` (the runner's ``stop``) that keeps why it was set."""

    def __init__(self) -> None:
        super().__init__()
        self.abort: Abort | None = None

    def request(self, cause: AbortCause, message: str) -> None:
        """End the test with ``cause`` and ``message`` (the first request's stand)."""
        if self.abort is None:
            self.abort = Abort(cause, message)
        self.set()


def abort_of(stop: asyncio.Event, default: str = OPERATOR) -> Abort:
    """The abort a set stop event stands for: the switch's own, else an operator's abort
    saying ``default``."""
    if isinstance(stop, StopSwitch) and stop.abort is not None:
        return stop.abort
    return Abort(AbortCause.OPERATOR_ABORT, default)


async def unless_stopped(work: Coroutine[Any, Any, T], stop: asyncio.Event) -> T | Literal[False]:
    """``work``'s result, or ``False`` as soon as ``stop`` is set: ``work`` is then
    cancelled and awaited, so a STOP never waits behind it (the gate reading a slow
    historian, a DCS that takes the connection and never answers). A STOP set when
    ``work`` has just finished wins too (nothing is started after it); a failure of
    ``work`` before the STOP is raised.
    """
    job = asyncio.ensure_future(work)  # awaited to its end on every path below
    stopped = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait({job, stopped}, return_when=asyncio.FIRST_COMPLETED)
    finally:  # done, or cut short: by the STOP, or by our own cancellation
        job.cancel()
        stopped.cancel()
        await asyncio.wait({job, stopped})
    if stop.is_set() and (job.cancelled() or job.exception() is None):
        return False
    return job.result()
