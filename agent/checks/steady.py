"""Is the loop steady? Cao-Rhinehart R-statistic and a slope t-test (pure functions).

The R-statistic (Cao and Rhinehart 1995, "An efficient method for on-line identification
of steady state", J. Process Control 5) compares two estimates of the noise variance:
from deviations about a filtered mean, and from successive differences. At steady state
their ratio is about 1; during a transient the first grows. It misses slow drifts that
are small next to the noise over a few samples, so a regression slope over the whole
window is tested too, for statistical and practical significance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats

from agent.checks.result import CheckResult, Status

__all__ = ["SteadyStateSettings", "r_statistic", "slope_test", "steady_state"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SteadyStateSettings:
    """Filter factors, critical values and drift limit.

    Attributes
    ----------
    lambda1, lambda2, lambda3
        Filter factors of the mean, the variance about it and the successive differences.
    r_steady, r_unsteady
        Hysteresis: steady once R falls below ``r_steady``, not steady once it rises
        above ``r_unsteady``.
    max_drift
        Largest change over the window a slope may explain and still pass, PV units;
        ``None``: three noise standard deviations.
    alpha
        Significance level of the slope test.
    """

    lambda1: float = 0.2
    lambda2: float = 0.1
    lambda3: float = 0.1
    r_steady: float = 2.0
    r_unsteady: float = 2.5
    max_drift: float | None = None
    alpha: float = 0.01


def r_statistic(x: npt.ArrayLike, s: SteadyStateSettings = SteadyStateSettings()) -> FloatArray:
    """The R-statistic at each sample (the first few are unreliable while filters start).

    Parameters
    ----------
    x
        Samples, evenly spaced, shape ``(N,)``.
    s
        Filter factors.
    """
    v = np.asarray(x, dtype=float)
    l1, l2, l3 = s.lambda1, s.lambda2, s.lambda3
    xf = v[0]
    nu2 = 0.0
    delta2 = float(np.var(np.diff(v[: min(len(v), 20)]))) / 2.0 or 1e-300
    out = np.empty(len(v))
    prev = v[0]
    for i, xi in enumerate(v):
        nu2 = l2 * (xi - xf) ** 2 + (1.0 - l2) * nu2
        xf = l1 * xi + (1.0 - l1) * xf
        delta2 = l3 * (xi - prev) ** 2 + (1.0 - l3) * delta2
        prev = xi
        out[i] = (2.0 - l1) * nu2 / delta2 if delta2 > 0 else math.inf
    return out


def slope_test(
    t_s: npt.ArrayLike, x: npt.ArrayLike, alpha: float = 0.01
) -> tuple[float, float, bool]:
    """Regression slope, its t-statistic and whether it is significant.

    The t-statistic uses an effective sample count ``N (1 − ρ)/(1 + ρ)`` for residuals
    with lag-one autocorrelation ``ρ``.

    Returns
    -------
    tuple
        ``(slope per second, t, significant)``.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(x, dtype=float)
    n = len(v)
    slope, intercept = np.polyfit(t, v, 1)
    e = v - (slope * t + intercept)
    rho = float(np.corrcoef(e[:-1], e[1:])[0, 1]) if n > 3 and np.std(e) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    n_eff = max(3.0, n * (1.0 - rho) / (1.0 + rho))
    sxx = float(np.sum((t - t.mean()) ** 2))
    se = math.sqrt(float(e @ e) / max(n - 2, 1) / sxx) * math.sqrt(n / n_eff) if sxx else math.inf
    tstat = float(slope) / se if se > 0 else math.inf
    crit = float(stats.t.ppf(1.0 - alpha / 2.0, max(n_eff - 2.0, 1.0)))
    return float(slope), tstat, abs(tstat) > crit


def steady_state(
    tag: str, t_s: npt.ArrayLike, x: npt.ArrayLike, s: SteadyStateSettings = SteadyStateSettings()
) -> CheckResult:
    """PASS when the R-statistic ends steady and no significant, sizeable drift shows.

    Parameters
    ----------
    tag
        The tag checked.
    t_s, x
        Times (s) and values over a window at least the settling time.
    s
        Settings.
    """
    v = np.asarray(x, dtype=float)
    t = np.asarray(t_s, dtype=float)
    r = r_statistic(v, s)
    steady = False
    for value in r[10:]:
        if steady and value > s.r_unsteady:
            steady = False
        elif not steady and value < s.r_steady:
            steady = True
    slope, tstat, significant = slope_test(t, v, s.alpha)
    noise = float(np.std(np.diff(v))) / math.sqrt(2.0)
    drift = abs(slope) * float(t[-1] - t[0])
    limit = s.max_drift if s.max_drift is not None else 3.0 * noise
    window = (t[-1] - t[0]) / 60.0
    if not steady:
        return CheckResult(
            "steady-state",
            tag,
            Status.FAIL,
            float(r[-1]),
            s.r_steady,
            "",
            f"{tag} is moving: R-statistic {r[-1]:.2f} is above {s.r_steady:g} at the end of "
            f"the {window:.0f} min window",
        )
    if significant and drift > limit:
        return CheckResult(
            "steady-state",
            tag,
            Status.FAIL,
            drift,
            limit,
            "",
            f"{tag} drifts {drift:.3g} over the {window:.0f} min window (t = {tstat:.1f}), "
            f"more than {limit:.3g}",
        )
    return CheckResult(
        "steady-state",
        tag,
        Status.PASS,
        drift,
        limit,
        "",
        f"{tag} is steady over {window:.0f} min (R {r[-1]:.2f}, drift {drift:.3g})",
    )
