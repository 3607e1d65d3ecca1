"""The RUNNING state's task group, as small named parts: the **writer** (the designed
moves through the guard), the **recorder** (every plan tag each scan into ``data.csv``),
the **monitor** (judges each scan before the next is read), the **heartbeat** (the DCS
watchdog) and the **stop watch** (an operator's abort). Any of them ending the test
raises :class:`TestEnds` with the verdict; the group then cancels the others and
:func:`run_tasks` returns that verdict (an internal error outranks it).

Each part is a method of :class:`RunningTest`, which holds what they share: the plan,
the guard, the connection, the clock, the run directory, the moves, the monitor and the
queue of scans between recorder and monitor.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any, TypeVar

from agent.dcs.client import DcsClient, Reading
from agent.dcs.watch import Watch
from agent.errors import (
    ApprovalError,
    BadQualityError,
    OperatorTookOverError,
    PlantRejectedError,
    RecordError,
    RestoredError,
    StepAgentError,
    TransportError,
    UnaccountedError,
    WriteDeferredError,
    WriteRejectedError,
    WriteUnconfirmedError,
)
from agent.fits.sufficiency import Sufficiency, earliest_stop_s, refit_instants
from agent.logs import get_logger
from agent.plan import Plan
from agent.record.clock import Clock
from agent.record.events import ModelEvent, ReliefEvent, ShiftEvent
from agent.record.journal import Journal
from agent.record.recorder import Recorder
from agent.record.rundir import RunDir
from agent.safety.guard import Guard
from agent.safety.monitor import Abort, AbortCause, Monitor
from agent.safety.relief import (
    Relief,
    SoftState,
    model_map,
    relieve,
    reversal,
    trusted_models,
)
from agent.safety.stopswitch import abort_of

if TYPE_CHECKING:
    from agent.fits.online import Refit

__all__ = [
    "Move",
    "Online",
    "Progress",
    "Restarts",
    "RunningTest",
    "TestEnds",
    "leaves",
    "planned_moves",
    "run_tasks",
]

_log = get_logger(__name__)
T = TypeVar("T")

#: What a refused move means for the test (an exception class -> the cause it ends with).
MOVE_ENDS_TEST: tuple[tuple[type[StepAgentError], AbortCause], ...] = (
    (OperatorTookOverError, AbortCause.MV_CHANGED),
    (RestoredError, AbortCause.CONNECTION_LOST),
    (UnaccountedError, AbortCause.SERVER_RESTARTED),
    (RecordError, AbortCause.RECORD_FAILED),
    (WriteRejectedError, AbortCause.PLANT_REFUSED),
    (ApprovalError, AbortCause.APPROVAL_EXPIRED),
)


@dataclass(frozen=True)
class Move:
    """One planned write: at ``t_s`` seconds from the start, ``node`` to ``value``."""

    t_s: float
    node: str
    value: float


@dataclass(frozen=True)
class Progress:
    """Where a running test is, for a display.

    Attributes
    ----------
    elapsed_s, remaining_s
        Plant time since the start and until the planned end, s.
    moves_done, moves_total
        Writes made so far, and planned.
    last_move
        The latest write, or ``None`` before the first.
    mvs, cvs
        ``(tag, value, low, high)`` of each MV and CV at this scan (value NaN when bad).
    model
        The latest refit of the data so far (a plan with ``stop_when``), else ``None``.
    soft
        ``{CV tag: (soft low, soft high)}`` of the CVs with a soft limit (``None``: that
        side has none).
    """

    elapsed_s: float
    remaining_s: float
    moves_done: int
    moves_total: int
    last_move: Move | None
    mvs: tuple[tuple[str, float, float, float], ...]
    cvs: tuple[tuple[str, float, float, float], ...]
    model: Sufficiency | None = None
    soft: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)

    def line(self) -> str:
        """One line: time, moves, and every MV and CV against its limits."""
        parts = [
            f"{self.elapsed_s / 60:6.1f} min done, {self.remaining_s / 60:6.1f} left",
            f"move {self.moves_done}/{self.moves_total}",
        ]
        if self.last_move is not None:
            parts.append(f"last {self.last_move.node} -> {self.last_move.value:g}")
        for tag, v, lo, hi in self.mvs + self.cvs:
            parts.append(f"{tag} {v:.4g} [{lo:g}..{hi:g}{_soft_text(self.soft.get(tag))}]")
        if self.model is not None:
            parts.append(self.model.line())
        return " | ".join(parts)


def _soft_text(soft: tuple[float | None, float | None] | None) -> str:
    """`` soft 335..365`` (a side without a soft limit as ``-``), or nothing."""
    if soft is None:
        return ""
    lo, hi = ("-" if v is None else f"{v:g}" for v in soft)
    return f" soft {lo}..{hi}"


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


#: Plant time between taking the data for a refit and acting on its verdict, s (at most
#: the refit interval): the fit runs in a worker thread meanwhile, and in lockstep the
#: verdict is applied at that instant, so a run is the same every time.
FIT_ALLOWANCE_S = 60.0

#: How far past a scan instant (a fraction of the scan) the writer may wake at a complete
#: test's end and still end it at that instant (a wall clock's wake latency); later, the
#: end waits for the next scan instant.
GRID_SLACK = 0.05


@dataclass(frozen=True)
class Scan:
    when: datetime
    readings: dict[str, Reading] | None  # None: not read (a gap)
    reason: str = ""
    refused: bool = False  # not read because the DCS refused the Read (not lost)


@dataclass
class Live:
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


def planned_moves(
    schedules: dict[str, Any], initial: dict[str, float], *, starts_at_s: float = 0.0
) -> list[Move]:
    """Every write of the designed schedules, in time order (no write that changes nothing).

    Parameters
    ----------
    schedules
        ``{node: Schedule}``.
    initial
        ``{node: value before the test}``.
    starts_at_s
        When the schedules' time 0 falls, s from the run's first scan (the baseline).
    """
    moves: list[Move] = []
    for node, sch in schedules.items():
        level = initial[node]
        for t, v in zip(sch.times_s, sch.values, strict=True):
            if v != level:
                moves.append(Move(starts_at_s + float(t), node, float(v)))
                level = v
    return sorted(moves, key=lambda m: (m.t_s, m.node))


def leaves(exc: BaseException) -> list[BaseException]:
    """The exceptions inside (nested) exception groups, in order."""
    if isinstance(exc, BaseExceptionGroup):
        return [leaf for e in exc.exceptions for leaf in leaves(e)]
    return [exc]


async def _no_wait(_seconds: float) -> None:
    return None


def _record(write: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Rows of ``data.csv`` (``write``'s result returned); a disk that cannot take them
    ends the test (never the return).

    Raises
    ------
    TestEnds
        With cause ``record_failed``.
    """
    try:
        return write(*args, **kwargs)
    except OSError as exc:
        raise TestEnds(
            Abort(AbortCause.RECORD_FAILED, f"data.csv cannot be written ({exc.strerror or exc})")
        ) from None


def _progress(
    plan: Plan,
    item: Scan,
    t0: datetime,
    ends: tuple[float, float],
    total: int,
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
        total,
        live.last_move,
        tuple((m.node, value(m.node), m.low, m.high) for m in plan.mvs),
        tuple((c.tag, value(c.tag), c.low, c.high) for c in plan.cvs),
        live.verdict,
        soft,
    )


@dataclass
class RunningTest:
    """What the parts of a running test share, and the parts themselves.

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

    def _tell(self, scan: Scan) -> None:
        if self.progress is not None:
            ends = (self.duration, self.end_s)
            self.progress(
                _progress(
                    self.plan, scan, self.t0, ends, len(self.moves), self.live, self.soft_limits
                )
            )

    async def _next_scan(self) -> None:
        await self.clock.sleep_until(self.clock.now() + timedelta(seconds=self.plan.scan_s))

    async def ready(self) -> Abort | None:
        """Readiness, before the first move: the DCS watchdog armed (its snapshot is the
        state before the test) and the first scan recorded and judged (the data start
        from that state, and the monitor is watching). A verdict ends the run with
        nothing moved: the monitor's, or the DCS refusing the watchdog or the first
        read (``plant_refused``), or the connection failing (``connection_lost``)."""
        try:
            if self.plan.run.heartbeat is not None:
                await self.guard.heartbeat(1)
            await self.watcher.start(self.t0)  # what the modes and MVs do from now on
            first = await self.dcs.read(self.recorder.tags)
            _record(self.recorder.record, self.t0, first, read_at=self.clock.now())
            verdict = self.monitor.scan(self.t0, first)
        except TestEnds as exc:  # the first row could not be written
            verdict = exc.abort
        except PlantRejectedError as exc:
            why = f"the DCS refused before the first move, nothing moved: {exc}"
            verdict = Abort(AbortCause.PLANT_REFUSED, why)
        except TransportError as exc:
            why = f"the connection failed before the first move, nothing moved: {exc}"
            verdict = Abort(AbortCause.CONNECTION_LOST, why)
        if verdict is None:
            self._tell(Scan(self.t0, first))
        return verdict

    async def _move(self, move: Move) -> float | None:
        """One designed write, tried each scan until it lands or the test ends; a refusal
        that ends the test raises :class:`TestEnds`. Returns the value in force (the one
        asked as the node holds it, or the one the DCS shows when it rounded or clamped
        it), or ``None`` when the test's end (planned, or early on good enough models)
        came first: the move is not made, and the way back starts on time. Retrying past
        the end would hold the MV displaced, and write outside the approved window, for
        as long as the DCS kept refusing (a service fault on every write is neither a
        lost connection nor bad quality, so the monitor never ends the test for it)."""
        while True:
            try:
                value = await self._held_inside(move)
                return (await self.guard.write(move.node, value)).value
            except WriteUnconfirmedError as exc:
                if math.isfinite(exc.read_back):
                    # The DCS shows another value than asked (it rounded or clamped it):
                    # that is the move, as the DCS made it.
                    _log.warning("move read back otherwise", reason=str(exc))
                    return exc.read_back
                _log.warning("move in flight; settled next scan", reason=str(exc))
            except BadQualityError as exc:  # not a takeover; the monitor ends it if it lasts
                _log.warning("move not sent (bad quality); next scan", reason=str(exc))
            except WriteDeferredError as exc:  # a write given up may still land: wait for it
                _log.warning("move deferred; next scan", reason=str(exc))
            except TransportError as exc:  # the monitor ends it if the connection stays lost
                _log.warning("move not sent; retrying next scan", reason=str(exc))
            except StepAgentError as exc:
                for kind, cause in MOVE_ENDS_TEST:
                    if isinstance(exc, kind):
                        raise TestEnds(Abort(cause, str(exc), move.node)) from None
                if not isinstance(exc, PlantRejectedError):
                    raise
                # A read before the write refused (a service fault: the DCS busy), not the
                # write (that is WriteRejectedError, above): nothing was sent. Tried again
                # next scan; a scan read refused for long ends the test anyway.
                _log.warning("move not sent (a read refused); next scan", reason=str(exc))
            await self._next_scan()
            now_s = self._elapsed_s()
            if now_s >= self.end_s - 1e-9 or self._ends_early():
                _log.warning(
                    "move not made: not landed by the end of the test",
                    node=move.node,
                    value=move.value,
                    planned_s=move.t_s,
                    at_s=now_s,
                    end_s=self.end_s,
                )
                return None

    async def _held_inside(self, move: Move) -> float:
        """The value to write for ``move``: the value asked — unless the node's rounding
        (an integer node holds whole numbers, and is sent every value rounded) would take
        it outside the approved limits or the maximum move from the MV's value now; then
        the nearest value the node holds inside them (53 for 53.6 against a high limit of
        53.6, where the node would hold 54). The node rounds every move anyway: this
        rounds the one at the edge towards the inside. The guard checks whichever it is.

        Raises
        ------
        TestEnds
            With cause ``move_outside_limits``: no value the node holds inside the
            envelope moves the MV (the envelope narrower than the node's whole numbers).
        """
        node, asked = move.node, move.value
        if node in self.guard.in_flight:
            await self.guard.settle(node)  # the guard's first step too: from the value now
        mv, last = self.mv_plans[node], self.guard.last[node]
        low, high = self.guard.reach(node)
        if not low <= asked <= high:
            return asked  # outside as asked, not by the rounding: the guard says why
        held = await self.guard.held(node, asked)
        if low <= held <= high:
            return asked
        near = float(math.floor(high) if held > high else math.ceil(low))
        if low <= near <= high and near != last and await self.guard.held(node, near) == near:
            _log.warning(
                "designed move sent as the nearest value the node holds inside the envelope",
                node=node,
                asked=asked,
                rounded=held,
                sent=near,
            )
            return near
        if held > high:
            limit = (
                f"the approved high limit {mv.high:g}"
                if high == mv.high
                else f"the approved maximum move {mv.max_move:g} up from {last:g}"
            )
        else:
            limit = (
                f"the approved low limit {mv.low:g}"
                if low == mv.low
                else f"the approved maximum move {mv.max_move:g} down from {last:g}"
            )
        raise TestEnds(
            Abort(
                AbortCause.MOVE_OUTSIDE_LIMITS,
                f"{node}: the designed move to {asked:g} would be sent as {held:g} (the node "
                f"rounds it), beyond {limit}, and no value the node holds inside moves it "
                f"from {last:g}: not sent",
                node,
            )
        )

    async def writer(self) -> None:
        """The designed moves at their times (soft CV limits holding, reversing or, for
        an MV's minimum hold after a reversal, delaying them), then the rest of the
        test; with ``stop_when``, the test ends at the first wake after a verdict that
        the models are good enough (no move is cut in the middle, and in lockstep the
        same scan every time)."""
        try:
            extending = self.end_s > self.duration
            for k, designed in enumerate(self.moves):
                # The schedule as shifted by the moves that landed late so far.
                move = replace(designed, t_s=designed.t_s + self.live.shift_s)
                if move.t_s >= self.end_s:
                    self._not_played(len(self.moves) - k)
                    break  # a move delayed past the end is never made
                if extending and move.t_s >= self.duration:
                    await self._planned_end()
                    extending = False
                if await self._until(self.t0 + timedelta(seconds=move.t_s)):
                    break
                made = self._soft_limited(move) if self.soft else move
                start_s = move.t_s  # from when this move's lateness counts
                while made is not None and (wait := self._hold_left(made.node)) > 0.0:
                    if self._relief_hold_left(made.node) >= wait - 1e-9:
                        start_s = self._elapsed_s() + wait  # a reversal's hold: this move's
                    if await self._until(self.clock.now() + timedelta(seconds=wait)):
                        made = None
                        break
                    made = self._soft_limited(move)
                if self.live.ended_early is not None:
                    break
                now_s = self._elapsed_s()
                in_time = now_s < self.end_s - 1e-9  # none past the end
                if made is not None and in_time and await self._make(made) is not None:
                    self._shift_if_late(made, start_s)
                self.live.moves_done += 1
            if extending and self.live.ended_early is None:
                await self._planned_end()
            if self.live.ended_early is None:
                await self._until(self.t0 + timedelta(seconds=self.end_s))
            await self._end_on_the_grid()
        finally:
            await self.clock.leave()

    async def _end_on_the_grid(self) -> None:
        """The test's end at a scan instant (the writer's wake, or the next scan when it
        woke between scans): the return starts there, so its first write is on the scan
        grid and in the row of the scan it lands in. The recorder records the scans up to
        that instant and no further; the heartbeat's next refresh is not waited for; nor
        the stop watch (the abort it would raise) or the identifier's refit (in lockstep
        either would move plant time on before the return); the connection watch goes
        on until the recorder is out (a read it has outstanding is still timed). Until
        the recorder and the heartbeat are out, this task takes part in the clock without
        waiting, so plant time cannot move past the end."""
        scan = self.plan.scan_s
        k = math.ceil(self._elapsed_s() / scan - GRID_SLACK)
        end = self.t0 + timedelta(seconds=k * scan)
        await self.clock.sleep_until(end)
        live = self.live
        live.ended_at, live.finished = end, True
        live.ended.set()
        for task in (live.stopper, live.identifier):
            if task is not None:
                task.cancel()
        out = [t for t in (live.recorder, live.heart) if t is not None]
        if out:
            await asyncio.wait(out)
        if live.lost_watch is not None:  # it timed a read the recorder had outstanding
            live.lost_watch.cancel()

    async def _sleep_or_end(self, when: datetime) -> bool:
        """Wait for ``when``; ``False`` as soon as the test ends (:meth:`_end_on_the_grid`)
        before it: the recorder and the heartbeat do not hold the return back."""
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

    def _elapsed_s(self) -> float:
        """Plant time since the run's first scan, s."""
        return (self.clock.now() - self.t0).total_seconds()

    def _ends_early(self) -> bool:
        """Whether a verdict of good enough models, made before now, ends the test."""
        at = self.live.sufficient_at
        if at is not None and at < self.clock.now() and self.live.ended_early is None:
            self.live.ended_early = self.live.sufficient
        return self.live.ended_early is not None

    async def _make(self, move: Move) -> float | None:
        """A write through the guard, and what it leaves in force, stamped at the scan it
        was made at (the grid instant, not when the write landed). Returns the value in
        force, or ``None`` when the test's end came first (:meth:`_move`)."""
        value = await self._move(move)
        if value is None:
            return None
        self.live.in_force[move.node] = value
        scan = self.plan.scan_s
        now_s = self._elapsed_s()
        self.live.histories.setdefault(move.node, []).append((round(now_s / scan) * scan, value))
        self.live.last_move = replace(move, value=value)  # as in force (an integer node's)
        return value

    def _shift_if_late(self, move: Move, start_s: float) -> None:
        """A move that landed a scan or more after ``start_s`` (its designed time, s from
        the start: the writer paused — a write retried each scan while the connection was
        lost, a long read) shifts the rest of the schedule by its delay in whole scans,
        so every later move keeps its designed hold from it and none is sent back to back
        (the designed signal's spectrum kept; a move shifted past the end is not made).
        Logged and journalled (a journal that cannot take it ends the test)."""
        scan = self.plan.scan_s
        made_s = self.live.histories[move.node][-1][0]
        late_s = made_s - start_s
        if late_s < scan / 2.0:
            return
        by_s = math.ceil(late_s / scan - 1e-9) * scan
        self.live.shift_s += by_s
        why = (
            f"{move.node}: the move designed for {start_s:.0f} s landed at {made_s:.0f} s; the "
            f"rest of the schedule shifted {by_s:.0f} s later ({self.live.shift_s:.0f} s in "
            "all), each move keeping its designed hold"
        )
        _log.warning("designed schedule shifted", reason=why)
        if self.journal is None:
            return
        event = ShiftEvent(
            move.node, start_s, made_s, by_s, self.live.shift_s, why, self.clock.now()
        )
        try:
            self.journal.append(event)
        except RecordError as exc:
            raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None

    def _not_played(self, left: int) -> None:
        """The designed moves the shifted schedule pushed past the end: not made, said."""
        if self.live.shift_s > 0.0:
            _log.warning(
                "designed moves not made: the shifted schedule passed the end of the test",
                moves=left,
                shift_s=self.live.shift_s,
                end_s=self.end_s,
            )

    def _hold_left(self, node: str) -> float:
        """How long the MV must still hold its value before its next move, s (to the next
        scan); 0 when free to move: its minimum hold from the agent's last move of it in
        force (a designed move that landed late, a reversal for a soft limit), and from a
        reversal's instant (:meth:`_relief_hold_left`). The designed moves keep the
        minimum hold among themselves as long as each lands on time; this holds it when
        one did not."""
        history = self.live.histories.get(node, [])
        held = 0.0
        if len(history) > 1:  # the first entry is the value before the test
            mv = self.mv_plans[node]
            scan = self.plan.scan_s
            free = math.ceil((history[-1][0] + mv.min_hold_s) / scan - 1e-9) * scan
            held = max(free - self._elapsed_s(), 0.0)
        return max(held, self._relief_hold_left(node))

    def _relief_hold_left(self, node: str) -> float:
        """How long the MV must still hold its value after the agent reversed it for a
        soft limit (its minimum hold, to the next scan), s; 0 when free to move."""
        relieved = self.live.relieved_at.get(node)
        if relieved is None:
            return 0.0
        mv = self.mv_plans[node]
        scan = self.plan.scan_s
        free = math.ceil((relieved + mv.min_hold_s) / scan - 1e-9) * scan
        now_s = self._elapsed_s()
        return max(free - now_s, 0.0)

    async def _until(self, when: datetime) -> bool:
        """Wait for ``when``; with soft CV limits or ``stop_when``, scan by scan —
        reversing an MV whose level pushes a CV beyond a soft limit
        (:func:`agent.safety.relief.reversal`), and returning ``True`` at once when a
        verdict of good enough models ends the test."""
        if not (self.soft or self.online is not None):
            await self.clock.sleep_until(when)
            return False
        scan = self.plan.scan_s
        while True:
            if self._ends_early():
                return True
            k = math.floor(self._elapsed_s() / scan + 1e-9) + 1
            next_scan = self.t0 + timedelta(seconds=k * scan)
            if next_scan >= when:
                break
            await self.clock.sleep_until(next_scan)
            if self.soft and not self._ends_early():
                await self._reverse_where_pushing()
        await self.clock.sleep_until(when)
        return self._ends_early()

    async def _reverse_where_pushing(self) -> None:
        now_s = self._elapsed_s()
        scan = self.plan.scan_s
        grid = round(now_s / scan) * scan  # the scan this wake is for
        for mv in self.plan.mvs:
            if self._relief_hold_left(mv.node) > 0.0 or mv.node not in self.live.in_force:
                continue
            history = self.live.histories.get(mv.node, [])
            if len(history) > 1 and grid - history[-1][0] < mv.min_hold_s - 1e-9:
                continue  # the designed move just made keeps its minimum hold too
            current = self.live.in_force[mv.node]
            base = self.initial.get(mv.node, current)
            relief = reversal(self.plan, mv, current, base, self._soft_state(grid))
            if relief is not None and relief.made is not None:
                self._note_relief(relief)
                self.live.relieved_at[mv.node] = grid
                await self._make(Move(grid, mv.node, relief.made))

    def _soft_state(self, now_s: float) -> SoftState:
        """What soft limits judge on now: the CVs' latest values, the MVs' histories and
        the models (the latest refit's trusted ones over the priors)."""
        verdict = self.live.verdict
        models = model_map(self.plan, trusted_models(verdict.pairs if verdict else ()))
        return SoftState(self.live.cv_values, self.live.histories, models, now_s)

    def _soft_limited(self, move: Move) -> Move | None:
        """The move to make for a designed one, the CVs' soft limits considered: as
        designed, reversed, or ``None`` (held, or nothing to change after a hold)."""
        current = self.live.in_force.get(move.node, math.nan)
        if move.value == current:
            return None  # an earlier hold or reversal left the MV where this move goes
        mv = self.mv_plans[move.node]
        base = self.initial.get(move.node, current)
        now_s = self._elapsed_s()
        relief = relieve(self.plan, mv, move.value, current, base, self._soft_state(now_s))
        if relief is None:
            return move
        self._note_relief(relief)
        if relief.made is None:
            return None
        self.live.relieved_at[move.node] = move.t_s
        return Move(move.t_s, move.node, relief.made)

    def _note_relief(self, relief: Relief) -> None:
        """A move held or reversed: kept, logged and journalled (a journal that cannot
        take it ends the test, as a write's would)."""
        self.live.reliefs.append(relief)
        _log.warning("designed move changed for a soft CV limit", reason=relief.why)
        if self.journal is None:
            return
        event = ReliefEvent(
            relief.node,
            relief.asked,
            relief.made if relief.made is not None else math.nan,
            relief.cv,
            relief.side,
            relief.limit,
            relief.value,
            relief.predicted,
            relief.why,
            self.clock.now(),
        )
        try:
            self.journal.append(event)
        except RecordError as exc:
            raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None

    async def _planned_end(self) -> None:
        """The planned end of a test that may be extended: it has come with the target
        not met (it would have ended the test otherwise), and the test goes on — said
        pair by pair, from the latest refit."""
        if await self._until(self.t0 + timedelta(seconds=self.duration)):
            return  # ended early meanwhile
        last = self.live.verdict
        _log.warning(
            "the planned end has come with the models not good enough; the test goes on",
            until_min=round(self.end_s / 60.0, 1),
            short=last.reason if last is not None else "no refit had a verdict yet",
            pairs=[p.text() for p in last.pairs] if last is not None else [],
        )

    async def _read_scan(self, when: datetime) -> Scan:
        """One scan recorded: a gap row when it cannot be read — then one reconnect when
        the connection failed; none when the DCS answered and refused the Read (a service
        fault, the DCS busy: the connection stands). The monitor counts either as a lost
        scan, and ends the test when they last. A read that returns after the scan's
        interval is a gap row too (:meth:`Recorder.late`), but the monitor still judges
        what it read: the values are the plant's, only too late for the row."""
        if self.live.unanswered_since is None:
            self.live.unanswered_since = self.monotonic()
        try:
            readings = await self.dcs.read(self.recorder.tags)
        except TransportError as exc:
            _record(self.recorder.gap, when, str(exc))
            # One attempt per scan; the monitor counts how long it has been lost.
            with contextlib.suppress(TransportError):
                await self.dcs.reconnect(attempts=1, first_delay_s=0.0, sleep=_no_wait)
            return Scan(when, None, str(exc))
        except PlantRejectedError as exc:
            _record(self.recorder.gap, when, str(exc))
            return Scan(when, None, str(exc), refused=True)
        read_at = self.clock.now()
        if not self.recorder.late(when, read_at):  # a read after its scan is no answer yet
            self.live.unanswered_since = None
        _record(self.recorder.record, when, readings, read_at=read_at)
        return Scan(when, readings)

    async def record(self) -> None:
        """Every plan tag at each scan into ``data.csv``, each scan judged before the next
        is read. A scan whose interval was over before it could be read (the read or the
        reconnect before it took that long) is a gap row, not read late: the monitor is
        not told of it (it judged the scan that took the time, and judges the next)."""
        step = timedelta(seconds=self.plan.scan_s)
        k = 1  # scan 0 was read by ready()
        try:
            while not self.live.finished:
                when = self.t0 + k * step
                now = self.clock.now()
                busy = self.t0 + (k - 1) * step  # the scan whose pass took the time
                took = (now - busy).total_seconds()
                why = f"the scan before took until {took:.3g} s after its time"
                due = _record(self.recorder.overdue, when, now, why)
                k += round((due - when) / step)
                when = due
                if not await self._sleep_or_end(when):
                    break  # the test ended before this scan: the return records it
                if self.rd.stop_file.exists():
                    stopped = Abort(AbortCause.OPERATOR_ABORT, f"stop file {self.rd.stop_file}")
                    raise TestEnds(stopped)
                scan = await self._read_scan(when)
                if self.restarts():
                    raise TestEnds(
                        Abort(
                            AbortCause.SERVER_RESTARTED,
                            f"the OPC UA server at {self.dcs.endpoint} restarted (its start "
                            "time changed): what the agent set may have been reset",
                        )
                    )
                await self.scans.put(scan)
                await self.scans.join()  # the monitor judges it before the next is read
                k += 1
        finally:  # data.csv stays open: the runner records the return, then closes it
            self.scans.put_nowait(None)
            await self.clock.leave()

    async def watch(self) -> None:
        """The monitor: each recorded scan judged — and what the modes and MVs did since
        the last one (:class:`~agent.dcs.watch.Watch`, caught up with the scan's read
        before it is judged, so in lockstep the same scan every time); a verdict ends the
        test. (Its subscription is ended after the return: :meth:`Watch.close`.)"""
        await self._watch()

    async def _watch(self) -> None:
        while (scan := await self.scans.get()) is not None:
            if scan.readings is None:
                verdict = self.monitor.lost(scan.when, scan.reason, refused=scan.refused)
            else:
                for mv in self.plan.mvs:  # a write given up that landed late: the agent's
                    r = scan.readings.get(mv.node)
                    if r is not None and r.good:
                        self.guard.observe(mv.node, r.value, scan.when)
                verdict = self.monitor.scan(scan.when, scan.readings)
                if verdict is None or verdict.cause is AbortCause.MV_CHANGED:
                    changes = await self.watcher.changes(scan.when, scan.readings)
                    between = self.monitor.between(changes, scan.readings)
                    # A mode taken between scans explains an MV the scan found moved
                    # (the loop's own control moved it meanwhile): that is the cause.
                    if between is not None and (
                        verdict is None or between.cause is AbortCause.MODE_CHANGED
                    ):
                        verdict = between
                        self._taken_over(verdict)
                for cv in self.plan.cvs:  # what soft limits judge the next move on
                    r = scan.readings.get(cv.tag)
                    if r is not None and r.good and math.isfinite(r.value):
                        self.live.cv_values[cv.tag] = r.value
                    else:
                        self.live.cv_values.pop(cv.tag, None)
                self._tell(scan)
            if verdict is not None:
                if verdict.cause is AbortCause.SERVER_RESTARTED:
                    self.restarts.seen = True
                # Before task_done: the recorder, still waiting for this verdict, is
                # cancelled with the others and plant time does not move on.
                raise TestEnds(verdict)
            self.scans.task_done()

    async def connection_watch(self) -> None:
        """The lost connection timed in seconds: from the start of the first scan read
        that has not answered good within its scan, on the monotonic wall clock (a
        session, a route and their timeouts are the network's time), checked here and not
        by the recorder — which may be stuck in a read or a reconnect for longer than
        ``connection_lost_s``. Past it the test ends ``connection_lost``, saying how long
        it has really been, and the way back starts without waiting for the recorder. No
        read outstanding (in lockstep, while plant time stands still) is not counted."""
        limit = self.plan.run.connection_lost_s
        while not self.live.finished:
            since = self.live.unanswered_since
            gone = 0.0 if since is None else self.monotonic() - since
            if gone > limit:
                why = (
                    f"no scan read has answered within its scan for {gone:.3g} s (the "
                    f"connection to the DCS lost or too slow; {limit:g} s allowed)"
                )
                raise TestEnds(Abort(AbortCause.CONNECTION_LOST, why))
            await asyncio.sleep(min(max(limit - gone, 0.0) + 0.05, 1.0))

    def _taken_over(self, verdict: Abort) -> None:
        """A takeover seen between scans, gone back by the scan: the guard told, as if it
        had seen it itself, so the return writes none of the MVs the operator took (the
        MV itself, or every MV of the loop whose mode changed)."""
        loops = self.plan.loop_map()
        for mv in self.plan.mvs:
            own = mv.node == verdict.tag or verdict.tag in loops.loop(mv.tag).mode_nodes
            if own and verdict.cause in (AbortCause.MV_CHANGED, AbortCause.MODE_CHANGED):
                self.guard.foreign(mv.node, verdict.message)

    async def heartbeat(self) -> None:
        """The DCS watchdog refreshed every interval (count 1 was ready()'s). A refresh
        not sent (the connection lost, a read refused, a reply lost) is sent again at the
        next interval; one the DCS refuses by its own status ends the test
        ``plant_refused``, the MVs walked back."""
        hb = self.plan.run.heartbeat
        assert hb is not None  # only started when the plan names one
        k = 1
        try:
            while not self.live.finished:
                if not await self._sleep_or_end(self.t0 + timedelta(seconds=k * hb.interval_s)):
                    break
                if self.live.finished:
                    break
                try:
                    await self.guard.heartbeat(k % 1_000_000 + 1)
                except RecordError as exc:
                    raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None
                except UnaccountedError as exc:
                    raise TestEnds(Abort(AbortCause.SERVER_RESTARTED, str(exc))) from None
                except WriteRejectedError as exc:
                    # Never to be delivered: the DCS's watchdog would trip and its own
                    # fallback take the loops, not put the MVs back. The agent does that.
                    why = f"the DCS refused the watchdog write, so the test ends: {exc}"
                    raise TestEnds(Abort(AbortCause.PLANT_REFUSED, why, hb.node)) from None
                except PlantRejectedError as exc:  # a read before it refused (busy)
                    _log.warning(
                        "heartbeat not sent (a read refused); next interval", reason=str(exc)
                    )
                except TransportError as exc:  # lost, or sent and its reply lost
                    _log.warning("heartbeat not sent", reason=str(exc))
                k += 1
        finally:
            await self.clock.leave()

    async def identify(self) -> None:
        """Online identification: every refit interval (``Plan.refit_interval_s``; and
        once as soon as the plan's time rules allow a stop,
        :func:`~agent.fits.sufficiency.refit_instants`)
        the data so far are refitted in a worker thread and, :data:`FIT_ALLOWANCE_S`
        later, its verdict is journalled and shown; a verdict that every pair is known
        well enough is kept for the writer, which ends the test at its first wake after
        it (:meth:`writer`).

        The data are taken in the event loop (whole rows) up to one scan before the
        refit's instant, so in lockstep the same rows are fitted whatever the order the
        tasks wake in, and the verdict is there at the same plant instant every time
        (the clock cannot pass that instant while this task awaits the fit). A refit
        that fails (a bug, a numerical corner) is logged and the test goes on to its
        planned end: it never ends a test early by failing.
        """
        job: asyncio.Future[Refit] | None = None
        try:
            from agent.fits.online import judge  # the fit's stack, only for such a plan

            online, stop = self.online, self.plan.stop_when
            assert online is not None
            assert stop is not None
            scan = self.plan.scan_s
            every = self.plan.refit_interval_s()
            allowance = min(every, max(scan, math.ceil(FIT_ALLOWANCE_S / scan - 1e-9) * scan))
            instants = refit_instants(
                self.plan.baseline_duration_s(),
                every,
                earliest_stop_s(stop, online.periods_s),
                scan,
                allowance,
            )
            previous = None  # the last refit's fit: the next one starts from it
            while not self.live.finished:
                taken = self.t0 + timedelta(seconds=next(instants))
                await self.clock.sleep_until(taken)
                if self.live.finished:
                    break
                # A written MV's row goes to disk when the next scan is recorded: every
                # row stamped before `taken - scan` is there, whichever task woke first.
                before = taken - timedelta(seconds=scan)
                data = self.rd.data.read_bytes()
                job = asyncio.ensure_future(
                    asyncio.to_thread(
                        judge,
                        self.plan,
                        data,
                        online.meta,
                        before,
                        planned_s=online.planned_s,
                        periods_s=online.periods_s,
                        warm=previous,
                    )
                )
                await self.clock.sleep_until(taken + timedelta(seconds=allowance))
                try:
                    refit = await job
                except Exception:  # a refit never ends a test; the test goes on as planned
                    _log.exception("the refit of the data so far failed; the test goes on")
                    previous = None  # the next one cold
                    continue
                finally:
                    job = None
                previous = refit.fitted
                self._verdict(refit.verdict)
                if refit.verdict.sufficient:
                    break  # the writer ends the test at its next wake
        finally:
            if job is not None:  # cancelled while a fit runs: its result is not wanted
                job.cancel()
            await asyncio.shield(self.clock.leave())  # a second cancel cannot cut it

    def _verdict(self, verdict: Sufficiency) -> None:
        """A refit's verdict: kept for the progress line, journalled, logged; one that
        says sufficient is kept, with its instant, for the writer."""
        self.live.verdict = verdict
        pairs = [p.to_dict() for p in verdict.pairs]
        if self.journal is not None:
            event = ModelEvent(
                verdict.sufficient, verdict.reason, verdict.tested_s, pairs, self.clock.now()
            )
            try:
                self.journal.append(event)
            except RecordError as exc:  # the next write through the guard ends the test
                _log.warning("refit's verdict not journalled", reason=str(exc))
        _log.info(
            "refit of the data so far",
            sufficient=verdict.sufficient,
            tested_min=round(verdict.tested_s / 60.0, 1),
            model=verdict.line(),
        )
        if verdict.sufficient:
            self.live.sufficient = verdict
            self.live.sufficient_at = self.clock.now()

    async def stop_watch(self) -> None:
        """The stop event ends the test: an operator's abort, or what its switch says
        (:class:`~agent.safety.stopswitch.StopSwitch`: who stopped it, the service stopping)."""
        await self.stop.wait()
        raise TestEnds(abort_of(self.stop))


@dataclass(frozen=True)
class TestOutcome:
    """How the RUNNING state ended: an abort, or complete (at its end, or early with the
    models good enough)."""

    abort: Abort | None = None
    sufficient: Sufficiency | None = None


async def run_tasks(test: RunningTest) -> TestOutcome:
    """The RUNNING state: readiness, then the task group. Returns the abort that ended
    the test, if any, or the verdict that ended it early (an internal error is raised
    instead)."""
    verdict = await test.ready()
    if verdict is not None:
        return TestOutcome(verdict)
    hb = test.plan.run.heartbeat
    identifying = test.online is not None and test.plan.stop_when is not None
    # writer, recorder (and heartbeat, identifier)
    for _ in range(2 + (hb is not None) + identifying):
        test.clock.join()
    try:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(test.writer(), name="writer")
            test.live.recorder = tg.create_task(test.record(), name="recorder")
            tg.create_task(test.watch(), name="monitor")
            if hb is not None:
                test.live.heart = tg.create_task(test.heartbeat(), name="heartbeat")
            if identifying:
                test.live.identifier = tg.create_task(test.identify(), name="identifier")
            test.live.stopper = tg.create_task(test.stop_watch(), name="stop-watch")
            test.live.lost_watch = tg.create_task(test.connection_watch(), name="lost-watch")
    except BaseExceptionGroup as group:
        ends, rest = group.split(TestEnds)
        if rest is not None:
            raise rest from None  # an internal error outranks an abort seen at the same time
        assert ends is not None  # split of a non-empty group
        leaf = leaves(ends)[0]
        assert isinstance(leaf, TestEnds)
        return TestOutcome(leaf.abort)  # an abort outranks the models being good enough
    return TestOutcome(sufficient=test.live.ended_early)
