"""Model structures for fitting: nonlinear parameters, linear columns, free-response modes.

Every structure is linear in its gain (and, for second order, in gain × lead), so the
fit is separable (variable projection, Golub and Pereyra 1973): for given dynamics
``q`` the gains, the bias and the initial state are solved by linear least squares, and
only ``q`` is searched by nonlinear least squares. Parametrisation keeps ``τ > 0`` (log)
and ``τ1 ≥ τ2`` without label switching (``τ2 = r·τ1``, ``0 < r ≤ 1``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.models import ModelType, ProcessModel
from agent.lti import (
    DISTINCT_LAGS,
    filter_delayed,
    first_order_response,
    integrating_tf,
    sample,
)

__all__ = ["FirstOrder", "Structure", "structure"]

FloatArray = npt.NDArray[np.float64]
#: A first order's response ``(tau_s, theta_s, ts, u) -> y``, as
#: :func:`agent.lti.first_order_response` gives it (or a memo of it).
FirstOrder = Callable[[float, float, float, FloatArray], FloatArray]


@dataclass(frozen=True)
class Structure:
    """How one path is parametrised.

    Attributes
    ----------
    kind
        ``fopdt``, ``sopdt`` or ``integrating``.
    names
        Names of the nonlinear parameters in natural units.
    """

    kind: ModelType

    @property
    def names(self) -> tuple[str, ...]:
        """Natural nonlinear parameter names."""
        return (
            ("deadtime_s", "lag_s", "lag2_s") if self.kind == "sopdt" else ("deadtime_s", "lag_s")
        )

    def natural(self, q: FloatArray) -> FloatArray:
        """Internal ``q`` → natural (θ, τ[, τ2]) in seconds."""
        theta, tau = q[0], math.exp(q[1])
        if self.kind == "sopdt":
            return np.array([theta, tau, tau * float(q[2])])
        return np.array([theta, tau])

    def internal(self, nat: FloatArray) -> FloatArray:
        """Natural → internal."""
        if self.kind == "sopdt":
            return np.array([nat[0], math.log(nat[1]), nat[2] / nat[1]])
        return np.array([nat[0], math.log(nat[1])])

    def bounds(
        self, ts: float, theta_max: float, tau_max: float
    ) -> tuple[list[float], list[float]]:
        """Bounds on ``q`` for ``scipy.optimize.least_squares``."""
        lo = [0.0, math.log(ts / 50.0)]
        hi = [theta_max, math.log(tau_max)]
        if self.kind == "sopdt":
            lo.append(1e-3)
            hi.append(1.0)
        return lo, hi

    def columns(
        self,
        nat: FloatArray,
        du: FloatArray,
        ts: float,
        first_order: FirstOrder = first_order_response,
    ) -> list[FloatArray]:
        """Responses of the path for unit linear parameters; ``first_order`` gives each
        first-order part (:func:`agent.lti.first_order_response`, or the same values
        remembered: a finite difference in one lag of a second order leaves the other
        lag's part as it was)."""
        theta = float(nat[0])
        if self.kind == "fopdt":
            return [first_order(float(nat[1]), theta, ts, du)]
        if self.kind == "integrating":
            return [_filter(integrating_tf(float(nat[1]), theta, ts), du)]
        t1, t2 = float(nat[1]), float(nat[2])
        if t1 - t2 > DISTINCT_LAGS * t1:
            # Partial fractions of two first orders, each sampled in closed form (exact
            # for a held input, and no matrix exponential in every residual):
            # 1/den = (τ1/(τ1s+1) − τ2/(τ2s+1))/(τ1−τ2), s/den = (1/(τ2s+1) − 1/(τ1s+1))/(τ1−τ2)
            y1 = first_order(t1, theta, ts, du)
            y2 = first_order(t2, theta, ts, du)
            # (t1·y1 − t2·y2)/(t1 − t2) and (y2 − y1)/(t1 − t2), each step in place (the
            # same operations on the same values; a temporary per step was a tenth of a
            # second-order residual on 100,000 rows)
            gain = t1 * y1
            gain -= t2 * y2
            gain /= t1 - t2
            lead = y2 - y1
            lead /= t1 - t2
            return [gain, lead]
        den = [t1 * t2, t1 + t2, 1.0]
        return [
            sample([1.0], den, theta, ts).filter(du),
            sample([1.0, 0.0], den, theta, ts).filter(du),
        ]

    def modes(self, nat: FloatArray, ts: float) -> list[float]:
        """Discrete poles whose powers make up the free response (initial state)."""
        poles = [math.exp(-ts / float(nat[1]))]
        if self.kind == "sopdt":
            poles.append(math.exp(-ts / float(nat[2])))
        return poles

    def model(self, nat: FloatArray, beta: FloatArray) -> ProcessModel:
        """The process model for natural parameters and the path's linear parameters."""
        k = float(beta[0])
        if self.kind == "sopdt":
            lead = float(beta[1]) / k if k != 0.0 else 0.0
            return ProcessModel("sopdt", k, float(nat[0]), float(nat[1]), float(nat[2]), lead)
        return ProcessModel(self.kind, k, float(nat[0]), float(nat[1]))


def _filter(tf: tuple[FloatArray, FloatArray], du: FloatArray) -> FloatArray:
    return filter_delayed(tf[0], tf[1], du)


def structure(kind: ModelType) -> Structure:
    """The structure for a model type."""
    return Structure(kind)
