"""What a planned test will do: correlations, predicted PV excursion and gain interval,
and how precisely it will know the model against a target (:mod:`agent.signals.precision`).

For the engineer choosing between signal kinds, before anything moves.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.crb import cramer_rao
from agent.identify.models import ProcessModel
from agent.signals.precision import DEFAULT_TARGET, Precision, precision
from agent.signals.schedule import Schedule

__all__ = ["DesignReport", "autocorrelation", "max_cross_correlation", "report"]

FloatArray = npt.NDArray[np.float64]


def autocorrelation(x: npt.ArrayLike, max_lag: int) -> FloatArray:
    """Normalised autocorrelation of a sampled signal at lags ``0..max_lag``."""
    raw = np.asarray(x, dtype=float)
    v = raw - float(np.mean(raw))
    n = len(v)
    denom = float(v @ v) or 1.0
    out: FloatArray = np.array([float(v[: n - k] @ v[k:]) / denom for k in range(max_lag + 1)])
    return out


def max_cross_correlation(a: npt.ArrayLike, b: npt.ArrayLike, max_lag: int) -> float:
    """Largest |normalised cross-correlation| of two signals over lags ``−max_lag..max_lag``."""
    ra, rb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    x, y = ra - float(np.mean(ra)), rb - float(np.mean(rb))
    n = len(x)
    denom = math.sqrt(float(x @ x) * float(y @ y)) or 1.0
    best = 0.0
    for k in range(-max_lag, max_lag + 1):
        c = float(x[max(0, -k) : n - max(0, k)] @ y[max(0, k) : n - max(0, -k)]) / denom
        best = max(best, abs(c))
    return best


@dataclass(frozen=True)
class DesignReport:
    """The figures of one MV's planned schedule.

    Attributes
    ----------
    mv
        The MV.
    kind, rule
        Signal kind and how it was timed.
    duration_s
        Test length, s.
    moves
        Number of moves.
    largest_move
        Largest single move, MV units.
    autocorrelation_lag1
        Autocorrelation at one scan (close to 1: a slow signal).
    pv_excursion
        Predicted largest PV deviation with the prior model, PV units (``None`` without
        a prior).
    gain_ci95_halfwidth
        Narrowest 95 % half-interval of the gain at the expected noise (Cramér-Rao),
        gain units (``None`` without a prior).
    precision
        The predicted intervals against the target as the test goes on (``None``
        without a prior, its noise or the signal's amplitude).
    """

    mv: str
    kind: str
    rule: str
    duration_s: float
    moves: int
    largest_move: float
    autocorrelation_lag1: float
    pv_excursion: float | None
    gain_ci95_halfwidth: float | None
    precision: Precision | None = None


def report(
    mv: str,
    schedule: Schedule,
    ts: float,
    prior: ProcessModel | None = None,
    noise_sd: float | None = None,
    amplitude: float | None = None,
    target: tuple[float, float] = DEFAULT_TARGET,
    after_s: float = 0.0,
) -> DesignReport:
    """Figures of a schedule and, with a prior, its predicted outcome.

    Parameters
    ----------
    mv
        The MV's name.
    schedule
        The plan.
    ts
        Scan interval, s.
    prior
        Prior model of the PV against this MV.
    noise_sd
        Expected PV noise (standard deviation, PV units), for the gain interval.
    amplitude
        The signal's amplitude, MV units, for the precision against ``target``.
    target
        Relative 95 % half-widths of the gain and of the response aimed at (fractions).
    after_s
        Recorded after a stop with the MV returned, s, counted toward the time to the
        target (a plan's ``stop_when.count_return``; see :func:`precision`).
    """
    u = schedule.sample(ts) - schedule.base
    excursion = None
    halfwidth = None
    predicted = None
    if prior is not None:
        excursion = float(np.max(np.abs(prior.simulate(u, ts))))
        if noise_sd is not None and noise_sd > 0:
            halfwidth = cramer_rao(prior, u, ts, noise_sd).gain_ci95_halfwidth
            if amplitude is not None:
                predicted = precision(schedule, amplitude, ts, prior, noise_sd, target, after_s)
    moves = schedule.moves
    return DesignReport(
        mv=mv,
        kind=schedule.kind,
        rule=schedule.rule,
        duration_s=schedule.duration_s,
        moves=int(moves.size),
        largest_move=float(np.max(np.abs(moves))) if moves.size else 0.0,
        autocorrelation_lag1=float(autocorrelation(u, 1)[1]) if len(u) > 1 else 1.0,
        pv_excursion=excursion,
        gain_ci95_halfwidth=halfwidth,
        precision=predicted,
    )


def correlation_bound(schedules: Sequence[Schedule], ts: float, max_lag: int) -> float:
    """Largest cross-correlation between any two MVs' schedules over the lags that matter."""
    samples = [s.sample(ts) for s in schedules]
    n = min(len(x) for x in samples)
    best = 0.0
    for i in range(len(samples)):
        for j in range(i + 1, len(samples)):
            best = max(best, max_cross_correlation(samples[i][:n], samples[j][:n], max_lag))
    return best
