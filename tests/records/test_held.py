"""An OP's mean over each scan (:class:`~agent.records.HeldMeans`): against a reference
computed a row at a time, and what it does for a deadtime read from history stored
faster than the scan."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from agent.identify import fit
from agent.records import Grid, HeldMeans, Samples

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def _samples(t: np.ndarray, v: np.ndarray, good: np.ndarray) -> Samples:
    return Samples.of([T0 + timedelta(seconds=float(x)) for x in t], list(v), list(good))


def reference(
    t: np.ndarray, v: np.ndarray, good: np.ndarray, ts: float, rows: int, hold: float
) -> np.ndarray:
    """Row by row: each reading's value in force from its stamp to the next reading's
    (the later of equal stamps holding), for at most ``hold``; a row is the mean over
    its interval, NaN unless every instant of it is held by a good reading."""
    order = np.argsort(t, kind="stable")
    t, v, good = t[order], v[order], good[order]
    out = np.full(rows, math.nan)
    for k in range(rows):
        a, b = k * ts, (k + 1) * ts
        total = known = 0.0
        for i in range(len(t)):
            if i + 1 < len(t) and t[i + 1] == t[i]:
                continue  # an equal stamp after it holds instead
            nxt = next((t[j] for j in range(i + 1, len(t)) if t[j] > t[i]), math.inf)
            lo, hi = max(a, t[i]), min(b, nxt, t[i] + hold, rows * ts)
            if hi > lo and good[i]:
                total += (hi - lo) * v[i]
                known += hi - lo
        if known >= ts * (1.0 - 1e-6):
            out[k] = total / known
    return out


@pytest.mark.parametrize("seed", range(12))
def test_the_means_are_the_rows_the_rule_gives(seed: int) -> None:
    """Random stamps (some before the start, some equal, gaps past the hold), bad
    readings, cut into random chunks: each row the mean the reference gives."""
    rng = np.random.default_rng(seed)
    ts = float(rng.choice([1.0, 3.0, 6.0]))
    rows = int(rng.integers(5, 40))
    hold = float(rng.choice([3.0 * ts, 1.5 * ts, 20.0 * ts]))
    n = int(rng.integers(1, 80))
    t = np.round(np.cumsum(rng.exponential(ts / 2.0, n)) - 2.0 * ts, 1)
    v = rng.integers(-20, 20, n).astype(float)
    good = rng.random(n) > 0.1
    want = reference(t, v, good, ts, rows, hold)
    means = HeldMeans(T0, ts, rows, hold)
    cuts = sorted(set(rng.integers(0, n + 1, int(rng.integers(0, 4))).tolist()))
    for a, b in zip([0, *cuts], [*cuts, n], strict=True):
        means.add("op", _samples(t[a:b], v[a:b], good[a:b]))
    got = means.columns["op"]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, equal_nan=True)


def _fopdt_history(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Six hours of an exact FOPDT (gain 2, deadtime 31 s, lag 60 s) whose input steps
    ±1 at whole seconds chosen at random, stored every second: stamps, input, PV."""
    rng = np.random.default_rng(seed)
    t = np.arange(6 * 3600 + 1, dtype=float)
    steps = np.round(np.cumsum(rng.uniform(120.0, 400.0, 60)) - 70.0)
    steps = steps[steps < t[-1] - 500.0]
    sizes = rng.choice([-1.0, 1.0], len(steps))
    u = np.zeros_like(t)
    y = rng.normal(0.0, 0.02, len(t))
    for when, size in zip(steps, sizes, strict=True):
        u[t >= when] += size
        late = t - when - 31.0
        y += np.where(late > 0.0, 2.0 * size * (1.0 - np.exp(-late / 60.0)), 0.0)
    return t, u, y


@pytest.mark.parametrize("seed", [1, 2])
def test_an_op_moved_at_any_second_gives_its_deadtime_read_as_its_mean(seed: int) -> None:
    """History stored every second on a 6 s scan: with the input as its mean over each
    scan and the PV as its reading at the scan's instant, the deadtime is the truth's to
    a tenth of a second and its interval holds it. The input read at the scan's instant
    and held (as a run's written MV is) places each step up to a scan late, and the
    deadtime comes out short by about half a scan (seed 1: 28.3 s [27.9, 28.7])."""
    t, u, y = _fopdt_history(seed)
    ts, rows = 6.0, int(t[-1] // 6.0) + 1
    good = np.ones(len(t), dtype=bool)
    grid, held = Grid(T0, ts, rows, 3 * ts), HeldMeans(T0, ts, rows, 3 * ts)
    for name, values in (("op", u), ("pv", y)):
        grid.add(name, _samples(t, values, good))
    held.add("op", _samples(t, u, good))
    pv, op_mean, op_read = grid.columns["pv"], held.columns["op"], grid.columns["op"]
    ok = np.isfinite(op_mean)
    theta = {}
    for name, op in (("mean", op_mean), ("read", op_read)):
        path = fit(pv[ok], {"op": op[ok]}, ts, model="fopdt").paths[0]
        theta[name] = path.model.deadtime_s
        if name == "mean":
            lo, hi = path.ci95["deadtime_s"]
            assert lo is not None
            assert hi is not None
            assert lo <= 31.0 <= hi, (lo, hi)
            assert abs(path.model.gain - 2.0) < 0.01
    assert abs(theta["mean"] - 31.0) < 0.1, theta
    assert theta["read"] < 31.0 - 2.0, theta  # what the mean is for
