"""How sure we are: covariance corrected for coloured residuals, metrics, grades.

Grades (in the spirit of Zhu's A-D grades for MPC models) from the uncertainty of what
the model is used for, its step response: the relative half-width of the gain's 95 %
interval ``w_gain = hw(K)/|K|`` (that interval holds the gain's profile over slower
lags and any structure error, not only the parameters' covariance), and the width of
the 95 % band of the response's shape ``w_dyn`` (:func:`agent.identify.band.dynamics_width`:
the band's half-width integrated over time, over ``θ + τ1 + τ2``; for a deadtime or a
lag alone it is ``hw/(θ + τ)``, and it counts a lead and the parameters' correlation):

- **A**: both ≤ 0.10 — use as it is;
- **B**: both ≤ 0.20 — good enough for PID tuning and most MPC;
- **C**: both ≤ 0.40 — usable with care; also the best a model with a deadtime
  ambiguity or too short a record can get;
- **D**: anything worse, a gain whose interval contains zero or is open, or a PV that
  did not respond at all (a response of rounding error: its gain and interval, both of
  rounding error too, have no relative precision).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import special

from agent.identify.results import FitMetrics

__all__ = ["grade", "hac_covariance", "metrics", "residual_acf"]

FloatArray = npt.NDArray[np.float64]


def hac_covariance(jac: FloatArray, resid: FloatArray, lags: int | None = None) -> FloatArray:
    """Parameter covariance of least squares, robust to autocorrelated residuals.

    Newey-West (1987) sandwich ``(JᵀJ)⁻¹ S (JᵀJ)⁻¹`` with Bartlett weights; with
    ``lags = 0`` it is White's heteroscedasticity-robust form, and for white residuals it
    tends to the usual ``σ² (JᵀJ)⁻¹``.

    Parameters
    ----------
    jac
        Jacobian of the model output, shape ``(N, p)``.
    resid
        Residuals, shape ``(N,)``.
    lags
        Bartlett truncation lag; default ``⌈4 (N/100)^{2/9}⌉`` widened to the first lag at
        which the residual autocorrelation falls below ``2/√N`` (at most 200).

    Returns
    -------
    ndarray
        Covariance, shape ``(p, p)``.
    """
    n = len(resid)
    if lags is None:
        acf = residual_acf(resid, min(200, n // 4))
        below = np.nonzero(np.abs(acf) < 2.0 / math.sqrt(n))[0]
        first = int(below[0]) + 1 if below.size else len(acf)
        lags = max(math.ceil(4.0 * (n / 100.0) ** (2.0 / 9.0)), min(first * 2, n // 4, 200))
    g = jac * resid[:, None]
    s = g.T @ g
    for lag in range(1, lags + 1):
        w = 1.0 - lag / (lags + 1.0)
        gamma = g[lag:].T @ g[:-lag]
        s += w * (gamma + gamma.T)
    bread = np.linalg.pinv(jac.T @ jac)
    cov: FloatArray = bread @ s @ bread
    return cov


def residual_acf(resid: FloatArray, max_lag: int) -> FloatArray:
    """Autocorrelation of the residuals at lags ``1..max_lag``."""
    e = resid - resid.mean()
    n = len(e)
    denom = float(e @ e)
    if denom == 0.0 or max_lag < 1:
        return np.zeros(max(0, max_lag))
    spec = np.fft.rfft(e, 2 * n)
    full = np.fft.irfft(spec * np.conj(spec))[: max_lag + 1]
    out: FloatArray = full[1:] / denom
    return out


def metrics(y: FloatArray, y_hat: FloatArray, validation_fit_percent: float | None) -> FitMetrics:
    """Fit metrics of a model output against the data."""
    e = y - y_hat
    sst = float(np.sum((y - y.mean()) ** 2))
    sse = float(e @ e)
    n = len(y)
    r2 = 1.0 - sse / sst if sst > 0 else 1.0
    fit = 100.0 * (1.0 - math.sqrt(sse / sst)) if sst > 0 else 100.0
    lags = min(25, max(1, n // 4))
    acf = residual_acf(e, lags)
    q = n * (n + 2) * float(np.sum(acf**2 / (n - np.arange(1, lags + 1))))
    # scipy.stats.chi2.sf's own function, without the distribution machinery around it.
    p_white = float(special.chdtrc(lags, q)) if sse > 0 else 1.0
    return FitMetrics(
        r2=r2,
        fit_percent=fit,
        noise_sd=float(np.std(e)),
        residual_max_acf=float(np.max(np.abs(acf))) if acf.size else 0.0,
        residual_white_p=p_white,
        validation_fit_percent=validation_fit_percent,
        n_samples=n,
    )


def grade(
    gain: float,
    gain_ci95: tuple[float, float],
    dynamics: float,
    capped_at_c: bool,
    *,
    responded: bool = True,
) -> str:
    """Grade A-D from the gain's interval and the width of the response's shape.

    Parameters
    ----------
    gain
        The fitted gain, PV units per MV unit (integrating: per second).
    gain_ci95
        Its 95 % interval (an open side is infinite).
    dynamics
        Relative width of the step response's shape
        (:func:`agent.identify.band.dynamics_width`), dimensionless.
    capped_at_c
        A warning (deadtime ambiguity, short record) limits the grade to C.
    responded
        False when the PV did not respond to the MV at all (warning ``no-response``):
        D, whatever the interval says.
    """
    lo, hi = gain_ci95
    if not responded:
        return "D"
    if not all(math.isfinite(v) for v in (gain, lo, hi)) or lo <= 0.0 <= hi:
        return "D"
    w = max((hi - lo) / 2.0 / abs(gain), dynamics)
    if not math.isfinite(w):
        return "D"
    for letter, limit in (("A", 0.10), ("B", 0.20), ("C", 0.40)):
        if w <= limit and not (capped_at_c and letter in "AB"):
            return letter
    return "D"
