"""Exact sampling of a linear process with deadtime, for a zero-order-hold input.

Shared by the simulated plant (:mod:`agent.sim.blocks`, which steps it sample by sample)
and by identification (:mod:`agent.identify`, which filters whole records with it), so
the plant and the models fitted to it are sampled the same, exact way.

Time-series convention (used throughout stepagent): ``u[k]`` is held over
``[t_k, t_k + ts)`` and ``y[k]`` is the output at ``t_k``. For a process
``G(s) e^{-θ s}`` with ``θ = d·ts + ε`` (``0 ≤ ε < ts``) and state space ``(A, B, C, D)``
of ``G``, the rational part sees ``u[k-d-1]`` during the first ``ε`` of step ``k`` and
``u[k-d]`` during the rest, so (modified z-transform)

``x[k+1] = Φ x[k] + Γe u[k-d-1] + Γl u[k-d]``,  ``y[k+1] = C x[k+1] + D u[k-d]``

with ``Φ = e^{A ts}``, ``Γl = Γ(ts-ε)``, ``Γe = e^{A(ts-ε)} Γ(ε)`` and
``Γ(h) = ∫₀ʰ e^{Aη} dη B``. The result is continuous in θ (at ``ε → ts`` it meets
``d + 1`` whole steps), so θ can be fitted by a gradient method.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm
from scipy.signal import lfilter, ss2tf, tf2ss

__all__ = [
    "DISTINCT_LAGS",
    "SampledLti",
    "filter_delayed",
    "first_order_response",
    "first_order_tf",
    "integrating_tf",
    "lag_filter",
    "sample",
    "second_order_tf",
    "split_deadtime",
]


def _private_filter() -> Callable[..., FloatArray] | None:
    """lfilter's own C filter, when it is there and filters as lfilter does.

    lfilter checks and converts its arguments (array-API namespaces, shapes, dtypes)
    before it calls this: 60 % of a call on a record of a few hundred samples, and
    identification filters a first order in every residual. It is private to SciPy, so
    it is looked up once and tried on a probe whose answer is known exactly (not taken
    from lfilter, which calls the same function); a SciPy that moved it, or changed what
    it takes or gives, gets lfilter. The tests hold the two equal
    (test_a_first_order_response_is_the_padded_filters_exactly)."""
    try:
        from scipy.signal._sigtools import _linear_filter

        # Every value a dyadic fraction: exact in any order of the sums.
        b, a = np.array([0.5, 0.25]), np.array([1.0, -0.5])
        x = np.array([1.0, 2.0, 3.0, 0.0, 0.0, -1.0, 4.0])
        want = [0.5, 1.5, 2.75, 2.125, 1.0625, 0.03125, 1.765625]
        if np.array_equal(_linear_filter(b, a, x, -1), want):
            found: Callable[..., FloatArray] = _linear_filter
            return found
    except Exception:  # any failure of a private function means: not the one we know
        return None
    return None  # pragma: no cover - one that filters otherwise


_c_filter = _private_filter()

#: Two lags closer than this (relative) are not split into partial fractions
#: (:func:`second_order_tf`): the difference would cancel to about 1e-16 / 1e-4.
DISTINCT_LAGS = 1e-4

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SampledLti:
    """A process sampled exactly at interval ``ts`` (see the module's convention).

    Attributes
    ----------
    phi, g_early, g_late, c
        State matrices; ``g_*`` and ``c`` are vectors (single input, single output).
    d_gain
        Direct feedthrough ``D``.
    delay_steps
        Whole sample intervals ``d`` of deadtime.
    ts
        Sample interval, s.
    """

    phi: FloatArray
    g_early: FloatArray
    g_late: FloatArray
    c: FloatArray
    d_gain: float
    delay_steps: int
    ts: float

    @property
    def order(self) -> int:
        """Number of states."""
        return int(self.phi.shape[0])

    def transfer_function(self) -> tuple[FloatArray, FloatArray]:
        """Numerator and denominator in powers of ``z^-1``, deadtime included.

        Returns
        -------
        tuple of ndarray
            ``(b, a)`` with ``a[0] == 1``, for ``scipy.signal.lfilter(b, a, u)``.
        """
        n = self.order
        if n == 0:
            b = np.zeros(self.delay_steps + 2)
            b[self.delay_steps + 1] = self.d_gain
            return b, np.array([1.0])
        both = np.column_stack([self.g_late, self.g_early])
        num, den = ss2tf(self.phi, both, self.c.reshape(1, -1), np.zeros((1, 2)), input=0)
        num_e, _ = ss2tf(self.phi, both, self.c.reshape(1, -1), np.zeros((1, 2)), input=1)
        # Polynomials of degree n in z over den(z): divide by z^n for z^-1 form.
        b = np.zeros(n + 2)
        b[: n + 1] += np.asarray(num, dtype=float).reshape(-1)
        b[1 : n + 2] += np.asarray(num_e, dtype=float).reshape(-1)
        b[1 : n + 2] += self.d_gain * np.asarray(den, dtype=float)
        b = np.concatenate([np.zeros(self.delay_steps), b])
        return b, np.asarray(den, dtype=float)

    def filter(self, u: npt.ArrayLike) -> FloatArray:
        """Response from rest to the input deviations ``u`` (``y[0] = 0``).

        Parameters
        ----------
        u
            Input deviations, one per sample; ``u[k]`` is held over ``[t_k, t_k + ts)``.
        """
        b, a = self.transfer_function()
        return filter_delayed(b, a, np.asarray(u, dtype=float))


def filter_delayed(b: FloatArray, a: FloatArray, u: FloatArray) -> FloatArray:
    """``lfilter(b, a, u)`` with the leading zeros of ``b`` applied as a shift.

    A deadtime of ``d`` samples puts ``d`` zeros in front of ``b``; filtering with them
    costs ``O(N·d)``, shifting costs ``O(N)``.
    """
    nz = np.flatnonzero(b)
    lead = int(nz[0]) if nz.size else len(b)
    n = len(u)
    out = np.zeros(n)
    if lead < n and nz.size:
        out[lead:] = lfilter(b[lead:], a, u[: n - lead])
    return out


def _gamma(a: FloatArray, b: FloatArray, h: float) -> FloatArray:
    """``∫₀ʰ e^{Aη} dη B`` from one matrix exponential of the augmented matrix."""
    n = a.shape[0]
    if h <= 0.0:
        return np.zeros(n)
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a
    m[:n, n] = b
    out: FloatArray = expm(m * h)[:n, n]
    return out


def sample(num: npt.ArrayLike, den: npt.ArrayLike, theta_s: float, ts: float) -> SampledLti:
    """Sample ``num(s)/den(s)·e^{-θs}`` exactly for a zero-order-hold input.

    Parameters
    ----------
    num, den
        Polynomial coefficients in ``s``, highest power first; ``den`` of at least the
        degree of ``num`` (proper).
    theta_s
        Deadtime, s (≥ 0, any real value).
    ts
        Sample interval, s (> 0).

    Returns
    -------
    SampledLti
        The exact sampled process.
    """
    steps = theta_s / ts
    whole = math.floor(steps + 1e-12)  # guard against 2.9999999 steps
    eps = max(0.0, (steps - whole) * ts)
    if eps < 1e-12 * ts:
        eps = 0.0
    a, b, c, dmat = tf2ss(np.atleast_1d(np.asarray(num, dtype=float)), np.asarray(den, dtype=float))
    n = a.shape[0]
    d_gain = float(np.asarray(dmat).reshape(-1)[0]) if np.size(dmat) else 0.0
    if n == 0:
        empty = np.zeros((0, 0))
        return SampledLti(empty, np.zeros(0), np.zeros(0), np.zeros(0), d_gain, whole, ts)
    a = np.asarray(a, dtype=float)
    bv = np.asarray(b, dtype=float).reshape(-1)
    phi = expm(a * ts)
    g_late = _gamma(a, bv, ts - eps)
    g_early = expm(a * (ts - eps)) @ _gamma(a, bv, eps)
    return SampledLti(
        phi, g_early, g_late, np.asarray(c, dtype=float).reshape(-1), d_gain, whole, ts
    )


def _split(theta_s: float, ts: float) -> tuple[int, float]:
    steps = theta_s / ts
    whole = math.floor(steps + 1e-12)
    eps = max(0.0, (steps - whole) * ts)
    return whole, 0.0 if eps < 1e-12 * ts else eps


def split_deadtime(theta_s: float, ts: float) -> tuple[int, float]:
    """A deadtime as whole sample intervals ``d`` and the fraction ``ε`` left, s
    (``θ = d·ts + ε``, ``0 ≤ ε < ts``), as every sampled model here splits it."""
    return _split(theta_s, ts)


def lag_filter(pole: float, u: FloatArray) -> FloatArray:
    """``g[k] = pole·g[k-1] + u[k]`` from rest, shape ``(N,)``: the recursion under
    :func:`first_order_response`, whose output at ``k`` is ``(1 − e^{-(ts−ε)/τ})·g[k−d−1]
    + (e^{-(ts−ε)/τ} − pole)·g[k−d−2]`` for ``pole = e^{-ts/τ}``; one filter serves
    every deadtime."""
    b, den = np.array([1.0]), np.array([1.0, -pole])
    out: FloatArray = lfilter(b, den, u) if _c_filter is None else _c_filter(b, den, u, -1)
    return out


def first_order_tf(tau_s: float, theta_s: float, ts: float) -> tuple[FloatArray, FloatArray]:
    """Closed form of ``e^{-θs}/(τs+1)`` sampled exactly: ``(b, a)`` in ``z^-1``.

    ``y[k+1] = a·y[k] + b1·u[k-d] + b2·u[k-d-1]`` with ``a = e^{-ts/τ}``,
    ``b1 = 1 − e^{-(ts−ε)/τ}``, ``b2 = e^{-(ts−ε)/τ} − a`` (the same as :func:`sample`,
    about fifty times faster; identification calls it in every residual).
    """
    d, eps = _split(theta_s, ts)
    a = math.exp(-ts / tau_s)
    late = math.exp(-(ts - eps) / tau_s)
    b = np.zeros(d + 3)
    b[d + 1], b[d + 2] = 1.0 - late, late - a
    return b, np.array([1.0, -a])


def first_order_response(tau_s: float, theta_s: float, ts: float, u: FloatArray) -> FloatArray:
    """Response of ``e^{-θs}/(τs+1)`` to ``u`` from rest: the same values as
    ``filter_delayed(*first_order_tf(tau_s, theta_s, ts), u)``.

    Without padding the numerator with the deadtime's zeros and searching it for its
    first non-zero coefficient: identification computes this in every residual, and that
    bookkeeping was a third of its cost on a short record.

    Parameters
    ----------
    tau_s
        Lag, s (> 0).
    theta_s
        Deadtime, s (≥ 0).
    ts
        Sample interval, s (> 0).
    u
        Input, one value per sample, shape ``(N,)``.

    Returns
    -------
    numpy.ndarray
        Output, shape ``(N,)``.
    """
    d, eps = _split(theta_s, ts)
    a = math.exp(-ts / tau_s)
    late = math.exp(-(ts - eps) / tau_s)
    n = len(u)
    out = np.zeros(n)
    lead = d + 1
    if lead < n:
        b, den, x = np.array([1.0 - late, late - a]), np.array([1.0, -a]), u[: n - lead]
        out[lead:] = lfilter(b, den, x) if _c_filter is None else _c_filter(b, den, x, -1)
    return out


def second_order_tf(
    tau1_s: float, tau2_s: float, lead_s: float, theta_s: float, ts: float
) -> tuple[FloatArray, FloatArray]:
    """Closed form of ``(T_a s+1) e^{-θs}/((τ1 s+1)(τ2 s+1))`` sampled exactly, for
    distinct lags (``τ1 − τ2 > DISTINCT_LAGS·τ1``): ``(b, a)`` in ``z^-1``.

    Partial fractions, ``((τ1 − T_a)/(τ1 s+1) − (τ2 − T_a)/(τ2 s+1))/(τ1 − τ2)``, each
    first order sampled by :func:`first_order_tf` (exact, as the sum of exact parts; no
    matrix exponential, which made second-order fits and their bands slow).
    """
    if not tau1_s - tau2_s > DISTINCT_LAGS * tau1_s:
        raise ValueError(f"lags {tau1_s:g} and {tau2_s:g} s are not distinct: use sample()")
    b1, a1 = first_order_tf(tau1_s, theta_s, ts)
    b2, a2 = first_order_tf(tau2_s, theta_s, ts)
    b = ((tau1_s - lead_s) * np.convolve(b1, a2) - (tau2_s - lead_s) * np.convolve(b2, a1)) / (
        tau1_s - tau2_s
    )
    return b, np.convolve(a1, a2)


def integrating_tf(tau_s: float, theta_s: float, ts: float) -> tuple[FloatArray, FloatArray]:
    """Closed form of ``e^{-θs}/(s(τs+1))`` sampled exactly: ``(b, a)`` in ``z^-1``.

    Uses ``1/(s(τs+1)) = 1/s − τ/(τs+1)``; the integrator alone is
    ``y[k+1] = y[k] + (ts−ε)·u[k-d] + ε·u[k-d-1]``.
    """
    d, eps = _split(theta_s, ts)
    b_lag, a_lag = first_order_tf(tau_s, theta_s, ts)
    b_int = np.zeros(d + 3)
    b_int[d + 1], b_int[d + 2] = ts - eps, eps
    a_int = np.array([1.0, -1.0])
    num = np.convolve(b_int, a_lag) - tau_s * np.convolve(b_lag, a_int)
    return num, np.convolve(a_int, a_lag)
