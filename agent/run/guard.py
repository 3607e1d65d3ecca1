"""The guard: the only caller of the DCS write gateway.

Before each write it checks that the node is on the plan's allow-list, the value inside
the approved limits, the move no larger than the approved maximum, the loop still in the
mode the plan requires, and the MV still at the value the agent last wrote (otherwise the
operator has taken over, and the agent must not write again). Each write is journalled,
fsynced, with the value it replaces, before it is sent; the read-back is journalled after.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Protocol

from agent.errors import GuardRefusedError, OperatorTookOverError
from agent.plan import MvPlan, Plan
from agent.run.journal import Journal

__all__ = ["Gateway", "Guard", "WriteRecord"]


class Gateway(Protocol):
    """What the guard needs of the DCS: the write gateway and two reads."""

    async def current(self, node: str) -> float:
        """The node's value now (NaN when its status is bad)."""
        ...

    async def mode(self, loop: str) -> int:
        """The loop's mode number now."""
        ...

    async def write(self, node: str, value: float) -> float:
        """Write and return the value read back."""
        ...


@dataclass(frozen=True)
class WriteRecord:
    """A write the guard let through.

    Attributes
    ----------
    node
        The node written.
    value
        The value asked.
    replaced
        The value it replaced.
    read_back
        What the DCS showed after the write.
    """

    node: str
    value: float
    replaced: float
    read_back: float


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
    tolerance
        Relative tolerance of "the value the agent last wrote" (read-back rounding).
    """

    def __init__(
        self,
        plan: Plan,
        gateway: Gateway,
        journal: Journal,
        now: Callable[[], datetime] = lambda: datetime.now(UTC),
        tolerance: float = 1e-6,
    ) -> None:
        self.plan = plan
        self._gw = gateway
        self._journal = journal
        self._now = now
        self._tol = tolerance
        self._mvs: dict[str, MvPlan] = {mv.node: mv for mv in plan.mvs}
        self.initial: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self._replaced: dict[str, float] = {}
        self._written: set[str] = set()
        self.taken_over: set[str] = set()

    def _same(self, a: float, b: float, span: float) -> bool:
        return abs(a - b) <= self._tol * max(span, 1.0)

    async def start(self) -> dict[str, float]:
        """Record every MV's value before the test (what the return goes back to)."""
        for node in self._mvs:
            value = await self._gw.current(node)
            if not math.isfinite(value):
                raise GuardRefusedError(f"{node} has no good value: the test cannot start")
            self.initial[node] = value
            self.last[node] = value
            self._journal.append(
                {"event": "initial", "node": node, "value": value, "t": self._now().isoformat()}
            )
        return dict(self.initial)

    def resume(self, initial: dict[str, float], last: dict[str, float]) -> None:
        """Take over a run's MVs from its journal (crash recovery) instead of :meth:`start`."""
        unknown = set(initial) - set(self._mvs)
        if unknown:
            raise GuardRefusedError(f"the journal names MVs the plan does not: {sorted(unknown)}")
        self.initial, self.last = dict(initial), dict(last)
        self._written = {n for n in last if last[n] != initial.get(n)}

    def wrote(self, node: str) -> bool:
        """The agent has written ``node`` (in this run, or before a crash it recovers)."""
        return node in self._written

    async def current(self, node: str) -> float:
        """An MV's value now (NaN when its status is bad); a read, never a write."""
        return await self._gw.current(node)

    def owns(self, node: str, value: float) -> bool:
        """``value`` is one the agent set: its last write, or the value that write replaced
        (a scan read just before the write landed)."""
        mv = self._mvs[node]
        span = mv.high - mv.low
        if self._same(value, self.last[node], span):
            return True
        old = self._replaced.get(node)
        return old is not None and self._same(value, old, span)

    async def heartbeat(self, count: int) -> None:
        """Refresh the DCS watchdog (the plan's heartbeat node only), journalled first.

        Raises
        ------
        GuardRefusedError
            When the plan names no heartbeat.
        """
        hb = self.plan.run.heartbeat
        if hb is None:
            raise GuardRefusedError("the plan names no heartbeat node: nothing to refresh")
        self._journal.append(
            {"event": "heartbeat", "node": hb.node, "value": count, "t": self._now().isoformat()}
        )
        await self._gw.write(hb.node, float(count))

    async def write(self, node: str, value: float, *, returning: bool = False) -> WriteRecord:
        """Let one write through, or refuse it.

        Parameters
        ----------
        node
            The node (``TIC-101.OP``).
        value
            The value asked, MV units.
        returning
            A move back towards the value before the test: it must lie between the
            agent's last value and the initial one (still within the maximum move), and
            may then leave the approved limits only to reach the initial value.

        Raises
        ------
        GuardRefusedError
            Not on the allow-list, outside the limits, too big a move, wrong mode.
        OperatorTookOverError
            The MV or the mode is no longer what the agent set.
        """
        mv = self._mvs.get(node)
        if mv is None:
            raise GuardRefusedError(f"{node} is not an MV of the plan: refused")
        if node in self.taken_over:
            raise OperatorTookOverError(f"{node}: the operator has taken over; no more writes")
        if node not in self.last:
            raise GuardRefusedError(f"{node}: the guard was not started (no initial value)")
        if not math.isfinite(value):
            raise GuardRefusedError(f"{node}: {value!r} is not a number")
        low, high = mv.low, mv.high
        if returning:
            a, b = sorted((self.last[node], self.initial[node]))
            if not a <= value <= b:
                raise GuardRefusedError(
                    f"{node}: {value:g} is not on the way back from {self.last[node]:g} to "
                    f"{self.initial[node]:g}"
                )
            low, high = min(low, a), max(high, b)
        if not low <= value <= high:
            raise GuardRefusedError(
                f"{node}: {value:g} is outside the approved {low:g} .. {high:g}"
            )
        last = self.last[node]
        if abs(value - last) > mv.max_move * (1 + 1e-9):
            raise GuardRefusedError(
                f"{node}: a move of {value - last:+g} exceeds the approved maximum {mv.max_move:g}"
            )
        want_mode = self.plan.modes[mv.mode]
        mode = await self._gw.mode(mv.tag)
        if mode != want_mode:
            self.taken_over.add(node)
            raise OperatorTookOverError(
                f"{mv.tag} is in mode {mode}, not {mv.mode} ({want_mode}): the operator has "
                "taken over"
            )
        current = await self._gw.current(node)
        if not math.isfinite(current):
            # Bad quality is not a takeover; the run's monitor decides when to abort.
            raise GuardRefusedError(f"{node} has no good value now: not written")
        if not self._same(current, last, high - low):
            self.taken_over.add(node)
            raise OperatorTookOverError(
                f"{node} is {current:g}, not the {last:g} the agent wrote: the operator has "
                "taken over"
            )
        self._journal.append(
            {
                "event": "intent",
                "node": node,
                "value": value,
                "replaces": current,
                "t": self._now().isoformat(),
            }
        )
        self._replaced[node] = current
        self._written.add(node)
        read_back = await self._gw.write(node, value)
        self._journal.append(
            {
                "event": "written",
                "node": node,
                "value": value,
                "read_back": read_back,
                "t": self._now().isoformat(),
            }
        )
        self.last[node] = read_back
        return WriteRecord(node, value, current, read_back)
