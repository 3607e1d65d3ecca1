"""The fit's small dense solves: a well-conditioned scaled Gram matrix by NumPy's own
gufunc, least squares by lstsq's, each probed at import against the public function."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

__all__ = [
    "gram_solve",
    "lstsq",
    "lstsq_errors",
    "scaled_solve",
    "scaled_solve_3",
    "well_conditioned",
]

FloatArray = npt.NDArray[np.float64]

#: Largest condition number of the scaled Gram matrix solved by the normal equations.
_MAX_COND = 1e10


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


# numpy.linalg.solve's and lstsq's own gufuncs (float64). solve and lstsq check, convert
# and set an error state around them: three quarters of a solve of a scaled Gram matrix of
# three columns, which a scan makes some 400 times, and a third of one of the ARX start's
# hundred regressions. Only matrices found well conditioned reach solve's
# (:func:`well_conditioned`), so it meets no singular one, where solve would raise;
# lstsq's runs in lstsq's error state (:func:`lstsq_errors`). They are private to NumPy,
# so each is looked up once, with solve or lstsq as the fallback (NumPy 1 has no single
# lstsq gufunc); test_the_fit_solves_as_numpy_linalg_does holds them equal.
_solve1: Callable[..., FloatArray] | None = None
_lstsq_m: Callable[..., tuple[FloatArray, ...]] | None = None
_svd_values: Callable[..., FloatArray] | None = None
_det: Callable[..., FloatArray] | None = None
try:
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - a NumPy that moved it
    pass
else:
    _solve1 = getattr(_umath_linalg, "solve1", None)
    _lstsq_m = getattr(_umath_linalg, "lstsq", None)
    _svd_values = getattr(_umath_linalg, "svd", None)
    _det = getattr(_umath_linalg, "det", None)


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
            with lstsq_errors():
                got = lstsq_m(x, y[:, None], _EPS * 4, signature="ddd->ddid")[0][:, 0]
            same = np.array_equal(got, np.linalg.lstsq(x, y, rcond=None)[0])
    except Exception:  # any failure of a private function means: not the one we know
        same = False
    return solve1, (lstsq_m if same else None)


def _probed_gufunc(
    gufunc: Callable[..., FloatArray] | None,
    public: Callable[[FloatArray], npt.NDArray[np.floating]],
) -> Callable[..., FloatArray] | None:
    """A gufunc of one matrix (svd's singular values, det's determinant), kept only when
    it gives on a probe what its public function gives."""
    x = np.array([[4.0, 1.0, 0.5, 0.2], [1.0, 3.0, 0.2, 0.1], [0.5, 0.2, 2.0, 0.3]])
    gram = x.T @ x
    try:
        same = gufunc is not None and np.array_equal(gufunc(gram, signature="d->d"), public(gram))
    except Exception:  # any failure of a private function means: not the one we know
        same = False
    return gufunc if same else None


def gram_solve(gram: FloatArray, rhs: FloatArray) -> npt.NDArray[np.floating]:
    """``numpy.linalg.solve(gram, rhs)`` of a well-conditioned float64 matrix."""
    if _solve1 is None:  # a NumPy that moved it
        return np.linalg.solve(gram, rhs)
    return _solve1(gram, rhs, signature="dd->d")


def _svd_failed(err: str, flag: int) -> None:
    raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")


def lstsq_errors() -> np.errstate:
    """numpy.linalg.lstsq's error state, for :func:`lstsq`: an SVD that does not
    converge raises ``LinAlgError`` (entered once around many calls)."""
    return np.errstate(
        call=_svd_failed, invalid="call", over="ignore", divide="ignore", under="ignore"
    )


_EPS = float(np.finfo(np.float64).eps)
_solve1, _lstsq_m = _probed(_solve1, _lstsq_m)
_svd_values = _probed_gufunc(_svd_values, lambda g: np.linalg.svd(g, compute_uv=False))
_det = _probed_gufunc(_det, np.linalg.det)


def lstsq(x: FloatArray, y: FloatArray) -> FloatArray:
    """``numpy.linalg.lstsq(x, y, rcond=None)[0]`` for a float64 matrix ``x`` and vector
    ``y``, inside :func:`lstsq_errors`."""
    if _lstsq_m is None:  # NumPy 1, or one that moved it
        return np.asarray(np.linalg.lstsq(x, y, rcond=None)[0], dtype=np.float64)
    rcond = _EPS * max(x.shape)
    got = _lstsq_m(x, y[:, None], rcond, signature="ddd->ddid")[0]
    return got[:, 0]


def well_conditioned(gram: FloatArray) -> bool:
    """Whether the scaled Gram matrix's condition number (2-norm) is below
    :data:`_MAX_COND`: ``numpy.linalg.cond`` without its wrapper's cost (a solve in a
    scan is a few tens of microseconds, and the wrapper was a fifth of it).

    A Gram matrix of at most three columns scaled to unit norm is first tried against a
    bound that needs no decomposition: its eigenvalues are positive and sum to its trace
    ``t``, so the largest is at most ``t`` and the smallest at least ``det/t^(m-1)``, and
    the condition number is at most ``t^m/det``. Where that bound is below a tenth of
    :data:`_MAX_COND` (with room for the determinant's rounding), the SVD would find the
    same answer; elsewhere it decides. A larger one (a second order's five columns) is
    tried against a sharper bound from its determinant (LAPACK's LU, a third of the
    SVD's cost): the eigenvalues other than the smallest have a product at most that of
    their mean, ``((t - λmin)/(m-1))^(m-1) < (t/(m-1))^(m-1)``, so the condition number
    is at most ``t (t/(m-1))^(m-1)/det``.
    """
    m = gram.shape[0]
    if m <= 3:
        trace, det = _trace_det(gram)
        if (det - 1e-12) * (0.1 * _MAX_COND) > trace**m:
            return True
    elif _det is not None:
        trace = float(gram.trace())
        det = float(_det(gram, signature="d->d"))
        if (det - 1e-12) * (0.1 * _MAX_COND) > trace * (trace / (m - 1)) ** (m - 1):
            return True
    # svd's own gufunc, without the wrapper's checks and error state (half of its cost on
    # the five columns of a second-order path); a matrix it cannot decompose (a value not
    # finite) goes to svd itself, which raises as it always did.
    if _svd_values is None or not math.isfinite(float(gram.sum())):
        sv = np.linalg.svd(gram, compute_uv=False)
    else:
        sv = _svd_values(gram, signature="d->d")
    low = float(sv[-1])
    return low > 0.0 and float(sv[0]) / low < _MAX_COND


def scaled_solve_3(g: FloatArray, xty: FloatArray) -> FloatArray | None:
    """:meth:`Separable._linear`'s solve of a Gram matrix ``g`` of three columns (a
    single first-order path's bias, response and free response), when the bound of
    :func:`well_conditioned` finds it well conditioned; ``None`` when the bound does not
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
    beta: FloatArray = gram_solve(gram, xty / scale) / scale
    return beta


def scaled_solve(g: FloatArray, xty: FloatArray) -> FloatArray | None:
    """:meth:`Separable._linear`'s solve of a Gram matrix ``g`` of four to six columns (a
    second-order path's five, an integrating path's four), when the determinant's bound
    of :func:`well_conditioned` finds it well conditioned; ``None`` when the bound does
    not decide (or NumPy's determinant gufunc is not there).

    The scale and the scaled matrix's entries ``g_ij/(s_i s_j)`` as the general code
    computes them (the same operations on the same values, elementwise), the bound from
    the determinant, and NumPy's solve; where the bound decides, the SVD would have found
    the matrix well conditioned too. (On Python floats, as :func:`scaled_solve_3` does
    for three columns, five took 15 µs against 11: a second-order residual solves one.)
    """
    if _det is None:
        return None
    scale = np.sqrt(g.diagonal())
    if not scale.all():
        scale[scale == 0.0] = 1.0
    gram = g / (scale[:, None] * scale)
    m = len(scale)
    trace = math.fsum(gram.diagonal().tolist())
    det = float(_det(gram, signature="d->d"))
    if not (det - 1e-12) * (0.1 * _MAX_COND) > trace * (trace / (m - 1)) ** (m - 1):
        return None
    beta: FloatArray = gram_solve(gram, xty / scale) / scale
    return beta
