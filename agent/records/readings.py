"""Readings as they came (:func:`series`) and put on the scan grid chunk by chunk
(:class:`Grid`): row ``k`` holds the value in force at ``start + k·ts``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.records.samples import Samples

if TYPE_CHECKING:  # only its shape: records must not pull asyncua in
    from agent.dcs.client import Reading

__all__ = ["Grid", "Series", "series"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Series:
    """One tag's readings as they came.

    Attributes
    ----------
    time_s
        Seconds from the origin, shape ``(n,)`` (0 for a reading without a timestamp).
    values
        Values, engineering units; NaN where the status is bad.
    good
        Each reading's status was good.
    """

    time_s: FloatArray
    values: FloatArray
    good: BoolArray


def series(readings: Sequence[Reading], origin: datetime | None = None) -> Series:
    """Readings as a :class:`Series` (through :class:`~agent.records.samples.Samples`).

    Parameters
    ----------
    readings
        In time order.
    origin
        Time zero (UTC); default the first reading's timestamp.
    """
    s = Samples.of_readings(readings)
    stamped = s.times[s.stamped()]
    if origin is None and not stamped.size:
        return Series(np.zeros(len(s)), s.values, s.good)
    t0 = origin or stamped[0].astype(datetime).replace(tzinfo=UTC)
    return Series(s.seconds_from(t0), s.values, s.good)


class Grid:
    """Columns on a regular grid, filled from readings chunk by chunk.

    Parameters
    ----------
    start
        The instant of row 0 (UTC).
    ts
        Grid interval, s.
    rows
        Rows of the grid.
    max_hold_s
        Longest a stored value holds without a newer one, s (a historian that stores
        every scan has a point each ``ts``; one that stores on change holds longer).
    """

    def __init__(self, start: datetime, ts: float, rows: int, max_hold_s: float) -> None:
        if not (ts > 0 and rows > 0):
            raise ValueError(f"a grid needs ts > 0 and rows > 0, got {ts!r}, {rows!r}")
        self.start, self.ts, self.rows, self.max_hold_s = start, ts, rows, max_hold_s
        self.columns: dict[str, FloatArray] = {}
        # Rows a stored point landed on (its value is the column's there).
        self.kept: dict[str, BoolArray] = {}
        # The value stored last before the grid's start (a server's bounding value).
        self.before: dict[str, float] = {}
        # Per column: the last point's row and value (the hold across chunks), and its
        # reading's distance from that row's instant and time, s (which of two chunks'
        # readings of one row is nearer it).
        self._last: dict[str, tuple[int, float, float, float]] = {}

    def add(self, name: str, readings: Samples | Sequence[Reading]) -> None:
        """Put a chunk of a tag's readings (in time order, after any chunk before) on the
        grid. Rows up to the last reading's are final; later rows hold it until the next
        chunk (or for :attr:`max_hold_s`).

        On arrays throughout: each reading lands on its row, the one nearest the row's
        instant wins, and each row holds the value of the last reading at or before it
        (a forward fill) unless that reading is more than :attr:`max_hold_s` older. A
        chunk whose times go backwards is put in time order first (the later of equal
        stamps winning).

        Parameters
        ----------
        name
            The column (created on the first chunk).
        readings
            The chunk, as :class:`~agent.records.samples.Samples` (a history read's) or
            as readings.
        """
        col = self.columns.get(name)
        if col is None:
            col = self.columns[name] = np.full(self.rows, np.nan)
            self.kept[name] = np.zeros(self.rows, dtype=bool)
        s = readings if isinstance(readings, Samples) else Samples.of_readings(readings)
        if not len(s):
            return
        t, values = s.seconds_from(self.start), s.values
        if np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            t, values = t[order], values[order]
        # The row each reading lands on: the first instant at most half a scan before it.
        at = np.ceil(t / self.ts - 0.5).astype(np.int64)
        # A value stored before the grid's start (a server's bounding value) is the one
        # in force at row 0, if it is recent enough to hold.
        before = np.flatnonzero(at < 0)
        if before.size:
            self.before[name] = float(values[before[-1]])
            if -t[before[-1]] <= self.max_hold_s:
                at[before[-1]] = 0
        keep = (at >= 0) & (at < self.rows)
        if not keep.any():
            return
        at, values, t = at[keep], values[keep], t[keep]
        # The reading nearest each row's instant wins (the earlier of two as near): the
        # value in force at ``t_k`` from a historian that stores faster than the scan,
        # the one reading of the scan from one that stores each scan a little late or
        # early. (The last of the row's half-scans either side would be the value half
        # a scan after ``t_k``: every PV read that much late.)
        off = np.abs(t - at * self.ts)
        order = np.lexsort((-np.arange(at.size), t, off, at))  # of equal stamps the later
        at, values, off, t = at[order], values[order], off[order], t[order]
        first_of_row = np.r_[True, at[1:] != at[:-1]]
        at, values, off, t = (
            at[first_of_row],
            values[first_of_row],
            off[first_of_row],
            t[first_of_row],
        )
        self.kept[name][at] = True
        prev = self._last.get(name)
        if prev is not None and prev[0] == at[0] and (prev[2], prev[3]) < (off[0], t[0]):
            values[0] = prev[1]  # the last chunk's reading of this row was nearer its instant
            off[0], t[0] = prev[2], prev[3]
        if prev is not None and prev[0] < at[0]:  # the last chunk's last value holds on
            at = np.r_[prev[0], at]
            values = np.r_[prev[1], values]
        self._fill(col, at, values)
        self._last[name] = (int(at[-1]), float(values[-1]), float(off[-1]), float(t[-1]))

    def _fill(self, col: FloatArray, at: IntArray, values: FloatArray) -> None:
        """Each row from the first point's on holds the last point at or before it (rows
        ``at``, strictly increasing), for at most the hold's scans; rows beyond it keep
        what they had."""
        hold = max(1, math.floor(self.max_hold_s / self.ts + 1e-9))
        lo, hi = int(at[0]), min(self.rows, int(at[-1]) + hold + 1)
        owner = np.zeros(hi - lo, dtype=np.int64)  # the point in force at each row
        owner[at - lo] = np.arange(at.size)
        owner = np.maximum.accumulate(owner)
        held = np.arange(lo, hi) - at[owner] <= hold
        part = col[lo:hi]
        part[held] = values[owner[held]]

    def reconstructed(self, name: str, interpolate: bool) -> FloatArray:
        """The column as a compressed archive is read: from the points it kept, straight
        lines between them (``interpolate``: an analog value) or each held to the next (a
        value that steps: an OP, a mode), however far apart, the value stored before the
        grid's start in force until the first; never across a bad point, which is in
        force (NaN) until the next point.

        Parameters
        ----------
        name
            The column.
        interpolate
            Lines between points; else steps.
        """
        col, kept = self.columns[name], self.kept[name].copy()
        if not kept[0] and name in self.before:  # in force from before the start
            col = col.copy()
            col[0], kept[0] = self.before[name], True
        points = pd.Series(np.where(kept, col, np.nan))
        filled = points.interpolate(limit_area="inside") if interpolate else points.ffill()
        marker = pd.Series(np.where(kept, np.where(np.isfinite(col), 1.0, -1.0), np.nan))
        in_bad = marker.ffill().to_numpy() == -1.0
        out: FloatArray = np.where(in_bad, np.nan, filled.to_numpy(dtype=float))
        return out
