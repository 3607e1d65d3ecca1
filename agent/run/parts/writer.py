"""The **writer**: the designed moves at their times, through the guard (each one landed
by :class:`~agent.run.parts.landing.Landing`), the soft CV limits holding, reversing or
delaying them (:class:`~agent.run.parts.soft.SoftLimits`), the schedule shifted by a move
that landed late; then the rest of the test, and its end on the scan grid, where the
return starts."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from datetime import datetime, timedelta

from agent.errors import RecordError
from agent.logs import get_logger
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.parts.landing import Landing
from agent.run.parts.moves import Move
from agent.run.parts.shared import RunningTest, TestEnds
from agent.run.parts.soft import SoftLimits
from agent.run.record.events import ShiftEvent

__all__ = ["GRID_SLACK", "Writer"]

_log = get_logger(__name__)

#: How far past a scan instant (a fraction of the scan) the writer may wake at a complete
#: test's end and still end it at that instant (a wall clock's wake latency); later, the
#: end waits for the next scan instant.
GRID_SLACK = 0.05


class Writer:
    """The designed moves of ``test``, each made by ``landing``, with ``limits`` judging
    them against the CVs' soft limits."""

    def __init__(self, test: RunningTest, landing: Landing, limits: SoftLimits) -> None:
        self.test = test
        self.landing = landing
        self.limits = limits

    async def run(self) -> None:
        """The designed moves at their times (soft CV limits holding, reversing or, for
        an MV's minimum hold after a reversal, delaying them), then the rest of the
        test; with ``stop_when``, the test ends at the first wake after a verdict that
        the models are good enough (no move is cut in the middle, and in lockstep the
        same scan every time)."""
        try:
            extending = self.test.end_s > self.test.duration
            for k, designed in enumerate(self.test.moves):
                # The schedule as shifted by the moves that landed late so far.
                move = replace(designed, t_s=designed.t_s + self.test.live.shift_s)
                if move.t_s >= self.test.end_s:
                    self._not_played(len(self.test.moves) - k)
                    break  # a move delayed past the end is never made
                if extending and move.t_s >= self.test.duration:
                    await self._planned_end()
                    extending = False
                if await self._until(self.test.t0 + timedelta(seconds=move.t_s)):
                    break
                made = self.limits.limited(move) if self.test.soft else move
                start_s = move.t_s  # from when this move's lateness counts
                while made is not None and (wait := self._hold_left(made.node)) > 0.0:
                    if self.limits.relief_hold_left(made.node) >= wait - 1e-9:
                        start_s = self.test.elapsed_s() + wait  # a reversal's hold: this move's
                    if await self._until(self.test.clock.now() + timedelta(seconds=wait)):
                        made = None
                        break
                    made = self.limits.limited(move)
                if self.test.live.ended_early is not None:
                    break
                now_s = self.test.elapsed_s()
                in_time = now_s < self.test.end_s - 1e-9  # none past the end
                if made is not None and in_time and await self.landing.make(made) is not None:
                    self._shift_if_late(made, start_s)
                self.test.live.moves_done += 1
            if extending and self.test.live.ended_early is None:
                await self._planned_end()
            if self.test.live.ended_early is None:
                await self._until(self.test.t0 + timedelta(seconds=self.test.end_s))
            await self._end_on_the_grid()
        finally:
            await self.test.clock.leave()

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
        scan = self.test.plan.scan_s
        k = math.ceil(self.test.elapsed_s() / scan - GRID_SLACK)
        end = self.test.t0 + timedelta(seconds=k * scan)
        await self.test.clock.sleep_until(end)
        live = self.test.live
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

    async def _until(self, when: datetime) -> bool:
        """Wait for ``when``; with soft CV limits or ``stop_when``, scan by scan —
        reversing an MV whose level pushes a CV beyond a soft limit
        (:func:`agent.run.kernel.relief.reversal`), and returning ``True`` at once when a
        verdict of good enough models ends the test."""
        if not (self.test.soft or self.test.online is not None):
            await self.test.clock.sleep_until(when)
            return False
        scan = self.test.plan.scan_s
        while True:
            if self.test.ends_early():
                return True
            k = math.floor(self.test.elapsed_s() / scan + 1e-9) + 1
            next_scan = self.test.t0 + timedelta(seconds=k * scan)
            if next_scan >= when:
                break
            await self.test.clock.sleep_until(next_scan)
            if self.test.soft and not self.test.ends_early():
                await self.limits.reverse_where_pushing()
        await self.test.clock.sleep_until(when)
        return self.test.ends_early()

    async def _planned_end(self) -> None:
        """The planned end of a test that may be extended: it has come with the target
        not met (it would have ended the test otherwise), and the test goes on — said
        pair by pair, from the latest refit."""
        if await self._until(self.test.t0 + timedelta(seconds=self.test.duration)):
            return  # ended early meanwhile
        last = self.test.live.verdict
        _log.warning(
            "the planned end has come with the models not good enough; the test goes on",
            until_min=round(self.test.end_s / 60.0, 1),
            short=last.reason if last is not None else "no refit had a verdict yet",
            pairs=[p.text() for p in last.pairs] if last is not None else [],
        )

    def _shift_if_late(self, move: Move, start_s: float) -> None:
        """A move that landed a scan or more after ``start_s`` (its designed time, s from
        the start: the writer paused — a write retried each scan while the connection was
        lost, a long read) shifts the rest of the schedule by its delay in whole scans,
        so every later move keeps its designed hold from it and none is sent back to back
        (the designed signal's spectrum kept; a move shifted past the end is not made).
        Logged and journalled (a journal that cannot take it ends the test)."""
        scan = self.test.plan.scan_s
        made_s = self.test.live.histories[move.node][-1][0]
        late_s = made_s - start_s
        if late_s < scan / 2.0:
            return
        by_s = math.ceil(late_s / scan - 1e-9) * scan
        self.test.live.shift_s += by_s
        why = (
            f"{move.node}: the move designed for {start_s:.0f} s landed at {made_s:.0f} s; the "
            f"rest of the schedule shifted {by_s:.0f} s later ({self.test.live.shift_s:.0f} s in "
            "all), each move keeping its designed hold"
        )
        _log.warning("designed schedule shifted", reason=why)
        if self.test.journal is None:
            return
        event = ShiftEvent(
            move.node, start_s, made_s, by_s, self.test.live.shift_s, why, self.test.clock.now()
        )
        try:
            self.test.journal.append(event)
        except RecordError as exc:
            raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None

    def _not_played(self, left: int) -> None:
        """The designed moves the shifted schedule pushed past the end: not made, said."""
        if self.test.live.shift_s > 0.0:
            _log.warning(
                "designed moves not made: the shifted schedule passed the end of the test",
                moves=left,
                shift_s=self.test.live.shift_s,
                end_s=self.test.end_s,
            )

    def _hold_left(self, node: str) -> float:
        """How long the MV must still hold its value before its next move, s (to the next
        scan); 0 when free to move: its minimum hold from the agent's last move of it in
        force (a designed move that landed late, a reversal for a soft limit), and from a
        reversal's instant (:meth:`SoftLimits.relief_hold_left`). The designed moves keep the
        minimum hold among themselves as long as each lands on time; this holds it when
        one did not."""
        history = self.test.live.histories.get(node, [])
        held = 0.0
        if len(history) > 1:  # the first entry is the value before the test
            mv = self.test.mv_plans[node]
            scan = self.test.plan.scan_s
            free = math.ceil((history[-1][0] + mv.min_hold_s) / scan - 1e-9) * scan
            held = max(free - self.test.elapsed_s(), 0.0)
        return max(held, self.limits.relief_hold_left(node))
