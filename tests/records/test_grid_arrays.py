"""The grid on arrays against the per-row rules it replaced: a simple reference, one row
at a time, over random chunked readings (holds across chunks, the longest hold, a
bounding value before the start, bad points, the last reading of a row winning)."""

from __future__ import annotations

import itertools
import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.dcs.client import Reading
from agent.records import Grid, Samples

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)

# (seconds from the grid's start, value, good), in time order.
Point = tuple[float, float, bool]


def reference(
    chunks: list[list[Point]], ts: float, rows: int, max_hold_s: float
) -> tuple[list[float], list[bool], float | None]:
    """The grid as the rules say it, a row at a time: each reading lands on the first
    instant at most half a scan before it; of each chunk's readings before the start, the
    last one is in force at row 0 if no older than the hold; of a row's readings, the one
    nearest its instant wins (of two as near the earlier, of equal stamps the later); a
    row holds the value of the last point at or before it for at most the hold's scans
    (at least one); a bad reading's value is NaN. Returns the column, the rows that
    hold a point, and the last value seen before the start."""
    points: dict[int, float] = {}
    nearest: dict[int, tuple[float, float]] = {}  # row: (distance from its instant, time)
    before: float | None = None

    def land(row: int, t: float, value: float) -> None:
        if row not in nearest or (abs(t - row * ts), t) <= nearest[row]:
            points[row], nearest[row] = value, (abs(t - row * ts), t)

    for chunk in chunks:
        early = [(t, v, g) for t, v, g in chunk if math.ceil(t / ts - 0.5) < 0]
        if early:
            t, v, g = early[-1]
            before = v if g else math.nan
            if -t <= max_hold_s:
                land(0, t, before)
        for t, v, g in chunk:
            row = math.ceil(t / ts - 0.5)
            if 0 <= row < rows:
                land(row, t, v if g else math.nan)
    hold = max(1, math.floor(max_hold_s / ts + 1e-9))
    col = [math.nan] * rows
    for k in range(rows):
        at = max((p for p in points if p <= k), default=None)
        if at is not None and k - at <= hold:
            col[k] = points[at]
    return col, [k in points for k in range(rows)], before


@st.composite
def chunked(draw: st.DrawFn) -> tuple[list[list[Point]], float, int, float]:
    ts = draw(st.sampled_from([0.5, 1.0, 3.0]))
    rows = draw(st.integers(1, 40))
    max_hold_s = draw(st.floats(0.0, 8.0 * ts)) if draw(st.booleans()) else 3.0 * ts
    gaps = draw(st.lists(st.floats(0.0, 4.0 * ts), min_size=0, max_size=60))
    first = draw(st.floats(-6.0 * ts, 2.0 * ts))
    times = list(first + np.cumsum(gaps)) if gaps else []
    points = [
        (float(t), float(draw(st.integers(-50, 50))), draw(st.booleans() | st.just(True)))
        for t in times
    ]
    cuts = sorted(draw(st.lists(st.integers(0, len(points)), max_size=5)))
    edges = [0, *cuts, len(points)]
    chunks = [points[a:b] for a, b in itertools.pairwise(edges)]
    return chunks, ts, rows, max_hold_s


def _readings(chunk: list[Point]) -> list[Reading]:
    return [
        Reading(v if g else math.nan, "Good" if g else "Bad", g, T0 + timedelta(seconds=t))
        for t, v, g in chunk
    ]


@given(chunked())
def test_the_grid_on_arrays_gives_the_rows_the_rules_give(
    case: tuple[list[list[Point]], float, int, float],
) -> None:
    """Over random readings cut into random chunks, every row's value, every row that
    holds a point, and the value before the start are the reference's."""
    chunks, ts, rows, max_hold_s = case
    want, kept, before = reference(chunks, ts, rows, max_hold_s)
    grid = Grid(T0, ts, rows, max_hold_s)
    for chunk in chunks:
        grid.add("x", Samples.of_readings(_readings(chunk)))
    np.testing.assert_array_equal(grid.columns["x"], want)
    assert grid.kept["x"].tolist() == kept
    if before is None:
        assert "x" not in grid.before
    else:
        np.testing.assert_array_equal(grid.before["x"], before)


@given(chunked())
def test_readings_and_their_arrays_give_one_grid(
    case: tuple[list[list[Point]], float, int, float],
) -> None:
    """A fake's :class:`Reading` objects and the same readings as :class:`Samples` (what
    the client's history read hands over) fill the same column."""
    chunks, ts, rows, max_hold_s = case
    objects, arrays = Grid(T0, ts, rows, max_hold_s), Grid(T0, ts, rows, max_hold_s)
    for chunk in chunks:
        objects.add("x", _readings(chunk))
        arrays.add("x", Samples.of_readings(_readings(chunk)))
    np.testing.assert_array_equal(objects.columns["x"], arrays.columns["x"])


def test_a_chunk_of_a_whole_day_is_filled_without_a_step_per_row() -> None:
    """A day of 1 s readings, every tenth missing and a gap longer than the hold: the
    held rows are the previous reading's, the gap's beyond the hold NaN, every reading
    on its row."""
    t = np.arange(86_400.0)
    t = t[(t % 10 != 0) & ((t < 5_000) | (t > 5_010))]
    values = np.sin(t / 600.0)
    stamps = np.datetime64(T0.replace(tzinfo=None), "us") + (t * 1e6).astype("timedelta64[us]")
    grid = Grid(T0, 1.0, 86_400, max_hold_s=3.0)
    grid.add("x", Samples(stamps, values, np.ones(t.size, dtype=bool)))
    col = grid.columns["x"]
    np.testing.assert_array_equal(col[t.astype(int)], values)
    assert col[10] == col[9]  # a missing scan holds the one before
    assert col[20] == col[19]
    assert np.isnan(col[0])  # nothing before the first reading
    assert (col[5_000:5_003] == col[4_999]).all()  # held for the hold's 3 s
    assert np.isnan(col[5_003:5_011]).all()  # then a gap, not bridged


def test_samples_refuse_arrays_of_different_lengths() -> None:
    stamps = np.array(["2026-01-05T06:00:00"], dtype="datetime64[us]")
    with pytest.raises(ValueError, match="one length"):
        Samples(stamps, np.zeros(2), np.ones(2, dtype=bool))
