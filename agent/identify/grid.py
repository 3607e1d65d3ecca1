"""The deadtime profile of a first-order path on a grid: every deadtime of the scan at
once, its lag minimised over a grid of ln τ that all the deadtimes share.

A first-order response is two shifted copies of one filtered record
(:func:`agent.lti.lag_filter`), the deadtime only choosing the shift and the weights, so
each lag tried costs one filter of the record for every deadtime of the scan, and the
fit of each (the other columns of the design projected out once per lag) is a few matrix
products over the scan's rows. A one-dimensional search per deadtime filtered the record
about eight times for each: half of a FOPDT fit's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.problem import Separable
from agent.lti import lag_filter, split_deadtime

__all__ = ["STEP_LN", "THIN", "THIN_FROM", "GridProfile", "first_order_profile"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: Spacing of the grid of ln τ; a parabola through each deadtime's best point and its
#: neighbours gives its lag and SSE (the one-dimensional search this replaces stopped
#: within 0.06 in ln τ; the parabola's vertex on this grid is nearer).
STEP_LN = 0.25
#: Scans of at least this many rows find each deadtime's best grid lag on every
#: :data:`THIN`-th row first (a grid point's fit over the scan's rows is most of the
#: scan's cost on a long record).
THIN_FROM = 2000
THIN = 4


@dataclass(frozen=True)
class GridProfile:
    """The profile at each deadtime: the least SSE on the rows (PV units²) and its lag, s."""

    sse: FloatArray
    lag_s: FloatArray


class _Columns:
    """The scan's rows and, per deadtime, where its response reads the filtered record."""

    def __init__(
        self, prob: Separable, nats: list[FloatArray], i: int, thetas: FloatArray, rows: slice
    ) -> None:
        self.prob, self.i = prob, i
        at = np.arange(prob.n)[rows]
        first = np.asarray(prob.starts)[prob.segment[at]]  # each row's segment start
        split = [split_deadtime(float(t), prob.ts) for t in thetas]
        self.eps = np.array([e for _, e in split])
        d = np.array([w for w, _ in split])
        # Index into the filtered record with a 0 in front: 0 where the response has not
        # started (before the segment's start plus the deadtime).
        back = (at - first)[:, None] - d[None, :] - 1
        self.idx1: IntArray = np.where(back >= 0, first[:, None] + back + 1, 0)
        self.idx2: IntArray = np.where(back >= 1, first[:, None] + back, 0)
        self.weight = None if prob.weight is None else prob.weight[rows]
        self.rows = rows
        # The columns no lag changes (biases, initial rates, the other paths), projected
        # out of the PV once.
        self.fixed = _basis([self._weighed(c) for c in prob.columns_but(i, nats, rows)])
        y = prob.y[rows]
        self.y = y - self.fixed @ (self.fixed.T @ y)

    def _weighed(self, col: FloatArray) -> FloatArray:
        return col if self.weight is None else col * self.weight

    def sse(self, nats: list[FloatArray], tau: float, cols: IntArray | None) -> FloatArray:
        """Least SSE at lag ``tau`` (s) of the deadtimes ``cols`` (all: ``None``), the
        other columns of the design refitted at each.

        The products are ``einsum``'s, not BLAS calls: on a loaded machine a threaded
        BLAS took a hundred times longer over these thin matrices.
        """
        prob, ts = self.prob, self.prob.ts
        pole = math.exp(-ts / tau)
        dus = prob.dus[self.i]
        g = np.concatenate([[0.0], *(lag_filter(pole, dus[a:b]) for a, b in prob.spans)])
        eps = self.eps if cols is None else self.eps[cols]
        idx1 = self.idx1 if cols is None else self.idx1[:, cols]
        idx2 = self.idx2 if cols is None else self.idx2[:, cols]
        late = np.exp(-(ts - eps) / tau)
        r = np.take(g, idx1)
        r *= 1.0 - late
        earlier = np.take(g, idx2)
        earlier *= late - pole
        r += earlier
        if self.weight is not None:
            r *= self.weight[:, None]
        # The path's free responses at this lag, orthogonal to the fixed columns.
        nat = np.array([float(nats[self.i][0]), tau])
        own = prob.mode_columns(self.i, nat, self.rows, remember=False)  # a lag of its own
        q = _basis([self._weighed(c) for c in own], self.fixed)
        q = np.column_stack([self.fixed, q])
        q_own = q[:, self.fixed.shape[1] :]
        y_perp = self.y - q_own @ (q_own.T @ self.y)
        yy = float(y_perp @ y_perp)
        qr = np.einsum("ik,ij->kj", q, r)
        ry = np.einsum("ij,i->j", r, y_perp)
        rr = np.einsum("ij,ij->j", r, r)
        perp = rr - np.einsum("kj,kj->j", qr, qr)
        usable = perp > 1e-12 * rr
        out = np.full(r.shape[1], yy)
        out[usable] = yy - ry[usable] ** 2 / perp[usable]
        # A fit near exact cancels in the difference: those are computed from residuals.
        for j in np.flatnonzero(usable & (out < 1e-6 * yy)):
            e = y_perp - (r[:, j] - q @ qr[:, j]) * (ry[j] / perp[j])
            out[j] = float(e @ e)
        return out


def _basis(cols: list[FloatArray], against: FloatArray | None = None) -> FloatArray:
    """An orthonormal basis of ``cols`` (Gram-Schmidt, twice over: a column within 1e-10
    of the span of those before it adds nothing), rows × basis; orthogonal to the
    orthonormal columns ``against`` too, when given."""
    basis: list[FloatArray] = []
    for c in cols:
        norm = math.sqrt(float(c @ c))
        if norm == 0.0:
            continue
        v = c / norm
        for _ in range(2):
            if against is not None and against.shape[1]:
                v = v - against @ (against.T @ v)
            for b in basis:
                v = v - float(b @ v) * b
        left = math.sqrt(float(v @ v))
        if left > 1e-10:
            basis.append(v / left)
    n = len(cols[0]) if cols else (0 if against is None else against.shape[0])
    return np.column_stack(basis) if basis else np.zeros((n, 0))


def first_order_profile(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    thetas: FloatArray,
    tau_max: float,
    rows: slice,
) -> GridProfile:
    """The deadtime profile of FOPDT path ``i`` at ``thetas`` (s) on ``rows``: at each
    deadtime the least SSE over its lag in ``[ts/50, tau_max]`` s, the other paths held.

    Parameters
    ----------
    prob
        The problem; path ``i`` is a first order.
    nats
        Each path's dynamics (path ``i``'s are replaced).
    i
        The path scanned.
    thetas
        Deadtimes, s.
    tau_max
        Longest lag searched, s.
    rows
        The rows fitted (the scan's).

    Returns
    -------
    GridProfile
        The SSE (PV units²) and lag (s) at each deadtime.
    """
    lo, hi = math.log(prob.ts / 50.0), math.log(tau_max)
    grid = np.linspace(lo, hi, max(3, math.ceil((hi - lo) / STEP_LN) + 1))
    step = float(grid[1] - grid[0])
    cols = _Columns(prob, nats, i, thetas, rows)
    # Each deadtime's best lag on the grid, found on every fourth of the rows when they
    # are many; the three grid points about it then on every row.
    thin = slice(rows.start, rows.stop, (rows.step or 1) * THIN)
    many = len(cols.y) >= THIN_FROM
    rough = _Columns(prob, nats, i, thetas, thin) if many else cols
    table = np.array([rough.sse(nats, math.exp(float(x)), None) for x in grid])
    k_best = np.argmin(table, axis=0)
    if many:
        table = np.full(table.shape, np.inf)
        for k in range(max(int(k_best.min()) - 1, 0), min(int(k_best.max()) + 2, len(grid))):
            which = np.flatnonzero(np.abs(k_best - k) <= 1)
            if which.size:
                table[k, which] = cols.sse(nats, math.exp(float(grid[k])), which)
        k_best = np.argmin(table, axis=0)
    every = np.arange(len(thetas))
    sse = table[k_best, every]
    ln_tau = grid[k_best].copy()
    for j in every:
        k = int(k_best[j])
        if 0 < k < len(grid) - 1 and np.isfinite(table[k - 1, j]) and np.isfinite(table[k + 1, j]):
            left, mid, right = table[k - 1, j], table[k, j], table[k + 1, j]
            curve = left - 2.0 * mid + right
            if curve > 0.0:
                shift = 0.5 * (left - right) / curve  # in grid steps, within ±½
                ln_tau[j] += shift * step
                sse[j] = mid - 0.125 * (right - left) ** 2 / curve
    return GridProfile(sse, np.exp(ln_tau))
