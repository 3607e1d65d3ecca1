"""A record downsampled to a screen keeps each pixel column's minimum and maximum: a
one-scan spike survives, the points fill no more columns than asked, a gap stays a gap,
and a record with no rows yet is drawn as nothing."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from agent.records.downsample import MAX_WIDTH, min_max_columns


def _seeded(n: int) -> npt.NDArray[np.float64]:
    return 350.0 + 0.2 * np.random.default_rng(7).standard_normal(n)


def test_a_single_scan_spike_survives_downsampling() -> None:
    """Six hours at 1 s drawn 800 columns wide: the one-scan spike (and the one-scan dip)
    is among the points, where every 27th scan would have dropped both."""
    n = 6 * 3600
    t = np.arange(n, dtype=float)
    pv = _seeded(n)
    pv[12_345] = 371.0
    pv[20_001] = 331.0
    d = min_max_columns(t, {"TIC-101.PV": pv}, 800)
    shown = d.values["TIC-101.PV"]
    assert np.nanmax(shown) == 371.0
    assert np.nanmin(shown) == 331.0
    assert d.t_s[int(np.nanargmax(shown))] == pytest.approx(12_345, abs=n / 800)
    assert 371.0 not in pv[:: n // 800]  # what plain decimation would have drawn


def test_the_points_fill_no_more_columns_than_asked() -> None:
    """Columns ≤ width, at most two points a column, times increasing, the first point
    the first row and the last the last row."""
    n = 10_000
    t = np.arange(0.0, 6.0 * n, 6.0)
    wave = np.sin(t / 600.0)
    d = min_max_columns(t, {"a": _seeded(n), "b": wave}, 300)
    assert d.columns <= 300
    assert d.t_s.size <= 2 * 300
    assert np.all(np.diff(d.t_s) >= 0.0)
    assert (d.t_s[0], d.t_s[-1]) == (0.0, t[-1])
    assert d.rows == n


def test_a_step_keeps_its_order_within_a_column() -> None:
    """A rise inside one column is drawn low then high, a fall high then low."""
    t = np.arange(40, dtype=float)
    up = np.where(t < 10, 40.0, 60.0)
    d = min_max_columns(t, {"mv": up, "down": -up}, 2)
    assert list(d.values["mv"][:2]) == [40.0, 60.0]
    assert list(d.values["down"][:2]) == [-40.0, -60.0]


def test_a_short_record_is_drawn_row_by_row_and_a_gap_stays_a_gap() -> None:
    """Fewer rows than columns: every row a point; a stretch without rows (the service
    was down) gets a NaN point between, and a NaN value stays NaN."""
    t = np.array([0.0, 6.0, 12.0, 120.0, 126.0])
    v = np.array([1.0, 2.0, np.nan, 4.0, 5.0])
    d = min_max_columns(t, {"pv": v}, 800)
    assert d.columns == 5
    assert d.t_s.tolist() == [0.0, 6.0, 12.0, 66.0, 120.0, 126.0]
    assert np.isnan(d.values["pv"][[2, 3]]).all()
    assert d.values["pv"][[0, 1, 4, 5]].tolist() == [1.0, 2.0, 4.0, 5.0]


def test_columns_without_rows_are_gaps_when_downsampled() -> None:
    """A long record with an hour missing: the columns of that hour hold NaN points, so
    no line is drawn across it."""
    t = np.concatenate([np.arange(0, 3600.0, 1.0), np.arange(7200.0, 10_800.0, 1.0)])
    d = min_max_columns(t, {"pv": _seeded(t.size)}, 100)
    inside = (d.t_s > 3600.0) & (d.t_s < 7200.0)
    assert inside.any()
    assert np.isnan(d.values["pv"][inside]).all()


def test_a_record_with_no_rows_yet_is_no_points() -> None:
    """No rows: no points, no columns."""
    d = min_max_columns(np.empty(0), {"pv": np.empty(0)}, 800)
    assert (d.columns, d.rows, d.t_s.size, d.values["pv"].size) == (0, 0, 0, 0)


@pytest.mark.parametrize("width", [0, -1, MAX_WIDTH + 1])
def test_a_width_that_is_no_screen_is_refused(width: int) -> None:
    """A width outside 1 .. MAX_WIDTH: one message naming it."""
    with pytest.raises(ValueError, match=f"width {width} is not"):
        min_max_columns(np.arange(3.0), {"pv": np.arange(3.0)}, width)
