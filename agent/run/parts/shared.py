"""What the parts of a running test share, given to each part's constructor: the
:class:`RunningTest` (the plan, the guard, the connection, the clock, the run directory,
the moves, the monitor, the queue of scans between the recorder and the monitor, and
:class:`Live`, what the parts tell one another as the test goes on), with the waits and
instants every part reads off it. A part ending the test raises :class:`TestEnds` with
the verdict (:func:`agent.run.tasks.run_tasks` returns it).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from agent.dcs.client import DcsClient, Reading
from agent.dcs.watch import Watch
from agent.plan import Plan
from agent.run.fits.sufficiency import Sufficiency
from agent.run.kernel.guard import Guard
from agent.run.kernel.monitor import Abort, Monitor
from agent.run.kernel.relief import Relief
from agent.run.parts.moves import Move
from agent.run.parts.progress import Progress
from agent.run.record.clock import Clock
from agent.run.record.journal import Journal
from agent.run.record.recorder import Recorder
from agent.run.record.rundir import RunDir

__all__ = ["Live", "Online", "Restarts", "RunningTest", "Scan", "TestEnds"]


class TestEnds(Exception):  # noqa: N818 — control flow, deliberately not named an error
    """Control flow inside the task group: the test must end (not an error)."""

    def __init__(self, abort: Abort) -> None:
        super().__init__(abort.message)
        self.abort = abort


@dataclass(frozen=True)
class Online:
    """What the identifier of a test with ``stop_when`` needs.

    Attributes
    ----------
    planned_s
        The planned length of the test from its first move, s.
    periods_s
        ``{MV node: one period of its signal, s}``.
    meta
        ``tags.json`` (units and ranges).
    """

    planned_s: float
    periods_s: dict[str, float]
    meta: dict[str, Any]


@dataclass(frozen=True)
class Scan:
    """One scan as the recorder hands it to the monitor: its instant and what was read."""

    when: datetime
    readings: dict[str, Reading] | None  # None: not read (a gap)
    reason: str = ""
    refused: bool = False  # not read because the DCS refused the Read (not lost)


@dataclass
class Live:
    """What the parts tell one another as the test goes on (the writer's moves, the end,
    the tasks the end stops, the refits' verdicts, the soft limits' state)."""

    moves_done: int = 0
    last_move: Move | None = None
    finished: bool = False
    # A complete test's end, on the scan grid (the return starts there), and its news
    # for the tasks sleeping towards a later instant.
    ended_at: datetime | None = None
    ended: asyncio.Event = field(default_factory=asyncio.Event, repr=False)
    stopper: asyncio.Task[None] | None = field(default=None, repr=False)
    lost_watch: asyncio.Task[None] | None = field(default=None, repr=False)
    # Monotonic wall time, s, since which the scan reads have not answered good (the
    # first read after the last good one began then); None while they do.
    unanswered_since: float | None = None
    identifier: asyncio.Task[None] | None = field(default=None, repr=False)
    recorder: asyncio.Task[None] | None = field(default=None, repr=False)
    heart: asyncio.Task[None] | None = field(default=None, repr=False)
    verdict: Sufficiency | None = None  # the latest refit's
    # A verdict that the models are good enough, and its plant instant: the writer ends
    # the test at its first wake strictly after it.
    sufficient: Sufficiency | None = None
    sufficient_at: datetime | None = None
    ended_early: Sufficiency | None = None  # the verdict that ended it
    # The instant of each MV's last reversal (its minimum hold counts from there).
    relieved_at: dict[str, float] = field(default_factory=dict)
    # For soft CV limits: each MV's value in force and its changes (s from the start),
    # the CVs' latest good values, and the moves held or reversed.
    in_force: dict[str, float] = field(default_factory=dict)
    histories: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    cv_values: dict[str, float] = field(default_factory=dict)
    reliefs: list[Relief] = field(default_factory=list)
    # How much later than designed the rest of the schedule runs: the sum of the delays
    # of the moves that landed late (the writer paused), s.
    shift_s: float = 0.0


class Restarts:
    """Whether the DCS restarted since the run began: the server said so on a
    reconnect, or the monitor saw source timestamps go back."""

    def __init__(self, dcs: DcsClient) -> None:
        self._dcs = dcs
        self._mark = dcs.restarts
        self.seen = False

    def __call__(self) -> bool:
        return self.seen or self._dcs.restarts != self._mark


def _next_move(moves: list[Move], live: Live, end_s: float) -> Move | None:
    """The next designed write as the schedule now stands (shifted by the moves that
    landed late), or ``None`` when none is left before the end."""
    if live.finished or live.moves_done >= len(moves):
        return None
    m = moves[live.moves_done]
    shifted = Move(m.t_s + live.shift_s, m.node, m.value)
    return shifted if shifted.t_s < end_s else None


def _progress(
    plan: Plan,
    item: Scan,
    t0: datetime,
    ends: tuple[float, float],
    moves: list[Move],
    live: Live,
    soft: Mapping[str, tuple[float | None, float | None]],
) -> Progress:
    readings = item.readings or {}

    def value(tag: str) -> float:
        r = readings.get(tag)
        return r.value if r is not None and r.good else math.nan

    elapsed = (item.when - t0).total_seconds()
    planned, extended = ends  # past the planned end, the time left is the extension's
    end = planned if elapsed < planned else extended
    return Progress(
        elapsed,
        max(end - elapsed, 0.0),
        live.moves_done,
        len(moves),
        live.last_move,
        tuple((m.node, value(m.node), m.low, m.high) for m in plan.mvs),
        tuple((c.tag, value(c.tag), c.low, c.high) for c in plan.cvs),
        live.verdict,
        soft,
        now=item.when,
        started_at=t0,
        next_move=_next_move(moves, live, extended),
    )


@dataclass
class RunningTest:
    """What the parts of a running test share (each part is given it).

    Attributes
    ----------
    plan, guard, dcs, clock, rd
        The plan, its guard, the connection, the run's clock and its directory.
    moves, duration
        The designed writes and the planned length of the test, s.
    extended_s
        How long the test may go on when the planned end comes with the models not good
        enough (``stop_when.max_duration_s``, its signal repeated), s; 0: no extension.
    online
        What the identifier needs (a plan with ``stop_when``), else ``None``.
    journal
        The run's journal, for the identifier's verdicts and the reliefs.
    initial
        Each MV's value before the test (the signal's centre, the soft limits' start).
    stop
        Set to abort (Ctrl-C, SIGTERM, the API).
    progress
        Told of every judged scan.
    restarts
        Whether the DCS restarted since the test began.
    """

    plan: Plan
    guard: Guard
    dcs: DcsClient
    clock: Clock
    rd: RunDir
    moves: list[Move]
    duration: float
    stop: asyncio.Event
    progress: Callable[[Progress], None] | None
    restarts: Restarts
    recorder: Recorder
    extended_s: float = 0.0
    online: Online | None = None
    journal: Journal | None = None
    initial: dict[str, float] = field(default_factory=dict)
    monotonic: Callable[[], float] = time.monotonic
    t0: datetime = field(init=False)
    live: Live = field(default_factory=Live)
    scans: asyncio.Queue[Scan | None] = field(default_factory=asyncio.Queue)

    def __post_init__(self) -> None:
        self.t0 = self.clock.now()
        self.monitor = Monitor(self.plan, self.guard.owns, self.guard.restored)
        # What the modes and MVs do between scans (bounded well inside a scan).
        self.watcher = Watch(
            self.dcs, self.monitor.between_tags, timeout_s=min(1.0, self.plan.scan_s / 4.0)
        )
        self.soft_limits = {c.tag: (c.soft_low, c.soft_high) for c in self.plan.cvs if c.has_soft}
        self.soft = bool(self.soft_limits)
        self.mv_plans = {m.node: m for m in self.plan.mvs}
        for node, value in self.initial.items():
            self.live.in_force[node] = value
            self.live.histories[node] = [(0.0, value)]

    @property
    def end_s(self) -> float:
        """When the writer's last move has been held, s from the start: the planned end,
        or the extension's."""
        return max(self.duration, self.extended_s)

    def tell(self, scan: Scan) -> None:
        """The display told where the test is at a judged ``scan``."""
        if self.progress is not None:
            ends = (self.duration, self.end_s)
            self.progress(
                _progress(self.plan, scan, self.t0, ends, self.moves, self.live, self.soft_limits)
            )

    async def next_scan(self) -> None:
        """Wait one scan interval of plant time from now."""
        await self.clock.sleep_until(self.clock.now() + timedelta(seconds=self.plan.scan_s))

    async def sleep_or_end(self, when: datetime) -> bool:
        """Wait for ``when``; ``False`` as soon as the test ends (the writer's
        :meth:`~agent.run.parts.writer.Writer._end_on_the_grid`) before it: the recorder
        and the heartbeat do not hold the return back."""
        live = self.live
        if not live.ended.is_set():
            sleeper = asyncio.ensure_future(self.clock.sleep_until(when))
            ender = asyncio.ensure_future(live.ended.wait())
            try:
                await asyncio.wait((sleeper, ender), return_when=asyncio.FIRST_COMPLETED)
            finally:
                for f in (sleeper, ender):
                    f.cancel()
                await asyncio.wait((sleeper, ender))
        if live.ended_at is not None and when > live.ended_at:
            return False
        await self.clock.sleep_until(when)  # come, or the end came exactly at it
        return True

    def elapsed_s(self) -> float:
        """Plant time since the run's first scan, s."""
        return (self.clock.now() - self.t0).total_seconds()

    def ends_early(self) -> bool:
        """Whether a verdict of good enough models, made before now, ends the test."""
        at = self.live.sufficient_at
        if at is not None and at < self.clock.now() and self.live.ended_early is None:
            self.live.ended_early = self.live.sufficient
        return self.live.ended_early is not None
