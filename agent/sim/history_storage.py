"""asyncua history storage backed by the simulated plant's own historian.

asyncua's built-in storages fail here (writes without timestamps break them, rows come
back out of time order, pruning follows the wall clock), so HistoryRead is answered from
:class:`agent.sim.historian.Historian` directly: raw values with SourceTimestamps in
simulation time, in the order asked, with continuation points for long reads.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from typing import Any

from asyncua import ua
from asyncua.server.history import HistoryStorageInterface

from agent.sim.historian import Historian

__all__ = ["PlantHistoryStorage"]


class PlantHistoryStorage(HistoryStorageInterface):  # type: ignore[misc]  # asyncua is Any to mypy
    """Serve raw history of the plant's tags.

    Parameters
    ----------
    historian
        The plant's historian.
    node_to_tag
        NodeId -> ``TAG.PARAM`` for every historised node.
    start
        The plant's time zero (UTC).
    max_values
        Values per response before a continuation point is returned.
    """

    def __init__(
        self,
        historian: Historian,
        node_to_tag: dict[ua.NodeId, str],
        start: datetime,
        max_values: int = 10_000,
    ) -> None:
        super().__init__(max_values)
        self._historian = historian
        self._tags = node_to_tag
        self._start = start

    async def init(self) -> None:
        """Nothing to open: the archive lives in the plant."""

    async def new_historized_node(
        self, node_id: ua.NodeId, period: timedelta | None, count: int = 0
    ) -> None:
        """Historisation is configured by the plant file, not through asyncua."""

    async def save_node_value(self, node_id: ua.NodeId, datavalue: ua.DataValue) -> None:
        """Values are stored by the simulation at each scan, not on data change."""

    def _seconds(self, when: datetime | None) -> float | None:
        if when is None or when <= ua.get_win_epoch():
            return None
        return (when - self._start).total_seconds()

    async def read_node_history(
        self,
        node_id: ua.NodeId,
        start: datetime | None,
        end: datetime | None,
        nb_values: int,
    ) -> tuple[list[ua.DataValue], datetime | None]:
        """Raw values between ``start`` and ``end`` (inclusive); reversed when end < start."""
        tag = self._tags.get(node_id)
        if tag is None:
            return [], None
        archive = self._historian.archives[tag]
        t0, t1 = self._seconds(start), self._seconds(end)
        reverse = (t0 is None and t1 is not None) or (t0 is not None and t1 is not None and t1 < t0)
        lo = -math.inf if t0 is None else t0
        hi = math.inf if t1 is None else t1
        if lo > hi:
            lo, hi = hi, lo
        limit = self.max_history_data_response_size
        if nb_values:
            limit = min(limit, nb_values)
        # Backwards, only the latest the answer can hold (and the one after them, for
        # the continuation point).
        points = archive.read(lo, hi, last=limit + 1 if reverse else None)
        if reverse:
            points.reverse()
        cont = None
        if len(points) > limit:
            cont = self._start + timedelta(seconds=points[limit].t_s)
            points = points[:limit]
        out: list[ua.DataValue] = []
        for p in points:
            ts = self._start + timedelta(seconds=p.t_s)
            if p.good:
                out.append(
                    ua.DataValue(
                        ua.Variant(p.value, ua.VariantType.Double),
                        ua.StatusCode(ua.StatusCodes.Good),
                        SourceTimestamp=ts,
                        ServerTimestamp=ts,
                    )
                )
            else:
                out.append(
                    ua.DataValue(
                        StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure),
                        SourceTimestamp=ts,
                        ServerTimestamp=ts,
                    )
                )
        return out, cont

    async def new_historized_event(
        self, source_id: ua.NodeId, evtypes: list[Any], period: timedelta | None, count: int = 0
    ) -> None:
        """The simulated plant keeps no event history."""

    async def save_event(self, event: Any) -> None:
        """The simulated plant keeps no event history."""

    async def read_event_history(
        self,
        source_id: ua.NodeId,
        start: datetime | None,
        end: datetime | None,
        nb_values: int,
        evfilter: ua.EventFilter,
    ) -> tuple[list[Any], datetime | None]:
        """No event history: always empty."""
        return [], None

    async def stop(self) -> None:
        """Nothing to close."""
