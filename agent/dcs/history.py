"""The pieces of a chunked history read: the windows, each read with both time bounds
(some servers refuse an open-ended read), and the value in force at the start, the last
one stored before it (a value stored on change, a mode, may be days old)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from datetime import datetime, timedelta

from asyncua.common.node import Node
from asyncua.ua import uaerrors

from agent.dcs.reading import samples_of
from agent.records.samples import Samples

__all__ = ["HISTORY_LOOKBACK_DAYS", "in_force_at", "windows"]

#: How far back a history read looks for the value in force at its start, days.
HISTORY_LOOKBACK_DAYS = 31


async def in_force_at(node: Node, start: datetime, timeout_s: float) -> Samples:
    """The value in force at ``start``: the last one stored before it (within
    :data:`HISTORY_LOOKBACK_DAYS`), read backwards, one value, both bounds; none when
    nothing was stored then (answered ``GoodNoData``, or ``BadNoData`` as several stacks
    answer it).

    Parameters
    ----------
    node
        The tag's asyncua node.
    start
        The instant (UTC).
    timeout_s
        How long the read may take, s.
    """
    async with asyncio.timeout(timeout_s):
        try:
            last = await node.read_raw_history(
                start, start - timedelta(days=HISTORY_LOOKBACK_DAYS), numvalues=1
            )
        except uaerrors.BadNoData:  # several stacks' "nothing stored then" (not GoodNoData)
            return Samples.empty()
    return samples_of(last[:1]).before(start)


def windows(start: datetime, end: datetime, chunk_s: float) -> Iterator[tuple[datetime, datetime]]:
    """The windows of ``chunk_s`` seconds from ``start`` to ``end`` (the last one shorter),
    each ``(from, to)`` (UTC)."""
    t = start
    while t < end:
        t1 = min(t + timedelta(seconds=chunk_s), end)
        yield t, t1
        t = t1
