"""Where the search starts: each path's deadtime and lag from ARX regressions scanned
over whole-sample delays (King eq. 2.19)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agent.identify.linalg import lstsq, lstsq_errors
from agent.identify.problem import WHOLE, Layout
from agent.identify.structures import Structure

__all__ = ["SCREEN_ROWS", "initial_dynamics"]

FloatArray = npt.NDArray[np.float64]

#: Records of one MV up to this many rows have their delays screened before the ARX
#: regressions (:func:`_screened`).
SCREEN_ROWS = 10_000
#: A delay is regressed when its screened variance is within this fraction of the best
#: one's, or within :data:`_SCREEN_ABS` of the target's variance of it.
_SCREEN_REL = 1e-3
_SCREEN_ABS = 1e-8
#: Largest condition number of a scaled Gram matrix the screen scores (worse: regressed).
_SCREEN_COND = 1e6


def _screened(target: FloatArray, du: FloatArray, candidates: range) -> list[int]:
    """The delays among ``candidates`` whose regression (one MV, one whole record, every
    equation) can be the best: each scored first from its normal equations, a few dot
    products, and kept when its residual variance is near the least of the scores.

    The scores' rounding (a scaled Gram matrix conditioned below :data:`_SCREEN_COND`,
    shifted to the target's mean) is far below the margins, so every delay whose own
    regression (lstsq's, which decides as before) can be the least is kept: the near
    ties, and every delay the normal equations do not score well. The scan then makes a
    few regressions where it made one per delay (lstsq's SVD was three quarters of a
    short record's ARX start).
    """
    n = len(target)
    ds = [d for d in candidates if n - (d + 1) >= 10]
    if len(ds) < 3:
        return ds
    t = target - float(np.mean(target))  # the intercept takes up a shift
    grams = np.empty((len(ds), 4, 4))
    rhs = np.empty((len(ds), 4))
    yy = np.empty(len(ds))
    rows = np.empty(len(ds))
    x = np.empty((n, 4))
    x[:, 3] = 1.0
    for j, d in enumerate(ds):  # the rows and columns regress() builds for delay d
        m = n - 2 - d
        xs = x[:m]
        xs[:, 0] = t[d + 1 : n - 1]
        xs[:, 1] = du[1 : n - 1 - d]
        xs[:, 2] = du[0 : n - 2 - d]
        y = t[d + 2 : n]
        grams[j] = xs.T @ xs
        rhs[j] = xs.T @ y
        yy[j] = y @ y
        rows[j] = m
    scale = np.sqrt(np.einsum("jkk->jk", grams))
    scale[scale == 0.0] = 1.0
    scaled = grams / (scale[:, :, None] * scale[:, None, :])
    # Conditioned below _SCREEN_COND by the determinant's bound (well_conditioned's).
    trace = np.einsum("jkk->j", scaled)
    det = np.linalg.det(scaled)
    scored = (det - 1e-12) * _SCREEN_COND > trace * (trace / 3.0) ** 3
    if not scored.any():
        return ds
    beta = np.linalg.solve(scaled[scored], (rhs[scored] / scale[scored])[:, :, None])[:, :, 0]
    sse = yy[scored] - np.einsum("jk,jk->j", beta, rhs[scored] / scale[scored])
    var = np.full(len(ds), -np.inf)  # a delay not scored is kept
    var[scored] = sse / rows[scored]
    least = float(var[scored].min())
    room = _SCREEN_REL * abs(least) + _SCREEN_ABS * yy / rows
    return [d for d, v, r in zip(ds, var.tolist(), room.tolist(), strict=True) if v <= least + r]


def _arx_init(
    target: FloatArray,
    dus: list[FloatArray],
    i: int,
    delays: list[int],
    ts: float,
    d_max: int,
    layout: Layout = WHOLE,
) -> tuple[float, float, int]:
    """Delay, lag and whole delay of path ``i`` from ARX regressions (King eq. 2.19).

    ``target[k+1] = a·target[k] + Σ_j (b1_j du_j[k-d_j] + b2_j du_j[k-d_j-1]) + c``,
    scanning ``d_i`` over whole samples with the other paths' delays held; with several
    segments, ``c`` is each segment's and no equation reaches across a segment's start.
    """
    # long: one delay scan, its regressions sharing the buffer and segment rows built once here
    n = len(target)
    starts = layout.starts
    ok = layout.counted if layout.counted is not None else np.ones(n, dtype=bool)
    segment = np.zeros(n, dtype=int)
    for j, a0 in enumerate(starts[1:], start=1):
        segment[a0:] = j
    first_row = np.asarray(starts)[segment]
    # Every whole delay while that is cheap, else a coarse pass refined around its best:
    # a periodic input (PRBS) has narrow minima, one per period, that a coarse grid misses.
    step = max(1, d_max // 600, math.ceil(min(n, 5000) * d_max * len(dus) ** 2 / 1e6))
    best: tuple[float, int, FloatArray] | None = None
    # The regressors of the whole-record case, written into the first rows of one
    # buffer (C-ordered, as column_stack builds it; fewer than 10,000 equations): a
    # short record makes a hundred regressions of some twenty microseconds each, and
    # building each matrix anew was a fifth of one.
    buffer = np.empty((min(n, 10_000), 2 * len(dus) + 2))
    buffer[:, -1] = 1.0

    def regress(d_i: int) -> tuple[float, FloatArray] | None:
        ds = list(delays)
        ds[i] = d_i
        start = max(ds) + 1
        if n - start < 10:
            return None
        # At most 5,000 equations: plenty for a starting guess, and fast.
        every = max(1, (n - 1 - start) // 5000)
        if len(starts) == 1 and layout.counted is None:
            # Every equation is kept: the rows are a slice, and so are their lags (the
            # same values as indexing by rows, without gathering them).
            def at(lag: int) -> slice:
                return slice(start - lag, n - 1 - lag, every)

            nxt = target[at(-1)]
            x = buffer[: len(nxt)]  # len(nxt) < 10,000 by the choice of every
            x[:, 0] = target[at(0)]
            for j, (du, d) in enumerate(zip(dus, ds, strict=True)):
                x[:, 1 + 2 * j] = du[at(d)]
                x[:, 2 + 2 * j] = du[at(d + 1)]
        else:
            rows = np.arange(start, n - 1, every)
            inside = (rows - start >= first_row[rows]) & (segment[rows + 1] == segment[rows])
            rows = rows[inside & ok[rows] & ok[rows + 1]]
            if rows.size < 10:
                return None
            cols = [target[rows]]
            for du, d in zip(dus, ds, strict=True):
                cols.append(du[rows - d])
                cols.append(du[rows - d - 1])
            # Each segment's own constant, taken out by removing each segment's means
            # (Frisch-Waugh-Lovell: the same coefficients and residuals as a column of
            # ones per segment), so the matrix has the regressors' columns alone: twenty
            # segments' columns made each solve ten times the cost and more.
            _, seg, count = np.unique(segment[rows], return_inverse=True, return_counts=True)

            def within(v: FloatArray) -> FloatArray:
                out: FloatArray = v - (np.bincount(seg, weights=v) / count)[seg]
                return out

            nxt = within(target[rows + 1])
            x = np.column_stack([within(c) for c in cols])
        coef = lstsq(x, nxt)
        e = nxt - x @ coef
        return float(e @ e) / len(nxt), np.asarray(coef, dtype=float)

    # One MV over one whole record of every equation: the delays screened first.
    screen = len(dus) == 1 and len(starts) == 1 and layout.counted is None and n <= SCREEN_ROWS

    def scan(candidates: range) -> None:
        nonlocal best
        for d in _screened(target, dus[0], candidates) if screen else candidates:
            got = regress(d)
            if got is not None and (best is None or got[0] < best[0]):
                best = (got[0], d, got[1])

    # lstsq's error state for the whole scan (the regressions' residuals, of values below
    # MAX_MAGNITUDE, neither overflow nor meet an invalid operation in it).
    with lstsq_errors():
        scan(range(0, d_max + 1, step))
        if best is not None and step > 1:
            centre = best[1]
            scan(range(max(0, centre - step + 1), min(d_max, centre + step - 1) + 1))
    if best is None:
        return 0.0, 10.0 * ts, 0
    _, d, coef = best
    a = float(coef[0])
    b1, b2 = float(coef[1 + 2 * i]), float(coef[2 + 2 * i])
    tau = -ts / math.log(a) if 0.0 < a < 1.0 else 20.0 * ts
    eps = 0.0
    if b1 + b2 != 0.0 and 0.0 < a < 1.0:
        f = b1 / (b1 + b2)
        inner = 1.0 - f * (1.0 - a)
        if 0.0 < inner < 1.0:
            eps = min(max(ts + tau * math.log(inner), 0.0), 0.999 * ts)
    return d * ts + eps, tau, d


def initial_dynamics(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    theta_max: float,
    layout: Layout = WHOLE,
) -> list[FloatArray]:
    """Natural parameters to start from, one array per path."""
    d_max = max(0, math.floor(theta_max / ts))
    delays = [0] * len(dus)
    guesses: list[tuple[float, float]] = [(0.0, 10.0 * ts)] * len(dus)
    for i, s in enumerate(structs):
        target = np.concatenate([[0.0], np.diff(y) / ts]) if s.kind == "integrating" else y
        theta, tau, d = _arx_init(target, dus, i, delays, ts, d_max, layout)
        delays[i] = d
        guesses[i] = (theta, tau)
    out = []
    for s, (theta, tau) in zip(structs, guesses, strict=True):
        if s.kind == "sopdt":
            out.append(np.array([theta * 0.8, tau * 0.8, tau * 0.25]))
        else:
            out.append(np.array([theta, tau]))
    return out
