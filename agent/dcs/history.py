"""The pieces of a chunked history read: the windows, each read with both time bounds
(some servers refuse an open-ended read), each window's raw values as arrays (decoded
off the wire by :mod:`agent.dcs.historywire`, by asyncua where that declines), and the
value in force at the start, the last one stored before it (a value stored on change, a
mode, may be days old)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from datetime import datetime, timedelta
from typing import Any

from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.common.node import Node
from asyncua.ua import uaerrors
from asyncua.ua.ua_binary import struct_from_binary

from agent.dcs.historywire import decode
from agent.dcs.reading import samples_of
from agent.records.samples import Samples

__all__ = ["HISTORY_LOOKBACK_DAYS", "in_force_at", "raw_samples", "windows"]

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


async def raw_samples(
    uaclient: UaClient, node: ua.NodeId, start: datetime, end: datetime
) -> Samples:
    """The raw history of ``node`` from ``start`` to ``end`` (UTC, bounds returned), every
    continuation point followed, as asyncua's ``read_raw_history`` reads it; each reply
    decoded straight into arrays (:func:`~agent.dcs.historywire.decode`: a month of 1 s
    values without an object per value), by asyncua where that declines.

    A window answered ``BadNoData`` (several stacks' answer where the specification says
    ``GoodNoData``) holds no values.

    Raises
    ------
    asyncua.ua.UaStatusCodeError
        The server refused the read, or answered with other than one result.
    """
    details = ua.ReadRawModifiedDetails(
        IsReadModified=False, StartTime=start, EndTime=end, NumValuesPerNode=0, ReturnBounds=True
    )
    parts: list[Samples] = []
    point: bytes | None = None
    while True:
        params = ua.HistoryReadParameters(
            HistoryReadDetails=details,
            TimestampsToReturn=ua.TimestampsToReturn.Both,
            ReleaseContinuationPoints=False,
            NodesToRead=[ua.HistoryReadValueId(NodeId=node, ContinuationPoint=point)],
        )
        data = await uaclient._send_request(ua.HistoryReadRequest(Parameters=params))
        status, samples, following = _reply(data)
        if status == ua.StatusCodes.BadNoData:  # several stacks' "nothing stored then"
            return Samples.joined(parts)
        ua.StatusCode(status).check()
        parts.append(samples)
        if not following or following == point:  # no more, or a server not moving on
            return Samples.joined(parts)
        point = following


def _reply(data: Any) -> tuple[int, Samples, bytes | None]:
    """A HistoryRead reply's one result: its status, its values and its continuation
    point (a reply of another number of results is the server's fault)."""
    decoded = decode(bytes(data))  # bytes(): the reply from where asyncua would read it
    if decoded is not None:
        header, chunks = decoded
        header.ServiceResult.check()
        if len(chunks) != 1:
            raise ua.uaerrors.BadUnexpectedError()
        (chunk,) = chunks
        return chunk.status, chunk.samples, chunk.continuation
    response = struct_from_binary(ua.HistoryReadResponse, data)
    response.ResponseHeader.ServiceResult.check()
    if len(response.Results) != 1:
        raise ua.uaerrors.BadUnexpectedError()
    (result,) = response.Results
    values = result.HistoryData.DataValues if result.StatusCode.is_good() else []
    return result.StatusCode.value, samples_of(values), result.ContinuationPoint
