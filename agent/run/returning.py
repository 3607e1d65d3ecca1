"""The way back: each moved MV to its value before the test, or left to the operator.

Used at the normal end, on every abort, and by crash recovery. Each MV is walked back in
steps no larger than its maximum move, one scan apart (or back to back when the plan
says not to ramp), every step through the guard — which refuses to write once the operator has
taken over (the MV or the mode is no longer what the agent set). A lost connection is
re-established first, with backoff in the run's clock. The caller bounds the whole walk
in time and shields it from cancellation (:func:`agent.run.shield.shielded`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import timedelta

from agent.errors import DcsError, GuardRefusedError, OperatorTookOverError, TransportError
from agent.logs import get_logger
from agent.run.clock import Clock
from agent.run.guard import Guard

__all__ = ["ReturnOutcome", "ReturnStatus", "return_and_release", "return_mvs"]

_log = get_logger(__name__)


class ReturnStatus(enum.StrEnum):
    """What became of one MV."""

    RETURNED = "returned"
    ALREADY_BACK = "already_back"
    UNMOVED = "unmoved"
    OPERATOR = "operator"
    FAILED = "failed"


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
        ``unmoved`` (never moved),
        ``operator`` (the operator has taken over: not written) or ``failed``.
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
    retry_s: float = 5.0,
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
    retry_s
        Wait before retrying a step the DCS could not take (bad quality, transport), s.

    Returns
    -------
    list[ReturnOutcome]
        One per MV, in plan order.
    """
    plan = guard.plan
    out: list[ReturnOutcome] = []
    for mv in plan.mvs:
        node = mv.node
        initial = guard.initial.get(node)
        if initial is None:
            continue
        while True:
            try:
                await _connected(reconnect, lost)
                if node in guard.taken_over:
                    raise OperatorTookOverError(f"{node}: the operator has taken over")
                last = guard.last[node]
                if math.isclose(last, initial, rel_tol=0.0, abs_tol=1e-9 * max(abs(initial), 1)):
                    # Nothing to write; still make sure nobody else moved it.
                    current = await guard.current(node)
                    if math.isfinite(current) and not guard.owns(node, current):
                        guard.taken_over.add(node)
                        raise OperatorTookOverError(f"{node} is {current:g}: moved by someone else")
                    status = ReturnStatus.RETURNED if guard.wrote(node) else ReturnStatus.UNMOVED
                    msg = f"{node} is at its initial value {initial:g}"
                    out.append(ReturnOutcome(node, status, initial, last, msg))
                    break
                current = await guard.current(node)
                if (
                    math.isfinite(current)
                    and not guard.owns(node, current)
                    and abs(current - initial) <= 1e-6 * max(abs(initial), 1.0)
                ):
                    msg = (
                        f"{node} was found back at its initial value {initial:g} (put back by "
                        "the DCS watchdog or the operator): not written"
                    )
                    back = ReturnStatus.ALREADY_BACK
                    out.append(ReturnOutcome(node, back, initial, current, msg))
                    break
                # Every step within the maximum move (the guard's rule for every write);
                # ramped, they are a scan apart, else written back to back.
                step = max(-mv.max_move, min(mv.max_move, initial - last))
                await guard.write(node, last + step, returning=True)
                if guard.last[node] != initial and plan.run.ramp_return:
                    await clock.sleep_until(clock.now() + timedelta(seconds=plan.scan_s))
            except OperatorTookOverError as exc:
                msg = f"{node}: not written back — {exc}; the operator is in charge"
                _log.warning("MV left to the operator", node=node, reason=str(exc))
                left = ReturnStatus.OPERATOR
                out.append(ReturnOutcome(node, left, initial, guard.last[node], msg))
                break
            except (TransportError, GuardRefusedError) as exc:
                # Lost connection or no good value now: wait and try again (the caller's
                # time bound ends the attempts).
                _log.warning("return step not taken; retrying", node=node, reason=str(exc))
                await clock.sleep_until(clock.now() + timedelta(seconds=retry_s))
            except DcsError as exc:
                msg = f"{node}: the plant refused the return write ({exc}); the operator must act"
                _log.error("return refused by the plant", node=node, reason=str(exc))
                out.append(ReturnOutcome(node, ReturnStatus.FAILED, initial, guard.last[node], msg))
                break
    return out


async def return_and_release(
    guard: Guard,
    clock: Clock,
    *,
    reconnect: Callable[[], Awaitable[None]] | None = None,
    lost: Callable[[], bool] = lambda: False,
) -> list[ReturnOutcome]:
    """:func:`return_mvs` as a participant of the clock, then the DCS watchdog disarmed —
    unless an MV could not be returned: then it stays armed, the last way back.

    Disarmed also when the operator took over, or the watchdog would later put the loop
    back against the operator's will.
    """
    clock.join()
    try:
        out = await return_mvs(guard, clock, reconnect=reconnect, lost=lost)
        if guard.plan.run.heartbeat is None:
            return out
        stuck = [o.node for o in out if o.status is ReturnStatus.FAILED]
        if stuck:
            _log.warning("DCS watchdog left armed: MVs not returned", nodes=stuck)
            return out
        try:
            await guard.heartbeat(0)
        except DcsError as exc:
            _log.warning("watchdog not disarmed", reason=str(exc))
        return out
    finally:
        await clock.leave()
