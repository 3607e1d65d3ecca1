"""Process models a step test produces, with their responses.

Conventions (see :mod:`agent.lti`): times in seconds; ``u[k]`` held over
``[t_k, t_k + ts)``; gains in engineering units (PV units per MV unit, and for an
integrating process PV units per second per MV unit).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from agent.lti import (
    DISTINCT_LAGS,
    SampledLti,
    filter_delayed,
    first_order_tf,
    sample,
    second_order_tf,
)

__all__ = ["ModelType", "ProcessModel", "StepResponse"]

ModelType = Literal["fopdt", "sopdt", "integrating"]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StepResponse:
    """Unit-step response coefficients, as DMC-type MPC consumes them.

    Attributes
    ----------
    interval_s
        Interval between coefficients, s.
    coefficients
        Response to a unit MV step at ``interval_s, 2·interval_s, ...``, PV units.
    """

    interval_s: float
    coefficients: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {"interval_s": self.interval_s, "coefficients": list(self.coefficients)}


@dataclass(frozen=True)
class ProcessModel:
    """One MV → PV path.

    ``fopdt``: ``K e^{-θs}/(τs+1)``; ``sopdt``: ``K(T_a s+1)e^{-θs}/((τ1 s+1)(τ2 s+1))``
    with ``τ1 ≥ τ2`` (``lead_s`` < 0 is inverse response, > ``lag_s`` overshoot);
    ``integrating``: ``K e^{-θs}/(s(τs+1))``, ``lag_s`` 0 for none.

    Attributes
    ----------
    type
        Structure.
    gain
        ``K``, PV units per MV unit (integrating: per second).
    deadtime_s, lag_s, lag2_s, lead_s
        ``θ``, ``τ`` (``τ1``), ``τ2``, ``T_a``, in seconds.
    """

    type: ModelType
    gain: float
    deadtime_s: float
    lag_s: float
    lag2_s: float = 0.0
    lead_s: float = 0.0

    def transfer(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator in ``s`` (highest power first), deadtime apart."""
        k = self.gain
        if self.type == "fopdt":
            return [k], [self.lag_s, 1.0]
        if self.type == "sopdt":
            t1, t2 = self.lag_s, self.lag2_s
            # No lead: no leading zero in the numerator (scipy calls it badly conditioned).
            num = [k * self.lead_s, k] if self.lead_s else [k]
            return num, [t1 * t2, t1 + t2, 1.0]
        return [k], [self.lag_s, 1.0, 0.0] if self.lag_s > 0 else [1.0, 0.0]

    def sampled(self, ts: float) -> SampledLti:
        """The model sampled exactly at ``ts`` seconds."""
        num, den = self.transfer()
        return sample(num, den, self.deadtime_s, ts)

    def simulate(self, u: npt.ArrayLike, ts: float) -> FloatArray:
        """PV deviation for MV deviations ``u`` from rest (``y[0] = 0``).

        Parameters
        ----------
        u
            MV deviations from the operating point, one per sample.
        ts
            Sample interval, s.
        """
        b, a = self.discrete_tf(ts)
        return filter_delayed(b, a, np.asarray(u, dtype=float))

    def discrete_tf(self, ts: float) -> tuple[FloatArray, FloatArray]:
        """``(b, a)`` in powers of ``z^-1``, deadtime included (``lfilter`` form); in
        closed form for a first order and for two distinct lags."""
        if self.type == "fopdt" and self.lag_s > 0:
            b, a = first_order_tf(self.lag_s, self.deadtime_s, ts)
            return self.gain * b, a
        if self.type == "sopdt" and self.lag_s - self.lag2_s > DISTINCT_LAGS * self.lag_s:
            b, a = second_order_tf(self.lag_s, self.lag2_s, self.lead_s, self.deadtime_s, ts)
            return self.gain * b, a
        return self.sampled(ts).transfer_function()

    def settling_time_s(self, tolerance: float = 0.01) -> float:
        """Time from a step until the response stays within ``tolerance`` of the gain, s
        (integrating: θ + 5τ, the ramp's lag settled).

        Found on the response itself, not from a rule: a lead moves the response's size
        (an overshoot, an inverse start), not how fast its slowest lag dies away, so a
        large lead no longer stretches the horizon by its own length (a spurious 6,073 s
        lead made one step-response table 1,100 rows long).
        """
        taus = [t for t in (self.lag_s, self.lag2_s) if t > 0]
        if self.type == "integrating" or not taus:
            return self.deadtime_s + 5.0 * sum(taus)
        if self.gain == 0.0:
            return self.deadtime_s + 5.0 * sum(taus)
        slow = max(taus)
        dt = max(min(taus) / 20.0, slow / 2000.0)
        n = math.ceil(30.0 * slow / dt)
        lagged = replace(self, deadtime_s=0.0)
        y = lagged.simulate(np.ones(n + 1), dt)[1:]
        outside = np.nonzero(np.abs(y - self.gain) > tolerance * abs(self.gain))[0]
        # y[i] is the response at (i + 1)·dt: inside from the sample after the last outside.
        settled = (int(outside[-1]) + 2) * dt if outside.size else 0.0
        return self.deadtime_s + settled

    def step_response(self, interval_s: float, horizon_s: float | None = None) -> StepResponse:
        """Unit-step response coefficients up to settling (or ``horizon_s``).

        Parameters
        ----------
        interval_s
            Coefficient interval, s (the MPC's sample time).
        horizon_s
            Length of the response, s; default the settling time (at least 10 intervals).
        """
        horizon = horizon_s if horizon_s is not None else self.settling_time_s()
        n = max(10, math.ceil(horizon / interval_s))
        y = self.simulate(np.ones(n + 1), interval_s)[1:]
        return StepResponse(interval_s, tuple(float(v) for v in y))

    def gain_fraction(self, mv_range: tuple[float, float], pv_range: tuple[float, float]) -> float:
        """Gain as fraction of range over fraction of range (King eq. 2.2).

        Parameters
        ----------
        mv_range, pv_range
            Instrument ranges (EURange) ``(low, high)`` of MV and PV.
        """
        return self.gain * (mv_range[1] - mv_range[0]) / (pv_range[1] - pv_range[0])

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return asdict(self)
