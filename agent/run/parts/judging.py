"""The judging side: the **monitor** (each recorded scan judged, and what the modes and
MVs did since the last), the **connection watch** (no scan read answered for too long, in
wall time) and the **stop watch** (an operator's abort); each ends the test with its
verdict."""

from __future__ import annotations

import asyncio
import math

from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.kernel.stopswitch import abort_of
from agent.run.parts.shared import RunningTest, TestEnds

__all__ = ["Judge"]


class Judge:
    """What ends ``test`` from the outside of its writes: the scans, the connection, STOP."""

    def __init__(self, test: RunningTest) -> None:
        self.test = test

    async def watch(self) -> None:
        """The monitor: each recorded scan judged — and what the modes and MVs did since
        the last one (:class:`~agent.dcs.watch.Watch`, caught up with the scan's read
        before it is judged, so in lockstep the same scan every time); a verdict ends the
        test. (Its subscription is ended after the return: :meth:`Watch.close`.)"""
        await self._watch()

    async def _watch(self) -> None:
        while (scan := await self.test.scans.get()) is not None:
            if scan.readings is None:
                verdict = self.test.monitor.lost(scan.when, scan.reason, refused=scan.refused)
            else:
                for mv in self.test.plan.mvs:  # a write given up that landed late: the agent's
                    r = scan.readings.get(mv.node)
                    if r is not None and r.good:
                        self.test.guard.observe(mv.node, r.value, scan.when)
                verdict = self.test.monitor.scan(scan.when, scan.readings)
                if verdict is None or verdict.cause is AbortCause.MV_CHANGED:
                    changes = await self.test.watcher.changes(scan.when, scan.readings)
                    between = self.test.monitor.between(changes, scan.readings)
                    # A mode taken between scans explains an MV the scan found moved
                    # (the loop's own control moved it meanwhile): that is the cause.
                    if between is not None and (
                        verdict is None or between.cause is AbortCause.MODE_CHANGED
                    ):
                        verdict = between
                        self._taken_over(verdict)
                for cv in self.test.plan.cvs:  # what soft limits judge the next move on
                    r = scan.readings.get(cv.tag)
                    if r is not None and r.good and math.isfinite(r.value):
                        self.test.live.cv_values[cv.tag] = r.value
                    else:
                        self.test.live.cv_values.pop(cv.tag, None)
                self.test.tell(scan)
            if verdict is not None:
                if verdict.cause is AbortCause.SERVER_RESTARTED:
                    self.test.restarts.seen = True
                # Before task_done: the recorder, still waiting for this verdict, is
                # cancelled with the others and plant time does not move on.
                raise TestEnds(verdict)
            self.test.scans.task_done()

    def _taken_over(self, verdict: Abort) -> None:
        """A takeover seen between scans, gone back by the scan: the guard told, as if it
        had seen it itself, so the return writes none of the MVs the operator took (the
        MV itself, or every MV of the loop whose mode changed)."""
        loops = self.test.plan.loop_map()
        for mv in self.test.plan.mvs:
            own = mv.node == verdict.tag or verdict.tag in loops.loop(mv.tag).mode_nodes
            if own and verdict.cause in (AbortCause.MV_CHANGED, AbortCause.MODE_CHANGED):
                self.test.guard.foreign(mv.node, verdict.message)

    async def connection_watch(self) -> None:
        """The lost connection timed in seconds: from the start of the first scan read
        that has not answered good within its scan, on the monotonic wall clock (a
        session, a route and their timeouts are the network's time), checked here and not
        by the recorder — which may be stuck in a read or a reconnect for longer than
        ``connection_lost_s``. Past it the test ends ``connection_lost``, saying how long
        it has really been, and the way back starts without waiting for the recorder. No
        read outstanding (in lockstep, while plant time stands still) is not counted."""
        limit = self.test.plan.run.connection_lost_s
        while not self.test.live.finished:
            since = self.test.live.unanswered_since
            gone = 0.0 if since is None else self.test.monotonic() - since
            if gone > limit:
                why = (
                    f"no scan read has answered within its scan for {gone:.3g} s (the "
                    f"connection to the DCS lost or too slow; {limit:g} s allowed)"
                )
                raise TestEnds(Abort(AbortCause.CONNECTION_LOST, why))
            await asyncio.sleep(min(max(limit - gone, 0.0) + 0.05, 1.0))

    async def stop_watch(self) -> None:
        """The stop event ends the test: an operator's abort, or what its switch says
        (:class:`~agent.run.kernel.stopswitch.StopSwitch`: who stopped it, the service stopping)."""
        await self.test.stop.wait()
        raise TestEnds(abort_of(self.test.stop))
