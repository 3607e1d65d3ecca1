"""What a few nodes did between two scans: the values a takeover shows in (a loop's mode,
the MV), seen by an OPC UA subscription, so an operator's change and back within one
scan is not lost between the scan reads.

The subscription asks for every change (sampling interval 0, the fastest the server
has; a queue of :data:`QUEUE_SIZE` per item, the oldest kept: the first change after a
scan is the one that shows a takeover), with its source timestamp; a change of the
timestamp alone counts too, so the watch knows when it has caught up with a scan's read
(:meth:`Watch.changes`). It is recreated on the new session after a reconnect. Where the
server refuses it (CreateSubscription or CreateMonitoredItems answered Bad), the nodes'
history is read instead, on the DCS's clock: for each node, from the last value its
history showed (or the source time of the first scan's read) to the source time this
scan read — never for the interval on the agent's clock, which a DCS clock off by more
than a scan would shift past the change (ahead: the changes seen scans late; behind:
the interval read before the DCS had stored it, never read again). A window refused
for a moment (busy) is read again with the next scan; where the DCS keeps no such
history (:data:`NO_HISTORY`), the log says once that changes between scans cannot be
seen, and the scan reads alone judge the test.

Nothing here waits for long: a call is bounded by ``timeout_s`` and a failure leaves the
changes of that interval unseen, never a scan, a write or the return held up.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Literal

from asyncua import Client, ua
from asyncua.common.subscription import (
    DataChangeEvent,
    DataChangeNotif,
    OverflowPolicy,
    StatusChangeEvent,
    Subscription,
)
from asyncua.ua import uaerrors

from agent.dcs.client import TRANSPORT_FAILURES, DcsClient, Reading
from agent.dcs.reading import reading_of  # the one DataValue -> Reading
from agent.errors import PlantRejectedError, TransportError
from agent.logs import get_logger

__all__ = ["NO_HISTORY", "QUEUE_SIZE", "Change", "Watch"]

_log = get_logger(__name__)

#: Notifications a server keeps per node between two publishes.
QUEUE_SIZE = 64
#: The statuses of a history read that say the DCS keeps no history of a node for this
#: client (any other refusal, ``BadTooManyOperations`` and kin, is for a moment).
NO_HISTORY = frozenset(
    {
        "BadHistoryOperationUnsupported",
        "BadHistoryOperationInvalid",
        "BadServiceUnsupported",
        "BadNotSupported",
        "BadNotImplemented",
        "BadNotReadable",
        "BadUserAccessDenied",
        "BadNodeIdUnknown",
        "BadNodeIdInvalid",
        "BadAttributeIdInvalid",
    }
)
#: Changes kept between two calls of :meth:`Watch.changes`, per node (a bound, not a
#: limit a plant should reach: a mode changes a few times a shift).
KEPT = 1000


@dataclass(frozen=True)
class Change:
    """One value a watched node took.

    Attributes
    ----------
    tag
        The logical tag (``TIC-101.MODE``).
    reading
        Its value, status and source timestamp.
    """

    tag: str
    reading: Reading


class Watch:
    """The changes of ``tags`` between scans.

    Parameters
    ----------
    dcs
        The connection (its current session is the one subscribed).
    tags
        The logical tags to watch.
    timeout_s
        Bound of each call to the server and of the wait to catch up with a scan, s.
    publishing_ms
        The publishing interval asked for, ms (0: as fast as the server can).
    """

    def __init__(
        self,
        dcs: DcsClient,
        tags: Sequence[str],
        *,
        timeout_s: float = 1.0,
        publishing_ms: float = 0.0,
    ) -> None:
        self._dcs = dcs
        self.tags = list(dict.fromkeys(tags))
        self._timeout = timeout_s
        self._publishing_ms = publishing_ms
        self._on: Client | None = None  # the session's client subscribed
        self._sub: Subscription | None = None
        self._handles: dict[int, str] = {}
        self._seen: list[Change] = []
        self._latest: dict[str, datetime] = {}
        self._since: datetime | None = None
        #: Per tag, the DCS's time its history has been read up to (history mode).
        self._until: dict[str, datetime] = {}
        #: ``subscription``, ``history`` (the server refused one), or ``none``.
        self.how: Literal["subscription", "history", "none"] = "subscription"
        self._told_late = False
        self._told_busy = False

    # ------------------------------------------------------------------ subscription
    def _drain(self) -> None:
        """Every notification asyncua has buffered, kept in the order they came (read
        from its iterator-mode queue without a task: no task per notification)."""
        queue = self._sub._event_queue if self._sub is not None else None  # asyncua's buffer
        while queue is not None:
            try:
                event = queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            if isinstance(event, DataChangeEvent):
                self._note(event.data)
            elif isinstance(event, StatusChangeEvent):
                _log.warning(
                    "the DCS ended the subscription of the watched nodes",
                    status=str(event.notification.Status),
                )
                self._on = None  # a new one at the next call
            elif event is None:  # the subscription closed
                return

    def _note(self, data: DataChangeNotif) -> None:
        tag = self._handles.get(data.monitored_item.ClientHandle)
        if tag is None:
            return
        r = reading_of(data.monitored_item.Value)
        self._seen.append(Change(tag, r))
        if len(self._seen) > KEPT * len(self.tags):
            del self._seen[0]
        if r.source_time is not None:
            self._latest[tag] = r.source_time

    async def _subscribe(self) -> None:
        """A subscription on the current session (the old one went with its session)."""
        client = self._dcs._client  # this package's own: the session to subscribe on
        if client is None or client is self._on:
            return
        self._on, self._sub, self._handles = client, None, {}
        params = ua.CreateSubscriptionParameters()
        params.RequestedPublishingInterval = self._publishing_ms
        params.RequestedLifetimeCount = 10_000
        params.RequestedMaxKeepAliveCount = 0  # the server's smallest
        params.MaxNotificationsPerPublish = 0  # no limit
        params.PublishingEnabled = True
        params.Priority = 0
        try:
            async with asyncio.timeout(self._timeout):
                sub = await client.create_subscription(
                    params,
                    None,
                    queue_maxsize=KEPT * len(self.tags),
                    overflow=OverflowPolicy.DROP_NEWEST,
                )
                requests = [self._item(sub, tag, handle) for handle, tag in enumerate(self.tags, 1)]
                self._handles = dict(enumerate(self.tags, 1))
                self._sub = sub
                results = await sub.create_monitored_items(requests)
        except uaerrors.UaStatusCodeError as exc:
            self._refused(f"{type(exc).__name__}")
            return
        except (*TRANSPORT_FAILURES, uaerrors.UaError) as exc:
            self._on, self._sub = None, None  # tried again at the next call
            _log.info("watched nodes not subscribed yet", reason=str(exc) or "timed out")
            return
        refused = [r for r in results if isinstance(r, ua.StatusCode)]
        if refused:
            self._refused(refused[0].name)

    def _item(self, sub: Subscription, tag: str, handle: int) -> ua.MonitoredItemCreateRequest:
        rv = ua.ReadValueId()
        rv.NodeId = self._dcs.node(tag)
        rv.AttributeId = ua.AttributeIds.Value
        params = ua.MonitoringParameters()
        params.ClientHandle = handle
        params.SamplingInterval = 0.0  # the fastest the server has
        params.QueueSize = QUEUE_SIZE
        params.DiscardOldest = False  # the first change after a scan is the telling one
        flt = ua.DataChangeFilter()
        flt.Trigger = ua.DataChangeTrigger.StatusValueTimestamp
        params.Filter = flt
        item = ua.MonitoredItemCreateRequest()
        item.ItemToMonitor = rv
        item.MonitoringMode = ua.MonitoringMode.Reporting
        item.RequestedParameters = params
        return item

    def _refused(self, status: str) -> None:
        _log.warning(
            "the DCS refused a subscription of the watched nodes; their history is read "
            "for each scan interval instead",
            status=status,
            tags=self.tags,
        )
        self.how, self._sub, self._handles = "history", None, {}

    async def start(self, when: datetime) -> None:
        """Subscribe (before the first scan, read at ``when``): what the nodes do from
        now on is seen."""
        self._since = when
        self._until.clear()
        if self.how == "subscription":
            await self._subscribe()

    def first(self, readings: Mapping[str, Reading]) -> None:
        """The first scan's read (after :meth:`start`): where the history is read instead
        of a subscription, each node's starts from its time there on the DCS's clock (its
        source time, else its server time)."""
        for tag in self.tags:
            stamp = _stamp(readings.get(tag))
            if stamp is not None:
                self._until.setdefault(tag, stamp)

    def stop(self) -> None:
        """Keep no more changes (the subscription is still the server's: :meth:`close`)."""
        self._sub, self._handles = None, {}
        self._seen.clear()

    async def close(self) -> None:
        """Keep no more changes and end the subscription on the server (at most
        ``timeout_s``; a failure leaves it to end with its session). A session outlives
        its tests (the service holds one for all of them): a subscription left would go on
        costing the DCS a notification per change of its nodes, and count against its
        subscriptions per session."""
        sub, on = self._sub, self._on
        self.stop()
        self._on = None
        if sub is None or on is not self._dcs._client:  # none, or gone with its session
            return
        try:
            async with asyncio.timeout(self._timeout):
                await sub.delete()
        except Exception as exc:  # after a run's return: nothing here may end it otherwise
            _log.info(
                "the watched nodes' subscription is left to end with its session",
                reason=str(exc) or type(exc).__name__,
            )

    # ------------------------------------------------------------------ per scan
    async def changes(self, when: datetime, readings: Mapping[str, Reading]) -> list[Change]:
        """The values the watched nodes took since the last call, in the order they came.

        With a subscription, the notifications are waited for (at most ``timeout_s``)
        until each watched tag's is as new as its reading in ``readings`` (the scan just
        read at ``when``), so the changes before the scan are all there; any later (a
        source time after the tag's reading: the node changed after it was read) are kept
        for the next call, to be judged with the scan that shows them. Without one, the
        history of (last call, ``when``].
        """
        since, self._since = self._since, when
        if self.how == "subscription":
            await self._subscribe()
            if self._sub is not None:
                await self._catch_up(readings)
                return self._up_to(readings)
        if self.how == "history" and since is not None:
            return await self._history(since, when, readings)
        return []

    def _up_to(self, readings: Mapping[str, Reading]) -> list[Change]:
        """The changes seen up to each tag's reading in ``readings``; the later kept."""
        out: list[Change] = []
        later: list[Change] = []
        for change in self._seen:
            r = readings.get(change.tag)
            read = r.source_time if r is not None else None
            stamp = change.reading.source_time
            after = read is not None and stamp is not None and stamp > read
            (later if after else out).append(change)
        self._seen = later
        return out

    async def _catch_up(self, readings: Mapping[str, Reading]) -> None:
        def behind() -> bool:
            for tag in self.tags:
                r = readings.get(tag)
                due = r.source_time if r is not None else None
                seen = self._latest.get(tag)
                if due is not None and (seen is None or seen < due):
                    return True
            return False

        deadline = time.monotonic() + self._timeout
        self._drain()
        while behind():
            left = deadline - time.monotonic()
            if left <= 0:
                if not self._told_late:
                    _log.warning(
                        "the watched nodes' notifications came later than their scan read; "
                        "the rest are judged with the next scan",
                        waited_s=self._timeout,
                    )
                    self._told_late = True
                return
            assert self._sub is not None  # changes() calls this only when subscribed
            event = await self._sub.next_event(timeout=left)
            if isinstance(event, DataChangeEvent):
                self._note(event.data)
            self._drain()

    def _window(
        self, tag: str, since: datetime, when: datetime, readings: Mapping[str, Reading]
    ) -> tuple[datetime, datetime] | None:
        """The window of ``tag``'s history to read, ``(from, to]``: on the DCS's clock,
        from where its history was read up to, to the source time this scan read (its
        server time, from a server that stamps no source time); on the agent's (the
        interval ``(since, when]``) for a node read with neither. ``None``: nothing new
        since (the node's stamp has not moved on)."""
        stamp = _stamp(readings.get(tag))
        if stamp is None:
            return since, when
        lo = self._until.get(tag, since)
        return (lo, stamp) if lo < stamp else None

    async def _history(
        self, since: datetime, when: datetime, readings: Mapping[str, Reading]
    ) -> list[Change]:
        out: list[Change] = []
        for tag in self.tags:
            window = self._window(tag, since, when, readings)
            if window is None:
                continue
            lo, hi = window
            try:
                async with asyncio.timeout(self._timeout):
                    values = await self._dcs.history(tag, lo, hi)
            except PlantRejectedError as exc:
                if exc.status == "BadNoData":  # another stack's "nothing in that window"
                    continue
                if exc.status not in NO_HISTORY:  # busy, for a moment: read again
                    if not self._told_busy:
                        _log.info(
                            "a history read of a watched node was refused; its window is "
                            "read again with the next scan",
                            tag=tag,
                            reason=str(exc),
                        )
                        self._told_busy = True
                    continue
                _log.warning(
                    "changes between scans cannot be seen: the DCS offers neither a "
                    "subscription nor the history of the watched nodes; the scan reads "
                    "alone judge the test",
                    tag=tag,
                    reason=str(exc),
                )
                self.how = "none"
                return []
            except (TransportError, TimeoutError):
                continue  # read again with the next scan's window: it starts where this did
            new = [r for r in values if r.source_time is None or lo < r.source_time <= hi]
            stamps = [r.source_time for r in new if r.source_time is not None]
            if stamps and _stamp(readings.get(tag)) is not None:
                # From the last value the history showed: one the DCS had not stored yet
                # when this window was read is in the next.
                self._until[tag] = max(stamps)
            out += [Change(tag, r) for r in new]
        return sorted(out, key=lambda c: c.reading.source_time or when)


def _stamp(r: Reading | None) -> datetime | None:
    """A reading's time on the DCS's clock: its source time, else its server time."""
    if r is None:
        return None
    return r.source_time if r.source_time is not None else r.server_time
