"""The **identifier** of a plan with ``stop_when``: the data so far refitted every refit
interval in a worker thread, each verdict journalled and shown, and one that says the
models are good enough kept for the writer, which ends the test early."""

from __future__ import annotations

import asyncio
import math
from datetime import timedelta
from typing import TYPE_CHECKING

from agent.errors import RecordError
from agent.logs import get_logger
from agent.run.fits.sufficiency import Sufficiency, earliest_stop_s, refit_instants
from agent.run.parts.shared import RunningTest
from agent.run.record.events import ModelEvent

if TYPE_CHECKING:
    from agent.run.fits.online import Refit

__all__ = ["FIT_ALLOWANCE_S", "Identifier"]

_log = get_logger(__name__)

#: Plant time between taking the data for a refit and acting on its verdict, s (at most
#: the refit interval): the fit runs in a worker thread meanwhile, and in lockstep the
#: verdict is applied at that instant, so a run is the same every time.
FIT_ALLOWANCE_S = 60.0


class Identifier:
    """The online refits of ``test`` (a plan with ``stop_when``)."""

    def __init__(self, test: RunningTest) -> None:
        self.test = test

    async def run(self) -> None:
        """Online identification: every refit interval (``Plan.refit_interval_s``; and
        once as soon as the plan's time rules allow a stop,
        :func:`~agent.run.fits.sufficiency.refit_instants`)
        the data so far are refitted in a worker thread and, :data:`FIT_ALLOWANCE_S`
        later, its verdict is journalled and shown; a verdict that every pair is known
        well enough is kept for the writer, which ends the test at its first wake after
        it (:meth:`Writer.run <agent.run.parts.writer.Writer.run>`).

        The data are taken in the event loop (whole rows) up to one scan before the
        refit's instant, so in lockstep the same rows are fitted whatever the order the
        tasks wake in, and the verdict is there at the same plant instant every time
        (the clock cannot pass that instant while this task awaits the fit). A refit
        that fails (a bug, a numerical corner) is logged and the test goes on to its
        planned end: it never ends a test early by failing.
        """
        job: asyncio.Future[Refit] | None = None
        try:
            from agent.run.fits.online import judge  # the fit's stack, only for such a plan

            online, stop = self.test.online, self.test.plan.stop_when
            assert online is not None
            assert stop is not None
            scan = self.test.plan.scan_s
            every = self.test.plan.refit_interval_s()
            allowance = min(every, max(scan, math.ceil(FIT_ALLOWANCE_S / scan - 1e-9) * scan))
            instants = refit_instants(
                self.test.plan.baseline_duration_s(),
                every,
                earliest_stop_s(stop, online.periods_s),
                scan,
                allowance,
            )
            previous = None  # the last refit's fit: the next one starts from it
            while not self.test.live.finished:
                taken = self.test.t0 + timedelta(seconds=next(instants))
                await self.test.clock.sleep_until(taken)
                if self.test.live.finished:
                    break
                # A written MV's row goes to disk when the next scan is recorded: every
                # row stamped before `taken - scan` is there, whichever task woke first.
                before = taken - timedelta(seconds=scan)
                data = self.test.rd.data.read_bytes()
                job = asyncio.ensure_future(
                    asyncio.to_thread(
                        judge,
                        self.test.plan,
                        data,
                        online.meta,
                        before,
                        planned_s=online.planned_s,
                        periods_s=online.periods_s,
                        warm=previous,
                    )
                )
                await self.test.clock.sleep_until(taken + timedelta(seconds=allowance))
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
            await asyncio.shield(self.test.clock.leave())  # a second cancel cannot cut it

    def _verdict(self, verdict: Sufficiency) -> None:
        """A refit's verdict: kept for the progress line, journalled, logged; one that
        says sufficient is kept, with its instant, for the writer."""
        self.test.live.verdict = verdict
        pairs = [p.to_dict() for p in verdict.pairs]
        if self.test.journal is not None:
            event = ModelEvent(
                verdict.sufficient, verdict.reason, verdict.tested_s, pairs, self.test.clock.now()
            )
            try:
                self.test.journal.append(event)
            except RecordError as exc:  # the next write through the guard ends the test
                _log.warning("refit's verdict not journalled", reason=str(exc))
        _log.info(
            "refit of the data so far",
            sufficient=verdict.sufficient,
            tested_min=round(verdict.tested_s / 60.0, 1),
            model=verdict.line(),
        )
        if verdict.sufficient:
            self.test.live.sufficient = verdict
            self.test.live.sufficient_at = self.test.clock.now()
