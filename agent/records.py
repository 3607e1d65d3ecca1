"""The records pipeline: readings, history and data files → what the checks and the fit take.

One module turns what the plant gave into records, so the gate, a run's fit and
``stepagent fit`` agree on what a value at an instant is:

- :func:`series` — readings as they came (history, scans): times from an origin, values
  (NaN where the status is bad), the good flags. The gate's checks take these: the
  compression test reads the spacing of the stored points itself.
- :class:`Grid` — readings put on a regular grid at the scan, chunk by chunk (history
  of days is read a window at a time; memory is the grid's): row ``k`` holds the value
  in force at ``start + k·ts`` — the last reading stamped at or before half a scan after
  that instant (a stored point rounds to its nearest instant and holds), NaN where that
  reading is bad or older than the longest hold allowed (a gap in the archive is never
  bridged).
- :func:`good_segments` — the stretches of rows where every column a fit needs is good,
  and :func:`unused_slices` — the rest, each with why it was not used; time slices an
  engineer excludes by hand (:func:`parse_slice`, :func:`excluded_rows`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError

if TYPE_CHECKING:  # only its shape: records must not pull asyncua in
    from agent.dcs.client import Reading

__all__ = [
    "MAX_SEGMENTS",
    "STEADY_CHANCE",
    "FitRows",
    "Grid",
    "Series",
    "TimeSlice",
    "Unused",
    "excluded_rows",
    "fit_rows",
    "frozen_rows",
    "good_segments",
    "joined",
    "parse_slice",
    "series",
    "unused_slices",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Below this chance of so many unchanged scans, an instrument that changes elsewhere is
#: stuck there (the gate's frozen check and the fit's both).
STEADY_CHANCE = 1e-3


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
    """Readings as a :class:`Series`.

    Parameters
    ----------
    readings
        In time order.
    origin
        Time zero (UTC); default the first reading's timestamp.
    """
    t0 = origin or next((r.source_time for r in readings if r.source_time is not None), None)
    times = np.array(
        [
            (r.source_time - t0).total_seconds() if r.source_time is not None and t0 else 0.0
            for r in readings
        ],
        dtype=float,
    )
    good = np.array([r.good for r in readings], dtype=bool)
    values = np.array([r.value if r.good else math.nan for r in readings], dtype=float)
    return Series(times, values, good)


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
        # Per column: the last reading's row, value and goodness (the hold across chunks).
        self._last: dict[str, tuple[int, float]] = {}

    def add(self, name: str, readings: Sequence[Reading]) -> None:
        """Put a chunk of a tag's readings (in time order, after any chunk before) on the
        grid. Rows up to the last reading's are final; later rows hold it until the next
        chunk (or for :attr:`max_hold_s`)."""
        col = self.columns.get(name)
        if col is None:
            col = self.columns[name] = np.full(self.rows, np.nan)
            self.kept[name] = np.zeros(self.rows, dtype=bool)
        if not readings:
            return
        s = series(readings, self.start)
        # The row each reading lands on: the first instant at most half a scan before it.
        at = np.ceil(s.time_s / self.ts - 0.5).astype(np.int64)
        # A value stored before the grid's start (a server's bounding value) is the one
        # in force at row 0, if it is recent enough to hold.
        before = np.flatnonzero(at < 0)
        if before.size:
            self.before[name] = float(s.values[before[-1]])
            if -s.time_s[before[-1]] <= self.max_hold_s:
                at[before[-1]] = 0
        keep = (at >= 0) & (at < self.rows)
        if not keep.any():
            return
        at, values = at[keep], s.values[keep]
        # The last reading of each row wins.
        last_of_row = np.r_[at[1:] != at[:-1], True]
        at, values = at[last_of_row], values[last_of_row]
        self.kept[name][at] = True
        hold = max(1, math.floor(self.max_hold_s / self.ts + 1e-9))
        prev = self._last.get(name)
        if prev is not None and prev[0] < at[0]:
            at = np.r_[prev[0], at]
            values = np.r_[prev[1], values]
        for j, (row, value) in enumerate(zip(at, values, strict=True)):
            nxt = int(at[j + 1]) if j + 1 < len(at) else self.rows
            col[int(row) : min(nxt, int(row) + hold + 1)] = value
        self._last[name] = (int(at[-1]), float(values[-1]))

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


def good_segments(ok: BoolArray, min_samples: int = 20) -> list[tuple[int, int]]:
    """Stretches ``[start, stop)`` of ``True`` rows at least ``min_samples`` long.

    Parameters
    ----------
    ok
        Each row is usable.
    min_samples
        Shortest stretch kept (a shorter one adds its own bias and initial state to the
        fit and little else).
    """
    padded = np.r_[False, np.asarray(ok, dtype=bool), False]
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    pairs = zip(edges[::2], edges[1::2], strict=True)
    return [(int(a), int(b)) for a, b in pairs if b - a >= min_samples]


#: Fewest repeats of one value that can count as stuck.
FROZEN_MIN_REPEATS = 10
#: Scans on each side of a still stretch its instrument's liveliness is judged from.
FROZEN_CONTEXT = 100


def frozen_rows(
    x: FloatArray,
    chance: float = STEADY_CHANCE,
    moves: BoolArray | None = None,
    answer_rows: int = 0,
) -> BoolArray:
    """Rows where a live instrument's value stood exactly still for longer than chance
    allows (a stuck transmitter, a held last value): each repeat after the first.

    With ``moves`` (rows where an input changed), a still stretch counts only if an
    input moved in it at least ``answer_rows`` before its end: a live PV must have
    answered that move, and a PV without noise, settled between moves, is not stuck.

    The instrument's liveliness is judged beside each still stretch: if, in the
    :data:`FROZEN_CONTEXT` scans before it *and* those after it, the value changed from
    one scan to the next in a fraction ``p`` of them (the smaller of the two), ``n``
    unchanged scans in a row have a chance ``(1 − p)^n``; below ``chance`` (and at least
    :data:`FROZEN_MIN_REPEATS` repeats) they are stuck. So a quiet or quantised PV
    that stands still in its baseline or in the deadtime after a step is not taken for
    stuck because it changes every scan during a transient.

    Parameters
    ----------
    x
        The record (NaN where bad).
    chance
        The chance below which a still stretch is stuck.
    moves
        Rows where an input (MV, DV) changed; ``None``: judged on the noise alone.
    answer_rows
        Rows within which a PV answers a move (its deadtime, and a little).
    """
    v = np.asarray(x, dtype=float)
    out = np.zeros(len(v), dtype=bool)
    moved_at = np.flatnonzero(moves) if moves is not None else None
    both = np.isfinite(v[1:]) & np.isfinite(v[:-1])
    same = both & (v[1:] == v[:-1])
    padded = np.r_[False, same, False]
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        n = int(b - a)  # same[a:b]: rows a+1 .. b repeat row a
        if n < FROZEN_MIN_REPEATS:
            continue
        if moved_at is not None and not np.any((moved_at >= a) & (moved_at <= b - answer_rows)):
            continue  # nothing it had to answer
        sides = []
        for lo, hi in ((max(0, a - FROZEN_CONTEXT), a), (b, b + FROZEN_CONTEXT)):
            judged = both[lo:hi]
            if judged.sum() >= 20:
                sides.append(float(np.mean(~same[lo:hi][judged])))
        if not sides or min(sides) == 0.0:
            continue
        p = min(sides)
        if p >= 1.0 or n * math.log1p(-p) < math.log(chance):
            out[a + 1 : b + 1] = True
    return out


@dataclass(frozen=True)
class FitRows:
    """Which rows of a record a fit takes: its segments, and the PVs it does not weigh.

    Attributes
    ----------
    segments
        Rows ``[start, stop)`` where every input is good and nothing blocks them.
    lead_in
        Rows at each segment's start whose PV still answers moves made before it (the
        fit does not weigh a PV there; the MVs drive the model).
    dropped
        Rows of good stretches beyond the :data:`MAX_SEGMENTS` longest.
    """

    segments: tuple[tuple[int, int], ...]
    lead_in: BoolArray
    dropped: BoolArray

    def ignore(self, pv: FloatArray) -> BoolArray:
        """The rows of ``pv`` the fit does not weigh: its lead-ins and its bad values."""
        out: BoolArray = self.lead_in | ~np.isfinite(pv)
        return out


#: Most segments one fit takes (the longest): each brings its own bias, initial state and
#: columns over the whole record, so the fit's cost grows with their number.
MAX_SEGMENTS = 20


def fit_rows(
    inputs_good: BoolArray, blocked: BoolArray, lead_in_rows: int, min_samples: int = 20
) -> FitRows:
    """The segments and lead-ins of a record, the same for a run, a data file and history.

    Parameters
    ----------
    inputs_good
        Each row has every input (MV, DV) good: a segment never spans a row without.
    blocked
        Rows not to fit at all (excluded by hand, a loop in another mode, between runs).
    lead_in_rows
        Rows at each segment's start whose PV is not weighed (about the deadtime: moves
        made before the segment are still arriving).
    min_samples
        Shortest segment.
    """
    segments = good_segments(np.asarray(inputs_good, dtype=bool) & ~blocked, min_samples)
    dropped = np.zeros(len(blocked), dtype=bool)
    if len(segments) > MAX_SEGMENTS:
        longest = sorted(segments, key=lambda ab: ab[0] - ab[1])[:MAX_SEGMENTS]
        for a, b in segments:
            if (a, b) not in longest:
                dropped[a:b] = True
        segments = sorted(longest)
    lead_in = np.zeros(len(blocked), dtype=bool)
    for a, b in segments:
        lead_in[a : min(b, a + lead_in_rows)] = True
    return FitRows(tuple(segments), lead_in, dropped)


@dataclass(frozen=True)
class Unused:
    """Rows of a record the fit did not use, and why.

    Attributes
    ----------
    start, stop
        Rows ``[start, stop)``.
    reason
        The first reason that applies to the stretch's first row.
    """

    start: int
    stop: int
    reason: str


def unused_slices(
    rows: int,
    segments: Sequence[tuple[int, int]],
    reasons: Mapping[str, BoolArray],
) -> list[Unused]:
    """The rows outside ``segments``, in stretches of one reason each.

    Parameters
    ----------
    rows
        Rows of the record.
    segments
        The rows used.
    reasons
        ``{reason: rows it applies to}``, in order of precedence; a row no reason names
        was in a stretch too short to fit.
    """
    used = np.zeros(rows, dtype=bool)
    for a, b in segments:
        used[a:b] = True
    label = np.full(rows, len(reasons), dtype=int)
    for j, mask in reversed(list(enumerate(reasons.values()))):
        label[np.asarray(mask, dtype=bool)] = j
    names = [*reasons, "a good stretch too short to fit"]
    label[used] = -1
    out: list[Unused] = []
    change = [int(c) for c in np.flatnonzero(np.r_[True, label[1:] != label[:-1], True])]
    for a, b in itertools.pairwise(change):
        if label[a] >= 0:
            out.append(Unused(a, b, names[int(label[a])]))
    return out


@dataclass(frozen=True)
class TimeSlice:
    """A slice of time: a window of history to fit, or one excluded by hand.

    Attributes
    ----------
    start, end
        The slice (UTC), both ends in it.
    """

    start: datetime
    end: datetime


def parse_slice(value: str, flag: str = "--exclude") -> TimeSlice:
    """``START/END`` (ISO 8601, UTC when no zone is given) as a :class:`TimeSlice`.

    Parameters
    ----------
    value
        The text.
    flag
        The option it came with, for the message.

    Raises
    ------
    DataFileError
        When it is not two times in order.
    """
    a, _, b = value.partition("/")
    try:
        start, end = _utc(datetime.fromisoformat(a)), _utc(datetime.fromisoformat(b))
    except ValueError:
        start = end = datetime.min.replace(tzinfo=UTC)
    if end <= start:
        raise DataFileError(
            "command line", flag, value, "give START/END, two ISO 8601 times in order"
        )
    return TimeSlice(start, end)


def _utc(when: datetime) -> datetime:
    return when if when.tzinfo is not None else when.replace(tzinfo=UTC)


def excluded_rows(times: pd.Series, excluded: Sequence[TimeSlice]) -> BoolArray:
    """Rows whose time lies in one of the slices (a row without a time in none).

    Parameters
    ----------
    times
        Each row's timestamp (UTC).
    excluded
        The slices.
    """
    out = np.zeros(len(times), dtype=bool)
    for e in excluded:
        inside = (times >= pd.Timestamp(e.start)) & (times <= pd.Timestamp(e.end))
        out |= inside.fillna(False).to_numpy(dtype=bool)
    return out


def joined(frames: Sequence[pd.DataFrame]) -> tuple[pd.DataFrame, BoolArray]:
    """Records end to end (several runs, several windows), a row of nothing between two
    of them so that no segment spans the join; and which rows are those.

    Parameters
    ----------
    frames
        Each with a ``time`` column (UTC) and the same other columns.
    """
    parts: list[pd.DataFrame] = []
    between: list[bool] = []
    for frame in frames:
        if parts:
            parts.append(pd.DataFrame({"time": [pd.NaT]}))
            between.append(True)
        parts.append(frame)
        between += [False] * len(frame)
    out = pd.concat(parts, ignore_index=True)
    out["time"] = pd.to_datetime(out["time"], utc=True)
    return out, np.array(between, dtype=bool)
