"""The separable least-squares problem (variable projection): for fixed dynamics, the
gains, biases, initial states and initial rates are solved linearly inside every residual."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify import memo
from agent.identify.linalg import gram_solve, scaled_solve, scaled_solve_3, well_conditioned
from agent.identify.memo import Memo
from agent.identify.structures import Structure

__all__ = ["MODE_FLOOR_LN", "WHOLE", "Layout", "Separable"]

FloatArray = npt.NDArray[np.float64]

#: ln of the smallest free-response value the design keeps (``e^-345 ≈ 1e-150``): the
#: square of anything smaller can be subnormal.
MODE_FLOOR_LN = -345.0


@dataclass(frozen=True)
class Layout:
    """How the rows of a record are laid out for the fit.

    Attributes
    ----------
    starts
        First row of each segment (the first is 0).
    counted
        Rows whose PV the fit weighs (``None``: all); the others still drive the model
        through the MVs — a bad PV, or a PV that answers moves made before its
        segment's start.
    """

    starts: tuple[int, ...] = (0,)
    counted: npt.NDArray[np.bool_] | None = None


WHOLE = Layout()

#: Segments from which :meth:`Separable._gram` sums the Gram matrix segment by segment.
SEGMENTED_GRAM_FROM = 4


class _Buffer:
    """The design a :class:`Separable` solved last: its rows, each path's column counts
    and columns (``(response, modes)``, as :meth:`Separable._columns` returned them),
    and the matrix, C-ordered as :meth:`Separable.design` builds it."""

    def __init__(
        self,
        rows: tuple[int | None, int | None, int | None],
        counts: list[tuple[int, int]],
        parts: list[tuple[list[FloatArray], list[FloatArray]]],
        x: FloatArray,
    ) -> None:
        self.rows, self.counts, self.parts, self.x = rows, counts, parts, x


class Separable:
    """The separable least-squares problem for fixed structures.

    The record may be several segments end to end (``layout.starts``): each segment
    has its own bias, initial state and (integrating) initial rate, and the MVs'
    responses start from rest at its first row, so a gap, a bad stretch or a record of
    another day between them is never bridged. Rows not ``layout.counted`` weigh
    nothing (weight 0): their PV may be anything, NaN included.
    """

    def __init__(
        self,
        y: FloatArray,
        dus: list[FloatArray],
        ts: float,
        structs: list[Structure],
        start: int = 0,
        layout: Layout = WHOLE,
    ) -> None:
        self.layout = layout
        starts = layout.starts
        self.weight: FloatArray | None = None
        if layout.counted is not None and not layout.counted.all():
            self.weight = layout.counted.astype(float)
            y = np.where(layout.counted, y, 0.0)
        self.y, self.dus, self.ts, self.structs = y, dus, ts, structs
        self.n = len(y)
        self.rows = slice(start, None)  # the samples the fit weighs
        self._cache: dict[int, tuple[object, tuple[list[FloatArray], list[FloatArray]]]] = {}
        self._fixed_cache: dict[object, tuple[list[FloatArray], list[FloatArray]]] = {}
        self._buffer: _Buffer | None = None
        self._responses = Memo()
        self._modes = Memo()
        self._remember = len(y) >= memo.MEMO_FROM_ROWS
        self.starts = starts
        self.spans = list(zip(starts, (*starts[1:], self.n), strict=True))
        segment = np.zeros(self.n, dtype=int)
        for j, a in enumerate(starts[1:], start=1):
            segment[a:] = j
        self.segment = segment
        # Samples since the segment's start.
        self.k = np.arange(self.n, dtype=float) - np.asarray(starts, dtype=float)[segment]
        self.k_max = float(self.k.max())
        self.has_ramp = any(s.kind == "integrating" for s in structs)
        self.sizes = [len(s.names) for s in structs]

    def split(self, q: FloatArray) -> list[FloatArray]:
        out, i = [], 0
        for size in self.sizes:
            out.append(q[i : i + size])
            i += size
        return out

    def _per_segment(self, col: FloatArray, rows: slice) -> list[FloatArray]:
        """One column per segment: ``col`` on the segment's rows, 0 elsewhere."""
        if len(self.starts) == 1:
            return [col]
        seg = self.segment[rows]
        return [np.where(seg == j, col, 0.0) for j in range(len(self.starts))]

    def design(
        self, nats: list[FloatArray], rows: slice = slice(None)
    ) -> tuple[FloatArray, list[slice]]:
        """Columns of the linear parameters at ``rows``: the bias of each segment, the
        paths' responses (from rest at each segment's start), then the free responses."""
        return self._assemble([self._columns(i, nat, rows) for i, nat in enumerate(nats)], rows)

    def _assemble(
        self, parts: list[tuple[list[FloatArray], list[FloatArray]]], rows: slice
    ) -> tuple[FloatArray, list[slice]]:
        """:meth:`design` from the paths' columns (as :meth:`_columns` returns them)."""
        bias, ramp = self._fixed(rows)
        cols: list[FloatArray] = list(bias)
        slices: list[slice] = []
        for response, _ in parts:
            slices.append(slice(len(cols), len(cols) + len(response)))
            cols.extend(response)
        for _, modes in parts:
            cols.extend(modes)
        cols.extend(ramp)
        return np.column_stack(cols), slices

    def _fixed(self, rows: slice) -> tuple[list[FloatArray], list[FloatArray]]:
        """The bias columns and (integrating paths) the initial-rate columns at ``rows``:
        the same for any dynamics, so built once per ``rows``."""
        key = (rows.start, rows.stop, rows.step)
        hit = self._fixed_cache.get(key)
        if hit is None:
            k = self.k[rows]
            bias = self._per_segment(np.ones(len(k)), rows)
            ramp = self._per_segment(k * self.ts, rows) if self.has_ramp else []
            hit = self._fixed_cache[key] = (bias, ramp)
        return hit

    def _columns(
        self, i: int, nat: FloatArray, rows: slice
    ) -> tuple[list[FloatArray], list[FloatArray]]:
        """Path ``i``'s response and free-response columns at ``rows`` (the free
        responses one per segment), remembered.

        A scan or a finite difference moves one path at a time; the other paths'
        columns are then not computed again.
        """
        key = (tuple(nat.tolist()), rows.start, rows.stop, rows.step)
        hit = self._cache.get(i)
        if hit is not None and hit[0] == key:
            return hit[1]
        s = self.structs[i]
        if s.kind != "sopdt" or not self._remember:  # a first order: every step moves it
            pieces = [s.columns(nat, self.dus[i][a:b], self.ts) for a, b in self.spans]
        else:
            pieces = [
                s.columns(nat, self.dus[i][a:b], self.ts, self._responses.first_order(i, a))
                for a, b in self.spans
            ]
        if len(pieces) == 1:
            full = pieces[0]
        else:
            full = [np.concatenate(c) for c in zip(*pieces, strict=True)]
        every_row = (rows.start or 0) == 0 and rows.stop is None and (rows.step or 1) == 1
        response = full if every_row else [col[rows] for col in full]
        part = (response, self.mode_columns(i, nat, rows))
        self._cache[i] = (key, part)
        return part

    def mode_columns(
        self, i: int, nat: FloatArray, rows: slice, remember: bool = True
    ) -> list[FloatArray]:
        """Path ``i``'s free-response columns at ``rows`` for dynamics ``nat`` (one per
        pole and segment), as :meth:`design` has them; remembered by pole unless
        ``remember`` is false (a grid of lags meets each pole once)."""
        every_row = (rows.start or 0) == 0 and rows.stop is None and (rows.step or 1) == 1
        k = self.k if every_row else self.k[rows]
        modes: list[FloatArray] = []
        remember = remember and self._remember
        for p in self.structs[i].modes(nat, self.ts):
            if p < 1.0 - 1e-9:
                key = (p, rows.start, rows.stop, rows.step)
                mode = self._modes.get(key) if remember else None
                if mode is None:
                    mode = self._mode(p, k)
                    if remember:
                        self._modes.put(key, mode)
                if len(self.starts) == 1:
                    modes.append(mode)
                else:
                    modes.extend(self._per_segment(mode, rows))
        return modes

    def columns_but(self, i: int, nats: list[FloatArray], rows: slice) -> list[FloatArray]:
        """Every column of :meth:`design` at ``rows`` that path ``i``'s dynamics leave
        alone: the biases, the initial rates, the other paths' responses and modes."""
        bias, ramp = self._fixed(rows)
        cols = [*bias, *ramp]
        for j, nat in enumerate(nats):
            if j != i:
                response, modes = self._columns(j, nat, rows)
                cols += [*response, *modes]
        return cols

    def _mode(self, p: float, k: FloatArray) -> FloatArray:
        """``p**k``, the free response of a pole ``p`` after ``k`` samples.

        As ``exp(k·ln p)``: the same to rounding, four times faster than power. Values
        below ``e^MODE_FLOOR_LN`` are 0: they weigh nothing beside a column of unit
        scale, and as subnormal numbers (their squares in the Gram matrix among them)
        they made every product with the design several times slower.
        """
        if p <= 0.0:
            out: FloatArray = np.power(p, k)
            return out
        log_p = math.log(p)
        e = k * log_p
        if log_p * self.k_max >= MODE_FLOOR_LN:
            return np.exp(e)
        if len(self.starts) > 1:
            out = np.exp(e)
            out[e < MODE_FLOOR_LN] = 0.0
            return out
        # One segment: k increases along the rows, e decreases, and the values below
        # the floor are the tail; the exponential is taken before it only (a fast mode
        # on a long record is mostly tail).
        head = len(e) - int(np.searchsorted(e[::-1], MODE_FLOOR_LN, side="left"))
        out = np.zeros(len(e))
        out[:head] = np.exp(e[:head])
        return out

    def moves(self, i: int) -> FloatArray:
        """Path ``i``'s MV moves from sample to sample, none across a segment's start."""
        d = np.diff(self.dus[i])
        for a in self.starts[1:]:
            d[a - 1] = 0.0
        return d

    def solve(
        self, nats: list[FloatArray], rows: slice | None = None
    ) -> tuple[FloatArray, FloatArray, list[slice]]:
        """Linear parameters for given dynamics, and the design at ``rows``."""
        rows = self.rows if rows is None else rows
        xs, slices = self.design(nats, rows)
        beta, xs = self._linear(xs, rows, self._owners_if_many(nats, rows))
        return beta, xs, slices

    def _owners_if_many(self, nats: list[FloatArray], rows: slice) -> npt.NDArray[np.int_] | None:
        many = len(self.starts) >= SEGMENTED_GRAM_FROM
        return self._owners(nats, rows) if many else None

    def _linear(
        self, xs: FloatArray, rows: slice, owners: npt.NDArray[np.int_] | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """The linear parameters of design ``xs`` at ``rows``, and the design weighed
        (``owners``: each column's segment, for :meth:`_gram`)."""
        ys = self.y[rows]
        if self.weight is not None:
            xs = xs * self.weight[rows][:, None]  # ys is 0 where the weight is
        # Normal equations with the columns scaled to unit norm are several times faster
        # than an SVD for these thin problems; the SVD takes over when the columns are
        # nearly dependent.
        g = self._gram(xs, rows, owners)
        if g.shape[0] == 3:
            beta3 = scaled_solve_3(g, xs.T @ ys)
            if beta3 is not None:
                return beta3, xs
        elif 4 <= g.shape[0] <= 6:
            beta_m = scaled_solve(g, xs.T @ ys)
            if beta_m is not None:
                return beta_m, xs
        scale = np.sqrt(g.diagonal())
        if not scale.all():
            scale[scale == 0.0] = 1.0
        gram = g / (scale[:, None] * scale)
        if well_conditioned(gram):
            beta_s = gram_solve(gram, (xs.T @ ys) / scale)
        else:
            beta_s, *_ = np.linalg.lstsq(xs / scale, ys, rcond=None)
        beta: FloatArray = beta_s / scale
        return beta, xs

    def _owners(self, nats: list[FloatArray], rows: slice) -> npt.NDArray[np.int_]:
        """The segment each column of :meth:`design` belongs to (``-1``: shared): the
        biases, each path's free responses and the initial rates are one column per
        segment, in segment order (:meth:`_per_segment`), the responses shared."""
        n = len(self.starts)
        each = np.arange(n)
        parts = [self._columns(i, nat, rows) for i, nat in enumerate(nats)]
        owners = [each, np.full(sum(len(r) for r, _ in parts), -1)]
        owners += [np.tile(each, len(modes) // n) for _, modes in parts]
        if self.has_ramp:
            owners.append(each)
        return np.concatenate(owners)

    def _gram(self, xs: FloatArray, rows: slice, owners: npt.NDArray[np.int_] | None) -> FloatArray:
        """``xs.T @ xs``, segment by segment when there are many: a segment's own
        columns (its bias, initial state and rate) are zero on every other segment's
        rows, so its rows meet only the shared columns (the paths' responses) and its
        own. Dense, the product grows with the square of the segments' count (20
        segments: 60-80 columns); by segment, with their sum. The same matrix to
        rounding.

        Parameters
        ----------
        xs
            The design at ``rows`` (weighed).
        rows
            Its rows.
        owners
            Each column's segment, ``-1`` for a shared one (:meth:`_owners`); ``None``:
            the dense product.
        """
        if owners is None or len(self.starts) < SEGMENTED_GRAM_FROM:
            g: FloatArray = xs.T @ xs
            return g
        seg = self.segment[rows]
        bounds = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        shared = np.flatnonzero(owners < 0)
        g = np.zeros((xs.shape[1], xs.shape[1]))
        for a, b in zip(bounds, (*bounds[1:], len(seg)), strict=True):
            cols = np.concatenate([shared, np.flatnonzero(owners == seg[a])])
            block = xs[a:b][:, cols]
            g[np.ix_(cols, cols)] += block.T @ block
        return g

    def _reused_design(self, nats: list[FloatArray], rows: slice) -> FloatArray:
        """:meth:`design`'s matrix, in a buffer kept from the last call: only the columns
        of the paths whose dynamics changed are written again (a scan or a finite
        difference moves one path at a time, and rebuilding all the columns was a
        seventh of a solve on 5,000 rows). The buffer never leaves this class: a caller
        that keeps a design gets :meth:`design`'s own.
        """
        if len(nats) == 1:
            return self._reused_one(self._columns(0, nats[0], rows), rows)
        parts = [self._columns(i, nat, rows) for i, nat in enumerate(nats)]
        counts = [(len(response), len(modes)) for response, modes in parts]
        key = (rows.start, rows.stop, rows.step)
        buf = self._buffer
        if buf is None or buf.rows != key or buf.counts != counts:
            x, _ = self._assemble(parts, rows)
            self._buffer = _Buffer(key, counts, parts, x)
            return x
        n_bias = len(self._fixed(rows)[0])
        first_mode = n_bias + sum(r for r, _ in counts)
        at_response, at_mode = n_bias, first_mode
        for part, old, (n_r, n_m) in zip(parts, buf.parts, counts, strict=True):
            if part is not old:
                response, modes = part
                for j, col in enumerate(response):
                    buf.x[:, at_response + j] = col
                for j, col in enumerate(modes):
                    buf.x[:, at_mode + j] = col
            at_response += n_r
            at_mode += n_m
        buf.parts = parts
        return buf.x

    def _reused_one(
        self, part: tuple[list[FloatArray], list[FloatArray]], rows: slice
    ) -> FloatArray:
        """:meth:`_reused_design` of a single path: its columns written into the buffer,
        the bias (and initial-rate) columns left in place (fewer steps than building the
        matrix anew, which was a tenth of a solve on a short record)."""
        response, modes = part
        key = (rows.start, rows.stop, rows.step)
        buf = self._buffer
        if buf is not None and buf.rows == key and buf.counts[0] == (len(response), len(modes)):
            if part is not buf.parts[0]:
                x = buf.x
                at = len(self._fixed(rows)[0])
                for col in response:
                    x[:, at] = col
                    at += 1
                for col in modes:
                    x[:, at] = col
                    at += 1
                buf.parts = [part]
            return buf.x
        x, _ = self._assemble([part], rows)
        self._buffer = _Buffer(key, [(len(response), len(modes))], [part], x)
        return x

    def residual(self, nats: list[FloatArray], rows: slice | None = None) -> FloatArray:
        rows = self.rows if rows is None else rows
        x = self._reused_design(nats, rows)
        beta, x = self._linear(x, rows, self._owners_if_many(nats, rows))
        r: FloatArray = x @ beta
        return np.subtract(self.y[rows], r, out=r)  # y − Xβ, in place

    def residual_q(self, q: FloatArray, rows: slice | None = None) -> FloatArray:
        nats = [s.natural(qi) for s, qi in zip(self.structs, self.split(q), strict=True)]
        return self.residual(nats, rows)

    def sse(self, nats: list[FloatArray], rows: slice | None = None) -> float:
        r = self.residual(nats, rows)
        return float(r @ r)

    def counted(self, rows: slice | None = None) -> npt.NDArray[np.bool_]:
        """Which of ``rows`` the fit weighs."""
        rows = self.rows if rows is None else rows
        if self.weight is None:
            return np.ones(len(self.y[rows]), dtype=bool)
        out: npt.NDArray[np.bool_] = self.weight[rows] > 0.0
        return out

    @property
    def scan_rows(self) -> slice:
        """Every m-th fitted sample, at most about 5,000: enough to locate minima."""
        start = self.rows.start or 0
        return slice(start, None, max(1, (self.n - start) // 5000))
