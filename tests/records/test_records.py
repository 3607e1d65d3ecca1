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


def test_a_bounding_value_before_the_start_is_in_force_at_row_0() -> None:
    """A server's bounding value stored before the window holds into it (within the
    hold); one older than the hold does not."""
    recent = Grid(T0, 1.0, 4, max_hold_s=10.0)
    recent.add("x", [reading(-5.0, 7.0), reading(2.0, 8.0)])
    np.testing.assert_array_equal(recent.columns["x"], [7.0, 7.0, 8.0, 8.0])
    old = Grid(T0, 1.0, 4, max_hold_s=3.0)
    old.add("x", [reading(-5.0, 7.0), reading(2.0, 8.0)])
    assert np.isnan(old.columns["x"][:2]).all()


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
    # A PV without noise, quantised, settled between two steps: still, but alive — no
    # move it had to answer (judged on noise alone, 901 of 1200 rows were taken for stuck).
    from agent.identify.models import ProcessModel

    u = np.zeros(1200)
    u[200:700] = 1.0
    quiet = np.round(ProcessModel("fopdt", 10.0, 10.0, 19.5).simulate(u, 1.0), 2)
    moves = np.r_[False, u[1:] != u[:-1]]
    assert not frozen_rows(quiet, 1e-3 / 1200, moves, 16).any()
    x = rng.standard_normal(1200)
    x[150:400] = x[150]  # stuck across the move at 200
    assert frozen_rows(x, 1e-3 / 1200, moves, 16)[151:400].all()


def test_time_slices_parse_and_select_rows() -> None:
    cut = parse_slice("2026-01-05T06:00:10/2026-01-05T06:00:20")
    assert cut == TimeSlice(T0 + timedelta(seconds=10), T0 + timedelta(seconds=20))
    times = pd.Series(pd.date_range(T0, periods=30, freq="1s"))
    assert np.flatnonzero(excluded_rows(times, [cut])).tolist() == list(range(10, 21))
    with pytest.raises(DataFileError, match=r"--window.*START/END"):
        parse_slice("2026-01-05T06:00:20/2026-01-05T06:00:10", "--window")


def test_a_compressed_archive_is_read_as_lines_or_steps_between_its_points() -> None:
    """Points 10 scans apart: a PV is the line between them, an OP the step; a bad point
    is not bridged."""
    grid = Grid(T0, 1.0, 31, max_hold_s=3.0)
    grid.add(
        "x",
        [
            reading(0.0, 0.0),
            reading(10.0, 10.0),
            reading(20.0, 0.0, good=False),
            reading(30.0, 5.0),
        ],
    )
    line = grid.reconstructed("x", interpolate=True)
    np.testing.assert_allclose(line[:11], np.arange(11.0))
    assert np.isnan(line[20:30]).all()
    assert line[30] == 5.0
    steps = grid.reconstructed("x", interpolate=False)
    assert (steps[:10] == 0.0).all()
    assert (steps[10:20] == 10.0).all()


def test_a_fit_takes_the_longest_segments_and_says_which_it_left() -> None:
    from agent.records import MAX_SEGMENTS

    good = np.ones(40 * (MAX_SEGMENTS + 5), dtype=bool)
    good[39::40] = False  # a bad input every 40 rows: 25 stretches of 39
    good[:39] = True
    good[39] = True  # the first stretch twice as long
    rows = fit_rows(good, np.zeros(len(good), dtype=bool), 0)
    assert len(rows.segments) == MAX_SEGMENTS
    assert rows.segments[0] == (0, 79)
    assert rows.dropped.sum() == 39 * 4  # the four shortest (the last ones) left out
