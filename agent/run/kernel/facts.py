"""What a run's journal says about its MVs and its watchdog, read back for recovery and
for the runs that must not start while it is unfinished."""

from __future__ import annotations

import math
from collections.abc import Callable, Container, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from agent.run.kernel.writes import LateWrite
from agent.run.record.events import (
    Event,
    HeartbeatEvent,
    InitialEvent,
    IntentEvent,
    LateEvent,
    ResolvedEvent,
    StateEvent,
    UnconfirmedEvent,
    WrittenEvent,
)
from agent.run.record.runstate import RunState

__all__ = ["JournalFacts", "journal_facts", "late_writes"]


@dataclass(frozen=True)
class JournalFacts:
    """What a journal says about the MVs of its run.

    Attributes
    ----------
    state
        The last state journalled.
    initial
        ``{node: value before the test}``.
    last
        ``{node: last value the agent confirmed}`` (initial when none).
    in_flight
        ``{node: every value a write in flight may have left}``.
    armed
        The run armed the DCS watchdog (a count other than 0 after the last 0).
    count
        The last watchdog count it journalled (0 when none since the last disarm); it is
        journalled before it is sent, so the DCS may still show ``previous_count``.
    previous_count
        The count journalled before ``count`` (0 when none).
    late
        The writes read back as not landed that may still land (until each one's
        ``gone_by``), less those seen landing since.
    server_started
        The OPC UA server's start time when the test began (``None``: not said), to
        tell a restart since then.
    """

    state: RunState | None
    initial: dict[str, float]
    last: dict[str, float]
    in_flight: dict[str, tuple[float, ...]]
    armed: bool = False
    count: int = 0
    server_started: datetime | None = None
    previous_count: int = 0
    late: tuple[LateEvent, ...] = ()


def journal_facts(events: Iterable[Event]) -> JournalFacts:
    """Read the MVs' story out of a run's journal events."""
    state: RunState | None = None
    initial: dict[str, float] = {}
    last: dict[str, float] = {}
    in_flight: dict[str, tuple[float, ...]] = {}
    armed, count, previous = False, 0, 0
    started: datetime | None = None
    late: list[LateEvent] = []
    for e in events:
        if isinstance(e, StateEvent):
            state = e.state
            if e.state is RunState.RUNNING:
                started = _time_or_none(e.extra.get("server_started"))
        elif isinstance(e, InitialEvent):
            initial[e.node] = e.value
            last.setdefault(e.node, e.value)
        elif isinstance(e, IntentEvent):
            in_flight[e.node] = (e.replaces, e.value)
        elif isinstance(e, UnconfirmedEvent):
            shown = (e.read_back,) if math.isfinite(e.read_back) else ()
            in_flight[e.node] = (e.replaces, e.value, *shown)
        elif isinstance(e, WrittenEvent):
            last[e.node] = e.read_back
            in_flight.pop(e.node, None)
        elif isinstance(e, ResolvedEvent):
            in_flight.pop(e.node, None)
            if e.ours:
                last[e.node] = e.value
                late = [w for w in late if not _landed(w, e)]
        elif isinstance(e, LateEvent):
            late.append(e)
        elif isinstance(e, HeartbeatEvent):
            armed, count, previous = e.value != 0, e.value, count if e.value else 0
    return JournalFacts(
        state, initial, last, in_flight, armed, count, started, previous, tuple(late)
    )


def _landed(w: LateEvent, seen: ResolvedEvent) -> bool:
    """``seen`` (the agent's own value read after ``w`` was kept) is ``w`` landing."""
    return seen.node == w.node and abs(seen.value - w.value) <= 1e-9 * max(1.0, abs(w.value))


def _time_or_none(text: Any) -> datetime | None:
    try:
        return datetime.fromisoformat(text) if isinstance(text, str) else None
    except ValueError:
        return None


def late_writes(
    facts: JournalFacts,
    nodes: Container[str],
    monotonic: Callable[[], float],
    wall: Callable[[], datetime] = lambda: datetime.now(UTC),
) -> list[LateWrite]:
    """The journalled writes of ``nodes`` that may still land, for a recovery's guard.

    Parameters
    ----------
    facts
        The dead run's journal, read.
    nodes
        The MVs the recovery takes over.
    monotonic
        The recovering guard's monotonic clock, s: each write's ``gone_by`` (UTC wall
        time) becomes the instant on it by which its session is gone.
    wall
        UTC wall time now.

    Returns
    -------
    list of LateWrite
        Those whose session may still be alive: the return watches them, and walks back
        one that lands (:mod:`agent.run.kernel.returning`).
    """
    now, mono = wall(), monotonic()
    return [
        LateWrite(w.node, w.value, w.replaced, w.t, mono + (w.gone_by - now).total_seconds())
        for w in facts.late
        if w.node in nodes and w.gone_by > now
    ]
