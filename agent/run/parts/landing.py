"""One designed write to landing: sent through the guard, tried each scan until it
lands or the test ends, an integer node's rounding kept inside the approved envelope,
and what it leaves in force noted for the writer and the soft limits."""

from __future__ import annotations

import math
from dataclasses import replace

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
from agent.logs import get_logger
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.parts.moves import Move
from agent.run.parts.shared import RunningTest, TestEnds

__all__ = ["Landing"]

_log = get_logger(__name__)

#: What a refused move means for the test (an exception class -> the cause it ends with).
MOVE_ENDS_TEST: tuple[tuple[type[StepAgentError], AbortCause], ...] = (
    (OperatorTookOverError, AbortCause.MV_CHANGED),
    (RestoredError, AbortCause.CONNECTION_LOST),
    (UnaccountedError, AbortCause.SERVER_RESTARTED),
    (RecordError, AbortCause.RECORD_FAILED),
    (WriteRejectedError, AbortCause.PLANT_REFUSED),
    (ApprovalError, AbortCause.APPROVAL_EXPIRED),
)


class Landing:
    """The designed writes of ``test`` made one at a time."""

    def __init__(self, test: RunningTest) -> None:
        self.test = test

    async def make(self, move: Move) -> float | None:
        """A write through the guard, and what it leaves in force, stamped at the scan it
        was made at (the grid instant, not when the write landed). Returns the value in
        force, or ``None`` when the test's end came first (:meth:`_move`)."""
        value = await self._move(move)
        if value is None:
            return None
        self.test.live.in_force[move.node] = value
        scan = self.test.plan.scan_s
        now_s = self.test.elapsed_s()
        self.test.live.histories.setdefault(move.node, []).append(
            (round(now_s / scan) * scan, value)
        )
        self.test.live.last_move = replace(move, value=value)  # as in force (an integer node's)
        return value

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
                return (await self.test.guard.write(move.node, value)).value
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
            await self.test.next_scan()
            now_s = self.test.elapsed_s()
            if now_s >= self.test.end_s - 1e-9 or self.test.ends_early():
                _log.warning(
                    "move not made: not landed by the end of the test",
                    node=move.node,
                    value=move.value,
                    planned_s=move.t_s,
                    at_s=now_s,
                    end_s=self.test.end_s,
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
        if node in self.test.guard.in_flight:
            await self.test.guard.settle(node)  # the guard's first step too: from the value now
        mv, last = self.test.mv_plans[node], self.test.guard.last[node]
        low, high = self.test.guard.reach(node)
        if not low <= asked <= high:
            return asked  # outside as asked, not by the rounding: the guard says why
        held = await self.test.guard.held(node, asked)
        if low <= held <= high:
            return asked
        near = float(math.floor(high) if held > high else math.ceil(low))
        if low <= near <= high and near != last and await self.test.guard.held(node, near) == near:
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
