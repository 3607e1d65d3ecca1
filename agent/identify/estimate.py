"""Output-error identification of FOPDT, second-order and integrating models.

The fit, for one PV against one or more MVs (MISO: each path its own model, fitted
jointly; recorded DVs are paths like any other):

1. **Initial guess** from an ARX regression scanned over whole-sample delays (King eq.
   2.19), per path. ARX alone is biased by output noise: it is only the start.
2. **Output-error nonlinear least squares** (``scipy.optimize.least_squares``) on the
   exact sampled model (:mod:`agent.lti`), continuous in the deadtime. The problem is
   separable: gains, bias, the initial state (so a test that did not start at steady
   state still fits, provided the MVs were constant for one deadtime before the record
   starts, or ``burn_in_s`` leaves that part out) and, for integrating paths, the
   initial ramp (the balance point, King eq. 2.52-2.58) are solved by linear least
   squares inside every residual; only the dynamics are searched (variable projection).
3. **Deadtime scan**: the profile of the fit over the whole deadtime range, to catch a
   better minimum the gradient missed and to report a near-equal competitor (King Fig.
   2.12: regular steps fit Kp = +1, θ = 3 min and Kp = −1, θ = 33 min almost equally).
4. **How sure**: covariance from the Jacobian, corrected for autocorrelated residuals
   (:func:`agent.identify.quality.hac_covariance`); 95 % intervals; a profile interval for
   each deadtime; metrics; validation on the last quarter when the record allows; a grade.

Closed-loop data fit the same way: the model is PV against the controller output (OP),
never PV against SP.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import optimize, special

from agent.errors import IdentificationError
from agent.identify.band import dynamics_width
from agent.identify.models import ModelType, ProcessModel
from agent.identify.quality import grade, hac_covariance, metrics, residual_acf
from agent.identify.results import FitResult, FitWarning, PathResult, StructureChoice
from agent.identify.structures import Structure, structure

__all__ = ["FitOptions", "IdentificationError", "fit"]

FloatArray = npt.NDArray[np.float64]
ModelChoice = Literal["auto", "fopdt", "sopdt", "integrating"]

_CHI2_95 = 3.841458820694124  # chi-square, one degree of freedom, 95 %


# Largest magnitude of a record value, in engineering units. No instrument reads beyond
# it, and it stays far below where the fit's sums of squares and the trust-region steps
# overflow (from about 1e40 on a few hundred samples): a value beyond it is a unit or
# export error, and the fit would only turn it into an overflow.
MAX_MAGNITUDE = 1e15
_THETA_CAP_S = 7200.0  # deadtimes beyond two hours are not a step test's business
_TAU_CAP_S = 86400.0


def _check_magnitude(what: str, record: FloatArray) -> None:
    """Refuse a finite record holding a value beyond :data:`MAX_MAGNITUDE`."""
    k = int(np.argmax(np.abs(record)))
    if abs(record[k]) > MAX_MAGNITUDE:
        raise IdentificationError(
            f"{what} sample {k} is {record[k]:g}, beyond ±{MAX_MAGNITUDE:g}: not a value in "
            "engineering units (a unit or export error?), and the fit would overflow"
        )


def _limits(opts: FitOptions, duration: float) -> tuple[float, float]:
    """Largest deadtime and lag searched, s."""
    theta = opts.theta_max_s if opts.theta_max_s is not None else min(0.5 * duration, _THETA_CAP_S)
    tau = opts.tau_max_s if opts.tau_max_s is not None else min(2.0 * duration, _TAU_CAP_S)
    return theta, tau


@dataclass(frozen=True)
class FitOptions:
    """Settings of a fit; the defaults suit a step test.

    Attributes
    ----------
    theta_max_s
        Largest deadtime searched, s; default half the record, at most two hours.
    tau_max_s
        Largest lag searched, s; default twice the record, at most a day.
    scan_points
        Points of the deadtime scan over ``[0, theta_max_s]``.
    ambiguity_tolerance
        A competing deadtime whose fit is within this fraction of the best is reported.
    validation_fraction
        Share of the record held back to validate a separate fit.
    min_validation_samples
        Fewest samples held back for validation; shorter records are not validated.
    burn_in_s
        Time at the start of the record left out of the fit (the model still runs from
        the first sample). Set it to at least one deadtime when the MVs were moving just
        before the record starts (moves still in flight are not part of a state).
    """

    theta_max_s: float | None = None
    tau_max_s: float | None = None
    scan_points: int = 40
    ambiguity_tolerance: float = 0.10
    validation_fraction: float = 0.25
    min_validation_samples: int = 100
    burn_in_s: float = 0.0


def _trace_det(gram: FloatArray) -> tuple[float, float]:
    """Trace and determinant of a symmetric matrix of at most three rows, in closed form
    (each entry at most 1 in magnitude: the determinant's rounding is below 1e-14)."""
    g = gram.tolist()
    if len(g) == 1:
        return g[0][0], g[0][0]
    if len(g) == 2:
        (a, b), (_, d) = g
        return a + d, a * d - b * b
    (a, b, c), (_, e, f), (_, _, i) = g
    return a + e + i, a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)


# --------------------------------------------------------------------------- problem
@dataclass(frozen=True)
class _Layout:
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


_WHOLE = _Layout()


class _Buffer:
    """The design a :class:`_Separable` solved last: its rows, each path's column counts
    and columns (``(response, modes)``, as :meth:`_Separable._columns` returned them),
    and the matrix, C-ordered as :meth:`_Separable.design` builds it."""

    def __init__(
        self,
        rows: tuple[int | None, int | None, int | None],
        counts: list[tuple[int, int]],
        parts: list[tuple[list[FloatArray], list[FloatArray]]],
        x: FloatArray,
    ) -> None:
        self.rows, self.counts, self.parts, self.x = rows, counts, parts, x


# numpy.linalg.solve's and lstsq's own gufuncs (float64). solve and lstsq check, convert
# and set an error state around them: three quarters of a solve of a scaled Gram matrix of
# three columns, which a scan makes some 400 times, and a third of one of the ARX start's
# hundred regressions. Only matrices found well conditioned reach solve's
# (:func:`_well_conditioned`), so it meets no singular one, where solve would raise;
# lstsq's runs in lstsq's error state (:func:`_lstsq_errors`). They are private to NumPy,
# so each is looked up once, with solve or lstsq as the fallback (NumPy 1 has no single
# lstsq gufunc); test_the_fit_solves_as_numpy_linalg_does holds them equal.
_solve1: Callable[..., FloatArray] | None = None
_lstsq_m: Callable[..., tuple[FloatArray, ...]] | None = None
try:
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - a NumPy that moved it
    pass
else:
    _solve1 = getattr(_umath_linalg, "solve1", None)
    _lstsq_m = getattr(_umath_linalg, "lstsq", None)


def _probed(
    solve1: Callable[..., FloatArray] | None, lstsq_m: Callable[..., tuple[FloatArray, ...]] | None
) -> tuple[Callable[..., FloatArray] | None, Callable[..., tuple[FloatArray, ...]] | None]:
    """Each private gufunc, kept only when it gives on a probe what its public function
    gives: a NumPy that changed what one takes or returns gets solve or lstsq."""
    x = np.array([[2.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 4.0], [1.0, 0.0, 1.0]])
    y = np.array([1.0, -2.0, 0.5, 3.0])
    gram, rhs = x.T @ x, x.T @ y
    try:
        same = solve1 is not None and np.array_equal(
            solve1(gram, rhs, signature="dd->d"), np.linalg.solve(gram, rhs)
        )
    except Exception:  # any failure of a private function means: not the one we know
        same = False
    if not same:
        solve1 = None
    try:
        if lstsq_m is not None:
            with _lstsq_errors():
                got = lstsq_m(x, y[:, None], _EPS * 4, signature="ddd->ddid")[0][:, 0]
            same = np.array_equal(got, np.linalg.lstsq(x, y, rcond=None)[0])
    except Exception:  # any failure of a private function means: not the one we know
        same = False
    return solve1, (lstsq_m if same else None)


def _solve(gram: FloatArray, rhs: FloatArray) -> npt.NDArray[np.floating]:
    """``numpy.linalg.solve(gram, rhs)`` of a well-conditioned float64 matrix."""
    if _solve1 is None:  # a NumPy that moved it
        return np.linalg.solve(gram, rhs)
    return _solve1(gram, rhs, signature="dd->d")


def _svd_failed(err: str, flag: int) -> None:
    raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")


def _lstsq_errors() -> np.errstate:
    """numpy.linalg.lstsq's error state, for :func:`_lstsq`: an SVD that does not
    converge raises ``LinAlgError`` (entered once around many calls)."""
    return np.errstate(
        call=_svd_failed, invalid="call", over="ignore", divide="ignore", under="ignore"
    )


_EPS = float(np.finfo(np.float64).eps)
_solve1, _lstsq_m = _probed(_solve1, _lstsq_m)


def _lstsq(x: FloatArray, y: FloatArray) -> FloatArray:
    """``numpy.linalg.lstsq(x, y, rcond=None)[0]`` for a float64 matrix ``x`` and vector
    ``y``, inside :func:`_lstsq_errors`."""
    if _lstsq_m is None:  # NumPy 1, or one that moved it
        return np.asarray(np.linalg.lstsq(x, y, rcond=None)[0], dtype=np.float64)
    rcond = _EPS * max(x.shape)
    got = _lstsq_m(x, y[:, None], rcond, signature="ddd->ddid")[0]
    return got[:, 0]


#: ln of the smallest free-response value the design keeps (``e^-345 ≈ 1e-150``): the
#: square of anything smaller can be subnormal.
MODE_FLOOR_LN = -345.0
#: Largest condition number of the scaled Gram matrix solved by the normal equations.
_MAX_COND = 1e10


def _well_conditioned(gram: FloatArray) -> bool:
    """Whether the scaled Gram matrix's condition number (2-norm) is below
    :data:`_MAX_COND`: ``numpy.linalg.cond`` without its wrapper's cost (a solve in a
    scan is a few tens of microseconds, and the wrapper was a fifth of it).

    A Gram matrix of at most three columns scaled to unit norm is first tried against a
    bound that needs no decomposition: its eigenvalues are positive and sum to its trace
    ``t``, so the largest is at most ``t`` and the smallest at least ``det/t^(m-1)``, and
    the condition number is at most ``t^m/det``. Where that bound is below a tenth of
    :data:`_MAX_COND` (with room for the determinant's rounding), the SVD would find the
    same answer; elsewhere it decides.
    """
    m = gram.shape[0]
    if m <= 3:
        trace, det = _trace_det(gram)
        if (det - 1e-12) * (0.1 * _MAX_COND) > trace**m:
            return True
    sv = np.linalg.svd(gram, compute_uv=False)
    low = float(sv[-1])
    return low > 0.0 and float(sv[0]) / low < _MAX_COND


def _scaled_solve_3(g: FloatArray, xty: FloatArray) -> FloatArray | None:
    """:meth:`_Separable._linear`'s solve of a Gram matrix ``g`` of three columns (a
    single first-order path's bias, response and free response), when the bound of
    :func:`_well_conditioned` finds it well conditioned; ``None`` when the bound does not
    decide.

    The same operations on the same values as the general code: the scale, the scaled
    matrix's entries ``g_ij/(s_i s_j)``, its trace and determinant on Python floats
    (``g`` is symmetric to the bit), and NumPy's solve. A third cheaper than NumPy's
    elementwise steps on a 3 × 3 matrix: the deadtime scan of a short record solves
    some 400 of them.
    """
    (a, b, c), (_, e, f), (_, _, i) = g.tolist()
    s0, s1, s2 = math.sqrt(a) or 1.0, math.sqrt(e) or 1.0, math.sqrt(i) or 1.0
    a, e, i = a / (s0 * s0), e / (s1 * s1), i / (s2 * s2)
    b, c, f = b / (s0 * s1), c / (s0 * s2), f / (s1 * s2)
    trace = a + e + i
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    if not (det - 1e-12) * (0.1 * _MAX_COND) > trace**3:
        return None
    scale = np.array([s0, s1, s2])
    gram = np.array([[a, b, c], [b, e, f], [c, f, i]])
    beta: FloatArray = _solve(gram, xty / scale) / scale
    return beta


class _Separable:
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
        layout: _Layout = _WHOLE,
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
        if len(self.spans) == 1:
            full = s.columns(nat, self.dus[i], self.ts)
        else:
            pieces = [s.columns(nat, self.dus[i][a:b], self.ts) for a, b in self.spans]
            full = [np.concatenate(c) for c in zip(*pieces, strict=True)]
        every_row = (rows.start or 0) == 0 and rows.stop is None and (rows.step or 1) == 1
        response = full if every_row else [col[rows] for col in full]
        k = self.k if every_row else self.k[rows]
        modes: list[FloatArray] = []
        for p in s.modes(nat, self.ts):
            if p < 1.0 - 1e-9:
                if len(self.starts) == 1:
                    modes.append(self._mode(p, k))
                else:
                    modes.extend(self._per_segment(self._mode(p, k), rows))
        part = (response, modes)
        self._cache[i] = (key, part)
        return part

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
        beta, xs = self._linear(xs, rows)
        return beta, xs, slices

    def _linear(self, xs: FloatArray, rows: slice) -> tuple[FloatArray, FloatArray]:
        """The linear parameters of design ``xs`` at ``rows``, and the design weighed."""
        ys = self.y[rows]
        if self.weight is not None:
            xs = xs * self.weight[rows][:, None]  # ys is 0 where the weight is
        # Normal equations with the columns scaled to unit norm are several times faster
        # than an SVD for these thin problems; the SVD takes over when the columns are
        # nearly dependent.
        g = xs.T @ xs
        if g.shape[0] == 3:
            beta3 = _scaled_solve_3(g, xs.T @ ys)
            if beta3 is not None:
                return beta3, xs
        scale = np.sqrt(g.diagonal())
        if not scale.all():
            scale[scale == 0.0] = 1.0
        gram = g / (scale[:, None] * scale)
        if _well_conditioned(gram):
            beta_s = _solve(gram, (xs.T @ ys) / scale)
        else:
            beta_s, *_ = np.linalg.lstsq(xs / scale, ys, rcond=None)
        beta: FloatArray = beta_s / scale
        return beta, xs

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
        beta, x = self._linear(self._reused_design(nats, rows), rows)
        r: FloatArray = self.y[rows] - x @ beta
        return r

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


# --------------------------------------------------------------------------- initial
def _arx_init(
    target: FloatArray,
    dus: list[FloatArray],
    i: int,
    delays: list[int],
    ts: float,
    d_max: int,
    layout: _Layout = _WHOLE,
) -> tuple[float, float, int]:
    """Delay, lag and whole delay of path ``i`` from ARX regressions (King eq. 2.19).

    ``target[k+1] = a·target[k] + Σ_j (b1_j du_j[k-d_j] + b2_j du_j[k-d_j-1]) + c``,
    scanning ``d_i`` over whole samples with the other paths' delays held; with several
    segments, ``c`` is each segment's and no equation reaches across a segment's start.
    """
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
            seg = segment[rows]
            cols.extend((seg == j).astype(float) for j in np.unique(seg))
            nxt = target[rows + 1]
            x = np.column_stack(cols)
        coef = _lstsq(x, nxt)
        e = nxt - x @ coef
        return float(e @ e) / len(nxt), np.asarray(coef, dtype=float)

    def scan(candidates: range) -> None:
        nonlocal best
        for d in candidates:
            got = regress(d)
            if got is not None and (best is None or got[0] < best[0]):
                best = (got[0], d, got[1])

    # lstsq's error state for the whole scan (the regressions' residuals, of values below
    # MAX_MAGNITUDE, neither overflow nor meet an invalid operation in it).
    with _lstsq_errors():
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


def _initial(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    theta_max: float,
    layout: _Layout = _WHOLE,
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


# --------------------------------------------------------------------------- search
def _bounds(prob: _Separable, theta_max: float, tau_max: float) -> tuple[list[float], list[float]]:
    lo: list[float] = []
    hi: list[float] = []
    for s in prob.structs:
        a, b = s.bounds(prob.ts, theta_max, tau_max)
        lo += a
        hi += b
    return lo, hi


def _clip(q: FloatArray, lo: list[float], hi: list[float]) -> FloatArray:
    span = np.array(hi) - np.array(lo)
    return np.clip(q, np.array(lo) + 1e-9 * span, np.array(hi) - 1e-9 * span)


def _nls(
    prob: _Separable,
    nats: list[FloatArray],
    lo: list[float],
    hi: list[float],
    rows: slice | None = None,
) -> list[FloatArray]:
    q0 = np.concatenate([s.internal(n) for s, n in zip(prob.structs, nats, strict=True)])
    sol = optimize.least_squares(
        prob.residual_q,
        _clip(q0, lo, hi),
        bounds=(lo, hi),
        method="trf",
        ftol=1e-13,
        xtol=1e-13,
        gtol=1e-13,
        max_nfev=400,
        kwargs={"rows": rows},
    )
    return [s.natural(qi) for s, qi in zip(prob.structs, prob.split(sol.x), strict=True)]


def _profile_point(
    prob: _Separable,
    nats: list[FloatArray],
    i: int,
    theta: float,
    tau_max: float,
    window: float | None = None,
    rows: slice | None = None,
    xatol: float = 0.02,
) -> tuple[float, list[FloatArray]]:
    """Best fit with path ``i``'s deadtime held at ``theta`` (its lag re-optimised).

    ``window`` limits the lag search to ``τ·e^{±window}`` around the starting lag (a warm
    start when stepping along a profile); ``xatol`` is the search's tolerance on ln τ.
    """
    s = prob.structs[i]
    trial = [n.copy() for n in nats]
    lo_tau, hi_tau = math.log(prob.ts / 50.0), math.log(tau_max)
    if window is not None:
        centre = math.log(float(nats[i][1]))
        lo_tau, hi_tau = max(lo_tau, centre - window), min(hi_tau, centre + window)

    # The dynamics of each lag tried, to return the best without solving it again (a
    # second lag's ratio to the first is carried from the lag tried last: it is solved
    # again).
    tried: dict[float, tuple[float, FloatArray]] = {}

    second = s.kind == "sopdt"

    def sse_at(log_tau: float) -> float:
        if second:
            nat = trial[i].copy()
            ratio = nat[2] / nat[1]
            nat[0], nat[1] = theta, math.exp(log_tau)
            nat[2] = nat[1] * ratio
        else:  # a new array at every lag tried
            nat = np.array([theta, math.exp(log_tau)])
        trial[i] = nat
        value = prob.sse(trial, rows)
        if not second:
            tried[log_tau] = (value, nat)
        return value

    best = _bounded_minimum(sse_at, lo_tau, hi_tau, xatol)
    if best in tried:
        sse, trial[i] = tried[best]
    else:
        sse = sse_at(best)
    return sse, [n.copy() for n in trial]


def _sign(v: float) -> float:
    """``numpy.sign`` of a float: -1, 0, 1, or NaN."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return v  # 0 (of either sign) or NaN


def _bounded_minimum(
    func: Callable[[float], float], x1: float, x2: float, xatol: float, maxfun: int = 500
) -> float:
    """Where ``func`` is least on ``[x1, x2]``: Brent's bounded search, step for step
    ``scipy.optimize.minimize_scalar(method="bounded")`` (SciPy's ``fminbound``), on
    Python floats.

    The same points are tried in the same order and the same one is returned; only the
    cost of each step differs (NumPy scalars and the result object cost a fifth of a
    deadtime scan's time on a short record, where each point tries about eight lags).

    Parameters
    ----------
    func
        The function, of one float.
    x1, x2
        The bounds, ``x1 ≤ x2``, finite.
    xatol
        Absolute tolerance on the minimum's location.
    maxfun
        Most calls of ``func``.

    Returns
    -------
    float
        The best point tried.
    """
    if not (math.isfinite(x1) and math.isfinite(x2)):
        raise ValueError("Optimization bounds must be finite scalars.")
    if x1 > x2:
        raise ValueError("The lower bound exceeds the upper bound.")
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = x1, x2
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    fx = func(xf)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # try a parabola through the three best points
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (_sign(xm - xf) + float(xm - xf == 0.0))
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (b - xf)
            rat = golden_mean * e
        size = abs(rat)
        reach = math.nan if math.isnan(size) or math.isnan(tol1) else max(size, tol1)
        x = xf + (_sign(rat) + float(rat == 0.0)) * reach
        fu = func(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if (fu <= fnfc) or (nfc == xf):
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:  # noqa: SIM109  # SciPy's ==, not in
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxfun:
            break
    return xf


#: The deadtime scan's tolerance on ln τ at each point: the scan only locates minima (each
#: is then refined by the full fit), so a lag within 6 % is enough there; the profile
#: interval keeps the default 2 %.
SCAN_XATOL = 0.06


@dataclass(frozen=True)
class _Scan:
    """A deadtime profile on the scan rows; ``reference`` is the fit's SSE on them."""

    thetas: FloatArray
    sse: FloatArray
    nats: list[list[FloatArray]]
    reference: float


def _scan(
    prob: _Separable, nats: list[FloatArray], i: int, theta_max: float, tau_max: float, points: int
) -> _Scan:
    # At least `points` points, and no coarser than half the fitted lag (up to 100
    # points, 60 for each path of a MISO fit): a minimum narrower than the grid is a
    # minimum the scan cannot see.
    lag = float(nats[i][1])
    cap = 100 if len(nats) == 1 else 60
    step = max(prob.ts, min(theta_max / max(points - 1, 1), lag / 2.0), theta_max / (cap - 1))
    thetas = np.arange(0.0, theta_max + 1e-9, step)
    # Walk out from the fitted deadtime both ways, each point warm-started from its
    # neighbour with a narrow lag window (a profile is smooth between its minima).
    rows = prob.scan_rows
    start = int(np.argmin(np.abs(thetas - float(nats[i][0]))))
    results: dict[int, tuple[float, list[FloatArray]]] = {}
    results[start] = _profile_point(prob, nats, i, float(thetas[start]), tau_max, rows=rows)
    for direction in (-1, 1):
        j, prev = start + direction, results[start][1]
        while 0 <= j < len(thetas):
            results[j] = _profile_point(
                prob, prev, i, float(thetas[j]), tau_max, window=1.5, rows=rows, xatol=SCAN_XATOL
            )
            prev = results[j][1]
            j += direction
    order = range(len(thetas))
    return _Scan(
        thetas,
        np.array([results[j][0] for j in order]),
        [results[j][1] for j in order],
        prob.sse(nats, rows),
    )


def _local_minima(values: FloatArray) -> list[int]:
    out = []
    for j in range(len(values)):
        left = values[j - 1] if j > 0 else math.inf
        right = values[j + 1] if j + 1 < len(values) else math.inf
        if values[j] <= left and values[j] <= right:
            out.append(j)
    return out


# --------------------------------------------------------------------------- figures
def _jacobian(prob: _Separable, nats: list[FloatArray], beta: FloatArray) -> FloatArray:
    """Model output's derivative w.r.t. every parameter: natural dynamics, then linear."""
    rows = prob.rows
    x, _ = prob.design(nats, rows)
    cols = []
    for i, nat in enumerate(nats):
        for j in range(len(nat)):
            h = 1e-5 * max(abs(float(nat[j])), prob.ts)
            up = [n.copy() for n in nats]
            dn = [n.copy() for n in nats]
            up[i][j] += h
            dn[i][j] = max(dn[i][j] - h, 0.0) if j == 0 else dn[i][j] - h
            xu, _ = prob.design(up, rows)
            xd, _ = prob.design(dn, rows)
            cols.append((xu @ beta - xd @ beta) / (up[i][j] - dn[i][j]))
    return np.column_stack([*cols, x]) if cols else x


def _profile_ci(
    prob: _Separable,
    nats: list[FloatArray],
    i: int,
    sse_min: float,
    threshold: float,
    se: float,
    theta_max: float,
    tau_max: float,
) -> tuple[float, float]:
    """Where the deadtime profile rises ``threshold`` above its minimum.

    Each side is probed at 2 and, if needed, 4 standard errors, and the crossing taken
    from a quadratic through the minimum (the profile's shape near it), so an interval
    costs a handful of profile points.
    """
    theta_hat = float(nats[i][0])
    base = 2.0 * se if math.isfinite(se) and se > 0 else prob.ts
    base = max(base, prob.ts / 20.0)
    ends: list[float] = []
    for direction in (-1.0, 1.0):
        end = theta_hat + direction * 2.0 * base
        for mult in (1.0, 2.0):
            t = min(max(theta_hat + direction * mult * base, 0.0), theta_max)
            if t == theta_hat:
                end = t
                break
            sse, _ = _profile_point(prob, nats, i, t, tau_max, window=1.0)
            rise = sse - sse_min
            if rise >= threshold or mult == 2.0:
                reach = abs(t - theta_hat) * math.sqrt(threshold / rise) if rise > 0 else math.inf
                end = theta_hat + direction * min(reach, 10.0 * base)
                break
        ends.append(min(max(end, 0.0), theta_max))
    return ends[0], ends[1]


@dataclass(frozen=True)
class _GainProfile:
    """How far a path's gain and slowest lag can go and still fit (profile over the lag).

    ``gain`` and ``lag_s`` are ``(low, high)``; a side is infinite when the longest lag
    searched still fits as well (``open_ended``: the record is too short for the steady
    state, and a slower process with a larger gain cannot be told from the one fitted).
    ``slope`` is the gain over the lag there, PV units per s per MV unit: what such a
    record does determine; ``gain_at_longest`` the gain fitted with that lag.
    """

    gain: tuple[float, float]
    lag_s: tuple[float, float]
    open_ended: bool
    slope: float
    gain_at_longest: float


def _gain_profile(
    prob: _Separable,
    nats: list[FloatArray],
    i: int,
    sse_min: float,
    threshold: float,
    se_log_tau: float,
    tau_max: float,
    lo: list[float],
    hi: list[float],
) -> _GainProfile:
    """Profile of path ``i``'s slowest lag: held at values further and further from the
    fit (the path's other dynamics re-fitted), until the fit is worse by
    ``threshold``; the gains met on the way bound the gain.

    The Wald interval of the gain holds only where the fit's curvature describes it. A
    record shorter than the process's settling time leaves a slower lag with a larger
    gain almost as good (the start of a slow response is a ramp): the profile shows it,
    and reaching the longest lag searched leaves that side of the gain open.

    Probes are 2 and 4 standard errors of ln τ from the fit, then doubling; a good fit
    crosses the threshold at the first or second probe on each side.
    """
    q_hat = np.concatenate([st.internal(n) for st, n in zip(prob.structs, nats, strict=True)])
    first = sum(prob.sizes[:i])
    j = first + 1  # path i's ln τ (its slowest lag)
    # Path i's own other dynamics re-fitted; the other paths' held (their gains and the
    # initial state are re-solved at every point): with MVs moved independently the
    # paths barely trade, and a MISO profile stays a one- or two-parameter search.
    free = np.array([m for m in range(first, first + prob.sizes[i]) if m != j], dtype=int)
    lo_a, hi_a = np.array(lo), np.array(hi)

    def gain_of(q: FloatArray) -> tuple[float, float]:
        pnats = [st.natural(qi) for st, qi in zip(prob.structs, prob.split(q), strict=True)]
        beta, _, slices = prob.solve(pnats)
        return float(beta[slices[i].start]), float(pnats[i][1])

    def point(log_tau: float, q0: FloatArray) -> tuple[float, FloatArray]:
        q = q0.copy()
        q[j] = log_tau
        if free.size == 0:
            r = prob.residual_q(q)
            return float(r @ r), q

        def resid(qf: FloatArray) -> FloatArray:
            q[free] = qf
            return prob.residual_q(q)

        span = hi_a[free] - lo_a[free]
        start = np.clip(q0[free], lo_a[free] + 1e-9 * span, hi_a[free] - 1e-9 * span)
        sol = optimize.least_squares(
            resid, start, bounds=(lo_a[free], hi_a[free]), method="trf", max_nfev=60
        )
        q[free] = sol.x
        r = prob.residual_q(q)
        return float(r @ r), q

    k_hat, tau_hat = gain_of(q_hat)
    step = 2.0 * se_log_tau if math.isfinite(se_log_tau) and se_log_tau > 0 else 0.5
    step = min(max(step, 0.02), 2.0)
    gains, logs = [k_hat], [float(q_hat[j])]
    open_ended, slope, top_gain = False, k_hat / tau_hat, k_hat
    for direction in (1.0, -1.0):
        limit = hi[j] if direction > 0 else lo[j]
        q, prev_rise, prev_gain, prev_log = q_hat, 0.0, k_hat, float(q_hat[j])
        d = step
        while True:
            log_tau = float(q_hat[j]) + direction * d
            at_limit = (log_tau >= limit) if direction > 0 else (log_tau <= limit)
            if at_limit:
                log_tau = limit
            sse, q = point(log_tau, q)
            rise = sse - sse_min
            gain, tau = gain_of(q)
            if rise >= threshold:
                f = (threshold - prev_rise) / (rise - prev_rise) if rise > prev_rise else 0.0
                gains.append(prev_gain + f * (gain - prev_gain))
                logs.append(prev_log + f * (log_tau - prev_log))
                break
            gains.append(gain)
            logs.append(log_tau)
            if at_limit:
                if direction > 0:
                    open_ended, slope, top_gain = True, gain / tau, gain
                break
            prev_rise, prev_gain, prev_log = max(rise, 0.0), gain, log_tau
            d *= 2.0
    g_lo, g_hi = min(gains), max(gains)
    t_lo, t_hi = math.exp(min(logs)), math.exp(max(logs))
    if open_ended:
        # A slower process with the same initial slope has a proportionally larger gain:
        # the open side is the gain's own sign.
        t_hi = math.inf
        g_lo, g_hi = (g_lo, math.inf) if top_gain > 0 else (-math.inf, g_hi)
    return _GainProfile((g_lo, g_hi), (t_lo, t_hi), open_ended, slope, top_gain)


def _fit_structures(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    scan: bool,
    layout: _Layout = _WHOLE,
    start: list[FloatArray] | None = None,
) -> tuple[_Separable, list[FloatArray], float, list[_Scan | None]]:
    # A deadtime or lag is identified within a segment: the longest one bounds them.
    starts = layout.starts
    longest = max(b - a for a, b in zip(starts, (*starts[1:], len(y)), strict=True))
    theta_max, tau_max = _limits(opts, longest * ts)
    prob = _Separable(y, dus, ts, structs, start=round(opts.burn_in_s / ts), layout=layout)
    lo, hi = _bounds(prob, theta_max, tau_max)
    if start is not None:  # warm: from a fit of (part of) the same record
        nats = _nls(prob, start, lo, hi)
    elif any(s.kind == "sopdt" for s in structs):
        nats = _initial_second_order(y, dus, ts, structs, opts, prob, lo, hi)
    elif len(structs) > 1:
        # Single-path fits first (good when the MVs move independently); when that
        # leaves structure in the residuals, the joint ARX start too, the better kept.
        nats = _nls(prob, _backfit(y, dus, ts, structs, opts, layout), lo, hi)
        acf = residual_acf(prob.residual(nats), 10)
        if np.max(np.abs(acf)) > 3.0 / math.sqrt(prob.n):
            other = _nls(prob, _initial(y, dus, ts, structs, theta_max, layout), lo, hi)
            nats = min((nats, other), key=prob.sse)
    else:
        nats = _nls(prob, _initial(y, dus, ts, structs, theta_max, layout), lo, hi)
    sse = prob.sse(nats)
    scans: list[_Scan | None] = [None] * len(structs)
    if scan:
        for i in range(len(structs)):
            sc = _scan(prob, nats, i, theta_max, tau_max, opts.scan_points)
            # Refine from the three lowest minima of the profile: a grid point beside a
            # narrow minimum can look worse than the fit the gradient found.
            # Minima more than 1.5 times worse than the fit are not worth the refinement.
            minima = sorted(_local_minima(sc.sse), key=lambda j: sc.sse[j])[:3]
            minima = [j for j in minima if sc.sse[j] < 1.5 * sc.reference]
            improved = False
            for j in minima:
                if abs(float(sc.thetas[j]) - float(nats[i][0])) <= sc.thetas[1] - sc.thetas[0]:
                    continue
                better = _nls(prob, sc.nats[j], lo, hi)
                better_sse = prob.sse(better)
                if better_sse < sse:
                    nats, sse, improved = better, better_sse, True
            # The profile warm-started from a worse fit; walk it again from the best one
            # so the competitors reported are judged against the fit reported.
            scans[i] = (
                _scan(prob, nats, i, theta_max, tau_max, opts.scan_points) if improved else sc
            )
    return prob, nats, sse, scans


def _backfit(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    layout: _Layout,
) -> list[FloatArray]:
    """Start a joint fit from single-path fits, each against what the others leave.

    Two Gauss-Seidel sweeps, integrating paths first: path ``i`` is fitted alone to the
    PV less the other paths' current responses. ARX has one pole for every path and
    starts a joint fit badly; this start brings it to a handful of iterations.
    """
    m = len(dus)
    nats: list[FloatArray | None] = [None] * m
    responses = [np.zeros_like(y) for _ in range(m)]
    # Integrating paths first: their ramps would otherwise be taken for a slow lag.
    order = sorted(range(m), key=lambda i: structs[i].kind != "integrating")
    for _ in range(2):
        for i in order:
            target = y - sum((responses[j] for j in range(m) if j != i), np.zeros_like(y))
            prob, nat, _, _ = _fit_structures(
                target, [dus[i]], ts, [structs[i]], opts, scan=False, layout=layout
            )
            beta, _, slices = prob.solve(nat, slice(None))
            x, _ = prob.design(nat)
            responses[i] = x[:, slices[0]] @ beta[slices[0]]
            nats[i] = nat[0]
    return [n for n in nats if n is not None]


def _initial_second_order(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    prob: _Separable,
    lo: list[float],
    hi: list[float],
) -> list[FloatArray]:
    """Start second-order paths from a first-order fit and a few spread-out guesses.

    An inverse response or a second lag shows in a first-order fit as extra deadtime, and
    a lead (overshoot) as a short lag, so the starts take fractions of that deadtime,
    multiples of that lag and several lag ratios; the best three by residual are refined
    and the best refinement kept.
    """
    first = [structure("fopdt") if s.kind == "sopdt" else s for s in structs]
    _, base, _, _ = _fit_structures(y, dus, ts, first, opts, scan=False, layout=prob.layout)
    nats = [
        np.array([n[0], n[1], 0.3 * n[1]]) if s.kind == "sopdt" else n
        for s, n in zip(structs, base, strict=True)
    ]
    for i, s in enumerate(structs):
        if s.kind != "sopdt":
            continue
        theta_f, tau_f = float(base[i][0]), float(base[i][1])
        starts = []
        for a in (0.0, 0.5, 0.9):
            for b in (0.6, 1.0, 3.0, 8.0):
                for r in (0.1, 0.3, 0.7):
                    trial = [n.copy() for n in nats]
                    trial[i] = np.array([a * theta_f, b * tau_f, b * r * tau_f])
                    starts.append((prob.sse(trial), trial))
        starts.sort(key=lambda st: st[0])
        refined = [_nls(prob, st[1], lo, hi) for st in starts[:3]]
        nats = min(refined, key=prob.sse)
    return nats


def _aic(sse: float, n: int, p: int, floor: float) -> float:
    return n * math.log(max(sse, floor) / n) + 2.0 * p


def _bic(sse: float, n: int, p: int, floor: float) -> float:
    """Schwarz's criterion: each parameter costs ``ln n`` (AIC's 2 lets a record of a
    thousand samples buy a second lag and a lead for a few hundredths of a percent of
    fit: a structure the process does not have)."""
    return n * math.log(max(sse, floor) / n) + math.log(n) * p


def _n_weighed(y: FloatArray, layout: _Layout) -> int:
    """Samples an information criterion counts: the PVs the fit weighs."""
    return len(y) if layout.counted is None else int(layout.counted.sum())


def _n_params(prob: _Separable, nats: list[FloatArray]) -> int:
    x, _ = prob.design(nats)
    return int(x.shape[1]) + sum(prob.sizes)


_Fitted = tuple[_Separable, list[FloatArray], float, list[_Scan | None]]


def _choose(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    opts: FitOptions,
    layout: _Layout = _WHOLE,
) -> tuple[list[Structure], StructureChoice, _Fitted | None]:
    """Fit the single-path candidates and choose by BIC, preferring the simpler on a tie
    (AIC is reported beside it).

    When another structure would win, the FOPDT candidate is fitted again in full
    (deadtime scan included; returned when it then wins): from the ARX start alone it
    can stop in a poor minimum — on a slow process a 2 h deadtime with a 4 s lag, 500
    BIC worse than the integrating model, where the scanned FOPDT is 19 better than it;
    on the fired heater's two steps and their return, 1,700 BIC worse than a second
    order model with a slow lead-lag pair (lag 2 h, gain undetermined), where the
    scanned FOPDT is 17 better than it and holds the true process.
    """
    n = _n_weighed(y, layout)
    floor = n * (1e-9 * max(float(np.std(y)), 1e-12)) ** 2
    fitted: dict[str, ProcessModel] = {}
    aic: dict[str, float] = {}
    bic: dict[str, float] = {}
    kinds: tuple[ModelType, ...] = ("fopdt", "integrating", "sopdt")

    def candidate(kind: ModelType, scan: bool) -> _Fitted:
        one = _fit_structures(y, dus, ts, [structure(kind)], opts, scan=scan, layout=layout)
        prob, nats, sse, _ = one
        beta, _, slices = prob.solve(nats)
        fitted[kind] = prob.structs[0].model(nats[0], beta[slices[0]])
        n_params = _n_params(prob, nats)
        aic[kind] = _aic(sse, n, n_params, floor)
        bic[kind] = _bic(sse, n, n_params, floor)
        return one

    for kind in kinds:
        candidate(kind, scan=False)

    def choose() -> ModelType:
        # Lowest BIC, but a candidate earlier in (fopdt, integrating, sopdt) within 2 of
        # it wins: a more complex model must earn its parameters.
        best = min(bic.values())
        return next(k for k in kinds if bic[k] - best < 2.0)

    chosen, full = choose(), None
    if chosen != "fopdt":
        full = candidate("fopdt", scan=True)
        chosen = choose()
    model = fitted[chosen]
    others = ", ".join(f"{k} {v:.1f}" for k, v in bic.items() if k != chosen)
    if chosen == "integrating":
        why = "the PV keeps ramping while the MV is held: integrating (non-self-regulating)"
    elif chosen == "sopdt" and model.lead_s < 0:
        why = f"the PV first moves the wrong way: inverse response (lead {model.lead_s:.1f} s)"
    elif chosen == "sopdt" and model.lead_s > model.lag_s:
        why = f"the PV overshoots its final value: lead {model.lead_s:.1f} s above the lag"
    elif chosen == "sopdt":
        why = "a second lag describes the response better than one"
    else:
        why = "self-regulating; a second lag or a lead does not improve the fit enough"
    reason = f"{why} (BIC {bic[chosen]:.1f}; {others})"
    choice = StructureChoice(chosen, reason, aic, bic, fitted)
    return [structure(chosen)], choice, full if chosen == "fopdt" else None


# --------------------------------------------------------------------------- public
def fit(
    y: npt.ArrayLike,
    inputs: Mapping[str, npt.ArrayLike],
    ts: float,
    *,
    model: ModelChoice | Sequence[ModelType] = "auto",
    pv: str = "pv",
    ranges: Mapping[str, tuple[float, float]] | None = None,
    options: FitOptions | None = None,
    segments: Sequence[tuple[int, int]] | None = None,
    ignore: npt.ArrayLike | None = None,
    warm: FitResult | None = None,
) -> FitResult:
    """Fit the models of one PV against one or more MVs.

    Parameters
    ----------
    y
        PV record, PV units, one value per sample, shape ``(N,)``.
    inputs
        ``{name: record}`` of the MVs (and DVs), same length; with several, the paths
        are fitted jointly (MISO).
    ts
        Sample interval, s.
    model
        ``auto`` (choose by BIC among FOPDT, integrating and second order with lead for
        one MV; FOPDT or integrating per path for several), one structure for every path,
        or a sequence of one structure per path.
    pv
        Name of the PV, for the result.
    ranges
        Instrument ranges ``{name: (low, high)}`` of the PV and MVs, for dimensionless
        gains (King eq. 2.2).
    options
        Search and reporting settings.
    segments
        Rows ``[start, stop)`` of the records to fit, in order and apart (default: all):
        each segment has its own bias and initial state, and the MVs' responses start
        from rest at its first row — several good stretches of one record (around a gap,
        a bad value or a mode change) or several records end to end are fitted as one.
        Rows outside them may hold NaN.
    ignore
        One flag per sample: the PV of a flagged sample is not fitted (a bad value, or a
        PV still answering moves made before its segment's start), though the MVs there
        drive the model; it may hold NaN.
    warm
        A fit of (the first part of) the same record, of the same MVs in the same order:
        its structures are kept and its dynamics are the start, so neither the structure
        search, the ARX start nor the deadtime scan is redone (a refit while the test
        runs). Its ``choice`` is carried over; a deadtime ambiguity is not looked for
        again. A fit of other MVs, or of another structure than ``model`` asks for, is
        no start: the fit is then cold.

    Returns
    -------
    FitResult
        The models, their intervals, metrics, grade and warnings.

    Raises
    ------
    IdentificationError
        When the records are too short, of unequal length, not finite, hold a value beyond
        ±:data:`MAX_MAGNITUDE`, or an MV never moves.

    References
    ----------
    Golub, G. and Pereyra, V. (1973), "The differentiation of pseudo-inverses and
    nonlinear least squares problems whose variables separate", SIAM J. Numer. Anal. 10.
    King, M. (2016), *Process Control: A Practical Approach*, 2nd ed., ch. 2.
    """
    opts = options or FitOptions()
    y_all = np.asarray(y, dtype=float)
    names = list(inputs)
    if not names:
        raise IdentificationError("at least one MV is needed")
    u_all = [np.asarray(inputs[n], dtype=float) for n in names]
    if y_all.ndim != 1 or any(u.shape != y_all.shape for u in u_all):
        raise IdentificationError("the PV and every MV must be 1-D records of the same length")
    spans = _segments(segments, len(y_all))
    skip = np.zeros(len(y_all), dtype=bool) if ignore is None else np.asarray(ignore, dtype=bool)
    if skip.shape != y_all.shape:
        raise IdentificationError("ignore must be one flag per sample of the records")
    counted = np.concatenate([~skip[a:b] for a, b in spans])
    yy = np.concatenate([y_all[a:b] for a, b in spans])
    us = [np.concatenate([u[a:b] for a, b in spans]) for u in u_all]
    if int(counted.sum()) < 20:
        raise IdentificationError(
            f"{int(counted.sum())} samples are too few to fit a model (need 20)"
        )
    if not (np.all(np.isfinite(yy[counted])) and all(np.all(np.isfinite(u)) for u in us)):
        raise IdentificationError("the records contain NaN or infinite values; drop or fill them")
    _check_magnitude(f"PV {pv!r}", yy[counted])
    for n, u in zip(names, us, strict=True):
        _check_magnitude(f"MV {n!r}", u)
    if not (math.isfinite(ts) and ts > 0):
        raise IdentificationError(f"the sample interval must be > 0 s, got {ts!r}")
    starts = tuple(int(v) for v in np.cumsum([0] + [b - a for a, b in spans[:-1]]))
    layout = _Layout(starts, None if counted.all() else counted)
    if layout.counted is not None:
        # A PV not fitted weighs nothing, but the starting guesses (ARX regressions) read
        # every row: they see it bridged.
        k = np.arange(len(yy))
        yy = np.interp(k, k[counted], yy[counted])
    # Each segment's MV deviations from its own first value: its responses start there.
    dus = [np.concatenate([u_all[j][a:b] - u_all[j][a] for a, b in spans]) for j in range(len(us))]
    for n, du in zip(names, dus, strict=True):
        if not np.any(du != 0.0):
            raise IdentificationError(f"MV {n!r} never moves: nothing to identify")

    choice: StructureChoice | None = None
    fitted: _Fitted | None = None
    start = _warm_start(warm, names, model)
    if start is not None and warm is not None:
        structs = [structure(kind) for kind, _ in start]
        fitted = _fit_structures(
            yy, dus, ts, structs, opts, scan=False, layout=layout, start=[n for _, n in start]
        )
        choice = warm.choice
    elif isinstance(model, str) and model == "auto":
        if len(names) == 1:
            structs, choice, fitted = _choose(yy, dus, ts, opts, layout)
        else:
            structs, fitted = _choose_miso(yy, dus, ts, opts, layout)
    elif isinstance(model, str):
        structs = [structure(model)] * len(names)  # type: ignore[arg-type]  # a ModelType here
    else:
        if len(model) != len(names):
            raise IdentificationError(f"{len(model)} structures given for {len(names)} MVs")
        structs = [structure(k) for k in model]

    if fitted is None:
        fitted = _fit_structures(yy, dus, ts, structs, opts, scan=True, layout=layout)
    prob, nats, sse, scans = fitted
    result = _report(prob, nats, sse, scans, names, pv, ranges or {}, opts, choice)
    forced = isinstance(model, str) and model != "auto" and len(names) == 1
    if forced and start is None and result.metrics.residual_white_p < STRUCTURE_CHECK_WHITE_P:
        # Residuals the forced structure leaves white hold nothing another structure
        # could explain; coloured ones may (and the candidates cost several fits).
        result = _structure_checked(result, _choose(yy, dus, ts, opts, layout)[1])
    return replace(
        result,
        u0=tuple(float(u[spans[0][0]]) for u in u_all),
        segments=tuple(spans),
        ignored=skip if ignore is not None else None,
    )


def _warm_start(
    warm: FitResult | None, names: list[str], model: ModelChoice | Sequence[ModelType]
) -> list[tuple[ModelType, FloatArray]] | None:
    """Each path's structure and dynamics from ``warm``, when it is a start for this fit:
    the same MVs in the same order, and the structures ``model`` asks for."""
    if warm is None or [p.mv for p in warm.paths] != names:
        return None
    kinds = [p.model.type for p in warm.paths]
    if isinstance(model, str):
        if model != "auto" and any(k != model for k in kinds):
            return None
    elif list(model) != kinds:
        return None
    out: list[tuple[ModelType, FloatArray]] = []
    for p in warm.paths:
        m = p.model
        nat = [m.deadtime_s, m.lag_s] + ([m.lag2_s] if m.type == "sopdt" else [])
        out.append((m.type, np.asarray(nat, dtype=float)))
    return out


def _segments(segments: Sequence[tuple[int, int]] | None, n: int) -> list[tuple[int, int]]:
    """The rows to fit, checked: in order, apart, inside the record, none empty."""
    if segments is None:
        return [(0, n)]
    spans = [(int(a), int(b)) for a, b in segments]
    if not spans:
        raise IdentificationError("no segment of the record to fit")
    last = 0
    for a, b in spans:
        if not 0 <= a < b <= n or a < last:
            raise IdentificationError(
                f"segment rows [{a}, {b}) must lie in [0, {n}), in order and apart"
            )
        last = b
    return spans


#: Warnings that cap a grade at C: the intervals do not hold what they are about.
_CAPPING = frozenset({"deadtime-ambiguity", "short-data"})
#: A path's response smaller than this fraction of the PV's magnitude is none (warning
#: ``no-response``, grade D): below the smallest difference the agent tells apart on a
#: Double node (the write gateway's 1e-9 relative), and far above the fit's own rounding
#: (about 1e-16 relative, which a PV that never moved leaves as its "gain").
NO_RESPONSE_REL = 1e-9

#: BIC lead of another structure over a forced one that counts as decisive (Kass and
#: Raftery 1995: above 10, "very strong").
STRUCTURE_BIC_DECISIVE = 10.0
#: A forced structure is checked against the others when its residuals' Ljung-Box
#: p-value is below this.
STRUCTURE_CHECK_WHITE_P = 0.05


def _structure_checked(result: FitResult, choice: StructureChoice) -> FitResult:
    """A forced structure checked against the free choice: when another fits decisively
    better, the forced model's intervals do not hold its structure's error — its gain
    interval is widened to hold the better structure's gain, its grade is at most B,
    and a warning says so with the numbers."""
    (path,) = result.paths
    forced = path.model.type
    best = choice.chosen
    lead = choice.bic[forced] - choice.bic[best]
    if best == forced or lead <= STRUCTURE_BIC_DECISIVE:
        return result
    other = choice.candidates[best]
    lo, hi = path.ci95["gain"]
    ci = dict(path.ci95)
    # An integrating gain is a slope (per s): only a steady-state gain widens another.
    comparable = "integrating" not in (forced, best)
    if comparable:
        ci["gain"] = (min(lo, other.gain), max(hi, other.gain))
    capped = any(w.code in _CAPPING for w in path.warnings)
    responded = not any(w.code == "no-response" for w in path.warnings)
    letter = grade(path.model.gain, ci["gain"], path.dynamics_ci95_rel, capped, responded=responded)
    warning = FitWarning(
        "structure-error",
        f"{best} fits the record decisively better than the {forced} asked for (BIC "
        f"{choice.bic[best]:.1f} against {choice.bic[forced]:.1f}); its gain is "
        f"{other.gain:.4g} against {path.model.gain:.4g}"
        + (", so the gain interval is widened to hold it" if comparable else "")
        + " and the grade is at most B",
        {
            "bic_better": choice.bic[best],
            "bic_forced": choice.bic[forced],
            "gain_better": other.gain,
            "gain_forced": path.model.gain,
        },
    )
    checked = replace(
        path,
        ci95=ci,
        grade="B" if letter == "A" else letter,
        warnings=(*path.warnings, warning),
    )
    return replace(result, paths=(checked,))


def _choose_miso(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    opts: FitOptions,
    layout: _Layout = _WHOLE,
) -> tuple[list[Structure], _Fitted | None]:
    """Greedy per path: FOPDT unless integrating lowers the BIC.

    Before an integrating path is taken, the structures it would replace are fitted in
    full (deadtime scans included; returned when they stay the choice): a gradient fit
    alone can stop in a poor minimum, and an integrating path then "improves" on it by
    fitting what the FOPDT missed (seen on the heater with its feed as a DV: integrating
    chosen for the feed, the residuals' noise three times the truth).
    """
    n = _n_weighed(y, layout)
    floor = n * (1e-9 * max(float(np.std(y)), 1e-12)) ** 2

    def bic_of(fitted: _Fitted) -> float:
        prob, nats, sse, _ = fitted
        return _bic(sse, n, _n_params(prob, nats), floor)

    structs = [structure("fopdt") for _ in dus]
    best = bic_of(_fit_structures(y, dus, ts, structs, opts, scan=False, layout=layout))
    kept: _Fitted | None = None  # the full fit of `structs`, once made
    for i in range(len(dus)):
        trial = list(structs)
        trial[i] = structure("integrating")
        bic = bic_of(_fit_structures(y, dus, ts, trial, opts, scan=False, layout=layout))
        if bic < best - 2.0 and kept is None:
            kept = _fit_structures(y, dus, ts, structs, opts, scan=True, layout=layout)
            best = min(best, bic_of(kept))
        if bic < best - 2.0:
            structs, best, kept = trial, bic, None
    return structs, kept


def _report(
    prob: _Separable,
    nats: list[FloatArray],
    sse: float,
    scans: list[_Scan | None],
    names: list[str],
    pv: str,
    ranges: Mapping[str, tuple[float, float]],
    opts: FitOptions,
    choice: StructureChoice | None,
) -> FitResult:
    ts = prob.ts
    theta_max, tau_max = _limits(opts, max(b - a for a, b in prob.spans) * ts)
    beta, x, slices = prob.solve(nats)
    rows = prob.rows
    keep = prob.counted()  # the rows weighed: a PV not fitted is not a residual
    y_fit = prob.y[rows][keep]
    y_hat = (x @ beta)[keep]
    resid = y_fit - y_hat
    n = len(y_fit)
    jac = _jacobian(prob, nats, beta)[keep]
    n_par = jac.shape[1]
    dof = max(n - n_par, 1)
    sigma2 = sse / dof
    cov = hac_covariance(jac, resid)
    naive = sigma2 * np.linalg.pinv(jac.T @ jac)
    se_all = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # Student's t quantile: scipy.stats.t.ppf's own function, without the distribution
    # machinery around it (forty times the cost of the function, twice per fit).
    tq = float(special.stdtrit(dof, 0.975))

    # Parameter names, in Jacobian order.
    pnames: list[str] = []
    for name, s in zip(names, prob.structs, strict=True):
        pnames += [f"{name}.{p}" for p in s.names]
    n_nat = len(pnames)
    n_seg = len(prob.starts)
    lin_names = ["bias"] if n_seg == 1 else [f"bias.{j}" for j in range(n_seg)]
    lin_names += [""] * (x.shape[1] - n_seg)
    for name, s, sl in zip(names, prob.structs, slices, strict=True):
        lin_names[sl.start] = f"{name}.gain"
        if s.kind == "sopdt":
            lin_names[sl.start + 1] = f"{name}.gain_x_lead"
    lin_names = [ln or f"initial_state.{j}" for j, ln in enumerate(lin_names)]
    pnames += lin_names
    std = np.where(se_all > 0, se_all, 1.0)
    corr = cov / np.outer(std, std)

    # Validation on the last part of the record.
    validation: float | None = None
    # The rows held back lie in the last segment, which keeps 20 weighed rows in the fit
    # (its bias and initial state are estimated there); counted in weighed rows.
    first = prob.rows.start or 0
    weighed = np.flatnonzero(prob.counted(slice(first, None))) + first
    last_seg = weighed[weighed >= prob.starts[-1]]
    n_val = min(round(opts.validation_fraction * len(weighed)), len(last_seg) - 20)
    lo, hi = _bounds(prob, theta_max, tau_max)
    if n_val >= opts.min_validation_samples and len(weighed) - n_val >= 20:
        v_rows = slice(first, int(weighed[-n_val]))
        held = slice(v_rows.stop, None)
        try:
            v_nats = _nls(prob, nats, lo, hi, v_rows)
            v_beta, _, _ = prob.solve(v_nats, v_rows)
            v_x, _ = prob.design(v_nats, held)
            v_keep = prob.counted(held)
            yv, yv_hat = prob.y[held][v_keep], (v_x @ v_beta)[v_keep]
            denom = float(np.linalg.norm(yv - yv.mean())) if yv.size else 0.0
            if denom > 0:
                validation = 100.0 * (1.0 - float(np.linalg.norm(yv - yv_hat)) / denom)
        except (ValueError, np.linalg.LinAlgError):
            validation = None
    fit_metrics = metrics(y_fit, y_hat, validation)
    noise = fit_metrics.noise_sd

    paths: list[PathResult] = []
    offset = 0
    for i, (name, s, nat, sl) in enumerate(zip(names, prob.structs, nats, slices, strict=True)):
        pm = s.model(nat, beta[sl])
        idx_nat = list(range(offset, offset + len(nat)))
        offset += len(nat)
        idx_k = n_nat + sl.start
        est = {"gain": pm.gain, "deadtime_s": pm.deadtime_s, "lag_s": pm.lag_s}
        se = {"gain": se_all[idx_k], "deadtime_s": se_all[idx_nat[0]], "lag_s": se_all[idx_nat[1]]}
        if s.kind == "sopdt":
            est["lag2_s"] = pm.lag2_s
            se["lag2_s"] = se_all[idx_nat[2]]
            k, kt = beta[sl.start], beta[sl.start + 1]
            i1, i2 = idx_k, idx_k + 1
            grad = np.array([-kt / k**2, 1.0 / k])
            sub = cov[np.ix_([i1, i2], [i1, i2])]
            est["lead_s"] = pm.lead_s
            se["lead_s"] = float(math.sqrt(max(grad @ sub @ grad, 0.0)))
        ci = {p: (est[p] - tq * se[p], est[p] + tq * se[p]) for p in est}
        for p in ("deadtime_s", "lag_s", "lag2_s"):
            if p in ci:
                ci[p] = (max(ci[p][0], 0.0), ci[p][1])
        # Profile interval of the deadtime, its threshold widened as the HAC variance is.
        th = idx_nat[0]
        inflation = max(1.0, cov[th, th] / naive[th, th]) if naive[th, th] > 0 else 1.0
        prof = _profile_ci(
            prob, nats, i, sse, _CHI2_95 * sigma2 * inflation, se["deadtime_s"], theta_max, tau_max
        )
        warnings, alternative = _path_warnings(
            prob, nats, i, s, pm, x[:, sl] @ beta[sl], scans[i], noise, opts, name
        )
        if s.kind != "integrating":
            lag_i = idx_nat[1]
            infl = (
                max(1.0, cov[lag_i, lag_i] / naive[lag_i, lag_i])
                if naive[lag_i, lag_i] > 0
                else 1.0
            )
            prof_k = _gain_profile(
                prob,
                nats,
                i,
                sse,
                _CHI2_95 * sigma2 * infl,
                se["lag_s"] / pm.lag_s,
                tau_max,
                lo,
                hi,
            )
            for p, (a, b) in (("gain", prof_k.gain), ("lag_s", prof_k.lag_s)):
                ci[p] = (min(ci[p][0], a), max(ci[p][1], b))
            if prof_k.open_ended:
                warnings.append(_undetermined(name, pm, prof_k, tau_max))
        capped = any(w.code in _CAPPING for w in warnings)
        responded = not any(w.code == "no-response" for w in warnings)
        own = idx_nat + [idx_k] + ([idx_k + 1] if s.kind == "sopdt" else [])
        own_names = (*s.names, "gain") + (("gain_x_lead",) if s.kind == "sopdt" else ())
        own_cov = cov[np.ix_(own, own)]
        gfrac = None
        if name in ranges and pv in ranges:
            gfrac = pm.gain_fraction(ranges[name], ranges[pv])
        dyn = dynamics_width(pm, own_names, own_cov)
        paths.append(
            PathResult(
                mv=name,
                model=pm,
                stderr={p: float(v) for p, v in se.items()},
                ci95={p: (float(a), float(b)) for p, (a, b) in ci.items()},
                deadtime_profile_ci95=(float(prof[0]), float(prof[1])),
                grade=grade(pm.gain, ci["gain"], dyn, capped, responded=responded),
                warnings=tuple(warnings),
                alternative=alternative,
                gain_fraction=gfrac,
                parameters=own_names,
                covariance=tuple(tuple(float(v) for v in row) for row in own_cov),
                dynamics_ci95_rel=dyn,
            )
        )
    return FitResult(
        pv=pv,
        ts=ts,
        method="output-error",
        paths=tuple(paths),
        bias=float(beta[0]),
        metrics=fit_metrics,
        parameter_names=tuple(pnames),
        correlation=tuple(tuple(float(v) for v in row) for row in corr),
        warnings=tuple(_global_warnings(prob, names, fit_metrics.residual_white_p)),
        choice=choice,
        fitted=prob.design(nats)[0] @ beta,
    )


def _path_warnings(
    prob: _Separable,
    nats: list[FloatArray],
    i: int,
    s: Structure,
    pm: ProcessModel,
    response: FloatArray,
    scan: _Scan | None,
    noise: float,
    opts: FitOptions,
    name: str,
) -> tuple[list[FitWarning], ProcessModel | None]:
    out: list[FitWarning] = []
    ts = prob.ts
    du = prob.dus[i]
    after = 0.0  # the longest response after a first move, over the segments
    for a, b in prob.spans:
        moved = np.nonzero(du[a:b] != 0.0)[0]
        if moved.size:
            after = max(after, (b - a - int(moved[0])) * ts)
    taus = pm.lag_s + pm.lag2_s
    needed = pm.deadtime_s + 4.0 * taus
    if after < needed:
        out.append(
            FitWarning(
                "short-data",
                f"{name} moved {after / 60:.1f} min before the record ends, less than "
                f"deadtime + 4 lags = {needed / 60:.1f} min of response",
                {"response_s": after, "needed_s": needed},
            )
        )
    amplitude = float(np.ptp(response))
    finite = prob.y[np.isfinite(prob.y)]
    scale = float(np.max(np.abs(finite))) if finite.size else 0.0
    if amplitude <= NO_RESPONSE_REL * scale:
        # Numerically nothing: a gain of rounding error, with an interval as narrow when
        # the PV has no noise either; the relative width a grade rests on means nothing.
        out.append(
            FitWarning(
                "no-response",
                f"the PV did not respond to {name}: the fitted response moves it by "
                f"{amplitude:.3g}, rounding error against its value {scale:.4g} (at most "
                f"{NO_RESPONSE_REL:.0e} of it), so the gain {pm.gain:.3g} measures nothing; "
                "check that the PV is live and the right tag, and that the MV reaches the "
                "process",
                {"pv_movement": amplitude, "pv_scale": scale},
            )
        )
    elif noise > 0 and amplitude < 5.0 * noise:
        out.append(
            FitWarning(
                "small-moves",
                f"{name} moved the PV by {amplitude:.3g}, {amplitude / noise:.1f} times the "
                f"noise (sd {noise:.3g}); King asks for at least five",
                {"pv_movement": amplitude, "noise_sd": noise},
            )
        )
    if name.upper().endswith(".SP"):
        out.append(
            FitWarning(
                "mv-is-sp",
                f"{name} looks like a set-point; the model must be PV against the "
                "controller output (OP), never against SP",
            )
        )
    alternative = None
    if scan is not None:
        theta_hat = float(nats[i][0])
        sep = max(3.0 * ts, 0.25 * (theta_hat + pm.lag_s))
        best_alt: tuple[float, int] | None = None
        for j in _local_minima(scan.sse):
            th = float(scan.thetas[j])
            near = scan.sse[j] <= scan.reference * (1.0 + opts.ambiguity_tolerance)
            if (
                abs(th - theta_hat) > sep
                and near
                and (best_alt is None or scan.sse[j] < best_alt[0])
            ):
                best_alt = (float(scan.sse[j]), j)
        if best_alt is not None:
            alt_nats = scan.nats[best_alt[1]]
            beta, _, slices = prob.solve(alt_nats)
            alternative = s.model(alt_nats[i], beta[slices[i]])
            # A record the model meets exactly (a PV that never moved): every deadtime does.
            ratio = best_alt[0] / scan.reference if scan.reference > 0.0 else 1.0
            out.append(
                FitWarning(
                    "deadtime-ambiguity",
                    f"gain {alternative.gain:.3g}, deadtime {alternative.deadtime_s / 60:.1f} "
                    f"min, lag {alternative.lag_s / 60:.1f} min fits almost as well (residual "
                    f"{ratio:.3f} times the best) as gain {pm.gain:.3g}, deadtime "
                    f"{pm.deadtime_s / 60:.1f} min; move the MV less regularly (King Fig. 2.12)",
                    {
                        "gain": alternative.gain,
                        "deadtime_s": alternative.deadtime_s,
                        "lag_s": alternative.lag_s,
                        "residual_ratio": ratio,
                    },
                )
            )
    return out, alternative


def _undetermined(name: str, pm: ProcessModel, prof: _GainProfile, tau_max: float) -> FitWarning:
    """The warning of a steady-state gain the record cannot determine."""
    return FitWarning(
        "gain-undetermined",
        f"a lag of {tau_max / 3600:.3g} h (the longest searched) with a gain of "
        f"{prof.gain_at_longest:.3g} fits {name}'s record as well as the "
        f"{pm.lag_s / 60:.3g} min and {pm.gain:.3g} fitted, and slower lags with larger "
        "gains would too: the record holds the start of a slower response, not its steady "
        f"state. It does determine the initial slope, {prof.slope * 60:.3g} PV units per "
        "min per MV unit (an integrating model). An open-loop step held until "
        "the PV settles, or a longer hold of the steps, would determine the gain",
        {
            "longest_lag_s": tau_max,
            "gain_at_longest_lag": prof.gain_at_longest,
            "initial_slope_per_s": prof.slope,
        },
    )


def _global_warnings(prob: _Separable, names: list[str], white_p: float) -> list[FitWarning]:
    out: list[FitWarning] = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            da, db = prob.moves(a), prob.moves(b)
            if np.std(da) > 0 and np.std(db) > 0:
                r = float(np.corrcoef(da, db)[0, 1])
                level = float(np.corrcoef(prob.dus[a], prob.dus[b])[0, 1])
                if abs(r) > 0.5 or abs(level) > 0.8:
                    out.append(
                        FitWarning(
                            "correlated-mvs",
                            f"{names[a]} and {names[b]} moved together (correlation of "
                            f"moves {r:.2f}, of values {level:.2f}); their gains cannot be "
                            "told apart well",
                            {"move_correlation": r, "value_correlation": level},
                        )
                    )
    if white_p < 0.01:
        out.append(
            FitWarning(
                "coloured-residuals",
                "the residuals are autocorrelated (unmeasured disturbance or model error); "
                "the intervals are corrected for it",
                {"residual_white_p": white_p},
            )
        )
    return out
