"""Brent's bounded search of one variable, SciPy's ``fminbound`` step for step on
Python floats."""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["bounded_minimum"]


def _sign(v: float) -> float:
    """``numpy.sign`` of a float: -1, 0, 1, or NaN."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return v  # 0 (of either sign) or NaN


def bounded_minimum(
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
