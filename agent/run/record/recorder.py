"""The run's recorder: every plan tag at each scan, with its status, flushed per row.

``data.csv`` in the run directory: a ``time`` column (ISO 8601 UTC, the scan time), a
``phase`` column (``baseline``: the scans before the first move; ``test``; ``return``:
while the MVs are walked back; ``after``: the settle recorded after a complete test's
return), then
for each tag its value, ``<tag>.status`` and ``<tag>.source_time`` (the DCS's source
timestamp, ISO 8601 UTC, empty when the server sent none). A bad status leaves the value
empty (NaN) and names the status; a missed scan is written as a row whose statuses are
``Gap`` with the reason, so a gap is visible in the data and not interpolated away.

**A row holds only what was read within its own scan interval** ``[t_k, t_k+1)`` (to
:data:`LATE_TOLERANCE` of a scan past its end), on the agent's clock: a read that
returned after that (a slow link, a reconnect) is a gap row saying how late it returned
— never a value read later and stamped with the missed scan's time. Scans whose interval
was over before they could be read are gap rows (:meth:`Recorder.overdue`), never read
late and back-filled. The scan grid is the agent's clock, the one its writes are timed
by; a source timestamp is the DCS's (or the field device's) clock, kept as evidence and
never judged against the agent's: a DCS whose clock is off by more than a scan is common
(no NTP on the control network), and its values are still the ones read in the scan. A
source time before ``t_k`` is the time a value unchanged since last changed.

**The MVs the run writes** are recorded as the value *in force at the row's time*
(design: time alignment), taken from the guard's writes
(:class:`~agent.run.record.inforce.MvTrace`): a move written at scan ``k`` is in row ``k``,
whether the read of that scan saw it or not; a write sent later inside the interval
``[t_k, t_k+1)`` (off the scan grid) is in force from row ``k+1`` on, and the fit takes
that row's input as the mean over its interval (:mod:`agent.run.fits.landing`). The value
the scan read is kept beside it as ``<tag>.read`` (its status and source time are the
read's). A row with MVs is written when the next scan is recorded (or the recorder
closes): a write meant for its scan may be sent just after the read.

Each row is flushed and fsynced: a crash loses at most the scans not yet written (one
when the run writes no MV, two otherwise).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import IO

import pandas as pd

from agent.dcs.client import Reading
from agent.logs import get_logger
from agent.run.record.inforce import MvTrace

__all__ = ["LATE_TOLERANCE", "Recorder"]

_log = get_logger(__name__)


#: How far past the end of its scan interval a read may return (or a value's source
#: timestamp lie) and still be that scan's, as a fraction of the scan interval.
LATE_TOLERANCE = 0.05


def _number(value: float) -> str:
    return repr(value) if math.isfinite(value) else ""


@dataclass(frozen=True)
class _Row:
    when: datetime
    readings: Mapping[str, Reading] | None
    gap: str = ""
    phase: str | None = None  # fixed when the row is taken, not when it is written


class Recorder:
    """Append rows of readings to a CSV file.

    Parameters
    ----------
    path
        ``data.csv`` (created, with its header, when missing; appended to otherwise).
    tags
        The tags, in column order.
    trace
        The guard's record of the MVs' values in force; with ``written``.
    written
        The tags the run writes (recorded from ``trace``, their reads as ``<tag>.read``).
    scan_s
        The scan interval, s (which scan a write belongs to).
    test_starts
        The first move's time: with it a ``phase`` column says ``baseline`` before it,
        ``test`` from it on.
    phase
        Instead, one phase for every row (and :meth:`set_phase` to change it).
    """

    def __init__(
        self,
        path: Path,
        tags: Sequence[str],
        *,
        trace: MvTrace | None = None,
        written: Sequence[str] = (),
        scan_s: float = 0.0,
        test_starts: datetime | None = None,
        phase: str | None = None,
    ) -> None:
        if written and (trace is None or scan_s <= 0.0):
            raise ValueError("recording written MVs needs the guard's trace and the scan")
        self.path = path
        self.tags = list(tags)
        self._trace = trace
        self._written = frozenset(written)
        self.scan_s = scan_s
        self._test_starts = test_starts
        self._phase = phase
        self._pending: _Row | None = None
        self._told_clock = False
        #: The time of the last row recorded (``None`` before the first).
        self.last_when: datetime | None = None
        new = not path.exists()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] = path.open("a", encoding="utf-8", newline="")
        self.rows = 0
        if new:
            phased = test_starts is not None or phase is not None
            header = ["time"] + (["phase"] if phased else [])
            for t in self.tags:
                header += [t] + ([f"{t}.read"] if t in self._written else [])
                header += [f"{t}.status", f"{t}.source_time"]
            self._write(header)

    def _write(self, row: list[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerow(row)
        self._fh.write(buf.getvalue())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def _cells(self, row: _Row) -> list[str]:
        out = [row.when.isoformat()] + ([row.phase] if row.phase is not None else [])
        for t in self.tags:
            in_force: list[str] = []
            if t in self._written:
                assert self._trace is not None  # checked in __init__
                in_force = [_number(self._trace.over(t, row.when, self.scan_s))]
            r = None if row.readings is None else row.readings.get(t)
            if r is None:
                reason = row.gap or "not read"
                out += [*in_force, "", f"Gap: {reason}", ""]
                continue
            stamp = r.source_time.isoformat() if r.source_time is not None else ""
            value = _number(r.value) if r.good else ""
            out += [*in_force, value, r.status, stamp]
        return out

    def _phase_at(self, when: datetime) -> str | None:
        if self._phase is not None:
            return self._phase
        if self._test_starts is not None:
            return "baseline" if when < self._test_starts else "test"
        return None

    def _add(self, row: _Row) -> None:
        self.last_when = row.when
        if not self._written:
            self._write(self._cells(row))
        else:
            self._flush_pending()
            self._pending = row
        self.rows += 1

    def _flush_pending(self) -> None:
        # Taken before it is written: a write that fails part way loses the row, never
        # writes it twice (a duplicate row would shift every later sample by a scan).
        row, self._pending = self._pending, None
        if row is not None:
            self._write(self._cells(row))

    def _ends(self, when: datetime) -> datetime:
        """The end of scan ``when``'s interval, with the tolerance."""
        return when + timedelta(seconds=self.scan_s * (1.0 + LATE_TOLERANCE))

    def late(self, when: datetime, read_at: datetime) -> str:
        """Why a read that returned at ``read_at`` is not scan ``when``'s; ``""`` when it is.

        Parameters
        ----------
        when
            The scan's time ``t_k``, UTC.
        read_at
            The clock's time when the read returned, UTC.
        """
        if self.scan_s <= 0.0:
            raise ValueError("judging when a read returned needs the scan interval")
        if read_at < self._ends(when):
            return ""
        after = (read_at - when).total_seconds()
        return (
            f"not read within its scan: the read returned {after:.3g} s after the scan's "
            f"time, past its {self.scan_s:g} s interval"
        )

    def _note_clock(self, when: datetime, readings: Mapping[str, Reading]) -> None:
        """Say once when the DCS's source times run ahead of the agent's clock by more
        than a scan (its clock is off): the rows stay on the agent's."""
        if self._told_clock or self.scan_s <= 0.0:
            return
        stamps = [r.source_time for r in readings.values() if r.source_time is not None]
        ahead = (max(stamps) - when).total_seconds() if stamps else 0.0
        if ahead >= self.scan_s * (1.0 + LATE_TOLERANCE):
            _log.warning(
                "the DCS's source timestamps run ahead of the agent's clock: its clock is "
                "off; rows are on the agent's scan grid, source times kept as the DCS's",
                ahead_s=round(ahead, 3),
                scan_s=self.scan_s,
            )
            self._told_clock = True

    def record(
        self,
        when: datetime,
        readings: Mapping[str, Reading],
        *,
        read_at: datetime | None = None,
    ) -> None:
        """One scan: every tag's value and status (a tag missing from ``readings`` is a gap).

        Parameters
        ----------
        when
            The scan's time ``t_k``, UTC.
        readings
            What the scan's read returned.
        read_at
            When that read returned (the clock's time), UTC: a read that returned after
            the scan's interval (:meth:`late`) makes the row a gap saying so. Source
            timestamps are the DCS's clock, kept, never judged against ``when``.
        """
        why = "" if read_at is None else self.late(when, read_at)
        if why:
            self.gap(when, why)
            return
        self._note_clock(when, readings)
        self._add(_Row(when, readings, phase=self._phase_at(when)))

    def gap(self, when: datetime, reason: str) -> None:
        """A scan that could not be read (lost connection, ...)."""
        self._add(_Row(when, None, reason, self._phase_at(when)))

    def overdue(self, when: datetime, now: datetime, reason: str) -> datetime:
        """Gap rows for the scans from ``when`` on whose interval was over by ``now`` (they
        can no longer be read within it); the first scan that still can be.

        Parameters
        ----------
        when
            The next scan due, UTC (on the grid of the rows before).
        now
            The clock's time, UTC.
        reason
            Why they were not read (what kept the recorder busy), after
            ``"not read within its scan: "``.
        """
        step = timedelta(seconds=self.scan_s)
        while self._ends(when) <= now:
            self.gap(when, f"not read within its scan: {reason}")
            when += step
        return when

    def close(self) -> None:
        """Write the last row and close the file (once; later calls do nothing). Never
        raises: it runs as a test ends, aborted or not, and a disk that cannot take the
        last row must not turn that ending into an internal error."""
        if self._fh.closed:
            return
        try:
            self._flush_pending()
        except OSError as exc:  # the test is over: a lost last row is said, never raised
            _log.error("last row of data.csv not written", reason=exc.strerror or str(exc))
        try:
            self._fh.close()  # flushes what a full disk left in the buffer: may fail again
        except OSError as exc:
            _log.error("data.csv not closed cleanly", reason=exc.strerror or str(exc))

    def set_phase(self, phase: str) -> None:
        """Every row from now on is in ``phase`` (the return, the settle after it): the
        file, its columns and the row a written MV holds back go on as they were."""
        self._phase = phase

    @staticmethod
    def read(path: Path) -> pd.DataFrame:
        """The recorded data, ``time`` parsed as UTC timestamps."""
        df = pd.read_csv(path)
        df["time"] = pd.to_datetime(df["time"], utc=True)
        return df
