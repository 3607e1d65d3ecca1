"""The textbook methods, read off one step response (King ch. 2, sections 2.4-2.5).

For comparison with the output-error fit and as initial guesses; each returns a
:class:`FitResult` like :func:`agent.identify.fit` does, with no confidence figures
(a graphical method gives none) and grade D. All assume a single step in the MV, a
response that settles before the record ends, and a FOPDT process.

- ``tangent``: Ziegler-Nichols steepest tangent.
- ``two_point``: 25 % and 75 % of the response, ``τ = 0.910 (t75 − t25)``,
  ``θ = 1.262 t25 − 0.262 t75`` (King eq. 2.36-2.37).
- ``sundaresan``: Sundaresan and Krishnaswamy (1977), 35.3 % and 85.3 %,
  ``τ = 0.67 (t2 − t1)``, ``θ = 1.3 t1 − 0.29 t2``.
- ``smith``: Smith (1972), 28.3 % and 63.2 %, ``τ = 1.5 (t63 − t28)``, ``θ = t63 − τ``.
- ``ten_percent``: the times of 10 %, 20 %, ... 90 % fitted by least squares to
  ``t = θ − τ ln(1 − f)`` (King eq. 2.43-2.51).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent.errors import IdentificationError
from agent.identify.models import ProcessModel
from agent.identify.quality import metrics
from agent.identify.results import FitResult, FitWarning, PathResult

__all__ = ["METHODS", "TextbookMethod", "textbook"]

FloatArray = npt.NDArray[np.float64]
TextbookMethod = Literal["tangent", "two_point", "sundaresan", "smith", "ten_percent"]


def _crossing(t: FloatArray, yn: FloatArray, level: float) -> float:
    """First time the normalised response reaches ``level`` (linear interpolation)."""
    idx = np.nonzero(yn >= level)[0]
    if idx.size == 0:
        raise IdentificationError(f"the response never reaches {100 * level:.1f} %")
    j = int(idx[0])
    if j == 0:
        return float(t[0])
    y0, y1 = yn[j - 1], yn[j]
    return float(t[j - 1] + (level - y0) / (y1 - y0) * (t[j] - t[j - 1]))


def _tangent(t: FloatArray, yn: FloatArray) -> tuple[float, float]:
    smooth = np.convolve(yn, np.ones(3) / 3.0, mode="same")
    slope = np.gradient(smooth, t)
    j = int(np.argmax(slope[1:-1])) + 1
    m = float(slope[j])
    theta = float(t[j] - smooth[j] / m)
    return max(theta, 0.0), 1.0 / m


Method = Callable[[FloatArray, FloatArray], tuple[float, float]]


def _two(
    levels: tuple[float, float], rule: Callable[[float, float], tuple[float, float]]
) -> Method:
    def method(t: FloatArray, yn: FloatArray) -> tuple[float, float]:
        return rule(_crossing(t, yn, levels[0]), _crossing(t, yn, levels[1]))

    return method


def _ten_percent(t: FloatArray, yn: FloatArray) -> tuple[float, float]:
    f = np.arange(0.1, 0.91, 0.1)
    times = np.array([_crossing(t, yn, float(x)) for x in f])
    slope, intercept = np.polyfit(-np.log(1.0 - f), times, 1)
    return float(intercept), float(slope)


METHODS: dict[str, Method] = {
    "tangent": _tangent,
    "two_point": _two((0.25, 0.75), lambda a, b: (1.262 * a - 0.262 * b, 0.910 * (b - a))),
    "sundaresan": _two((0.353, 0.853), lambda a, b: (1.3 * a - 0.29 * b, 0.67 * (b - a))),
    "smith": _two((0.283, 0.632), lambda a, b: (b - 1.5 * (b - a), 1.5 * (b - a))),
    "ten_percent": _ten_percent,
}


def textbook(
    method: TextbookMethod,
    y: npt.ArrayLike,
    u: npt.ArrayLike,
    ts: float,
    *,
    pv: str = "pv",
    mv: str = "mv",
    settle_fraction: float = 0.1,
) -> FitResult:
    """FOPDT model of one MV step read off the response by a textbook method.

    Parameters
    ----------
    method
        One of ``tangent``, ``two_point``, ``sundaresan``, ``smith``, ``ten_percent``.
    y, u
        PV and MV records (one step in the MV), shape ``(N,)``.
    ts
        Sample interval, s.
    pv, mv
        Names for the result.
    settle_fraction
        Last part of the record averaged for the final PV.

    Raises
    ------
    IdentificationError
        When there is no step, or the response never reaches a level the method needs.
    """
    yy, uu = np.asarray(y, dtype=float), np.asarray(u, dtype=float)
    moved = np.nonzero(np.abs(uu - uu[0]) > 0.5 * np.max(np.abs(uu - uu[0])))[0]
    if moved.size == 0 or np.max(np.abs(uu - uu[0])) == 0.0:
        raise IdentificationError(f"{mv} never moves: no step to read")
    k0 = int(moved[0])
    du = float(uu[k0] - uu[0])
    y0 = float(np.mean(yy[: max(k0, 1)]))
    tail = max(1, math.ceil(settle_fraction * len(yy)))
    dy = float(np.mean(yy[-tail:])) - y0
    if dy == 0.0:
        raise IdentificationError(f"{pv} did not move: no response to read")
    t = ts * np.arange(len(yy) - k0, dtype=float)
    yn = (yy[k0:] - y0) / dy
    theta, tau = METHODS[method](t, yn)
    model = ProcessModel("fopdt", dy / du, max(theta, 0.0), max(tau, 1e-9))
    y_hat = y0 + model.simulate(uu - uu[0], ts)
    path = PathResult(
        mv=mv,
        model=model,
        stderr={},
        ci95={},
        deadtime_profile_ci95=None,
        grade="D",
        warnings=(FitWarning("no-confidence", f"the {method} method gives no confidence figures"),),
    )
    return FitResult(
        pv=pv,
        ts=ts,
        method=method,
        paths=(path,),
        bias=y0,
        metrics=metrics(yy, y_hat, None),
        u0=(float(uu[0]),),
    )
