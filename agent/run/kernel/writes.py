"""What passes the guard, as records: the gateway it writes through, a write it let
through, and the ledger of writes given up that may still land (until their session is
provably gone).

**Writes delivered late.** A read cannot prove that a write still in the network will
never land: after a reconnect, the write's old session may still be alive on the server,
and bytes the network held (a retransmission once the route comes back) land the write
later. So a write in flight that its read-back resolves as *not* landed, on a session
other than the one it was sent on, stays a :class:`LateWrite` until that session is
provably gone (its timeout, as the server granted it, passed since the write was sent,
with :data:`LATE_GRACE` to spare). So does one the server answered ``BadTimeout``, on
any session: a server in front of a DCS stops waiting for the controller and answers,
and the controller may make the write after a read on the same session shows it not
made (such a server is taken to have made or dropped it within the same bound).
Meanwhile the value it would leave counts as the agent's
(:meth:`~agent.run.kernel.guard.Guard.owns`), no other designed move of that MV is sent
(:class:`~agent.errors.WriteDeferredError`: a late landing then makes exactly the move
the guard checked, from the value it replaced), a landing is recognised as the agent's
own (:meth:`~agent.run.kernel.guard.Guard.observe`) and, after the return, walked back;
the DCS watchdog stays armed till then (:mod:`agent.run.kernel.returning`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Protocol

from agent.dcs.client import SessionInfo
from agent.dcs.loops import ModeCheck
from agent.logs import get_logger

__all__ = [
    "LATE_GRACE",
    "LATE_SLACK_S",
    "Gateway",
    "LateLedger",
    "LateWrite",
    "WatchdogCounts",
    "WriteRecord",
    "gone_by",
]

_log = get_logger(__name__)

#: A given-up session is taken as gone this many of its timeouts after the write was sent
#: (a server checks idle sessions now and then, not at the instant), plus LATE_SLACK_S.
LATE_GRACE = 1.5
LATE_SLACK_S = 2.0


def gone_by(session: SessionInfo, sent_mono: float) -> float:
    """Monotonic time by which a session a write went out on is provably gone, s.

    Parameters
    ----------
    session
        The session the write was sent on (its timeout as the server granted it, s).
    sent_mono
        When the write was sent, monotonic s.
    """
    return sent_mono + LATE_GRACE * session.timeout_s + LATE_SLACK_S


class Gateway(Protocol):
    """What the guard needs of the DCS: the write gateway, two reads, a precision and the
    value a node holds for a value written."""

    async def current(self, node: str) -> float:
        """The node's value now (NaN when its status is bad)."""
        ...

    async def mode(self, loop: str, want: str) -> ModeCheck:
        """The loop's mode now against ``want`` (the loop map's judgement)."""
        ...

    async def held(self, node: str, value: float) -> float:
        """The value ``node`` holds once ``value`` is written to it (rounded to a whole
        number on an integer node; ``value`` itself on a floating-point one)."""
        ...

    async def write(self, node: str, value: float) -> float:
        """Write and return the value read back (raises WriteUnconfirmedError when the
        outcome is unknown, WriteRejectedError when the plant refused the write)."""
        ...

    async def precision(self, node: str, value: float) -> float:
        """The smallest difference the node can tell apart near ``value``."""
        ...

    def session(self) -> SessionInfo:
        """The session requests go out on now (a new epoch after each reconnect)."""
        ...


@dataclass(frozen=True)
class LateWrite:
    """A write given up as not landed whose session may still deliver it.

    Attributes
    ----------
    node
        The MV.
    value
        The value it would leave (as sent).
    replaced
        The value it would replace.
    sent
        When it was sent (the run's clock, UTC).
    until
        Monotonic time, s, by which its session is gone (it cannot land after).
    """

    node: str
    value: float
    replaced: float
    sent: datetime
    until: float


@dataclass(frozen=True)
class WriteRecord:
    """A write the guard let through.

    Attributes
    ----------
    node
        The node written.
    value
        The value sent: the value asked as the node holds it (rounded to a whole number
        on an integer node).
    replaced
        The value it replaced.
    read_back
        What the DCS showed after the write.
    sent
        False when the MV already held the value (a write in flight had landed): nothing
        was sent.
    """

    node: str
    value: float
    replaced: float
    read_back: float
    sent: bool = True


class LateLedger:
    """The writes given up that may still land, and the watchdog refreshes likewise.

    A write is noted as it is sent (:meth:`sending`) with the session it went out on; when
    its read-back says it did not land on a session other than its own, it is kept
    (:meth:`keep_if_late`) until that session is provably gone (:func:`gone_by`).

    Parameters
    ----------
    monotonic
        Monotonic wall time, s (a session's timeout runs on the network's time).
    """

    def __init__(self, monotonic: Callable[[], float]) -> None:
        self._mono = monotonic
        #: Writes given up as not landed that may still land, by MV.
        self.writes: dict[str, list[LateWrite]] = {}
        # The session each write in flight went out on, and when (monotonic s).
        self._sent_on: dict[str, tuple[SessionInfo, float]] = {}
        # Writes in flight the server answered "timed out": they may land on any session.
        self._timed_out: set[str] = set()
        # Watchdog refreshes not confirmed: (their session's epoch, monotonic s by which
        # that session is gone, whether they may land on any session: timed out).
        self._refreshes: list[tuple[int, float, bool]] = []

    def sending(self, node: str, session: SessionInfo) -> None:
        """A write of ``node`` goes out now on ``session``."""
        self._sent_on[node] = (session, self._mono())
        self._timed_out.discard(node)

    def timed_out(self, node: str) -> None:
        """The server answered the write of ``node`` "timed out" (``BadTimeout``): the DCS
        may still make it, even after a read on its own session shows it not made."""
        if node in self._sent_on:
            self._timed_out.add(node)

    def answered(self, node: str) -> None:
        """The write of ``node`` is confirmed, refused or never sent: it cannot land later."""
        self._sent_on.pop(node, None)
        self._timed_out.discard(node)

    def pending(self, node: str | None = None) -> list[LateWrite]:
        """The writes that may still land (of ``node``, or of every MV), those whose
        session is provably gone dropped first."""
        now = self._mono()
        for n in list(self.writes):
            kept = [w for w in self.writes[n] if w.until > now]
            if len(kept) < len(self.writes[n]):
                _log.info("a write given up can no longer land: its session is gone", node=n)
            if kept:
                self.writes[n] = kept
            else:
                del self.writes[n]
        if node is None:
            return [w for ws in self.writes.values() for w in ws]
        return list(self.writes.get(node, ()))

    def until(self) -> float | None:
        """Monotonic time, s, by which every late write's session is gone (``None``: none
        pending)."""
        pending = self.pending()
        return max(w.until for w in pending) if pending else None

    def keep_if_late(
        self,
        node: str,
        candidates: tuple[float, ...],
        t: datetime,
        *,
        landed: bool,
        epoch: int,
    ) -> LateWrite | None:
        """A write of ``node`` settled: kept as a :class:`LateWrite` when it was read back
        as not landed (``landed`` false) on a session other than its own (``epoch`` is the
        session's now), or on any when the server answered it "timed out".
        ``candidates`` are the values replaced and asked (and read back); ``t`` is the
        run's clock. Returns the write kept, else ``None``."""
        sent_on = self._sent_on.pop(node, None)
        timed_out = node in self._timed_out
        self._timed_out.discard(node)
        if sent_on is None or len(candidates) < 2:
            return None
        session, sent_mono = sent_on
        if landed or (epoch == session.epoch and not timed_out):
            return None  # landed, or answered on its own session (the server took it in order)
        asked = candidates[1]
        until = gone_by(session, sent_mono)
        late = LateWrite(node, asked, candidates[0], t, until)
        self.writes.setdefault(node, []).append(late)
        _log.warning(
            "a write given up may still land: its old session may deliver it",
            node=node,
            value=asked,
            for_s=round(until - self._mono(), 1),
        )
        return late

    def resume(self, late: Sequence[LateWrite]) -> None:
        """Writes a run journalled as possibly still landing (a recovery takes them up;
        those whose session is gone by now drop at the next :meth:`pending`)."""
        for w in late:
            self.writes.setdefault(w.node, []).append(w)

    def land(self, node: str, same: Callable[[float], bool]) -> LateWrite | None:
        """The late write of ``node`` whose value ``same`` recognises, taken off the
        ledger (the latest when several); ``None`` when none."""
        landed = [w for w in self.pending(node) if same(w.value)]
        if not landed:
            return None
        self.writes[node] = [w for w in self.writes[node] if w not in landed]
        if not self.writes[node]:
            del self.writes[node]
        return landed[-1]

    def refresh_given_up(
        self, session: SessionInfo, sent_mono: float, *, timed_out: bool = False
    ) -> None:
        """A watchdog refresh sent on ``session`` at ``sent_mono`` is unconfirmed; with
        ``timed_out`` the server answered it "timed out", and the DCS may make it even
        after a write on the same session (the disarm)."""
        self._refreshes.append((session.epoch, gone_by(session, sent_mono), timed_out))

    def refresh_until(self, epoch: int) -> float | None:
        """Monotonic time, s, by which no refresh given up on a session other than
        ``epoch``'s (the one now), nor one timed out on any, can land any more (``None``:
        none can)."""
        now = self._mono()
        self._refreshes = [r for r in self._refreshes if r[1] > now]
        pending = [u for e, u, anyhow in self._refreshes if anyhow or e != epoch]
        return max(pending) if pending else None


@dataclass
class WatchdogCounts:
    """The DCS watchdog as this run left it: armed or not, and the counts it may show
    that are this run's (the last one journalled and, until its write is confirmed, the
    one before: journalled first, then sent).

    Attributes
    ----------
    armed
        This run armed the watchdog and has not disarmed it.
    count
        The last count this run sent (0: none, or disarmed).
    shown
        The counts the DCS may show that are this run's.
    """

    armed: bool = False
    count: int = 0
    shown: frozenset[int] = frozenset()

    def resume(self, *, armed: bool, count: int, previous_count: int) -> None:
        """Taken over from a journal: its last count and the one before it."""
        self.armed, self.count = armed, count if armed else 0
        self.shown = frozenset({count, previous_count} - {0}) if armed else frozenset()

    def ours(self, shown: float) -> bool:
        """``shown`` (the watchdog node's value) is a count this run sent while armed."""
        return self.armed and math.isfinite(shown) and round(shown) in self.shown

    def sending(self, count: int) -> None:
        """A refresh with ``count`` (not 0) may be sent from now: it may show."""
        self.armed, self.count = True, count
        self.shown = self.shown | {count}

    def confirmed(self, count: int) -> None:
        """The write of ``count`` confirmed: only it shows (0: disarmed)."""
        if count == 0:
            self.armed, self.count, self.shown = False, 0, frozenset()
        else:
            self.shown = frozenset({count})
