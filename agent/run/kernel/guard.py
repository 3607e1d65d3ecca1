"""The guard: the only caller of the DCS write gateway.

Before each write it checks that the approval has not expired (after it, only the way
back is written), the node is on the plan's allow-list, the value inside the approved
limits, the move no larger than the approved maximum, the loop still in the mode the
plan requires, and the MV still at a value the agent set (otherwise the operator has
taken over, and the agent must not write again). Each write is journalled, fsynced, with
the value it replaces, before it is sent; the read-back is journalled after.

**Writes in flight.** A write whose outcome is unknown (the reply lost, the read-back
failed or off by more than the node's precision) leaves its MV *in flight*: it may hold
the value replaced, the value asked, or the value read back. Every one of those is the
agent's own, never evidence of a takeover; the next read settles which it is. Only a
value that is none of them — or a mode the agent never sets — is the operator's.

**Writes delivered late.** A write read back as not landed on another session than its
own (on any, when the server answered it ``BadTimeout``) may still land: it is kept on
the :class:`~agent.run.kernel.writes.LateLedger` (the rules are told there), its value is
the agent's (:meth:`Guard.owns`), no other designed move of that MV is sent, a landing
is the agent's own (:meth:`Guard.observe`), and the return walks it back.

**The DCS watchdog's restoration.** An MV the agent moved, found at its value before the
test on a connection made since the agent last saw it as it set it, was put back during
the outage — by the DCS watchdog, the agent's own fault explains it — not by the
operator: :class:`~agent.errors.RestoredError`, the test ends ``connection_lost``, and the
return finds it ``already_back``.

**A DCS restart** (the server's start time changed, or its source timestamps went back)
makes the same evidence ambiguous: a loop back in its default mode, an MV at a default
value, were set by the restart, not by the operator. After one, a value or mode the
agent cannot account for raises :class:`~agent.errors.UnaccountedError` instead of an
operator takeover, and the guard does not touch the DCS watchdog of the new server.

**The journal on the way back** is best effort: a return write is sent even when the
journal cannot be written (the failure is logged and kept), so a full disk never leaves
an MV displaced. During the test a journal failure refuses the write.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime, timedelta

from agent.errors import (
    ApprovalError,
    BadQualityError,
    GuardRefusedError,
    OperatorTookOverError,
    PlantRejectedError,
    RecordError,
    RestoredError,
    TransportError,
    UnaccountedError,
    WriteDeferredError,
    WriteUnconfirmedError,
)
from agent.logs import get_logger
from agent.plan import MvPlan, Plan
from agent.run.kernel.envelope import check_envelope, check_start, made_by_write, reach
from agent.run.kernel.writes import (
    LATE_GRACE,
    Gateway,
    LateLedger,
    LateWrite,
    WatchdogCounts,
    WriteRecord,
)
from agent.run.record.events import (
    Event,
    HeartbeatEvent,
    InitialEvent,
    IntentEvent,
    LateEvent,
    ResolvedEvent,
    UnconfirmedEvent,
    WrittenEvent,
)
from agent.run.record.inforce import MvTrace
from agent.run.record.journal import Journal

__all__ = ["LATE_GRACE", "Gateway", "Guard", "LateWrite", "WriteRecord"]


_log = get_logger(__name__)


class Guard:
    """Check, journal, send, read back: every plant write of a run goes through here.

    Parameters
    ----------
    plan
        The approved plan.
    gateway
        The write gateway (and reads) of the DCS.
    journal
        The run's journal.
    now
        The clock (UTC).
    restarted
        True once the DCS is known to have restarted since the test started.
    tolerance
        Relative tolerance (of the approved span) of "a value the agent set", on top of
        the node's own precision.
    approved_until
        When the run's approval expires (UTC): from then on only writes on the way back
        go through. ``None``: no window (recovery, which only returns).
    monotonic
        Monotonic wall time, s: a session's timeout runs on the network's time, not the
        plant's (injected by tests).
    wall
        UTC wall time, for what a write that may still land is journalled with.
    """

    def __init__(
        self,
        plan: Plan,
        gateway: Gateway,
        journal: Journal,
        now: Callable[[], datetime] = lambda: datetime.now(UTC),
        *,
        restarted: Callable[[], bool] = lambda: False,
        tolerance: float = 1e-6,
        approved_until: datetime | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], datetime] = lambda: datetime.now(UTC),
    ) -> None:
        self.plan = plan
        self._wall = wall
        self._mono = self.monotonic = monotonic
        self._gw = gateway
        self._journal = journal
        self._now = now
        self._restarted = restarted
        self._tol = tolerance
        self._approved_until = approved_until
        self._mvs: dict[str, MvPlan] = {mv.node: mv for mv in plan.mvs}
        self.initial: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self._precision: dict[str, float] = {}
        self._replaced: dict[str, float] = {}
        self.in_flight: dict[str, tuple[float, ...]] = {}
        self._written: set[str] = set()
        self.taken_over: set[str] = set()
        self.unaccounted: set[str] = set()
        #: The DCS watchdog as this run left it (armed, its counts).
        self.watchdog = WatchdogCounts()
        self.journal_failures: list[str] = []
        #: Writes given up as not landed that may still land (see the module's doc).
        self.late = LateLedger(monotonic)
        # The session on which each MV was last seen holding what the agent set.
        self._seen_on: dict[str, int] = {}
        #: Each MV's value in force, from the instants its writes were sent (the data's MV).
        self.trace = MvTrace()

    # ---------------------------------------------------------------- journal
    def _note(self, event: Event, *, best_effort: bool) -> None:
        try:
            self._journal.append(event)
        except RecordError as exc:
            if not best_effort:
                raise
            self.journal_failures.append(str(exc))
            _log.error("journal failed; going on with the way back", reason=str(exc))

    # ---------------------------------------------------------------- start
    async def start(self) -> dict[str, float]:
        """Record every MV's value before the test (what the return goes back to).

        Raises
        ------
        GuardRefusedError
            When an MV has no good value, or is outside its approved limits already.
        RecordError
            When the journal cannot be written.
        """
        for node, mv in self._mvs.items():
            value = await self._gw.current(node)
            check_start(mv, value)
            self._precision[node] = await self._gw.precision(node, value)
            self.initial[node] = value
            self.last[node] = value
            self._seen_on[node] = self._gw.session().epoch
            t = self._now()
            self.trace.set(node, t, value)
            self._note(InitialEvent(node, value, t), best_effort=False)
        return dict(self.initial)

    async def resume(
        self,
        initial: dict[str, float],
        last: dict[str, float],
        in_flight: dict[str, tuple[float, ...]],
        *,
        armed: bool,
        count: int = 0,
        previous_count: int = 0,
        late: Sequence[LateWrite] = (),
    ) -> None:
        """Take over a run's MVs from its journal (crash recovery) instead of :meth:`start`.

        Parameters
        ----------
        initial, last
            Each MV's value before the test and the last value the agent confirmed.
        in_flight
            MVs whose last write was not confirmed, with every value they may hold.
        armed
            The run had armed the DCS watchdog and not disarmed it.
        count
            The last watchdog count the run journalled (it may not have been sent).
        previous_count
            The one journalled before it (what the DCS shows if the last was not sent).
        late
            Writes the run journalled as possibly still landing (those of its MVs whose
            session may still live: :func:`~agent.run.kernel.facts.late_writes`).
        """
        unknown = (set(initial) | set(last) | set(in_flight)) - set(self._mvs)
        if unknown:
            raise GuardRefusedError(f"the journal names MVs the plan does not: {sorted(unknown)}")
        for node, value in initial.items():  # first: "the same value" needs it
            self._precision[node] = await self._gw.precision(node, value)
        self.initial, self.last = dict(initial), dict(last)
        self.in_flight = {n: v for n, v in in_flight.items() if n in initial}
        self._written = {
            n for n in initial if n in self.in_flight or not self._same(n, last[n], initial[n])
        }
        self.watchdog.resume(armed=armed, count=count, previous_count=previous_count)
        self.late.resume(late)

    # ---------------------------------------------------------------- ownership
    def _tolerance(self, node: str) -> float:
        mv = self._mvs[node]
        return max(self._tol * max(mv.high - mv.low, 1.0), self._precision.get(node, 0.0))

    def _same(self, node: str, a: float, b: float) -> bool:
        return abs(a - b) <= self._tolerance(node)

    def wrote(self, node: str) -> bool:
        """The agent has written ``node`` (in this run, or before a crash it recovers)."""
        return node in self._written

    def at_initial(self, node: str, value: float) -> bool:
        """``value`` is the MV's value before the test, at the node's precision."""
        return self._same(node, value, self.initial[node])

    def owns(self, node: str, value: float) -> bool:
        """``value`` is one the agent set: its last write, the value that write replaced
        (a scan read just before it landed), or any value a write in flight may have left."""
        candidates = (self.last[node], *self.in_flight.get(node, ()))
        candidates += tuple(w.value for w in self.late_writes(node))
        old = self._replaced.get(node)
        if old is not None:
            candidates += (old,)
        return any(self._same(node, value, c) for c in candidates)

    # ---------------------------------------------------------------- late writes
    def late_writes(self, node: str | None = None) -> list[LateWrite]:
        """The writes that may still land (of ``node``, or of every MV)."""
        return self.late.pending(node)

    def late_until(self) -> float | None:
        """Monotonic time, s, by which every late write's session is gone (``None``: none
        pending)."""
        return self.late.until()

    def late_refresh_until(self) -> float | None:
        """Monotonic time, s, by which no watchdog refresh given up at a reconnect can
        land any more (``None``: none can). One landing after the disarm would re-arm the
        DCS watchdog on a state nobody watches, and it would trip a timeout later."""
        return self.late.refresh_until(self._gw.session().epoch)

    def restored(self, node: str, value: float) -> bool:
        """``value`` is the MV's value before the test, none of the agent's present
        values, and the connection was replaced since the agent last saw the MV as it
        set it: put back while the connection was lost (the DCS watchdog)."""
        return (
            node in self._written
            and self.at_initial(node, value)
            and not self._same(node, value, self.last[node])
            and self._gw.session().epoch != self._seen_on.get(node)
        )

    def observe(self, node: str, value: float, when: datetime) -> bool:
        """A scan's good reading of an MV: a write given up that has landed late is the
        agent's own (journalled, in force from ``when``, the agent's value from now on);
        a value as the agent set it is noted as seen on this session.

        Returns
        -------
        bool
            True when it was a late write landing.
        """
        if node not in self.last or node in self.in_flight:
            return False
        if self._same(node, value, self.last[node]):
            self._seen_on[node] = self._gw.session().epoch
            return False
        w = self.late.land(node, lambda v: self._same(node, value, v))
        if w is None:
            return False
        self._note(ResolvedEvent(node, value, True, when), best_effort=True)
        self.last[node] = value
        self._seen_on[node] = self._gw.session().epoch
        self.trace.set(node, when, value)
        _log.warning(
            "a write given up (held by the network or the DCS) landed late: the agent's own",
            node=node,
            value=value,
            sent=w.sent.isoformat(),
        )
        return True

    async def current(self, node: str) -> float:
        """An MV's value now (NaN when its status is bad); a read, never a write."""
        return await self._gw.current(node)

    async def held(self, node: str, value: float) -> float:
        """The value ``node`` holds once ``value`` is written (rounded to a whole number on
        an integer node): the value :meth:`write` checks and sends; never a write."""
        return await self._gw.held(node, value)

    def reach(self, node: str) -> tuple[float, float]:
        """The values a designed write of ``node`` (not on the way back) may leave it
        holding now: the approved limits, within the maximum move of the agent's last
        value — what :meth:`write` lets through, MV units."""
        return reach(self._mvs[node], self.last[node])

    def foreign(self, node: str, what: str) -> GuardRefusedError:
        """The error for an MV (or its mode) that is not what the agent set."""
        if self._restarted():
            self.unaccounted.add(node)
            return UnaccountedError(
                f"{what} after the DCS restarted: not a value the agent set, nor shown to "
                "be the operator's; not written — the operator must check it"
            )
        self.taken_over.add(node)
        return OperatorTookOverError(f"{what}: the operator has taken over")

    async def settle(self, node: str) -> float:
        """Read the MV and, when a write of it is in flight, settle which value it holds.

        Returns
        -------
        float
            The value read (NaN when its status is bad: still in flight).

        Raises
        ------
        OperatorTookOverError
            The MV holds none of the agent's values.
        UnaccountedError
            The same, after a DCS restart.
        """
        value = await self._gw.current(node)
        candidates = self.in_flight.get(node)
        if candidates is None or not math.isfinite(value):
            return value
        best = min(candidates, key=lambda c: abs(c - value))
        ours = self._same(node, value, best)
        del self.in_flight[node]
        t = self._now()
        landed = len(candidates) >= 2 and self._same(node, value, candidates[1])
        epoch = self._gw.session().epoch
        if late := self.late.keep_if_late(node, candidates, t, landed=landed, epoch=epoch):
            # For a recovery in another process: when its session is gone, in wall time.
            gone = self._wall() + timedelta(seconds=late.until - self._mono())
            self._note(LateEvent(node, late.value, late.replaced, gone, t), best_effort=True)
        restored = not ours and self.restored(node, value)
        self._note(ResolvedEvent(node, value, ours, t), best_effort=True)
        if restored:
            self.trace.set(node, t, value)
            return value  # put back during the outage: for the caller to judge (restored)
        if not ours:
            shown = ", ".join(f"{c:g}" for c in candidates)
            raise self.foreign(node, f"{node} is {value:g}, none of {shown} a write left")
        self.last[node] = value
        self._seen_on[node] = self._gw.session().epoch
        self.trace.set(node, t, value)  # known again from now (unknown since it was sent)
        return value

    # ---------------------------------------------------------------- writes
    async def watchdog_is_ours(self) -> bool:
        """The DCS watchdog still shows a count this run sent (the last one, or the one
        before while the last one's write is unconfirmed): nobody else (another agent, a
        restart) has written it since."""
        hb = self.plan.run.heartbeat
        if hb is None or not self.watchdog.armed or not self.watchdog.shown:
            return False
        return self.watchdog.ours(await self._gw.current(hb.node))

    async def heartbeat(self, count: int) -> None:
        """Refresh the DCS watchdog (the plan's heartbeat node only), journalled first;
        0 disarms it — only when it still shows this run's last count.

        Raises
        ------
        GuardRefusedError
            When the plan names no heartbeat; a refresh after the DCS restarted (it would
            arm the new server's watchdog on a state nobody checked); a disarm of a
            watchdog that no longer shows this run's count.
        """
        hb = self.plan.run.heartbeat
        if hb is None:
            raise GuardRefusedError("the plan names no heartbeat node: nothing to refresh")
        if count != 0 and self._restarted():
            raise UnaccountedError(
                f"{hb.node}: the DCS restarted; its watchdog is not refreshed (it would arm "
                "on a state nobody checked)"
            )
        if count == 0 and not await self.watchdog_is_ours():
            raise GuardRefusedError(
                f"{hb.node} no longer shows this run's count {self.watchdog.count}: another "
                "agent or a restart wrote it; not disarmed"
            )
        self._note(HeartbeatEvent(hb.node, count, self._now()), best_effort=count == 0)
        if count != 0:  # from the moment it may have been sent; the last one may still show
            self.watchdog.sending(count)
        session, sent = self._gw.session(), self._mono()
        try:
            await self._gw.write(hb.node, float(count))
        except WriteUnconfirmedError as exc:
            if count != 0:  # a refresh that may land late: it would re-arm a disarmed watchdog
                self.late.refresh_given_up(session, sent, timed_out=exc.timed_out)
            raise
        self.watchdog.confirmed(count)  # only this one is shown now (0: disarmed)

    async def write(self, node: str, value: float, *, returning: bool = False) -> WriteRecord:
        """Let one write through, or refuse it.

        Parameters
        ----------
        node
            The node (``TIC-101.OP``).
        value
            The value asked, MV units. Checked, journalled and sent as the node holds it
            (rounded to a whole number on an integer node): a value whose rounding leaves
            the limits, the maximum move or the way back is refused.
        returning
            A move back towards the value before the test: it must lie between the
            agent's last value and the initial one (still within the maximum move), and
            may then leave the approved limits only to reach the initial value. Its
            journal records are best effort.

        Raises
        ------
        GuardRefusedError
            Not on the allow-list, outside the limits, too big a move, no good value now.
        ApprovalError
            A move that is not ``returning`` once the approval has expired.
        OperatorTookOverError
            The MV or the mode is no longer what the agent set.
        UnaccountedError
            The same after a DCS restart, when it cannot be called the operator's.
        WriteUnconfirmedError
            Sent, outcome unknown: the MV is in flight (see :meth:`settle`).
        WriteRejectedError
            The plant refused the write: not applied.
        DcsError
            A read before it (the MV, its mode) failed: nothing sent.
        RecordError
            The journal cannot be written (not when ``returning``).
        """
        mv = self._admit(node, value, returning=returning)
        # Every check on the value the node will hold, the one sent: not the value asked.
        asked, value = value, await self._gw.held(node, value)
        shown = (
            f"{asked:g}"
            if value == asked
            else f"{asked:g}, sent as {value:g} (the node rounds it),"
        )
        await self._clear_to_move(node, returning=returning)
        last = self.last[node]
        initial = self.initial[node] if returning else last
        check_envelope(mv, value, shown, last, initial, returning=returning)
        current = await self._as_the_agent_left(mv, last)
        if self._same(node, current, value):
            return WriteRecord(node, value, current, current, sent=False)
        return await self._send(mv, value, current, returning=returning)

    def _admit(self, node: str, value: float, *, returning: bool) -> MvPlan:
        """The checks of a write that need no read: an MV of the plan, not taken over nor
        unaccounted for, the guard started, the approval not expired (but on the way
        back), a number. Returns the MV's plan."""
        mv = self._mvs.get(node)
        if mv is None:
            raise GuardRefusedError(f"{node} is not an MV of the plan: refused")
        if node in self.taken_over:
            raise OperatorTookOverError(f"{node}: the operator has taken over; no more writes")
        if node in self.unaccounted:
            raise UnaccountedError(f"{node}: its value after the DCS restart is not accounted for")
        if node not in self.last:
            raise GuardRefusedError(f"{node}: the guard was not started (no initial value)")
        until = self._approved_until
        if not returning and until is not None and self._now() >= until:
            raise ApprovalError(
                f"{node}: the approval expired at {until.isoformat()}; only the way back is written"
            )
        if not math.isfinite(value):
            raise GuardRefusedError(f"{node}: {value!r} is not a number")
        return mv

    async def _clear_to_move(self, node: str, *, returning: bool) -> None:
        """No write of ``node`` unsettled (its last one settled first), and during the
        test none given up that may still land."""
        if node in self.in_flight:
            await self.settle(node)
            if node in self.in_flight:
                raise BadQualityError(f"{node} has no good value now: its last write unsettled")
        if not returning and (late := self.late_writes(node)):
            raise WriteDeferredError(
                f"{node}: the write of {late[-1].value:g} given up at a reconnect may still "
                f"land for {late[-1].until - self._mono():.0f} s; no other move until then"
            )

    async def _as_the_agent_left(self, mv: MvPlan, last: float) -> float:
        """The loop in the plan's mode and the MV at the agent's last value, read now;
        returns that value (else the operator's, the watchdog's, or bad quality)."""
        node = mv.node
        mode = await self._gw.mode(mv.tag, mv.mode)
        if mode.ok is None:
            raise BadQualityError(
                f"{mv.tag}'s mode has no good value now ({mode.shown}): {node} not written"
            )
        if not mode.ok:
            raise self.foreign(node, f"{mv.tag} is in {mode.shown}, not {mv.mode}")
        current = await self._gw.current(node)
        if not math.isfinite(current):
            # Bad quality is not a takeover; the run's monitor decides when to abort.
            raise BadQualityError(f"{node} has no good value now: not written")
        if not self._same(node, current, last):
            if self.observe(node, current, self._now()):  # the agent's own, landed late
                raise WriteDeferredError(
                    f"{node}: a write given up at a reconnect landed late ({current:g}): "
                    "the agent's own; not written, the next step goes from there"
                )
            if self.restored(node, current):
                raise RestoredError(
                    f"{node} is back at its initial value {current:g} after the connection "
                    "to the DCS was lost: put back by the DCS watchdog; not written"
                )
            raise self.foreign(node, f"{node} is {current:g}, not the {last:g} the agent set")
        return current

    async def _send(
        self, mv: MvPlan, value: float, current: float, *, returning: bool
    ) -> WriteRecord:
        """Journal the intent (fsynced), send, read back, journal the outcome: the write
        in flight from before it is sent until its outcome is known."""
        node = mv.node
        sent = self._now()
        self._note(IntentEvent(node, value, current, sent, returning), best_effort=returning)
        self._replaced[node] = current
        self._written.add(node)
        # In flight from before it is sent until it is confirmed: a cancellation at any
        # point in between (a stop, a sibling task failing) leaves both values the agent's.
        self.in_flight[node] = (current, value)
        # Unknown in the data from the instant it is sent until its outcome is known: a
        # row written meanwhile (a slow or cancelled write) says so instead of the old value.
        self.trace.set(node, sent, math.nan)
        self.late.sending(node, self._gw.session())
        try:
            read_back = await self._gw.write(node, value)
        except WriteUnconfirmedError as exc:
            rb = exc.read_back
            self._note(
                UnconfirmedEvent(node, value, current, rb, exc.reason, self._now()),
                best_effort=True,
            )
            if math.isfinite(rb) and not made_by_write(
                mv, rb, current, value, self._tolerance(node)
            ):
                # Read back far from both the value replaced and the one asked: not the
                # DCS rounding or clamping this write — somebody else's value.
                del self.in_flight[node]
                raise self.foreign(
                    node, f"{node} read back {rb:g} after a write of {value:g} from {current:g}"
                ) from None
            self.in_flight[node] = (current, value, *((rb,) if math.isfinite(rb) else ()))
            if exc.timed_out:  # the DCS may make it after a read shows it not made
                self.late.timed_out(node)
            # A read-back this write made is the move as the DCS made it; none: unknown.
            self.trace.set(node, sent, rb)
            _log.warning("write in flight", node=node, value=value, reason=exc.reason)
            raise
        except (PlantRejectedError, TransportError):
            del self.in_flight[node]  # refused by the plant, or never sent: not applied
            self.late.answered(node)
            self.trace.set(node, sent, current)
            raise
        del self.in_flight[node]
        self.late.answered(node)
        self._seen_on[node] = self._gw.session().epoch
        self.last[node] = read_back
        self.trace.set(node, sent, read_back)
        self._note(WrittenEvent(node, value, read_back, self._now()), best_effort=returning)
        return WriteRecord(node, value, current, read_back)
