"""Fitting several segments of a record (or several records) as one."""

from __future__ import annotations

import numpy as np
import pytest

from agent.errors import IdentificationError
from agent.identify import fit
from agent.identify.models import ProcessModel

from .test_fit import assert_recovered

TS = 3.0
TRUE = ProcessModel("fopdt", 2.0, 30.0, 60.0)


def _record(seed: int, n: int, op0: float, pv0: float, sd: float) -> tuple[np.ndarray, np.ndarray]:
    """A plant at rest at (op0, pv0) moved by a random step sequence, with noise."""
    rng = np.random.default_rng(seed)
    u = op0 + np.r_[np.zeros(40), np.repeat(rng.choice([-1.0, 1.0], n // 20), 20)][:n]
    y = pv0 + TRUE.simulate(u - op0, TS) + sd * rng.standard_normal(u.size)
    return y, u


def _joined(
    parts: list[tuple[np.ndarray, np.ndarray]], gap: int
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Records end to end with ``gap`` rows of NaN between them, and their segments."""
    ys: list[np.ndarray] = []
    us: list[np.ndarray] = []
    spans: list[tuple[int, int]] = []
    at = 0
    for y, u in parts:
        if ys:
            ys.append(np.full(gap, np.nan))
            us.append(np.full(gap, np.nan))
            at += gap
        ys.append(y)
        us.append(u)
        spans.append((at, at + len(y)))
        at += len(y)
    return np.concatenate(ys), np.concatenate(us), spans


def test_two_records_at_different_operating_points_are_fitted_exactly() -> None:
    """Noise-free: two records of the same plant on different days (other operating
    points, a gap of NaN between them) give the true model, as each alone does. Fitted
    as one record, the jump between them would be taken for a response."""
    a = _record(1, 600, 40.0, 300.0, 0.0)
    b = _record(2, 600, 55.0, 318.0, 0.0)
    y, u, spans = _joined([a, b], gap=50)
    result = fit(y, {"OP": u}, TS, model="fopdt", segments=spans)
    assert_recovered(result.paths[0].model, TRUE, tol=1e-5)
    assert result.segments == tuple(spans)
    assert result.u0 == (40.0,)
    assert result.bias == pytest.approx(300.0, abs=1e-6)
    out = result.output(len(y))
    assert np.all(np.isnan(out[600:650]))
    np.testing.assert_allclose(out[650:], b[0], atol=1e-6)
    # Bridging the gap (the NaN rows dropped, the records end to end) is wrong.
    keep = np.isfinite(y)
    bridged = fit(y[keep], {"OP": u[keep]}, TS, model="fopdt")
    assert abs(bridged.paths[0].model.gain - TRUE.gain) > 0.05


def test_merged_records_give_the_same_model_with_tighter_intervals() -> None:
    """Two noisy records merged: the gain holds the truth and its interval is narrower
    than either record's alone. (Over 20 seeds the merged 95 % interval held the true
    gain 19 times.)"""
    a = _record(5, 800, 40.0, 300.0, 0.1)
    b = _record(6, 800, 52.0, 310.0, 0.1)
    y, u, spans = _joined([a, b], gap=10)
    merged = fit(y, {"OP": u}, TS, model="fopdt", segments=spans).paths[0]
    lo, hi = merged.ci95["gain"]
    assert lo <= TRUE.gain <= hi
    for part in (a, b):
        alone = fit(part[0], {"OP": part[1]}, TS, model="fopdt").paths[0]
        a_lo, a_hi = alone.ci95["gain"]
        assert hi - lo < a_hi - a_lo


def test_one_segment_over_the_whole_record_is_the_plain_fit() -> None:
    """``segments`` of the whole record changes nothing."""
    y, u = _record(5, 600, 50.0, 200.0, 0.05)
    plain = fit(y, {"OP": u}, TS, model="fopdt")
    seg = fit(y, {"OP": u}, TS, model="fopdt", segments=[(0, len(y))])
    assert seg.paths[0].model == plain.paths[0].model
    assert seg.paths[0].ci95 == plain.paths[0].ci95


@pytest.mark.parametrize(
    "segments",
    [[], [(0, 0)], [(-1, 10)], [(0, 700)], [(100, 200), (150, 300)], [(300, 400), (0, 100)]],
)
def test_segments_out_of_order_overlapping_or_outside_are_refused(
    segments: list[tuple[int, int]],
) -> None:
    y, u = _record(6, 600, 50.0, 200.0, 0.05)
    with pytest.raises(IdentificationError, match="segment"):
        fit(y, {"OP": u}, TS, model="fopdt", segments=segments)


def test_a_bad_pv_stretch_is_not_fitted_and_the_state_carries_across_it() -> None:
    """Noise-free: the PV is bad (NaN) for 60 scans in the middle while the MV keeps
    moving; ignored there, the fit is exact — one segment, no new initial state."""
    y, u = _record(7, 900, 50.0, 200.0, 0.0)
    bad = np.zeros(len(y), dtype=bool)
    bad[400:460] = True
    y[bad] = np.nan
    result = fit(y, {"OP": u}, TS, model="fopdt", ignore=bad)
    assert_recovered(result.paths[0].model, TRUE, tol=1e-5)
    assert result.metrics.n_samples == len(y) - 60
    resid = result.residuals(y)  # what the report draws: the weighed residuals only
    assert np.isnan(resid[bad]).all()
    assert np.abs(resid[~bad]).max() < 1e-6


def test_a_record_that_starts_mid_transient_is_exact_once_its_lead_in_is_ignored() -> None:
    """Moves made just before a record's start are still in the deadtime when it starts:
    no initial state explains that, so the first deadtime of rows is ignored. Noise-free:
    exact with it, and a misfit without it (what a history window cut at an arbitrary
    instant does)."""
    y, u = _record(8, 1000, 50.0, 200.0, 0.0)
    move = int(np.flatnonzero(np.diff(u))[5]) + 1
    y, u = y[move + 2 :], u[move + 2 :]  # a move 2 scans before the record starts
    lead_in = np.zeros(len(y), dtype=bool)
    lead_in[: int(np.ceil(TRUE.deadtime_s / TS)) + 1] = True
    exact = fit(y, {"OP": u}, TS, model="fopdt", ignore=lead_in)
    assert_recovered(exact.paths[0].model, TRUE, tol=1e-5)
    off = fit(y, {"OP": u}, TS, model="fopdt")
    assert off.metrics.noise_sd > 1e-3


def test_validation_holds_back_weighed_rows_of_the_last_segment() -> None:
    """The last segment's first rows ignored (its lead-in): the validation fit still
    estimates its bias from weighed rows (it set it to 0 and reported −965 %)."""
    y, u = _record(9, 1100, 50.0, 200.0, 0.05)
    ignore = np.zeros(len(y), dtype=bool)
    ignore[:50] = True
    ignore[801:851] = True
    result = fit(y, {"OP": u}, TS, model="fopdt", segments=[(0, 800), (801, 1100)], ignore=ignore)
    assert result.metrics.validation_fit_percent is not None
    assert result.metrics.validation_fit_percent > 80.0
