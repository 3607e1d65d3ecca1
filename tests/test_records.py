"""The records pipeline: readings onto the scan grid, segments, unused slices, stuck PVs."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest

from agent.dcs.client import Reading
from agent.errors import DataFileError
from agent.records import (
    Grid,
    TimeSlice,
    excluded_rows,
    fit_rows,
    frozen_rows,
    good_segments,
    parse_slice,
    series,
    unused_slices,
)

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def reading(t_s: float, value: float, good: bool = True) -> Reading:
    return Reading(
        value if good else math.nan,
        "Good" if good else "BadSensorFailure",
        good,
        T0 + timedelta(seconds=t_s),
    )


def test_a_stored_point_lands_on_its_nearest_instant_and_holds() -> None:
    """A point stamped within half a scan of an instant is that instant's value (jitter
    of the stamps does not shift the grid) and holds until the next point."""
    grid = Grid(T0, 3.0, 6, max_hold_s=30.0)
    grid.add("x", [reading(0.2, 1.0), reading(2.9, 2.0), reading(7.4, 3.0)])
    np.testing.assert_array_equal(grid.columns["x"], [1.0, 2.0, 3.0, 3.0, 3.0, 3.0])


def test_a_gap_longer_than_the_hold_is_nan_and_a_bad_point_is_nan() -> None:
    grid = Grid(T0, 1.0, 8, max_hold_s=2.0)
    grid.add("x", [reading(0.0, 1.0), reading(5.0, 2.0, good=False), reading(7.0, 4.0)])
    np.testing.assert_array_equal(
        grid.columns["x"], [1.0, 1.0, 1.0, np.nan, np.nan, np.nan, np.nan, 4.0]
    )


def test_chunks_give_the_grid_one_read_gives() -> None:
    """Read in pieces (the last value held across a chunk's end), the same column."""
    points = [reading(t, float(t)) for t in (0.0, 1.0, 4.0, 5.0, 10.0)]
    whole = Grid(T0, 1.0, 12, max_hold_s=3.0)
    whole.add("x", points)
    pieces = Grid(T0, 1.0, 12, max_hold_s=3.0)
    for chunk in (points[:2], points[2:3], [], points[3:]):
        pieces.add("x", chunk)
    np.testing.assert_array_equal(pieces.columns["x"], whole.columns["x"])
    assert whole.columns["x"][8] == 5.0  # held for 3 s
    assert np.isnan(whole.columns["x"][9])  # 4 s after it, more than the hold: a gap


def test_series_keeps_the_stamps_and_blanks_bad_values() -> None:
    s = series([reading(0.0, 1.0), reading(3.0, 2.0, good=False)])
    np.testing.assert_array_equal(s.time_s, [0.0, 3.0])
    assert s.good.tolist() == [True, False]
    assert math.isnan(s.values[1])


def test_segments_lead_ins_and_the_slices_left_out_with_why() -> None:
    good = np.ones(100, dtype=bool)
    good[40:45] = False  # an input bad
    blocked = np.zeros(100, dtype=bool)
    blocked[80:] = True  # excluded by hand
    rows = fit_rows(good, blocked, lead_in_rows=3, min_samples=20)
    assert rows.segments == ((0, 40), (45, 80))
    assert np.flatnonzero(rows.lead_in).tolist() == [0, 1, 2, 45, 46, 47]
    pv = np.zeros(100)
    pv[60] = np.nan
    assert rows.ignore(pv)[60]
    unused = unused_slices(100, rows.segments, {"excluded": blocked, "input bad": ~good})
    assert [(u.start, u.stop, u.reason) for u in unused] == [
        (40, 45, "input bad"),
        (80, 100, "excluded"),
    ]
    assert good_segments(np.r_[np.ones(10, bool), False, np.ones(30, bool)], 20) == [(11, 41)]


def test_a_stuck_value_is_flagged_and_a_quantised_steady_one_is_not() -> None:
    """A noisy PV that stops for 50 scans is stuck there (each repeat after the first); a
    PV that changes one scan in ten holds ten-scan stretches by its nature."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal(1000)
    x[300:350] = x[300]
    stuck = frozen_rows(x)
    assert np.flatnonzero(stuck).tolist() == list(range(301, 350))
    quantised = np.repeat(rng.standard_normal(100), 10)
    assert not frozen_rows(quantised).any()
    assert not frozen_rows(np.full(50, 3.0)).any()  # never changes: not judged


def test_time_slices_parse_and_select_rows() -> None:
    cut = parse_slice("2026-01-05T06:00:10/2026-01-05T06:00:20")
    assert cut == TimeSlice(T0 + timedelta(seconds=10), T0 + timedelta(seconds=20))
    times = pd.Series(pd.date_range(T0, periods=30, freq="1s"))
    assert np.flatnonzero(excluded_rows(times, [cut])).tolist() == list(range(10, 21))
    with pytest.raises(DataFileError, match=r"--window.*START/END"):
        parse_slice("2026-01-05T06:00:20/2026-01-05T06:00:10", "--window")
