"""Linear blocks of the simulated plant, exact for a zero-order-hold input.

A *path* is a chain of elements — gain, first-order lag, lead-lag, integrator,
second order with lead, deadtime — from one signal to another. The chain is multiplied
out into one continuous transfer function, turned into state space and discretised
once with the matrix exponential, so the sampled response is exact for an input held
constant over each step (no Euler approximation), and a deadtime that is not a whole
number of steps is exact too (the modified z-transform: the input switches part-way
through a step).

Time-series convention, used by every block here: ``step(u_k)`` takes the input held
over ``[t_k, t_k + dt)`` and returns the output at ``t_{k+1}`` (its left limit, so a
pure gain returns ``K·u_k``). Inputs and outputs are deviations from the operating
point at which the path was built, so every path starts at equilibrium, integrating
ones included (their balance point is that operating point).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.errors import SimulationError
from agent.lti import sample

__all__ = [
    "Deadtime",
    "Element",
    "FirstOrderLag",
    "Gain",
    "Integrator",
    "LeadLag",
    "Path",
    "SecondOrderLead",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Gain:
    """Steady-state gain ``K`` (output units per input unit)."""

    k: float

    def polynomials(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the transfer function, highest power first."""
        return [self.k], [1.0]


@dataclass(frozen=True)
class FirstOrderLag:
    """``1 / (τ s + 1)`` with lag ``tau_s`` in seconds (> 0)."""

    tau_s: float

    def polynomials(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the transfer function, highest power first."""
        return [1.0], [self.tau_s, 1.0]


@dataclass(frozen=True)
class LeadLag:
    """``(T_lead s + 1) / (T_lag s + 1)``; a negative lead gives inverse response."""

    lead_s: float
    lag_s: float

    def polynomials(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the transfer function, highest power first."""
        return [self.lead_s, 1.0], [self.lag_s, 1.0]


@dataclass(frozen=True)
class Integrator:
    """``K / s``: output rate (units/s) per unit of input."""

    k_per_s: float

    def polynomials(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the transfer function, highest power first."""
        return [self.k_per_s], [1.0, 0.0]


@dataclass(frozen=True)
class SecondOrderLead:
    """``(T_a s + 1) / ((τ1 s + 1)(τ2 s + 1))``.

    ``T_a < 0`` gives inverse response; ``T_a > τ1`` gives overshoot.
    """

    tau1_s: float
    tau2_s: float
    lead_s: float = 0.0

    def polynomials(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the transfer function, highest power first."""
        den = np.polymul([self.tau1_s, 1.0], [self.tau2_s, 1.0])
        return [self.lead_s, 1.0], [float(c) for c in den]


@dataclass(frozen=True)
class Deadtime:
    """Pure delay ``e^{-θ s}`` of ``theta_s`` seconds (≥ 0, any real value)."""

    theta_s: float

    def polynomials(self) -> tuple[list[float], list[float]]:
        """A delay has unit rational part; the delay itself is handled by the path."""
        return [1.0], [1.0]


Element = Gain | FirstOrderLag | LeadLag | Integrator | SecondOrderLead | Deadtime


def _check(element: Element) -> None:
    """Refuse element parameters that have no physical meaning."""
    positive = {
        FirstOrderLag: ("tau_s",),
        LeadLag: ("lag_s",),
        SecondOrderLead: ("tau1_s", "tau2_s"),
    }
    for name in positive.get(type(element), ()):
        value = getattr(element, name)
        if not (math.isfinite(value) and value > 0.0):
            raise SimulationError(f"{type(element).__name__}.{name} must be > 0 s, got {value!r}")
    if isinstance(element, Deadtime) and not (
        math.isfinite(element.theta_s) and element.theta_s >= 0.0
    ):
        raise SimulationError(f"Deadtime.theta_s must be >= 0 s, got {element.theta_s!r}")


class Path:
    """A chain of elements discretised exactly for a zero-order-hold input.

    Parameters
    ----------
    elements
        The chain, in any order (the rational parts commute; deadtimes add up).
    dt_s
        Step of the discretisation, in seconds.

    Notes
    -----
    The sampling is :func:`agent.lti.sample`'s (exact, fractional deadtime included);
    this class steps it one sample at a time.
    """

    def __init__(self, elements: Sequence[Element], dt_s: float) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise SimulationError(f"Path step dt_s must be > 0 s, got {dt_s!r}")
        for element in elements:
            _check(element)
        self.elements = tuple(elements)
        self.dt_s = dt_s
        num: FloatArray = np.array([1.0])
        den: FloatArray = np.array([1.0])
        theta = 0.0
        for element in self.elements:
            if isinstance(element, Deadtime):
                theta += element.theta_s
            n, d = element.polynomials()
            num = np.asarray(np.polymul(num, n), dtype=np.float64)
            den = np.asarray(np.polymul(den, d), dtype=np.float64)
        self.deadtime_s = theta
        self.numerator = num
        self.denominator = den
        sampled = sample(num, den, theta, dt_s)
        self._d = sampled.delay_steps
        self._n = sampled.order
        self._phi, self._c, self._dgain = sampled.phi, sampled.c, sampled.d_gain
        self._g_early, self._g_late = sampled.g_early, sampled.g_late
        self._x: FloatArray = np.zeros(self._n)
        self._u: deque[float] = deque([0.0] * (self._d + 2), maxlen=self._d + 2)
        self.y = 0.0

    def reset(self) -> None:
        """Return to equilibrium at the operating point (zero deviation)."""
        self._x = np.zeros(self._n)
        self._u.extend([0.0] * (self._d + 2))
        self.y = 0.0

    def step(self, u: float) -> float:
        """Advance one step with input deviation ``u`` held over it.

        Parameters
        ----------
        u
            Input deviation from the operating point, in input units.

        Returns
        -------
        float
            Output deviation at the end of the step, in output units.
        """
        self._u.append(u)
        late = self._u[-1 - self._d]
        if self._n:
            early = self._u[-2 - self._d]
            self._x = self._phi @ self._x + self._g_early * early + self._g_late * late
            self.y = float(self._c @ self._x) + self._dgain * late
        else:
            self.y = self._dgain * late
        return self.y

    @property
    def gain(self) -> float:
        """Steady-state gain; ``inf`` for an integrating path."""
        if self.denominator[-1] == 0.0:
            return math.inf
        return float(self.numerator[-1] / self.denominator[-1])
