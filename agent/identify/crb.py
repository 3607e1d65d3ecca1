"""The Cramér-Rao bound of a FOPDT (or integrating) output-error fit, before the test.

For white Gaussian output noise of standard deviation σ, the covariance of any unbiased
estimate of the model's parameters is at least ``σ² (JᵀJ)⁻¹``, with ``J`` the
derivative of the noise-free output with respect to the parameters, here the gain,
deadtime and lag and the nuisance parameters the fit estimates too (bias, initial
state). Signal design uses it to predict how well a planned test will pin the gain, and
:func:`bounds_over_time` how that narrows as the test goes on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.identify.models import ProcessModel

__all__ = [
    "NARROWING_LIMIT",
    "BoundsOverTime",
    "Narrowing",
    "ParameterBound",
    "bounds_over_time",
    "cramer_rao",
    "cramer_rao_segments",
    "narrowing",
    "sensitivity",
]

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


class BoundsOverTime(NamedTuple):
    """The bound after each of several lengths of a planned record.

    Attributes
    ----------
    times_s
        The lengths, s from the start, increasing, the last the whole record; shape
        ``(M,)``.
    bounds
        The bound on the first ``times_s[i]`` of the record, one per length.
    """

    times_s: FloatArray
    bounds: list[ParameterBound]


def sensitivity(model: ProcessModel, u: npt.ArrayLike, ts: float) -> FloatArray:
    """The ``J`` of the bound: the noise-free output's derivative with respect to each
    parameter a fit estimates.

    Columns: the gain, deadtime and lag (those three first, by central differences),
    then the bias, the initial state and, for an integrating model, the initial ramp.

    Parameters
    ----------
    model
        The prior model (FOPDT or integrating), the point the derivative is taken at.
    u
        Planned MV deviations, one per sample, shape ``(N,)``.
    ts
        Sample interval, s.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, p)``, ``p`` 5 (6 for an integrating model); column ``j`` in PV units
        per unit of parameter ``j``.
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
    j_mat: FloatArray = np.column_stack(cols)
    return j_mat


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
    j_mat = sensitivity(model, u, ts)
    return _bound(j_mat.T @ j_mat, noise_sd)


def cramer_rao_segments(
    model: ProcessModel, us: Sequence[npt.ArrayLike], ts: float, noise_sd: float
) -> ParameterBound:
    """Cramér-Rao bound of the gain, deadtime and lag for several records fitted as the
    segments of one fit, each with its own bias and initial state (episodes of routine
    operation, several runs).

    Each segment's nuisance parameters are its own: its information about the gain,
    deadtime and lag is what is left once they are estimated (the Schur complement of
    its nuisance block), and the segments' add up.

    Parameters
    ----------
    model
        The model the bound is evaluated at (FOPDT or integrating).
    us
        Each segment's MV deviations from its first value, one per sample.
    ts
        Sample interval, s.
    noise_sd
        PV noise, standard deviation in PV units.
    """
    info = np.zeros((3, 3))
    for u in us:
        j_mat = sensitivity(model, u, ts)
        a, b = j_mat[:, :3], j_mat[:, 3:]
        bb = b.T @ b
        info += a.T @ a - a.T @ b @ np.linalg.pinv(bb) @ (b.T @ a)
    return _bound(info, noise_sd)


def bounds_over_time(
    model: ProcessModel, u: npt.ArrayLike, ts: float, noise_sd: float, points: int = 200
) -> BoundsOverTime:
    """The bound after each of ``points`` lengths of the record: how the intervals
    narrow as the planned test goes on.

    One sensitivity of the whole record; the information ``JᵀJ`` of each prefix is
    the running sum of its blocks of rows, so the last equals :func:`cramer_rao`'s.

    Parameters
    ----------
    model, u, ts, noise_sd
        As for :func:`cramer_rao`.
    points
        Lengths evaluated, evenly spaced up to the whole record (fewer when the record
        has fewer samples).

    Raises
    ------
    ValueError
        For an empty record or ``points`` below 1.
    """
    j_mat = sensitivity(model, u, ts)
    n = len(j_mat)
    if n == 0 or points < 1:
        raise ValueError(f"a bound over time needs samples and points, got {n} and {points}")
    stops = np.unique(np.clip(np.rint(np.linspace(n / points, n, points)), 1, n).astype(int))
    info = np.zeros((j_mat.shape[1], j_mat.shape[1]))
    bounds: list[ParameterBound] = []
    start = 0
    for stop in stops:
        block = j_mat[start:stop]
        info = info + block.T @ block
        start = stop
        bounds.append(_bound(info, noise_sd))
    return BoundsOverTime(stops.astype(float) * ts, bounds)


#: A narrowing predicted from a model is counted on only for a record whose own
#: intervals are within this many times the target: a linearised prediction holds near
#: the model it is taken at, not from a fit that has hardly seen the response (the stop
#: rule's ``count_return``, and signal design's time to the target with it).
NARROWING_LIMIT = 2.0


class Narrowing(NamedTuple):
    """How much a record's bound narrows when more samples follow it (each a ratio of
    the longer record's standard error to the record's own, at most 1).

    Attributes
    ----------
    gain
        The gain's.
    dynamics
        The response's: the larger of the deadtime's and the lag's standard errors.
    """

    gain: float
    dynamics: float


def narrowing(model: ProcessModel, u: npt.ArrayLike, ts: float, extra: int) -> Narrowing:
    """The bound of record ``u`` followed by ``extra`` samples of the MV back at its base
    (deviation 0: the return and the settle after it), against the bound of ``u`` alone.

    The noise cancels in the ratio. A figure the record alone does not determine, or
    does not determine after the extra samples either, narrows by 1 (nothing is
    counted on).

    Parameters
    ----------
    model
        The model the bound is evaluated at (FOPDT or integrating).
    u
        The MV's deviations from its base so far, one per sample, shape ``(N,)``.
    ts
        Sample interval, s.
    extra
        Samples that follow at the base.
    """
    du = np.asarray(u, dtype=float)
    j_mat = sensitivity(model, np.concatenate((du, np.zeros(max(extra, 0)))), ts)
    head = j_mat[: len(du)]
    now = _bound(head.T @ head, 1.0)
    later = _bound(j_mat.T @ j_mat, 1.0)

    def ratio(after: float, before: float) -> float:
        if not (math.isfinite(after) and math.isfinite(before) and before > 0.0):
            return 1.0
        return min(1.0, after / before)

    return Narrowing(
        ratio(later.gain, now.gain),
        ratio(max(later.deadtime_s, later.lag_s), max(now.deadtime_s, now.lag_s)),
    )


def _bound(info: FloatArray, noise_sd: float) -> ParameterBound:
    """The bound from an information matrix ``JᵀJ``: ``σ²`` times the first three
    diagonal entries of its (pseudo-)inverse.

    A parameter the record does not determine (its direction outside the matrix's
    range: the gain before the PV has answered at all) is unbounded, ``inf``, where the
    pseudo-inverse alone would say 0.
    """
    inv = np.linalg.pinv(info)
    var = noise_sd**2 * np.diag(inv)[:3]
    # info @ pinv(info) projects onto the range: e_i is inside it when its entry is 1.
    seen = np.abs(np.diag(info @ inv)[:3] - 1.0) < 1e-6
    se = np.where(seen, np.sqrt(np.maximum(var, 0.0)), math.inf)
    return ParameterBound(float(se[0]), float(se[1]), float(se[2]))
