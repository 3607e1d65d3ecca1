"""A readable one-screen summary of a fit, in minutes or seconds as asked."""

from __future__ import annotations

from typing import Literal

import numpy as np

from agent.identify.models import ProcessModel
from agent.identify.results import FitResult, PathResult

__all__ = ["describe_response", "format_time", "summary"]

TimeUnit = Literal["min", "s"]

_KIND = {"fopdt": "FOPDT", "sopdt": "second order with lead", "integrating": "integrating"}
#: Times shorter than this are shown as 0 (a fit bounded at zero lands a hair above it).
SHOWN_AS_ZERO_S = 5e-4


def format_time(seconds: float, unit: TimeUnit) -> str:
    """A time for people: 4 significant figures in ``unit``, and 0 for anything under a
    millisecond (a deadtime of ``6.4e-20 min`` is none).

    Parameters
    ----------
    seconds
        The time, s.
    unit
        ``min`` or ``s``.
    """
    if abs(seconds) < SHOWN_AS_ZERO_S:
        seconds = 0.0
    return f"{seconds / 60.0:.4g} min" if unit == "min" else f"{seconds:.4g} s"


_t = format_time


def describe_response(model: ProcessModel, pv: str, mv: str) -> str:
    """A model's step response in words, as an engineer would say it: the deadtime, and
    an overshoot (a lead above the lag: a fast path the slow one partly undoes, such as an
    O2 trim taking back some of the fuel's effect) or an inverse start, then where it
    settles and when.

    Parameters
    ----------
    model
        The model.
    pv, mv
        Their names, for the sentence.
    """
    gain = model.gain
    if model.type == "integrating":
        return (
            f"{pv} ramps at {gain:.3g} per s per unit of {mv} after "
            f"{format_time(model.deadtime_s, 'min')}"
        )
    settle = model.settling_time_s()
    horizon = max(settle, model.deadtime_s + 1.0)
    dt = horizon / 2000.0
    y = np.asarray(model.step_response(dt, horizon).coefficients, dtype=float)
    t = dt * np.arange(1, y.size + 1)
    after = f"after a deadtime of {format_time(model.deadtime_s, 'min')}"
    ends = f"settles at {gain:.3g} per unit of {mv} within {format_time(settle, 'min')}"
    if gain != 0.0:
        k = int(np.argmax(y * np.sign(gain)))
        low = int(np.argmin(y * np.sign(gain)))
        if y[k] * np.sign(gain) > 1.02 * abs(gain):
            return (
                f"{pv} {after} overshoots to {y[k]:.3g} per unit of {mv} at "
                f"{format_time(t[k], 'min')}, then {ends}"
            )
        if y[low] * np.sign(gain) < -0.02 * abs(gain):
            return (
                f"{pv} {after} first moves the wrong way, to {y[low]:.3g} at "
                f"{format_time(t[low], 'min')}, then {ends}"
            )
    return f"{pv} {after} {ends}"


def _ci(path: PathResult, name: str, unit: TimeUnit | None) -> str:
    if name not in path.ci95:
        return ""
    lo, hi = path.ci95[name]
    if unit is None:
        return f"95% [{lo:.4g}, {hi:.4g}]"
    return f"95% [{_t(lo, unit)}, {_t(hi, unit)}]"


def summary(result: FitResult, unit: TimeUnit = "min") -> str:
    """The fit as text an engineer reads at a glance.

    Parameters
    ----------
    result
        A fit.
    unit
        Show times in minutes (``min``) or seconds (``s``).
    """
    m = result.metrics
    lines = []
    for path in result.paths:
        model = path.model
        head = f"{result.pv} against {path.mv}: {_KIND[model.type]} ({result.method})"
        lines.append(head)
        if result.choice is not None:
            lines.append(f"  chosen because {result.choice.reason}")
        lines.append(f"  response  {describe_response(model, result.pv, path.mv)}")
        gain_unit = "per s" if model.type == "integrating" else ""
        frac = (
            f"   dimensionless {path.gain_fraction:.4g}" if path.gain_fraction is not None else ""
        )
        lines.append(
            f"  gain      {model.gain:<10.4g}{gain_unit:<7}{_ci(path, 'gain', None)}{frac}"
        )
        prof = ""
        if path.deadtime_profile_ci95 is not None:
            lo, hi = path.deadtime_profile_ci95
            prof = f"   profile [{_t(lo, unit)}, {_t(hi, unit)}]"
        lines.append(
            f"  deadtime  {_t(model.deadtime_s, unit):<17}{_ci(path, 'deadtime_s', unit)}{prof}"
        )
        if model.lag_s > 0 or model.type != "integrating":
            lines.append(f"  lag       {_t(model.lag_s, unit):<17}{_ci(path, 'lag_s', unit)}")
        if model.type == "sopdt":
            lines.append(f"  lag 2     {_t(model.lag2_s, unit):<17}{_ci(path, 'lag2_s', unit)}")
            lines.append(f"  lead      {_t(model.lead_s, unit):<17}{_ci(path, 'lead_s', unit)}")
        val = (
            f"   validation {m.validation_fit_percent:.1f} %"
            if m.validation_fit_percent is not None
            else ""
        )
        lines.append(
            f"  grade {path.grade}   fit {m.fit_percent:.1f} %{val}   noise sd {m.noise_sd:.3g}"
            f"   {m.n_samples} samples of {result.ts:g} s"
        )
        lines.extend(f"  warning: {w}" for w in (*path.warnings, *result.warnings))
    return "\n".join(lines)
