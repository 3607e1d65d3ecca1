"""The Cramér-Rao bound of a FOPDT (or integrating) output-error fit, before the test.

For white Gaussian output noise of standard deviation σ, the covariance of any unbiased
estimate of the model's parameters is at least ``σ² (JᵀJ)⁻¹``, with ``J`` the
derivative of the noise-free output with respect to the parameters, here the gain,
deadtime and lag and the nuisance parameters the fit estimates too (bias, initial
state). Signal design uses it to predict how well a planned test will pin the gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.models import ProcessModel

__all__ = ["ParameterBound", "cramer_rao"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ParameterBound:
    """Lower bounds on the standard errors of a planned fit.

    Attributes
    ----------
    gain, deadtime_s, lag_s
        Smallest achievable standard error of each parameter (units of the parameter).
    gain_ci95_halfwidth
        ``1.96 × gain`` bound: the narrowest 95 % half-interval of the gain.
    """

    gain: float
    deadtime_s: float
    lag_s: float

    @property
    def gain_ci95_halfwidth(self) -> float:
        """Narrowest 95 % half-width of the gain."""
        return 1.959963984540054 * self.gain


def cramer_rao(model: ProcessModel, u: npt.ArrayLike, ts: float, noise_sd: float) -> ParameterBound:
    """Cramér-Rao bound of the gain, deadtime and lag for an MV record ``u``.

    Parameters
    ----------
    model
        The prior model (FOPDT or integrating), the point the bound is evaluated at.
    u
        Planned MV deviations, one per sample, shape ``(N,)``.
    ts
        Sample interval, s.
    noise_sd
        Expected PV noise, standard deviation in PV units.
    """
    du = np.asarray(u, dtype=float)
    base = np.array([model.gain, model.deadtime_s, max(model.lag_s, ts / 10.0)])

    def out(p: FloatArray) -> FloatArray:
        return ProcessModel(model.type, float(p[0]), float(p[1]), float(p[2])).simulate(du, ts)

    cols = []
    for j in range(3):
        h = 1e-4 * max(abs(base[j]), ts)
        up, dn = base.copy(), base.copy()
        up[j] += h
        dn[j] = max(dn[j] - h, 0.0) if j == 1 else dn[j] - h
        cols.append((out(up) - out(dn)) / (up[j] - dn[j]))
    k = np.arange(len(du))
    cols.append(np.ones(len(du)))
    cols.append(math.exp(-ts / base[2]) ** k)
    if model.type == "integrating":
        cols.append(k * ts)
    j_mat = np.column_stack(cols)
    cov = noise_sd**2 * np.linalg.pinv(j_mat.T @ j_mat)
    se = np.sqrt(np.maximum(np.diag(cov)[:3], 0.0))
    return ParameterBound(float(se[0]), float(se[1]), float(se[2]))
