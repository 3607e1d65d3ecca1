"""``data.csv`` past the test: the way back (``return`` rows) and the settle after it.

The engineer sees the whole test in the data: the baseline before the first move, the
test, the return walk, and — after a complete test — the plant settling from the last
moves (``after`` rows, one settling time by default: the fit gets the end of the last
response too).

Recording here is a bystander of the return and must never hinder it: it reads on the
scan grid the test used (a scan it could not take — the connection lost, or the Read
refused by a busy DCS — is a gap row), stops at the first failure of its own (a full
disk, a clock that cannot move) with a log line, never raises into the walk, and reads
nothing while the connection is known to be lost (the walk is reconnecting it). In
lockstep it takes part in the clock beside the walk, so each row is read at its own
plant instant.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from datetime import datetime, timedelta
from typing import TypeVar

from agent.dcs.client import DcsClient
from agent.errors import PlantRejectedError, StepAgentError, TransportError
from agent.logs import get_logger
from agent.run.record.clock import Clock
from agent.run.record.recorder import Recorder

__all__ = ["record_after", "record_while"]

_log = get_logger(__name__)
T = TypeVar("T")


async def _no_wait(_seconds: float) -> None:
    return None


def _next_on_grid(rec: Recorder, now: datetime) -> datetime:
    """The first scan after the last row; scans the test's end skipped (a slow way back
    on a wall clock) are gap rows, so the grid stays regular and nothing is bridged."""
    if rec.last_when is None:
        return now
    step = timedelta(seconds=rec.scan_s)
    when = rec.last_when + step
    while when < now - step / 2:
        rec.gap(when, "not recorded (the run was between phases)")
        when += step
    return when


async def _rows(
    rec: Recorder,
    dcs: DcsClient,
    clock: Clock,
    done: Callable[[datetime], bool],
    *,
    reconnect: bool = False,
) -> int:
    """Rows on the scan grid until ``done(when)``; never raises but to a cancel.

    Reads as a bystander (a failure does not mark the connection lost). ``reconnect``:
    a lost connection is tried again once a scan (after the return only: during it the
    walk owns the connection). A read that returns after its scan's interval, and the
    scans that passed meanwhile, are gap rows (:meth:`Recorder.late`,
    :meth:`Recorder.overdue`)."""
    rows = 0
    try:
        when = _next_on_grid(rec, clock.now())
        while not done(when):
            await clock.sleep_until(when)
            if dcs.lost.is_set() and reconnect:
                with contextlib.suppress(TransportError):
                    await dcs.reconnect(attempts=1, first_delay_s=0.0, sleep=_no_wait)
            if dcs.lost.is_set():
                rec.gap(when, "connection lost")
            else:
                try:
                    readings = await dcs.read(rec.tags, marks_lost=False)
                    rec.record(when, readings, read_at=clock.now())
                except (TransportError, PlantRejectedError) as exc:  # lost, or refused (busy)
                    rec.gap(when, str(exc))
            rows += 1
            took = (clock.now() - when).total_seconds()
            why = f"the scan before took until {took:.3g} s after its time"
            when = rec.overdue(when + timedelta(seconds=rec.scan_s), clock.now(), why)
    except asyncio.CancelledError:
        raise
    except (OSError, StepAgentError) as exc:  # its own failure ends only the recording
        _log.warning("recording past the test stopped", reason=str(exc), rows=rows)
    except Exception:  # a bug here must not touch the return: said, not raised
        _log.exception("recording past the test failed", rows=rows)
    return rows


async def record_while(
    rec: Recorder, dcs: DcsClient, clock: Clock, walk: Awaitable[T], *, phase: str = "return"
) -> T:
    """Await ``walk`` (the return) while recording ``phase`` rows beside it.

    The recording runs as its own task, a participant of the clock until the walk is
    over; the walk's result (or exception) is the result. When the walk ends the
    recording is cancelled at once: the way back never waits for a scan or a read of
    the data. The test's last row, held back until the next is recorded, takes the
    return's first write if it is sent at that row's scan.
    """
    rec.set_phase(phase)
    clock.join()  # before the walk can wait: the clock must count the recorder
    left = False

    async def leave_once() -> None:
        nonlocal left
        if not left:  # no await between the test and the mark: one leave, ever
            left = True
            await asyncio.shield(clock.leave())  # a cancel cannot cut the decrement

    async def beside() -> None:
        try:
            await _rows(rec, dcs, clock, lambda _when: False)
        finally:
            await leave_once()

    # A task of its own, not a TaskGroup: a group would wrap the walk's own exception in
    # an ExceptionGroup and tie the walk's end to the recorder's; here the walk's result
    # or exception is returned as it is, and the recorder is cancelled and awaited below.
    task = asyncio.create_task(beside(), name="return-recorder")
    try:
        return await walk
    finally:
        task.cancel()
        try:
            await asyncio.wait([task])  # never raises: the recorder's end is its own
        finally:
            await leave_once()  # cancelled before it ever ran, or we were cancelled here


async def record_after(
    rec: Recorder, dcs: DcsClient, clock: Clock, seconds: float, stop: asyncio.Event
) -> tuple[int, bool]:
    """``after`` rows for ``seconds`` of plant time from now, or until ``stop`` is set.

    Returns
    -------
    tuple[int, bool]
        The rows recorded, and whether ``stop`` cut the settle short.
    """
    if seconds <= 0:
        return 0, False
    rec.set_phase("after")
    end = clock.now() + timedelta(seconds=seconds)
    clock.join()
    try:
        rows = await _rows(
            rec, dcs, clock, lambda when: when > end or stop.is_set(), reconnect=True
        )
    finally:
        await clock.leave()
    return rows, stop.is_set()
