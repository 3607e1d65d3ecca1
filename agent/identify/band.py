"""The 95 % band of a fitted path's unit-step response, from its parameters' covariance.

The fit gives each parameter's standard error (corrected for coloured residuals) and the
correlation of all of them; the band is the 2.5-97.5 % range of the step responses of
models drawn from that normal distribution (seeded: the same band every time). It is the
uncertainty of what an MPC uses — the response and its steady-state gain — rather than of
each parameter alone (a deadtime and a lag that trade against each other give a narrow
band though each interval is wide).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agent.identify.results import FitResult, PathResult

__all__ = ["StepBand", "step_band"]

FloatArray = npt.NDArray[np.float64]
_PARAMS = ("gain", "deadtime_s", "lag_s", "lag2_s", "lead_s")


@dataclass(frozen=True)
class StepBand:
    """A unit-step response with its 95 % band.

    Attributes
    ----------
    time_s
        Times after the step, s, shape ``(n,)``.
    nominal, low, high
        The fitted model's response and the band's edges, PV units per MV unit.
    """

    time_s: FloatArray
    nominal: FloatArray
    low: FloatArray
    high: FloatArray


def step_band(
    result: FitResult, path: PathResult, interval_s: float, *, draws: int = 300, seed: int = 0
) -> StepBand:
    """The unit-step response of ``path`` and its 95 % band.

    Parameters
    ----------
    result
        The fit the path belongs to (its parameter correlation).
    path
        One MV's model.
    interval_s
        Step-response interval, s.
    draws
        Models drawn from the parameters' normal distribution.
    seed
        Seed of the draws.
    """
    model = path.model
    nominal = np.asarray(model.step_response(interval_s).coefficients, dtype=float)
    n = nominal.size
    times: FloatArray = interval_s * np.arange(1, n + 1, dtype=float)
    names = [p for p in _PARAMS if p in path.stderr and np.isfinite(path.stderr[p])]
    index = {name: i for i, name in enumerate(result.parameter_names)}
    keys = [f"{path.mv}.{p}" for p in names]
    if not names or any(k not in index for k in keys):
        return StepBand(times, nominal, nominal, nominal)
    sd = np.array([path.stderr[p] for p in names])
    corr = np.asarray(result.correlation)[
        np.ix_([index[k] for k in keys], [index[k] for k in keys])
    ]
    cov = corr * np.outer(sd, sd)
    mean = np.array([getattr(model, p) for p in names])
    rng = np.random.default_rng(seed)
    samples = rng.multivariate_normal(mean, cov, size=draws, method="eigh")
    curves = np.empty((draws, n))
    for j, values in enumerate(samples):
        params = dict(zip(names, values, strict=True))
        for lag in ("deadtime_s", "lag_s", "lag2_s"):  # physical: not below zero
            if lag in params:
                params[lag] = max(params[lag], 0.0)
        drawn = replace(model, **params)
        curves[j] = drawn.step_response(interval_s, n * interval_s).coefficients[:n]
    low, high = np.percentile(curves, [2.5, 97.5], axis=0)
    return StepBand(times, nominal, low, high)
