"""The scanning side: readiness before the first move (the watchdog armed, the first
scan recorded and judged), then the **recorder**, every plan tag at each scan into
``data.csv`` (a gap row when it cannot be read), each scan handed to the monitor and
judged before the next is read."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Any, TypeVar

from agent.errors import PlantRejectedError, TransportError
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.parts.shared import RunningTest, Scan, TestEnds

__all__ = ["Scanner"]

T = TypeVar("T")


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


class Scanner:
    """The scans of ``test``: the first (:meth:`ready`), then the recorder's."""

    def __init__(self, test: RunningTest) -> None:
        self.test = test

    async def ready(self) -> Abort | None:
        """Readiness, before the first move: the DCS watchdog armed (its snapshot is the
        state before the test) and the first scan recorded and judged (the data start
        from that state, and the monitor is watching). A verdict ends the run with
        nothing moved: the monitor's, or the DCS refusing the watchdog or the first
        read (``plant_refused``), or the connection failing (``connection_lost``)."""
        try:
            if self.test.plan.run.heartbeat is not None:
                await self.test.guard.heartbeat(1)
            await self.test.watcher.start(self.test.t0)  # what the modes and MVs do from now on
            first = await self.test.dcs.read(self.test.recorder.tags)
            self.test.watcher.first(first)  # a history's windows start on the DCS's clock
            _record(self.test.recorder.record, self.test.t0, first, read_at=self.test.clock.now())
            verdict = self.test.monitor.scan(self.test.t0, first)
        except TestEnds as exc:  # the first row could not be written
            verdict = exc.abort
        except PlantRejectedError as exc:
            why = f"the DCS refused before the first move, nothing moved: {exc}"
            verdict = Abort(AbortCause.PLANT_REFUSED, why)
        except TransportError as exc:
            why = f"the connection failed before the first move, nothing moved: {exc}"
            verdict = Abort(AbortCause.CONNECTION_LOST, why)
        if verdict is None:
            self.test.tell(Scan(self.test.t0, first))
        return verdict

    async def _read_scan(self, when: datetime) -> Scan:
        """One scan recorded: a gap row when it cannot be read — then one reconnect when
        the connection failed; none when the DCS answered and refused the Read (a service
        fault, the DCS busy: the connection stands). The monitor counts either as a lost
        scan, and ends the test when they last. A read that returns after the scan's
        interval is a gap row too (:meth:`Recorder.late`), but the monitor still judges
        what it read: the values are the plant's, only too late for the row."""
        if self.test.live.unanswered_since is None:
            self.test.live.unanswered_since = self.test.monotonic()
        try:
            readings = await self.test.dcs.read(self.test.recorder.tags)
        except TransportError as exc:
            _record(self.test.recorder.gap, when, str(exc))
            # One attempt per scan; the monitor counts how long it has been lost.
            with contextlib.suppress(TransportError):
                await self.test.dcs.reconnect(attempts=1, first_delay_s=0.0, sleep=_no_wait)
            return Scan(when, None, str(exc))
        except PlantRejectedError as exc:
            _record(self.test.recorder.gap, when, str(exc))
            return Scan(when, None, str(exc), refused=True)
        read_at = self.test.clock.now()
        if not self.test.recorder.late(when, read_at):  # a read after its scan is no answer yet
            self.test.live.unanswered_since = None
        _record(self.test.recorder.record, when, readings, read_at=read_at)
        return Scan(when, readings)

    async def record(self) -> None:
        """Every plan tag at each scan into ``data.csv``, each scan judged before the next
        is read. A scan whose interval was over before it could be read (the read or the
        reconnect before it took that long) is a gap row, not read late: the monitor is
        not told of it (it judged the scan that took the time, and judges the next)."""
        step = timedelta(seconds=self.test.plan.scan_s)
        k = 1  # scan 0 was read by ready()
        try:
            while not self.test.live.finished:
                when = self.test.t0 + k * step
                now = self.test.clock.now()
                busy = self.test.t0 + (k - 1) * step  # the scan whose pass took the time
                took = (now - busy).total_seconds()
                why = f"the scan before took until {took:.3g} s after its time"
                due = _record(self.test.recorder.overdue, when, now, why)
                k += round((due - when) / step)
                when = due
                if not await self.test.sleep_or_end(when):
                    break  # the test ended before this scan: the return records it
                if self.test.rd.stop_file.exists():
                    stopped = Abort(
                        AbortCause.OPERATOR_ABORT, f"stop file {self.test.rd.stop_file}"
                    )
                    raise TestEnds(stopped)
                scan = await self._read_scan(when)
                if self.test.restarts():
                    raise TestEnds(
                        Abort(
                            AbortCause.SERVER_RESTARTED,
                            f"the OPC UA server at {self.test.dcs.endpoint} restarted (its start "
                            "time changed): what the agent set may have been reset",
                        )
                    )
                await self.test.scans.put(scan)
                await self.test.scans.join()  # the monitor judges it before the next is read
                k += 1
        finally:  # data.csv stays open: the runner records the return, then closes it
            self.test.scans.put_nowait(None)
            await self.test.clock.leave()
