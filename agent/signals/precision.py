"""How precisely a planned test will know its model: the Cramér-Rao bound as the test goes
on, against a target (a plan's ``stop_when``, or gain ±10 % and response ±25 %).

For the engineer choosing a signal kind, an amplitude and a length before anything moves:
the gain's and the response's 95 % half-widths at the end and after one hour, when the
target is first reached and after how many moves, and the amplitude or the length that
would reach it. Both follow from how the bound scales: as 1/amplitude (the PV's answer
scales with the MV's moves, the noise does not) and, over whole periods of the signal,
as 1/√time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.crb import NARROWING_LIMIT, bounds_over_time, narrowing
from agent.identify.models import ProcessModel
from agent.signals.schedule import Schedule

__all__ = ["DEFAULT_TARGET", "Precision", "precision"]

#: The target when a plan states none: gain ±10 %, response ±25 % (relative 95 %
#: half-widths, as ``stop_when.gain_ci95_rel`` and ``dynamics_ci95_rel`` say them).
DEFAULT_TARGET = (0.10, 0.25)
_Z95 = 1.959963984540054
_HOUR_S = 3600.0


@dataclass(frozen=True)
class Precision:
    """A schedule's predicted intervals against a target, at the expected noise.

    Of the MV alone, open loop: the bound of a fit of its PV against this schedule with
    the prior as the truth and the noise white. Other MVs moved at the same time, if
    uncorrelated, cost the fit little; a noise that is not white costs more.

    Attributes
    ----------
    amplitude
        The schedule's amplitude, MV units.
    gain_target, dynamics_target
        The relative 95 % half-widths aimed at (fractions).
    gain_ci95_rel, dynamics_ci95_rel
        Predicted at the schedule's end (fractions): the gain's 95 % half-width over
        the gain, and the response's, ``1.96 · max(σθ, στ) / (θ + τ)`` (a deadtime or a
        lag known to ±δ alone moves the step response by ``δ/(θ + τ)`` of its area, the
        grade's dynamics term). ``inf`` when the record does not determine them.
    gain_ci95_rel_1h
        The gain's after the first hour of the schedule (``None`` for a shorter one).
    time_to_target_s
        When both are within the target and one settling time ``θ + 4τ`` of the prior
        has passed, s from the start of the schedule (the settling time itself when the
        bound is met sooner, else to within 1/200 of the schedule's length); ``None``
        when not within the schedule. Counting a return (``after_s``, the stop rule's
        ``count_return``): when the record left by stopping then, the MV returned and
        ``after_s`` recorded, is within the target, its own bound within
        :data:`~agent.identify.crb.NARROWING_LIMIT` times it, and the settle completes
        one settling time.
    moves_to_target
        Moves made by then (``None`` likewise).
    amplitude_for_target
        The amplitude that would reach the target at the schedule's end, the same
        moves scaled, MV units: ``amplitude`` times the worst of predicted over target
        (exact for a PRBS, a GBN and steps the envelope does not clip; a doublet's
        pulses narrow as its amplitude grows, so for doublets a first guess).
    duration_for_target_s
        The length that would reach it at ``amplitude``, s: ``time_to_target_s`` when
        within the schedule, else the end's worst ratio squared times the schedule's
        length (the signal played on, the bound shrinking as 1/√time: within a few per
        cent for a PRBS or a GBN played again), at least one settling time.
    settling_time_s
        The prior's ``θ + 4τ``, s: no target is reached sooner.
    """

    amplitude: float
    gain_target: float
    dynamics_target: float
    gain_ci95_rel: float
    dynamics_ci95_rel: float
    gain_ci95_rel_1h: float | None
    time_to_target_s: float | None
    moves_to_target: int | None
    amplitude_for_target: float
    duration_for_target_s: float
    settling_time_s: float

    @property
    def worst_ratio(self) -> float:
        """The worst of predicted over target at the end: at most 1 when the target is met
        (then by how much it is beaten), above 1 by how far it is missed."""
        return max(
            self.gain_ci95_rel / self.gain_target, self.dynamics_ci95_rel / self.dynamics_target
        )


def precision(
    schedule: Schedule,
    amplitude: float,
    ts: float,
    prior: ProcessModel,
    noise_sd: float,
    target: tuple[float, float] = DEFAULT_TARGET,
    after_s: float = 0.0,
) -> Precision:
    """The predicted intervals of ``schedule`` as it is played, against ``target``.

    Parameters
    ----------
    schedule
        The planned schedule.
    amplitude
        Its amplitude, MV units (what :attr:`Precision.amplitude_for_target` scales).
    ts
        Scan interval, s.
    prior
        Prior model of the PV against this MV (open loop), the point of the bound.
    noise_sd
        Expected PV noise, standard deviation in PV units.
    target
        Relative 95 % half-widths of the gain and of the response aimed at (fractions).
    after_s
        Recorded after a stop, the MV back at its base, s: the time to the target
        counts it, as a plan's ``stop_when.count_return`` does (0: the schedule alone).

    Raises
    ------
    ValueError
        For a target, an amplitude or a noise that is not positive.
    """
    gain_target, dyn_target = target
    if not (gain_target > 0 and dyn_target > 0 and amplitude > 0 and noise_sd > 0):
        raise ValueError(
            f"precision needs a positive target, amplitude and noise; got target "
            f"{target}, amplitude {amplitude}, noise_sd {noise_sd}"
        )
    u = schedule.sample(ts) - schedule.base
    times, bounds = bounds_over_time(prior, u, ts, noise_sd)
    gain = abs(prior.gain)
    scale = prior.deadtime_s + prior.lag_s
    g_rel = np.array([_Z95 * b.gain / gain if gain > 0 else math.inf for b in bounds])
    d_rel = np.array(
        [_Z95 * max(b.deadtime_s, b.lag_s) / scale if scale > 0 else math.inf for b in bounds]
    )
    # The bound only narrows as rows are added: once met it stays met, so the target is
    # reached at the later of the first length that meets it and one settling time.
    settle = prior.deadtime_s + 4.0 * prior.lag_s
    met = (g_rel <= gain_target) & (d_rel <= dyn_target)
    first = float(times[int(np.argmax(met))]) if met.any() else math.inf
    when = max(first, settle) if max(first, settle) <= times[-1] else None
    if after_s > 0.0:
        returned = _returned_at(prior, u, ts, times, g_rel, d_rel, target, settle, after_s)
        if returned is not None and (when is None or returned < when):
            when = returned
    one_hour = None
    if times[-1] >= _HOUR_S:
        at_hour = float(np.interp(_HOUR_S, times, g_rel))
        one_hour = at_hour if math.isfinite(at_hour) else math.inf
    worst = max(float(g_rel[-1]) / gain_target, float(d_rel[-1]) / dyn_target)
    length = when if when is not None else max(settle, float(times[-1]) * worst**2)
    return Precision(
        amplitude=amplitude,
        gain_target=gain_target,
        dynamics_target=dyn_target,
        gain_ci95_rel=float(g_rel[-1]),
        dynamics_ci95_rel=float(d_rel[-1]),
        gain_ci95_rel_1h=one_hour,
        time_to_target_s=when,
        moves_to_target=_moves_before(schedule, when) if when is not None else None,
        amplitude_for_target=amplitude * worst,
        duration_for_target_s=length,
        settling_time_s=settle,
    )


def _returned_at(
    prior: ProcessModel,
    u: npt.NDArray[np.float64],
    ts: float,
    times: npt.NDArray[np.float64],
    g_rel: npt.NDArray[np.float64],
    d_rel: npt.NDArray[np.float64],
    target: tuple[float, float],
    settle: float,
    after_s: float,
) -> float | None:
    """The first length of the schedule at which stopping, returning the MV and
    recording ``after_s`` would leave a record within ``target`` (the stop rule's
    ``count_return``), s; ``None`` when none does. Only lengths whose own bound is
    within :data:`NARROWING_LIMIT` times the target are tried, in order."""
    gain_target, dyn_target = target
    extra = round(after_s / ts)
    for at, g, d in zip(times, g_rel, d_rel, strict=True):
        if at + after_s < settle - 1e-9:
            continue
        if not (g <= NARROWING_LIMIT * gain_target and d <= NARROWING_LIMIT * dyn_target):
            continue
        n = narrowing(prior, u[: round(at / ts)], ts, extra)
        if g * n.gain <= gain_target and d * n.dynamics <= dyn_target:
            return float(at)
    return None


def _moves_before(schedule: Schedule, time_s: float) -> int:
    """Changes of the MV made before ``time_s`` (s from the start of the schedule)."""
    values = np.asarray(schedule.values, dtype=float)
    before = np.concatenate(([schedule.base], values[:-1]))
    at = np.asarray(schedule.times_s, dtype=float)[values != before]
    return int(np.sum(at < time_s - 1e-9))
