"""The way back: each moved MV to its value before the test, or left to the operator.

Used at the normal end, on every abort, and by crash recovery. Each MV is walked back in
steps no larger than its maximum move, one scan apart (or back to back when the plan
says not to ramp), every step through the guard — which refuses to write once the
operator has taken over (the MV or the mode is no longer what the agent set). A lost
connection is re-established first, with backoff; a write in flight is settled by
reading the MV before the next step. A read the DCS cannot answer just now (the
connection, or a Read it refuses while busy) is tried again like a lost connection,
after a wait in which the other MVs are walked: one MV that cannot be written now (its
loop's mode read Bad) never holds another's way back. Only a write the plant refuses
gives the MV up (``failed``). The CVs are watched on the way: a CV that was inside its
limits when the return began and is outside them now stops the walk (the return itself
may be what pushes it), and the operator is told.

The walk is bounded in wall time (``deadline_s``): an MV not back by then is
``pending``, and the run stays recoverable. The caller also shields it from
cancellation (:func:`agent.run.record.shield.shielded`).

**Writes that may still land.** A write given up at a reconnect may still be delivered
by the network until its old session is gone (:class:`~agent.run.kernel.guard.LateWrite`). Once
every MV is back, the walk watches those MVs, within its deadline, until no such write is
left: one that lands is the agent's own and is walked back again. An MV whose late write
could still land at the deadline is ``pending`` (the run stays recoverable).

The DCS watchdog is disarmed afterwards only if this run armed it and every MV is
confirmed back or confirmed in the operator's hands; otherwise it stays armed, the last
way back.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import math
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import timedelta

from agent.dcs.client import Reading
from agent.errors import (
    BadQualityError,
    DcsError,
    GuardRefusedError,
    OperatorTookOverError,
    TransportError,
    UnaccountedError,
    WriteRejectedError,
)
from agent.logs import get_logger
from agent.plan import MvPlan, Plan
from agent.run.kernel.guard import Guard
from agent.run.record.clock import Clock

__all__ = [
    "CONFIRMED",
    "CvWatch",
    "ReturnOutcome",
    "ReturnReport",
    "ReturnStatus",
    "WatchdogFate",
    "return_and_release",
    "return_mvs",
]

_log = get_logger(__name__)
WALL_BACKOFF_S = 1.0  # wall-clock wait between tries when the run's clock cannot move, s
LATE_POLL_S = 0.5  # wall-clock interval of the watch for writes that may still land, s
#: Reads of the DCS watchdog's count at its release before one not good leaves it armed.
COUNT_READS = 5
COUNT_POLL_S = 0.1  # wall-clock interval of those reads, s


class ReturnStatus(enum.StrEnum):
    """What became of one MV."""

    RETURNED = "returned"
    ALREADY_BACK = "already_back"
    UNMOVED = "unmoved"
    OPERATOR = "operator"
    UNKNOWN = "unknown"
    STOPPED = "stopped"
    REFUSED = "refused"
    FAILED = "failed"
    PENDING = "pending"


#: Statuses that end the agent's responsibility for the MV: back, or the operator's.
CONFIRMED = frozenset(
    {ReturnStatus.RETURNED, ReturnStatus.ALREADY_BACK, ReturnStatus.UNMOVED, ReturnStatus.OPERATOR}
)
#: Statuses a later recovery may still complete (the run stays RETURN_PENDING).
RETRYABLE = frozenset({ReturnStatus.STOPPED, ReturnStatus.FAILED, ReturnStatus.PENDING})


@dataclass(frozen=True)
class ReturnOutcome:
    """One MV after the return.

    Attributes
    ----------
    node
        The MV.
    status
        ``returned`` (written back), ``already_back`` (found at its initial value though
        the agent had moved it: the DCS watchdog or the operator put it back),
        ``unmoved`` (never moved), ``operator`` (the operator has taken over: not
        written), ``unknown`` (after a DCS restart it holds a value nobody can account
        for: not written), ``stopped`` (a CV crossed its limit on the way back),
        ``refused`` (recovery would not trust the journal's value), ``failed`` (the
        plant refused the write) or ``pending`` (not reached in time).
    initial
        Its value before the test.
    final
        The value the agent last saw (NaN when unknown).
    message
        In words, for the operator.
    """

    node: str
    status: ReturnStatus
    initial: float
    final: float
    message: str

    def to_dict(self) -> dict[str, str]:
        """For the journal."""
        return {"node": self.node, "status": self.status.value, "message": self.message}


class WatchdogFate(enum.StrEnum):
    """What became of the DCS watchdog after the return."""

    NONE = "none"  # the plan names none, or this run never armed it
    DISARMED = "disarmed"
    LEFT_ARMED = "left_armed"  # an MV is not confirmed back: the DCS may still return it
    NOT_OURS = "not_ours"  # it no longer shows this run's count (a restart, another agent)
    NOT_DISARMED = "not_disarmed"  # the disarm write did not get through


@dataclass(frozen=True)
class ReturnReport:
    """The return as a whole.

    Attributes
    ----------
    outcomes
        One per MV, in plan order.
    watchdog
        What became of the DCS watchdog.
    journal_failures
        Journal writes that failed on the way (the return went on without them).
    """

    outcomes: tuple[ReturnOutcome, ...]
    watchdog: WatchdogFate
    journal_failures: tuple[str, ...] = ()

    @property
    def confirmed(self) -> bool:
        """Every MV is back or the operator's."""
        return all(o.status in CONFIRMED for o in self.outcomes)

    @property
    def retryable(self) -> bool:
        """Some MV may still be returned by a later recovery."""
        return any(o.status in RETRYABLE for o in self.outcomes)


class CvWatch:
    """The CVs on the way back: which were inside their limits when it began.

    Parameters
    ----------
    plan
        The plan (its CVs and limits).
    read
        Reads tags (``DcsClient.read``).
    """

    def __init__(
        self, plan: Plan, read: Callable[[Sequence[str]], Awaitable[Mapping[str, Reading]]]
    ) -> None:
        self._cvs = list(plan.cvs)
        self._read = read
        self._inside: set[str] | None = None
        self.stopped: str | None = None

    async def _values(self) -> dict[str, float] | None:
        """Each CV read good (or Uncertain: its value, the plant's best word) now;
        ``None`` when the read failed."""
        try:
            readings = await self._read([cv.tag for cv in self._cvs])
        except DcsError:
            return None  # no reading, no evidence: the return goes on
        values = {t: r.value if r.good else r.uncertain for t, r in readings.items()}
        return {t: v for t, v in values.items() if math.isfinite(v)}

    async def start(self) -> None:
        """Note the CVs inside their limits now (tried again at the next check when the
        read fails: a return often begins with the connection lost)."""
        values = await self._values()
        if values is None:
            return
        self._inside = {
            cv.tag for cv in self._cvs if cv.tag in values and cv.low <= values[cv.tag] <= cv.high
        }

    async def crossed(self) -> str | None:
        """A CV that was inside its limits when the return began and is outside now
        (kept in :attr:`stopped`: once crossed, the walk stays stopped)."""
        if self.stopped is not None:
            return self.stopped
        if self._inside is None:
            await self.start()
            return None
        values = await self._values() or {}
        for cv in self._cvs:
            v = values.get(cv.tag)
            if cv.tag in self._inside and v is not None and not cv.low <= v <= cv.high:
                self.stopped = (
                    f"CV {cv.tag} went to {v:g} on the way back, outside {cv.low:g} .. {cv.high:g}"
                )
                _log.error("the return stopped on a CV limit", reason=self.stopped)
        return self.stopped


async def _connected(
    reconnect: Callable[[], Awaitable[None]] | None, lost: Callable[[], bool]
) -> None:
    if reconnect is not None and lost():
        await reconnect()


async def return_mvs(
    guard: Guard,
    clock: Clock,
    *,
    reconnect: Callable[[], Awaitable[None]] | None = None,
    lost: Callable[[], bool] = lambda: False,
    watch: CvWatch | None = None,
    deadline_s: float = math.inf,
    retry_s: float = 5.0,
    wall: Callable[[], float] = time.monotonic,
    pause: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> list[ReturnOutcome]:
    """Walk every MV of the guard back to its initial value.

    Parameters
    ----------
    guard
        The run's guard (started or resumed).
    clock
        The run's clock; steps are one scan apart in it.
    reconnect
        Re-establishes a lost connection (raises :class:`TransportError` when it cannot).
    lost
        True while the connection is known to be lost.
    watch
        The CVs to watch on the way (stops the walk when one crosses a limit).
    deadline_s
        Wall-clock seconds the walk may take; an MV not back by then is ``pending``.
    retry_s
        Wait before retrying a step the DCS could not take (bad quality, transport, a
        refused read), s of the run's clock.
    wall
        Monotonic wall time, s (injected by tests).
    pause
        Waits that many seconds of wall time, for the watch of writes that may still
        land (injected by tests).

    Returns
    -------
    list[ReturnOutcome]
        One per MV the guard knows, in plan order.
    """
    walk = _Walk(
        guard, clock, reconnect, lost, watch, wall() + deadline_s, deadline_s, retry_s, pause
    )
    mvs = [mv for mv in guard.plan.mvs if mv.node in guard.initial]
    done: dict[str, ReturnOutcome] = {}  # the CV watch starts at the first step, once connected
    while True:
        # Each MV walked as far as it goes now; one whose step cannot be taken (its mode
        # Bad, a read refused) is tried again after the wait, never holding the others.
        for mv in mvs:
            if mv.node not in done and (o := await walk.attempt(mv, wall)):
                done[mv.node] = o
        if len(done) == len(mvs):
            break
        await walk._wait()
    return await walk.late([done[mv.node] for mv in mvs], wall)


@dataclass(frozen=True)
class _Walk:
    """The settings of one return, shared by the walk of each MV."""

    guard: Guard
    clock: Clock
    reconnect: Callable[[], Awaitable[None]] | None
    lost: Callable[[], bool]
    watch: CvWatch | None
    ends: float
    deadline_s: float
    retry_s: float
    pause: Callable[[float], Awaitable[None]] = asyncio.sleep

    def _outcome(
        self, mv: MvPlan, status: ReturnStatus, msg: str, final: float | None = None
    ) -> ReturnOutcome:
        seen = self.guard.last.get(mv.node, math.nan) if final is None else final
        return ReturnOutcome(mv.node, status, self.guard.initial[mv.node], seen, msg)

    async def back(self, mv: MvPlan, wall: Callable[[], float]) -> ReturnOutcome:
        """Walk one MV back, step by step, until it is back or cannot be (a step not taken
        now tried again after :meth:`_wait`)."""
        while (done := await self.attempt(mv, wall)) is None:
            await self._wait()
        return done

    async def attempt(self, mv: MvPlan, wall: Callable[[], float]) -> ReturnOutcome | None:
        """Walk one MV back, step by step, as far as it goes now: its outcome, or ``None``
        when a step cannot be taken now (the connection, a refused read, no good value),
        to be tried again after :meth:`_wait` (the other MVs walked meanwhile)."""
        guard, node = self.guard, mv.node
        initial = guard.initial[node]
        while True:
            if self.watch is not None and self.watch.stopped is not None:
                why = f"{node}: not walked back — {self.watch.stopped}; the operator must act"
                return self._outcome(mv, ReturnStatus.STOPPED, why)
            if wall() >= self.ends:
                return self._outcome(
                    mv,
                    ReturnStatus.PENDING,
                    f"{node}: not confirmed back within {self.deadline_s:g} s; the run stays "
                    "recoverable ('stepagent recover') — check the MV",
                )
            try:
                done = await self._step(mv, initial)
                if done is not None:
                    return done
            except OperatorTookOverError as exc:
                _log.warning("MV left to the operator", node=node, reason=str(exc))
                why = f"{node}: not written back — {exc}; the operator is in charge"
                return self._outcome(mv, ReturnStatus.OPERATOR, why)
            except UnaccountedError as exc:
                _log.error("MV not accounted for", node=node, reason=str(exc))
                return self._outcome(mv, ReturnStatus.UNKNOWN, str(exc))
            except WriteRejectedError as exc:
                _log.error("return refused by the plant", node=node, reason=str(exc))
                why = f"{node}: the plant refused the return write ({exc}); the operator must act"
                return self._outcome(mv, ReturnStatus.FAILED, why)
            except (DcsError, GuardRefusedError) as exc:
                # Lost connection, a write in flight, a read the DCS refused just now (a
                # service fault: busy) or no good value now: wait and try again (the
                # deadline ends the attempts).
                _log.warning("return step not taken; retrying", node=node, reason=str(exc))
                return None

    async def late(
        self, out: list[ReturnOutcome], wall: Callable[[], float]
    ) -> list[ReturnOutcome]:
        """The MVs back (``returned``, ``already_back``) watched while a write of theirs
        given up at a reconnect may still land; one that lands is walked back again.
        Waits in wall time (a session's timeout is the network's), within the deadline:
        an MV whose write could still land then is ``pending``."""
        back = {ReturnStatus.RETURNED, ReturnStatus.ALREADY_BACK}
        mvs = {mv.node: mv for mv in self.guard.plan.mvs}
        landed: set[str] = set()
        while (until := self.guard.late_until()) is not None:
            watched = {w.node for w in self.guard.late_writes()}
            watched &= {o.node for o in out if o.status in back}
            if not watched:
                break
            if wall() >= self.ends:
                return [self._still_late(o) if o.node in watched else o for o in out]
            for node in sorted(watched):
                with contextlib.suppress(DcsError):
                    await _connected(self.reconnect, self.lost)
                    value = await self.guard.current(node)
                    if math.isfinite(value) and self.guard.observe(node, value, self.clock.now()):
                        landed.add(node)
                        again = await self.back(mvs[node], wall)
                        out = [again if o.node == node else o for o in out]
            await self.pause(max(0.0, min(LATE_POLL_S, until - wall(), self.ends - wall())))
        return [self._landed(o) if o.node in landed else o for o in out]

    def _still_late(self, o: ReturnOutcome) -> ReturnOutcome:
        late = self.guard.late_writes(o.node)
        shown = ", ".join(f"{w.value:g}" for w in late)
        why = (
            f"{o.node} is back at {o.final:g}, but a write of {shown} given up at a reconnect "
            f"may still land after the {self.deadline_s:g} s the return may take; the run "
            "stays recoverable ('stepagent recover') — check the MV"
        )
        return ReturnOutcome(o.node, ReturnStatus.PENDING, o.initial, o.final, why)

    @staticmethod
    def _landed(o: ReturnOutcome) -> ReturnOutcome:
        why = (
            f"{o.message} (a write given up, held by the network or the DCS, landed late "
            "and was walked back)"
        )
        return ReturnOutcome(o.node, o.status, o.initial, o.final, why)

    async def _wait(self) -> None:
        """Wait ``retry_s`` of the run's clock — or, when the clock itself cannot move (a
        simulation's lockstep clock with its server away), a moment of wall time."""
        try:
            await self.clock.sleep_until(self.clock.now() + timedelta(seconds=self.retry_s))
        except TransportError as exc:
            _log.warning("the clock cannot move; waiting in wall time", reason=str(exc))
            await asyncio.sleep(WALL_BACKOFF_S)

    async def _step(self, mv: MvPlan, initial: float) -> ReturnOutcome | None:
        """One step of the walk; the outcome once the MV needs no more."""
        guard, node, plan = self.guard, mv.node, self.guard.plan
        await _connected(self.reconnect, self.lost)
        if node in guard.taken_over:
            raise OperatorTookOverError(f"{node}: the operator has taken over")
        if node in guard.unaccounted:
            raise UnaccountedError(f"{node}: not accounted for after the DCS restarted")
        current = await guard.settle(node)
        if node in guard.in_flight or not math.isfinite(current):
            raise BadQualityError(f"{node} has no good value: not confirmed back yet")
        # A write given up at a reconnect that lands now is the agent's own, walked back
        # from where it left the MV (not the operator's: it lands after the walk's write).
        guard.observe(node, current, self.clock.now())
        last = guard.last[node]
        if guard.at_initial(node, current):
            if guard.at_initial(node, last):
                status = ReturnStatus.RETURNED if guard.wrote(node) else ReturnStatus.UNMOVED
                msg = f"{node} is at its initial value {initial:g}"
                return self._outcome(mv, status, msg, current)
            return self._outcome(
                mv,
                ReturnStatus.ALREADY_BACK,
                f"{node} was found back at its initial value {initial:g} (put back by "
                "the DCS watchdog or the operator): not written",
                current,
            )
        if guard.at_initial(node, last):  # the agent had left it at initial; now it is not
            raise guard.foreign(
                node, f"{node} is {current:g}, not the {initial:g} the agent left it at"
            )
        if self.watch is not None and await self.watch.crossed() is not None:
            return None  # the walk stops: the loop reports it
        # Every step within the maximum move (the guard's rule for every write); ramped,
        # they are a scan apart, else written back to back.
        if abs(initial - last) <= mv.max_move:
            target = initial
        else:
            toward = math.copysign(1.0, initial - last)
            target = last + toward * mv.max_move
            if abs(await guard.held(node, target) - last) > mv.max_move:
                # An integer node rounds the full step past the maximum move: the whole
                # units inside it (the node holds whole numbers, ``last`` among them).
                target = last + toward * math.floor(mv.max_move)
        await guard.write(node, target, returning=True)
        if not guard.at_initial(node, guard.last[node]) and plan.run.ramp_return:
            await self.clock.sleep_until(self.clock.now() + timedelta(seconds=plan.scan_s))
        return None


async def return_and_release(
    guard: Guard,
    clock: Clock,
    *,
    reconnect: Callable[[], Awaitable[None]] | None = None,
    lost: Callable[[], bool] = lambda: False,
    watch: CvWatch | None = None,
    deadline_s: float = math.inf,
    also: Sequence[ReturnOutcome] = (),
) -> ReturnReport:
    """:func:`return_mvs` as a participant of the clock, then the DCS watchdog disarmed —
    only if this run armed it and every MV is confirmed back or the operator's.

    Disarmed also when the operator took over, or the watchdog would later put the loop
    back against the operator's will. Left armed when an MV is not confirmed (refused,
    pending, stopped on a CV, unknown after a restart): the DCS's last way back.
    ``also`` are outcomes decided before the walk (recovery's refusals), counted too.
    """
    clock.join()
    ends = guard.monotonic() + deadline_s  # the walk and the watchdog's release, together
    try:
        out = list(also) + await return_mvs(
            guard,
            clock,
            reconnect=reconnect,
            lost=lost,
            watch=watch,
            deadline_s=deadline_s,
            wall=guard.monotonic,
        )
        fate = WatchdogFate.NONE
        if guard.plan.run.heartbeat is not None and guard.watchdog.armed:
            if await _refreshes_gone(guard, ends - guard.monotonic()):
                fate = await _release(guard, out, ends)
            else:
                _log.warning("DCS watchdog left armed: a refresh given up may still land")
                fate = WatchdogFate.LEFT_ARMED
        return ReturnReport(tuple(out), fate, tuple(guard.journal_failures))
    finally:
        await clock.leave()


async def _refreshes_gone(guard: Guard, deadline_s: float) -> bool:
    """Wait (the guard's wall time, at most ``deadline_s``) until no watchdog refresh
    given up at a reconnect can land any more: one landing after the disarm would re-arm
    it on a state nobody watches, to trip a timeout later."""
    wall = guard.monotonic
    ends = wall() + deadline_s
    while (until := guard.late_refresh_until()) is not None:
        if wall() >= ends:
            return False
        await asyncio.sleep(max(0.0, min(LATE_POLL_S, until - wall(), ends - wall())))
    return True


async def _count_reads_good(guard: Guard, ends: float) -> bool:
    """The DCS watchdog's count reads good within a moment (:data:`COUNT_READS` reads,
    :data:`COUNT_POLL_S` apart on the wall clock, inside the bound ``ends``): a read not
    good — Bad or Uncertain for a moment, a busy server — is no sign that anyone else
    wrote it."""
    hb = guard.plan.run.heartbeat
    assert hb is not None  # called only for a plan with a heartbeat
    for attempt in range(COUNT_READS):
        try:
            shown = await guard.current(hb.node)
        except DcsError:
            shown = math.nan  # no answer: read again, as a value not good
        if math.isfinite(shown):
            return True
        if attempt + 1 == COUNT_READS or guard.monotonic() + COUNT_POLL_S > ends:
            return False
        await asyncio.sleep(COUNT_POLL_S)
    return False


async def _release(guard: Guard, out: list[ReturnOutcome], ends: float) -> WatchdogFate:
    try:
        if not await _count_reads_good(guard, ends):
            _log.warning(
                "DCS watchdog not disarmed: its count does not read good",
                count=guard.watchdog.count,
            )
            return WatchdogFate.NOT_DISARMED
        if not await guard.watchdog_is_ours():
            _log.warning(
                "DCS watchdog not this run's any more: not touched", count=guard.watchdog.count
            )
            return WatchdogFate.NOT_OURS
        stuck = [o.node for o in out if o.status not in CONFIRMED]
        if stuck:
            _log.warning("DCS watchdog left armed: MVs not confirmed back", nodes=stuck)
            return WatchdogFate.LEFT_ARMED
        await guard.heartbeat(0)
    except (DcsError, GuardRefusedError) as exc:
        _log.warning("watchdog not disarmed", reason=str(exc))
        return WatchdogFate.NOT_DISARMED
    return WatchdogFate.DISARMED
