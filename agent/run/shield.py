"""Work that must finish even when the task awaiting it is cancelled, within a time bound.

The return of the MVs must not be cut short by the cancellation that ended the run
(Ctrl-C, a failing sibling task), and a step of the simulation's clock must not be cut
in half (the plant stepped but its new values not all published).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

__all__ = ["shielded"]

T = TypeVar("T")


async def shielded(coro: Awaitable[T], timeout_s: float) -> T:
    """Run ``coro`` to its end even if the caller is cancelled, within ``timeout_s``.

    The cleanup of a run must not be cut short by the cancellation that ended the run
    (Ctrl-C, a failing sibling task); it is bounded in wall time instead. When the caller
    is cancelled meanwhile, the cleanup still completes, then the cancellation goes on.

    Raises
    ------
    TimeoutError
        When ``coro`` did not finish in time (it is then cancelled).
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
    if cancelled:
        raise asyncio.CancelledError
    return result
