"""SciPy's trust-region reflective least squares, step for step with less around each
step: ``scipy.optimize.least_squares(method="trf")`` within finite bounds, its 2-point
Jacobian, the exact trust-region solver, linear loss and unit scale, as the fit calls it.

The same points are tried in the same order and the same one is returned, to the last
bit; only the machinery around each step is gone: the function and Jacobian wrappers
(``VectorFunction``), the general finite-difference routine (its steps worked out
again at each Jacobian, through array-API checks), the SVD's batch and argument
handling, and the argument checks of a general solver. On a record of a few hundred
samples that machinery was about half of each fit of a second-order model. The
trust-region steps themselves are SciPy's own functions; the SVD is the LAPACK driver
``scipy.linalg.svd`` calls. Both are private to SciPy, so each is probed at import
against the public function, which takes over for a SciPy that moved or changed them
(``tests/identify/test_trf.py`` holds the two equal on the fit's own problems).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import optimize

__all__ = ["Solution", "least_squares"]

FloatArray = npt.NDArray[np.float64]
Residual = Callable[[FloatArray], FloatArray]

#: The relative step of SciPy's 2-point differences: the square root of the machine
#: epsilon, as a NumPy float (as SciPy takes it).
_RSTEP = np.finfo(np.float64).eps ** 0.5


@dataclass(frozen=True)
class Solution:
    """The end of a search: what ``least_squares`` returns that the fit reads.

    Attributes
    ----------
    x
        The parameters found.
    fun
        The residuals there.
    nfev, njev
        Residuals and Jacobians evaluated by the steps (not counting the differences).
    status
        SciPy's termination status (1 gtol, 2 ftol, 3 xtol, 4 both, 0 evaluations).
    """

    x: FloatArray
    fun: FloatArray
    nfev: int
    njev: int
    status: int


def _helpers() -> dict[str, Any] | None:
    """SciPy's trust-region steps and the SVD's LAPACK driver, or ``None`` when this
    SciPy does not have them where this module looks."""
    try:
        from scipy.linalg.lapack import _compute_lwork, get_lapack_funcs
        from scipy.optimize._lsq import common, trf

        gesdd, gesdd_lwork = get_lapack_funcs(
            ("gesdd", "gesdd_lwork"), (np.zeros((2, 2)),), ilp64="preferred"
        )
        return {
            "scaling": common.CL_scaling_vector,
            "tr_solve": common.solve_lsq_trust_region,
            "select_step": trf.select_step,
            "feasible": common.make_strictly_feasible,
            "tr_radius": common.update_tr_radius,
            "termination": common.check_termination,
            "in_bounds": common.in_bounds,
            "gesdd": gesdd,
            "gesdd_lwork": gesdd_lwork,
            "compute_lwork": _compute_lwork,
        }
    except Exception:  # any failure of a private function means: not the one we know
        return None


_H = _helpers()
_LWORK: dict[tuple[int, int], Any] = {}


def _svd(a: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``scipy.linalg.svd(a, full_matrices=False)``: its LAPACK driver and workspace,
    its checks (a value not finite raises ``ValueError``, no convergence
    ``LinAlgError``)."""
    assert _H is not None
    if not np.isfinite(a).all():
        raise ValueError("array must not contain infs or NaNs")
    shape = (int(a.shape[0]), int(a.shape[1]))
    lwork = _LWORK.get(shape)
    if lwork is None:
        lwork = _LWORK[shape] = _H["compute_lwork"](
            _H["gesdd_lwork"], shape[0], shape[1], compute_uv=True, full_matrices=False
        )
    u, s, v, info = _H["gesdd"](
        a, compute_uv=True, lwork=lwork, full_matrices=False, overwrite_a=False
    )
    if info > 0:
        raise np.linalg.LinAlgError("SVD did not converge")
    if info < 0:
        raise ValueError(f"illegal value in {-info}th argument of internal gesdd")
    return u, s, v


def _jacobian(
    fun: Residual, x: FloatArray, f: FloatArray, lb: FloatArray, ub: FloatArray
) -> FloatArray:
    """SciPy's 2-point finite differences within bounds (``approx_derivative`` with
    ``method="2-point"``): each step ``√eps·max(1, |x|)`` signed as ``x``, turned back
    or shortened where it would leave the bounds; the same operations in the same order,
    on Python floats where SciPy's are elementwise."""
    n = x.size
    jt = np.empty((n, f.size))
    xs = x.tolist()
    los, his = lb.tolist(), ub.tolist()
    rstep = float(_RSTEP)
    for i in range(n):
        x0, lo, hi = xs[i], los[i], his[i]
        sign = 1.0 if x0 >= 0 else -1.0
        h = rstep * sign * max(1.0, abs(x0))
        lower, upper = x0 - lo, hi - x0
        fitting = abs(h) <= max(lower, upper)
        if fitting:
            moved = x0 + h
            if moved < lo or moved > hi:
                h = -h
        elif upper >= lower:
            h = upper / 1
        else:
            h = -lower / 1
        x1 = x.copy()
        x1[i] = x0 + h
        dx = (x0 + h) - x0
        jt[i] = (fun(x1) - f) / dx
    out: FloatArray = jt.T
    return out


def _scaling(
    x: FloatArray, g: FloatArray, lb: FloatArray, ub: FloatArray
) -> tuple[FloatArray, FloatArray, Any]:
    """SciPy's ``CL_scaling_vector`` within finite bounds (``v`` the distance to the bound
    the gradient points away from, ``dv`` its derivative) and the infinity norm of
    ``g·v``: elementwise, so the same values on Python floats, without the masks."""
    v: list[float] = []
    dv: list[float] = []
    for xi, gi, lo, hi in zip(x.tolist(), g.tolist(), lb.tolist(), ub.tolist(), strict=True):
        if gi > 0:
            v.append(xi - lo)
            dv.append(1.0)
        elif gi < 0:
            v.append(hi - xi)
            dv.append(-1.0)
        else:  # 0 or NaN
            v.append(1.0)
            dv.append(0.0)
    sizes = [abs(gi * vi) for gi, vi in zip(g.tolist(), v, strict=True)]
    g_norm = np.float64(math.nan if any(a != a for a in sizes) else max(sizes))
    return np.array(v), np.array(dv), g_norm


def _feasible(x: FloatArray, lb: FloatArray, ub: FloatArray) -> FloatArray:
    """SciPy's ``make_strictly_feasible(x, lb, ub, rstep=0)``: a value on or beyond a
    bound moved to the next float inside it, one still outside to the middle."""
    out: list[float] = []
    for xi, lo, hi in zip(x.tolist(), lb.tolist(), ub.tolist(), strict=True):
        if xi >= hi:
            xi = math.nextafter(hi, lo)
        elif xi <= lo:
            xi = math.nextafter(lo, hi)
        if xi < lo or xi > hi:
            xi = 0.5 * (lo + hi)
        out.append(xi)
    return np.array(out)


def least_squares(
    fun: Residual,
    x0: FloatArray,
    bounds: tuple[Sequence[float] | FloatArray, Sequence[float] | FloatArray],
    *,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    gtol: float = 1e-8,
    max_nfev: int | None = None,
) -> Solution:
    """``scipy.optimize.least_squares(fun, x0, bounds=bounds, method="trf", ftol=ftol,
    xtol=xtol, gtol=gtol, max_nfev=max_nfev)``, step for step.

    Parameters
    ----------
    fun
        The residuals at a point, shape ``(m,)``.
    x0
        The start, inside the bounds.
    bounds
        Lower and upper bounds, finite, one per parameter.
    ftol, xtol, gtol
        Tolerances on the cost, the step and the gradient, as SciPy's (at least the
        machine epsilon).
    max_nfev
        Most residuals evaluated by the steps; default 100 per parameter.

    Returns
    -------
    Solution
        The point found and its residuals.

    Raises
    ------
    ValueError
        For a start outside the bounds or residuals not finite at it (as SciPy).
    """
    x0 = np.atleast_1d(x0).astype(float)
    if _H is None:  # a SciPy that moved its steps
        sol = optimize.least_squares(
            fun,
            x0,
            bounds=bounds,
            method="trf",
            ftol=ftol,
            xtol=xtol,
            gtol=gtol,
            max_nfev=max_nfev,
        )
        return Solution(sol.x, sol.fun, int(sol.nfev), int(sol.njev), int(sol.status))
    lb, ub = (np.asarray(b, dtype=float) for b in bounds)
    if np.any(lb >= ub):
        raise ValueError("Each lower bound must be strictly less than each upper bound.")
    if not _H["in_bounds"](x0, lb, ub):
        raise ValueError("Initial guess is outside of provided bounds")
    if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
        raise ValueError("the bounds must be finite")  # the fit's always are
    x = _H["feasible"](x0, lb, ub)
    f = np.atleast_1d(fun(x))
    if not np.all(np.isfinite(f)):
        raise ValueError("Residuals are not finite in the initial point.")
    jac = _jacobian(fun, x, f, lb, ub)
    return _trf_bounds(fun, x, f, jac, lb, ub, ftol, xtol, gtol, max_nfev)


def _trf_bounds(
    fun: Residual,
    x0: FloatArray,
    f0: FloatArray,
    j0: FloatArray,
    lb: FloatArray,
    ub: FloatArray,
    ftol: float,
    xtol: float,
    gtol: float,
    max_nfev: int | None,
) -> Solution:
    """SciPy's ``trf_bounds`` for a linear loss, unit scale and the exact solver."""
    # long: SciPy's loop, kept as one piece so that it reads against SciPy's line by line
    assert _H is not None
    tr_solve, select_step = _H["tr_solve"], _H["select_step"]
    tr_radius, termination = _H["tr_radius"], _H["termination"]

    def norm(a: FloatArray) -> Any:
        """``numpy.linalg.norm`` of a contiguous vector, as it computes it."""
        return np.sqrt(a.dot(a))

    x = x0.copy()
    f = f0
    f_true = f.copy()
    nfev = njev = 1
    jac = j0
    m, n = jac.shape
    cost = 0.5 * np.dot(f, f)
    g = jac.T.dot(f)
    # SciPy's scale is 1 for every parameter here: its products by the scale and by its
    # inverse are exact and left out.
    v, dv, g_norm = _scaling(x, g, lb, ub)
    # A NumPy float, as SciPy's is (a division by a zero radius warns, not raises).
    delta: Any = norm(x0 / v**0.5)
    if delta == 0:
        delta = 1.0
    f_augmented = np.zeros(m + n)
    j_augmented = np.empty((m + n, n))
    if max_nfev is None:
        max_nfev = x0.size * 100
    alpha = 0.0
    status: int | None = None
    while True:
        v, dv, g_norm = _scaling(x, g, lb, ub)
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        d = v**0.5
        diag_h = g * dv
        g_h = d * g
        f_augmented[:m] = f
        j_augmented[:m] = jac * d
        j_h = j_augmented[:m]
        j_augmented[m:] = np.diag(diag_h**0.5)
        u, s, vt = _svd(j_augmented)
        vv = vt.T
        uf = u.T.dot(f_augmented)
        theta = max(0.995, 1 - g_norm)
        actual_reduction = -1.0
        while actual_reduction <= 0 and nfev < max_nfev:
            p_h, alpha, _ = tr_solve(n, m, uf, s, vv, delta, initial_alpha=alpha)
            p = d * p_h
            step, step_h, predicted_reduction = select_step(
                x, j_h, diag_h, g_h, p, p_h, d, delta, lb, ub, theta
            )
            x_new = _feasible(x + step, lb, ub)
            f_new = np.atleast_1d(fun(x_new))
            nfev += 1
            step_h_norm = norm(step_h)
            if not np.all(np.isfinite(f_new)):
                delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * np.dot(f_new, f_new)
            actual_reduction = cost - cost_new
            delta_new, ratio = tr_radius(
                delta,
                actual_reduction,
                predicted_reduction,
                step_h_norm,
                step_h_norm > 0.95 * delta,
            )
            step_norm = norm(step)
            status = termination(actual_reduction, cost, step_norm, norm(x), ratio, ftol, xtol)
            if status is not None:
                break
            alpha *= delta / delta_new
            delta = delta_new
        if actual_reduction > 0:
            x = x_new
            f = f_new
            f_true = f.copy()
            cost = cost_new
            jac = _jacobian(fun, x, f, lb, ub)
            njev += 1
            g = jac.T.dot(f)
    return Solution(x, f_true, nfev, njev, 0 if status is None else int(status))


def _probe() -> bool:
    """Whether this module's search is SciPy's to the last bit on a small bounded
    problem (a first order's residuals, with a bound met on the way)."""
    t = np.arange(40.0)
    y = 2.0 * np.exp(-t / 7.0) + 0.3 * np.sin(t)

    def resid(q: FloatArray) -> FloatArray:
        out: FloatArray = q[0] * np.exp(-t / math.exp(q[1])) + q[2] * np.sin(t) - y
        return out

    x0, lo, hi = np.array([1.0, 1.0, 0.0]), [0.0, 0.0, -0.1], [5.0, 4.0, 0.25]
    want = optimize.least_squares(resid, x0, bounds=(lo, hi), method="trf", ftol=1e-12)
    try:
        got = least_squares(resid, x0, (lo, hi), ftol=1e-12)
    except Exception:  # any failure of a private function means: not the one we know
        return False
    return bool(np.array_equal(got.x, want.x) and got.nfev == want.nfev)


if _H is not None and not _probe():  # pragma: no cover - a SciPy whose steps changed
    _H = None
