"""The 95 % band of a fitted path's unit-step response, from its parameters' covariance.

The fit gives the covariance of a path's own parameters, in the fit's parametrisation —
deadtime, lag(s), gain and, for second order, gain × lead (the fit is linear in it) —
corrected for coloured residuals; the band is the 2.5-97.5 % range of the step responses
of models drawn from that normal distribution (seeded: the same band every time). It is
the uncertainty of what an MPC uses — the response and its steady-state gain — rather
than of each parameter alone: a deadtime and a lag that trade against each other give a
narrow band though each interval is wide, and a lead's uncertainty is in it.

:func:`dynamics_width` is the same band with each drawn model scaled to its own gain: the
uncertainty of the response's *shape*, which the grade uses beside the gain's interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agent.identify.models import ProcessModel
from agent.identify.results import PathResult
from agent.lti import DISTINCT_LAGS

__all__ = ["StepBand", "draw_models", "dynamics_width", "step_band", "unit_steps"]

FloatArray = npt.NDArray[np.float64]

#: Models drawn for the band and for the grade's dynamics width.
DRAWS = 300
#: Points of the grid the shape's width is integrated on.
_SHAPE_POINTS = 400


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


def draw_models(
    model: ProcessModel,
    parameters: Sequence[str],
    covariance: FloatArray,
    *,
    draws: int = DRAWS,
    seed: int = 0,
) -> list[ProcessModel]:
    """Models drawn from the normal distribution of a path's parameters.

    Parameters
    ----------
    model
        The fitted model (the distribution's mean).
    parameters
        Names of the parameters, in the order of ``covariance``: ``deadtime_s``,
        ``lag_s``, ``lag2_s``, ``gain``, ``gain_x_lead`` (those the structure has).
    covariance
        Their covariance, square of shape ``len(parameters)``.
    draws
        Models drawn.
    seed
        Seed of the draws.

    Returns
    -------
    list of ProcessModel
        Physical models: deadtime not below 0, lags positive and ``τ2 ≤ τ1``; a draw
        whose gain has the other sign (or is 0) gives no lead.
    """
    values = {
        "deadtime_s": model.deadtime_s,
        "lag_s": model.lag_s,
        "lag2_s": model.lag2_s,
        "gain": model.gain,
        "gain_x_lead": model.gain * model.lead_s,
    }
    mean = np.array([values[p] for p in parameters])
    rng = np.random.default_rng(seed)
    samples = rng.multivariate_normal(mean, _psd(covariance), size=draws, method="eigh")
    tiny = 1e-6 * max(model.lag_s, model.deadtime_s, 1.0)
    out = []
    for row in samples:
        p = dict(zip(parameters, (float(v) for v in row), strict=True))
        k = p.get("gain", model.gain)
        lag = max(p.get("lag_s", model.lag_s), tiny)
        lead = model.lead_s
        if "gain_x_lead" in p:
            lead = p["gain_x_lead"] / k if k * model.gain > 0.0 else 0.0
        out.append(
            replace(
                model,
                gain=k,
                deadtime_s=max(p.get("deadtime_s", model.deadtime_s), 0.0),
                lag_s=lag,
                lag2_s=min(max(p.get("lag2_s", model.lag2_s), tiny), lag)
                if model.type == "sopdt"
                else model.lag2_s,
                lead_s=lead,
            )
        )
    return out


def _psd(covariance: FloatArray) -> FloatArray:
    """The covariance made symmetric and positive semi-definite: a HAC estimate (or its
    rounding) can have a slightly negative eigenvalue, which says nothing about the
    spread and would make the draws warn; it counts as 0."""
    raw = np.asarray(covariance, dtype=float)
    cov: FloatArray = (raw + raw.T) / 2.0
    w, v = np.linalg.eigh(cov)
    if w.min() >= 0.0:
        return cov
    out: FloatArray = (v * np.clip(w, 0.0, None)) @ v.T
    return out


def step_band(
    path: PathResult, interval_s: float, *, draws: int = DRAWS, seed: int = 0
) -> StepBand:
    """The unit-step response of ``path`` and its 95 % band.

    Parameters
    ----------
    path
        One MV's model with its parameters' covariance.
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
    if not path.parameters:  # a model without a covariance (a textbook method's)
        return StepBand(times, nominal, nominal, nominal)
    cov = np.asarray(path.covariance, dtype=float)
    drawn = draw_models(model, path.parameters, cov, draws=draws, seed=seed)
    curves = unit_steps(drawn, times)
    low, high = np.percentile(curves, [2.5, 97.5], axis=0)
    return StepBand(times, nominal, low, high)


def dynamics_width(
    model: ProcessModel,
    parameters: Sequence[str],
    covariance: FloatArray,
    *,
    draws: int = DRAWS,
    seed: int = 0,
) -> float:
    """Relative uncertainty of the response's shape: the grade's dynamics term.

    Each drawn model is scaled to unit gain (for an integrating model, its rate of
    change is: the shape of how the ramp builds up); the half-width of the 95 % band of
    those shapes is integrated over time and divided by ``θ + τ1 + τ2``. A deadtime
    known to ±δ alone gives ``δ/(θ + τ)`` (the area between two shifted steps), as does a
    lag known to ±δ alone; correlated errors that leave the response where it is count
    for what they change in it, and a lead counts too.

    Parameters
    ----------
    model
        The fitted model.
    parameters, covariance
        As for :func:`draw_models`.
    draws, seed
        As for :func:`draw_models`.

    Returns
    -------
    float
        The width, dimensionless (``inf`` when the covariance is not finite).
    """
    cov = np.asarray(covariance, dtype=float)
    if not np.all(np.isfinite(cov)):
        return math.inf
    dyn = [p for p in parameters if p != "gain"]
    if not dyn:
        return 0.0
    scale = model.deadtime_s + model.lag_s + model.lag2_s
    if scale <= 0.0:
        return math.inf
    horizon = 2.0 * _shape(model).settling_time_s() + scale
    dt = horizon / _SHAPE_POINTS
    times = dt * np.arange(1, _SHAPE_POINTS + 1, dtype=float)
    if model.type in ("fopdt", "integrating"):
        shapes = _first_order_shapes(model, parameters, cov, times, draws, seed)
    else:
        drawn = [_shape(m) for m in draw_models(model, parameters, cov, draws=draws, seed=seed)]
        shapes = unit_steps(drawn, times)
    # The shapes are this function's own: percentile may partition them in place rather
    # than copy them first (the copy of 120,000 values was a quarter of the width's time).
    low, high = np.percentile(shapes, [2.5, 97.5], axis=0, overwrite_input=True)
    return float(np.sum(high - low) / 2.0 * dt / scale)


def _first_order_shapes(
    model: ProcessModel,
    parameters: Sequence[str],
    covariance: FloatArray,
    times_s: FloatArray,
    draws: int,
    seed: int,
) -> FloatArray:
    """Unit-gain step responses of the first-order shapes of models drawn as
    :func:`draw_models` draws them, from an FOPDT or integrating ``model``.

    The same values as ``unit_steps([_shape(m) for m in draw_models(...)], times_s)``
    (the same draws and the same operations on them), without a model object per draw:
    the grade of every fitted path calls it, and the objects were most of its time.
    """
    rng = np.random.default_rng(seed)
    mean = np.array([_value(model, p) for p in parameters])
    samples = rng.multivariate_normal(mean, _psd(covariance), size=draws, method="eigh")

    def drawn(name: str) -> FloatArray:
        if name in parameters:
            col: FloatArray = samples[:, list(parameters).index(name)]
            return col
        return np.full(draws, getattr(model, name), dtype=float)

    tiny = 1e-6 * max(model.lag_s, model.deadtime_s, 1.0)
    theta = np.maximum(drawn("deadtime_s"), 0.0)[:, None]
    tau = np.maximum(drawn("lag_s"), tiny)[:, None]
    # unit_steps' k·(1 − e^{-max(t − θ, 0)/τ}) at k = 1, as -expm1(-after/τ), each step
    # in place in one array, the sign taken by the divisor (a sign change commutes
    # exactly with the division, zeros' signs included): a temporary per step was a
    # fifth of the width's time.
    out: FloatArray = np.subtract(times_s[None, :], theta)
    np.maximum(out, 0.0, out=out)
    np.divide(out, -tau, out=out)
    np.expm1(out, out=out)
    np.negative(out, out=out)
    return out


def _value(model: ProcessModel, name: str) -> float:
    """The fitted value of one of :func:`draw_models`'s parameters."""
    if name == "gain_x_lead":
        return model.gain * model.lead_s
    value: float = getattr(model, name)
    return value


def unit_steps(models: Sequence[ProcessModel], times_s: FloatArray) -> FloatArray:
    """Unit-step responses of many models at once, shape ``(len(models), len(times_s))``.

    A first order and a second order with distinct lags (and any lead) in closed form,
    all models of a kind in one array operation; any other model simulated. The same
    values as ``model.simulate(np.ones(n + 1), dt)[1:]`` at ``times_s = dt·(1..n)``: a
    step held from 0 is sampled exactly by the zero-order hold.

    Parameters
    ----------
    models
        Self-regulating models (``fopdt`` or ``sopdt``).
    times_s
        Times after the step, s, evenly spaced from one interval on.
    """
    out = np.empty((len(models), len(times_s)))
    first = [j for j, m in enumerate(models) if m.type == "fopdt" and m.lag_s > 0.0]
    second = [
        j
        for j, m in enumerate(models)
        if m.type == "sopdt" and m.lag_s - m.lag2_s > DISTINCT_LAGS * m.lag_s and m.lag2_s > 0.0
    ]
    if first:
        k, theta, tau = (np.array([[getattr(models[j], a)] for j in first]) for a in _FOPDT)
        after = np.maximum(times_s[None, :] - theta, 0.0)
        out[first] = k * -np.expm1(-after / tau)
    if second:
        k, theta, t1, t2, lead = (
            np.array([[getattr(models[j], a)] for j in second]) for a in _SOPDT
        )
        after = np.maximum(times_s[None, :] - theta, 0.0)
        c1, c2 = (lead - t1) / (t1 - t2), (lead - t2) / (t1 - t2)
        out[second] = k * (1.0 + c1 * np.exp(-after / t1) - c2 * np.exp(-after / t2))
    done = set(first) | set(second)
    if len(times_s):
        dt = float(times_s[0])
        for j, m in enumerate(models):
            if j not in done:
                out[j] = m.simulate(np.ones(len(times_s) + 1), dt)[1:]
    return out


_FOPDT = ("gain", "deadtime_s", "lag_s")
_SOPDT = ("gain", "deadtime_s", "lag_s", "lag2_s", "lead_s")


def _shape(model: ProcessModel) -> ProcessModel:
    """The model at unit gain; an integrating one as its rate (first order or none)."""
    lead = model.lead_s if model.gain != 0.0 else 0.0
    if model.type == "integrating":
        return ProcessModel("fopdt", 1.0, model.deadtime_s, model.lag_s)
    return replace(model, gain=1.0, lead_s=lead)
