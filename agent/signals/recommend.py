"""Which signal kind to play, and why: the one whose predicted intervals reach the target
soonest, or, when none does, the closest, with the amplitude or length each would need.

Reads the :class:`~agent.signals.precision.Precision` of every kind designed for one MV
and says its choice in words and numbers, for the engineer and the operator who approve
the test.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from agent.signals.analysis import DesignReport
from agent.signals.precision import Precision
from agent.signals.schedule import MvEnvelope

__all__ = ["Recommendation", "recommend"]

#: Kinds that swing from +amplitude to −amplitude in one move (twice the amplitude).
_SWINGING = frozenset({"prbs", "gbn", "doublets"})


@dataclass(frozen=True)
class Recommendation:
    """The kind to play for one MV.

    Attributes
    ----------
    kind
        The kind recommended, ``None`` when no interval is predicted (no prior, no
        ``noise_sd``, a closed-loop test).
    reason
        Why, in words and numbers (or why there is no recommendation).
    """

    kind: str | None
    reason: str


def _amplitude_allowed(kind: str, env: MvEnvelope, base: float) -> tuple[float, str]:
    """The largest amplitude the envelope allows a kind about ``base``, and what sets it.

    The limits allow ``min(base − low, high − base)`` (``(high − low)/2`` at mid-range);
    a PRBS, a GBN and a doublet also swing twice the amplitude in one move, so at most
    ``max_move/2``.

    Returns
    -------
    tuple
        ``(amplitude, what sets it)``, MV units and words.
    """
    room = min(base - env.low, env.high - base)
    if kind in _SWINGING and env.max_move / 2.0 < room:
        return env.max_move / 2.0, f"max_move {env.max_move:g} allows"
    return room, f"the limits {env.low:g} .. {env.high:g} allow"


def recommend(
    reports: Mapping[str, DesignReport | str],
    env: MvEnvelope,
    base: float,
    earliest_stop_s: Mapping[str, float] | None = None,
) -> Recommendation:
    """The kind reaching the target soonest (ties: the tighter intervals at the end, then
    fewer moves), with its reason.

    Parameters
    ----------
    reports
        ``{kind: report, or the reason it was refused}`` for one MV, every kind designed.
    env
        The MV's envelope (what amplitude and length it allows).
    base
        The MV's value the schedules are centred on, MV units.
    earliest_stop_s
        For a plan with ``stop_when``: ``{kind: test time before which its stop rule
        cannot end the test, s}`` (one signal period of a PRBS, ``min_duration_s``).
        Kinds are then ranked by when the test would end, the later of that and the
        target: a PRBS of long periods reaches the target early but is not let stop.
    """
    judged = {
        k: r.precision
        for k, r in reports.items()
        if not isinstance(r, str) and r.precision is not None
    }
    if not judged:
        return Recommendation(
            None,
            "no recommendation: intervals are predicted only for an open-loop test (the OP "
            "moved) with a prior and its noise_sd (the expected PV noise)",
        )
    refused = [f"{k} refused" for k, r in reports.items() if isinstance(r, str)]
    first = next(iter(judged.values()))
    goal = f"gain ±{_pct(first.gain_target)} % and response ±{_pct(first.dynamics_target)} %"
    reached = {k: p for k, p in judged.items() if p.time_to_target_s is not None}
    if reached:
        ends = {k: _stop_s(p, (earliest_stop_s or {}).get(k, 0.0)) for k, p in reached.items()}
        # Sooner; then the tighter intervals at the schedule's end (where both reach
        # the target after one settling time the bound alone cannot tell them apart:
        # the efficiency bench's steps ended as soon as a GBN, with intervals 1.5 to 3
        # times as wide, and one test in 20 ran 2.8 h instead of 21 min); then fewer moves.
        best = min(
            reached,
            key=lambda k: (ends[k], reached[k].worst_ratio, reached[k].moves_to_target or 0),
        )
        p = reached[best]
        others = [_when(k, q, reports, ends.get(k)) for k, q in judged.items() if k != best]
        others += refused
        spare = ""
        if p.amplitude_for_target < p.amplitude:
            spare = (
                f"; ±{p.amplitude_for_target:.2g} instead of ±{p.amplitude:g} would reach it by "
                f"the end of its {_span(_duration(reports[best]))}"
            )
        at = p.time_to_target_s or 0.0
        settled = ""
        if math.isclose(at, p.settling_time_s):
            settled = ", one settling time,"
        elif at < p.settling_time_s:  # counting the return: its settle completes one
            settled = ", then the return and its settle,"
        held = ""
        if ends[best] > at:
            held = f", its stop_when letting it end after {_span(ends[best])}"
        return Recommendation(
            best,
            f"{best}: reaches {goal} in {_span(at)}{settled} after {_moves(p.moves_to_target)}"
            + held
            + (f" ({', '.join(others)})" if others else "")
            + spare,
        )
    best = min(judged, key=lambda k: (judged[k].worst_ratio, _duration(reports[k])))
    p = judged[best]
    order = [best] + [k for k in judged if k != best]
    needs = [_need(k, judged[k], env, base, _duration(reports[k])) for k in order] + refused
    return Recommendation(
        best,
        f"{best}, the closest: no kind reaches {goal} within its schedule; {best} ends at gain "
        f"±{_pct(p.gain_ci95_rel)} % and response ±{_pct(p.dynamics_ci95_rel)} %; to reach "
        f"the target {'; '.join(needs)}",
    )


def _stop_s(p: Precision, earliest_s: float) -> float:
    """When a test of this kind would end: at the target, or later if its stop rule
    holds it (a whole signal period, ``min_duration_s``), s."""
    return max(p.time_to_target_s or 0.0, earliest_s)


def _when(
    kind: str, p: Precision, reports: Mapping[str, DesignReport | str], ends_s: float | None
) -> str:
    """When another kind reaches the target (and ends, when its stop rule holds it
    longer), or that it does not."""
    if p.time_to_target_s is None:
        return f"{kind} not within the {_span(_duration(reports[kind]))} planned"
    text = f"{kind} {_span(p.time_to_target_s)} after {_moves(p.moves_to_target)}"
    if ends_s is not None and ends_s > p.time_to_target_s:
        text += f", ending after {_span(ends_s)}"
    return text


def _need(kind: str, p: Precision, env: MvEnvelope, base: float, planned_s: float) -> str:
    """The amplitude and the length one kind would need, and what the envelope allows."""
    allowed, by = _amplitude_allowed(kind, env, base)
    amp = f"{kind} needs ±{p.amplitude_for_target:.3g} instead of ±{p.amplitude:g}"
    if p.amplitude_for_target > allowed + 1e-9:
        amp += f", above the ±{allowed:g} {by}"
    elif kind == "steps" and 2.0 * p.amplitude_for_target > env.max_move + 1e-9:
        # Steps alternate in direction: a move up to twice the amplitude, clipped.
        amp += f" (more: its moves would be clipped to max_move {env.max_move:g})"
    length = p.duration_for_target_s
    if not math.isfinite(length):
        return f"{amp} (no length would do: the record does not determine the model)"
    where = f"beyond the {_span(planned_s)} planned"
    if length > env.max_duration_s + 1e-9:
        where += f" and the {_span(env.max_duration_s)} allowed"
    return f"{amp}, or about {_span(length)} at ±{p.amplitude:g}, {where}"


def _moves(count: int | None) -> str:
    return "1 move" if count == 1 else f"{count} moves"


def _duration(report: DesignReport | str) -> float:
    return report.duration_s if not isinstance(report, str) else math.inf


def _pct(fraction: float) -> str:
    """A fraction as a percentage, two significant figures (``14``, ``0.33``)."""
    v = 100.0 * fraction
    if not math.isfinite(v):
        return "∞"
    return f"{v:.0f}" if v >= 10.0 else f"{v:.2g}"


def _span(seconds: float) -> str:
    """A duration: minutes below two hours (tenths below 100), else hours (tenths below 10)."""
    if seconds < 6000.0:
        return f"{seconds / 60:.1f} min"
    if seconds < 7200.0:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h" if seconds < 36000.0 else f"{seconds / 3600:.0f} h"
