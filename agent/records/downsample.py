"""A record downsampled to a screen: the minimum and maximum of each pixel column, so no
move and no single-scan spike is lost however long the record (a mean, or every k-th
scan, drops a one-scan spike of a 6-hour run drawn 800 pixels wide).

Pure numpy: times and values in, points to draw out. A gap stays a gap: a missing value
(NaN) is never bridged, and where no scan at all was recorded (a column without rows, or
rows further apart than :data:`GAP_SCANS` scans) a NaN point breaks the line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["GAP_SCANS", "MAX_WIDTH", "Downsampled", "min_max_columns"]

FloatArray = npt.NDArray[np.float64]

#: Rows further apart than this many (median) scan intervals have a gap between them.
GAP_SCANS = 1.5
#: The widest screen drawn, pixel columns.
MAX_WIDTH = 4000


@dataclass(frozen=True)
class Downsampled:
    """The points to draw.

    Attributes
    ----------
    t_s
        Each point's time, s (the rows' own times), shape ``(M,)``, increasing.
    values
        ``{series: values}``, each shape ``(M,)``; NaN where there is none (a gap).
    columns
        Pixel columns the points fill (at most the width asked); 0 for no rows.
    rows
        Rows read.
    """

    t_s: FloatArray
    values: dict[str, FloatArray]
    columns: int
    rows: int


def _gap_s(t_s: FloatArray) -> float:
    steps = np.diff(t_s)
    return GAP_SCANS * float(np.median(steps)) if steps.size else np.inf


def _raw(t_s: FloatArray, values: Mapping[str, FloatArray]) -> Downsampled:
    """Every row its own point, a NaN point inside each gap in time."""
    n = t_s.size
    cut = np.nonzero(np.diff(t_s) > _gap_s(t_s))[0] + 1  # rows after a gap
    t = np.insert(t_s, cut, t_s[cut - 1] + (t_s[cut] - t_s[cut - 1]) / 2.0)
    out = {k: np.insert(np.asarray(v, dtype=float), cut, np.nan) for k, v in values.items()}
    return Downsampled(t, out, n, n)


def _extremes(v: FloatArray, first: int, last: int) -> tuple[float, float]:
    """The minimum and maximum of ``v[first:last + 1]`` in the order they came; NaN for
    a column with no value."""
    part = v[first : last + 1]
    finite = np.isfinite(part)
    if not finite.any():
        return np.nan, np.nan
    low = int(np.nanargmin(part))
    high = int(np.nanargmax(part))
    a, b = sorted((low, high))
    return float(part[a]), float(part[b])


def min_max_columns(t_s: FloatArray, values: Mapping[str, FloatArray], width: int) -> Downsampled:
    """Downsample rows to ``width`` pixel columns, each column's minimum and maximum kept.

    With no more rows than ``width`` every row is a point. Otherwise the time from the
    first row to the last is cut into ``width`` equal columns; a column with rows gives
    two points, at its first and its last row's times, holding each series' minimum and
    maximum in the order they came (a rise stays a rise); a column holding one row gives
    that row; a column with no rows gives one NaN point (a gap). A series with no value
    in a column is NaN there.

    Parameters
    ----------
    t_s
        The rows' times, s, shape ``(N,)``, non-decreasing.
    values
        ``{series: values}``, each shape ``(N,)``, NaN where missing.
    width
        Pixel columns, 1 .. :data:`MAX_WIDTH`.

    Raises
    ------
    ValueError
        A width outside 1 .. :data:`MAX_WIDTH`, or a series not as long as ``t_s``.
    """
    if not 1 <= width <= MAX_WIDTH:
        raise ValueError(f"width {width} is not a number of pixel columns 1 .. {MAX_WIDTH}")
    t = np.asarray(t_s, dtype=float)
    for name, v in values.items():
        if np.shape(v) != t.shape:
            raise ValueError(f"series {name!r} has {np.size(v)} values for {t.size} times")
    n = t.size
    if n == 0:
        return Downsampled(t, {k: np.asarray(v, dtype=float) for k, v in values.items()}, 0, 0)
    if n <= width:
        return _raw(t, values)
    span = float(t[-1] - t[0]) or 1.0
    col = np.minimum(((t - t[0]) / span * width).astype(np.int64), width - 1)
    starts = np.searchsorted(col, np.arange(width), side="left")
    ends = np.searchsorted(col, np.arange(width), side="right") - 1
    times: list[float] = []
    cols: dict[str, list[float]] = {k: [] for k in values}
    arrays = {k: np.asarray(v, dtype=float) for k, v in values.items()}
    for k in range(width):
        first, last = int(starts[k]), int(ends[k])
        if last < first:  # no row in this column: a gap in time
            times.append(t[0] + k * span / width)
            for name in arrays:
                cols[name].append(np.nan)
            continue
        times += [float(t[first])] if first == last else [float(t[first]), float(t[last])]
        for name, v in arrays.items():
            a, b = _extremes(v, first, last)
            cols[name] += [a] if first == last else [a, b]
    return Downsampled(np.asarray(times), {k: np.asarray(c) for k, c in cols.items()}, width, n)
