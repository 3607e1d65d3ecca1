"""Work that must finish even when the task awaiting it is cancelled, within a time bound.

The return of the MVs must not be cut short by the cancellation that ended the run
(Ctrl-C, a failing sibling task), and a step of the simulation's clock must not be cut
in half (the plant stepped but its new values not all published).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

__all__ = ["shielded", "timed_out"]

T = TypeVar("T")


async def shielded(coro: Awaitable[T], timeout_s: float) -> T:
    """Run ``coro`` to its end even if the caller is cancelled, within ``timeout_s``.

    The cleanup of a run must not be cut short by the cancellation that ended the run
    (Ctrl-C, a failing sibling task); it is bounded in wall time instead. When the caller
    is cancelled meanwhile, the cleanup still completes, then the cancellation goes on,
    however the cleanup ended: a cancel is never swallowed, and the caller never needs
    ``Task.cancelling()`` to find out (Python 3.11's TaskGroup leaves that count raised
    after a child fails while the group is exiting, cpython#116720).

    Raises
    ------
    TimeoutError
        When ``coro`` did not finish in time (it is then cancelled).
    asyncio.CancelledError
        When the caller was cancelled meanwhile, once ``coro`` has ended; its exception,
        if it raised one (a ``TimeoutError``), is the cause.
    """

    async def bounded() -> T:
        async with asyncio.timeout(timeout_s):
            return await coro

    # A task outside any task group, and the only kind: awaited to its end on every path.
    task = asyncio.ensure_future(bounded())
    cancelled = False
    while True:
        try:
            result = await asyncio.shield(task)
            break
        except asyncio.CancelledError:
            if task.done():
                raise
            cancelled = True
        except BaseException as exc:
            if cancelled:
                raise asyncio.CancelledError from exc
            raise
    if cancelled:
        raise asyncio.CancelledError
    return result


def timed_out(exc: BaseException) -> bool:
    """The exception :func:`shielded` raised says its work ran out of time (whether or
    not the caller was cancelled meanwhile)."""
    return isinstance(exc, TimeoutError) or isinstance(exc.__cause__, TimeoutError)
