"""Design every MV's schedule of a plan, and compare the signal kinds.

The one place that turns a plan's ``signal`` section into a :class:`Schedule`; the run
(later) and ``stepagent design`` both call it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from agent.errors import SignalDesignError
from agent.plan import MvPlan, Plan
from agent.signals.analysis import DesignReport, correlation_bound, report
from agent.signals.closed_loop import SignalTiming
from agent.signals.designs import doublets, gbn, prbs, steps
from agent.signals.precision import DEFAULT_TARGET
from agent.signals.recommend import recommend
from agent.signals.schedule import MvEnvelope, Schedule

__all__ = ["MvDesign", "design_mv", "design_plan"]


@dataclass(frozen=True)
class MvDesign:
    """The chosen schedule of one MV, and the alternatives for comparison.

    Attributes
    ----------
    mv
        The node written (``TIC-101.OP``).
    schedule
        The schedule of the plan's signal kind.
    report
        Its figures.
    alternatives
        The other kinds, designed for the same duration: ``{kind: report or refusal}``.
    recommended
        The kind that reaches the plan's target (``stop_when``, default gain ±10 % and
        response ±25 %) soonest, or the closest when none does; ``None`` when no
        interval is predicted (no prior noise, a closed-loop test).
    recommendation
        Why, in words and numbers: when each kind reaches the target, or the amplitude
        and the length each would need.
    early_end
        A plan with ``stop_when`` and a PRBS: when its test would end on its own (the
        target reached, one signal period and ``min_duration_s`` passed), and, when the
        period is what holds it back, how many periods would let it end sooner; empty
        otherwise.
    """

    mv: str
    schedule: Schedule
    report: DesignReport
    alternatives: dict[str, DesignReport | str]
    recommended: str | None
    recommendation: str
    early_end: str = ""


def design_mv(
    plan: Plan,
    mv: MvPlan,
    kind: str,
    base: float,
    duration_s: float | None = None,
    index: int = 0,
) -> Schedule:
    """The schedule of one kind for one MV of the plan, centred on ``base``.

    ``index`` is the MV's place in the plan: each MV gets its own PRBS shift and GBN or
    step seed, so several MVs moved together stay uncorrelated.

    Raises
    ------
    SignalDesignError
        When the kind cannot fit the MV's envelope.
    """
    env = mv.envelope(plan.scan_s, plan.signal_duration_s())
    timing = mv.timing(plan.scan_s)
    length = duration_s if duration_s is not None else env.max_duration_s
    try:
        sch = _design_kind(kind, mv, base, env, timing, length, index)
    except SignalDesignError as exc:
        # A duration refusal ("... min allowed") of a closed-loop test: say which
        # settling time asked for that long.
        if mv.write == "SP" and timing.note and "allowed" in str(exc):
            raise SignalDesignError(f"{exc} ({timing.note})") from exc
        raise
    # The designs work within 1e-9 of the limits; the guard allows none: clip the
    # rounding (base - amplitude landing a hair below low) so every value is inside.
    rule = f"{timing.note}; {sch.rule}" if mv.write == "SP" and timing.note else sch.rule
    values = tuple(min(max(v, env.low), env.high) for v in sch.values)
    return replace(sch, values=values, rule=rule)


def _design_kind(
    kind: str,
    mv: MvPlan,
    base: float,
    env: MvEnvelope,
    timing: SignalTiming,
    length: float,
    index: int,
) -> Schedule:
    """One kind of schedule for ``mv``, timed from ``timing``."""
    theta, lag = timing.deadtime_s, timing.lag_s
    sig = mv.signal
    name = mv.node
    seed = sig.seed + 7919 * index
    sch: Schedule
    if kind == "prbs":
        # Shifted copies of one m-sequence: uncorrelated at lags below the shift.
        shift = index * max(1, round((theta + 4.0 * lag) / max(env.min_hold_s, 1.0)) + 1)
        sch = prbs(
            name, base, sig.amplitude, env, theta, lag, periods=sig.periods, shift_bits=shift
        )
    elif kind == "gbn":
        sch = gbn(name, base, sig.amplitude, env, theta, lag, length, seed=seed)
    elif kind == "steps":
        sch = steps(name, base, sig.amplitude, env, theta, lag, length, seed=seed)
    elif kind == "doublets":
        if mv.prior is None or sig.pv_margin is None:
            raise SignalDesignError(f"{name}: doublets need a prior and signal.pv_margin")
        sch = doublets(name, base, sig.amplitude, env, mv.prior.gain, theta, lag, sig.pv_margin)
    else:
        raise SignalDesignError(f"{name}: unknown signal kind {kind!r}")
    return sch


# Seeds tried for several MVs. Two GBNs of a few hundred switches pass the 2/√N bound
# at every lag in about 1 try in 20 (3 of the first 60 seeds for the heater's plan).
DESIGN_TRIES = 100


def design_plan(plan: Plan, bases: dict[str, float] | None = None) -> list[MvDesign]:
    """Schedules of every MV (see :func:`_design_once`); for several MVs with random
    signals, seeds are tried until the schedules are uncorrelated (at most
    :data:`DESIGN_TRIES` tries).

    Raises
    ------
    SignalDesignError
        When a signal cannot fit, or no seed makes the MVs uncorrelated.
    """
    last: SignalDesignError | None = None
    for attempt in range(DESIGN_TRIES if len(plan.mvs) > 1 else 1):
        try:
            return _design_once(plan, bases, attempt)
        except SignalDesignError as exc:
            if "correlate" not in str(exc):
                raise
            last = exc
    assert last is not None  # the loop ran and every try correlated
    raise last


def _design_once(plan: Plan, bases: dict[str, float] | None, attempt: int) -> list[MvDesign]:
    """Schedules of every MV, each centred on its current value (default: mid-range);
    once they are uncorrelated, each compared with the other kinds.

    Parameters
    ----------
    plan
        The plan.
    bases
        ``{node: current value}`` read from the DCS; offline, the middle of the limits.
    attempt
        Added to every seed (a new try when MVs correlate).
    """
    centres = [(bases or {}).get(mv.node, (mv.low + mv.high) / 2.0) for mv in plan.mvs]
    chosen = [
        design_mv(plan, mv, mv.signal.kind, base, index=index + 101 * attempt)
        for index, (mv, base) in enumerate(zip(plan.mvs, centres, strict=True))
    ]
    _check_uncorrelated(plan, chosen)
    return [
        _compare(plan, mv, base, sch, index + 101 * attempt)
        for index, (mv, base, sch) in enumerate(zip(plan.mvs, centres, chosen, strict=True))
    ]


def _compare(plan: Plan, mv: MvPlan, base: float, chosen: Schedule, index: int) -> MvDesign:
    """The chosen schedule's figures beside the other kinds' (designed for its duration),
    and the kind recommended for the plan's target."""
    # The prior is PV against OP: it predicts an open-loop test. In a closed-loop
    # test the PV follows the SP, so no prediction is made from it.
    open_loop = mv.prior is not None and mv.write == "OP"
    prior = mv.prior.model() if open_loop and mv.prior else None
    noise = mv.prior.noise_sd if open_loop and mv.prior else None
    stop = plan.stop_when
    target = (stop.gain_ci95_rel, stop.dynamics_ci95_rel) if stop else DEFAULT_TARGET
    amplitude = mv.signal.amplitude
    # A stop rule counting the return: the record left once the MV is back and settled.
    after = plan.after_duration_s() if stop is not None and stop.count_return else 0.0

    def figures(sch: Schedule) -> DesignReport:
        return report(mv.node, sch, plan.scan_s, prior, noise, amplitude, target, after)

    rep = figures(chosen)
    alternatives: dict[str, DesignReport | str] = {}
    kinds = ["prbs", "gbn", "steps"] + (["doublets"] if mv.signal.pv_margin else [])
    for kind in kinds:
        if kind == mv.signal.kind:
            continue
        try:
            alternatives[kind] = figures(design_mv(plan, mv, kind, base, chosen.duration_s, index))
        except SignalDesignError as exc:
            alternatives[kind] = str(exc)
    env = mv.envelope(plan.scan_s, plan.signal_duration_s())
    reports = {chosen.kind: rep, **alternatives}
    earliest = None
    if stop is not None:  # a PRBS stops only after a whole period
        earliest = {
            k: max(stop.min_duration_s, r.duration_s / mv.signal.periods if k == "prbs" else 0.0)
            for k, r in reports.items()
            if not isinstance(r, str)
        }
    choice = recommend(reports, env, base, earliest)
    early = _early_end(plan, mv, chosen, rep)
    return MvDesign(mv.node, chosen, rep, alternatives, choice.kind, choice.reason, early)


#: Most PRBS periods suggested for a test that may end early: more, in the same length,
#: cut the register to a few bits (a period of a few switches, poor low frequencies).
MAX_PERIODS = 6


def _early_end(plan: Plan, mv: MvPlan, chosen: Schedule, rep: DesignReport) -> str:
    """When a PRBS test with ``stop_when`` would end on its own, predicted: the latest of
    the target (Cramér-Rao), one signal period and ``min_duration_s``; and, when the
    period holds it back, the periods that would let it end sooner (each still one
    settling time long at least)."""
    stop, p = plan.stop_when, rep.precision
    if stop is None or p is None or chosen.kind != "prbs":
        return ""
    period = chosen.duration_s / mv.signal.periods
    if p.time_to_target_s is None:
        return (
            f"with stop_when it would not end early: the target is not predicted within the "
            f"{chosen.duration_s / 60:.0f} min of its signal"
        )
    # The time to the target holds the settling rule (and, counting the return, the
    # settle recorded after it); a period is still one settling time long at least.
    needed = max(p.time_to_target_s, stop.min_duration_s)
    ends = max(needed, period)
    text = (
        f"with stop_when it would end after about {ends / 60:.0f} min of its "
        f"{chosen.duration_s / 60:.0f} (target predicted at {p.time_to_target_s / 60:.0f} min, "
        f"one signal period {period / 60:.0f} min, min_duration {stop.min_duration_s / 60:g} min)"
    )
    k = min(MAX_PERIODS, math.floor(chosen.duration_s / max(needed, p.settling_time_s)))
    if period > needed and k > mv.signal.periods:
        text += (
            f"; signal.periods {k} (about {chosen.duration_s / k / 60:.0f} min each) would let "
            f"it end after about {max(needed, chosen.duration_s / k) / 60:.0f} min"
        )
    return text


def _check_uncorrelated(plan: Plan, scheds: list[Schedule]) -> None:
    """Refuse MVs whose schedules correlate above 2/√N over the lags that matter."""
    if len(scheds) < 2:
        return
    settle = plan.settling_time_s() or 10.0 * plan.scan_s
    # Judged at the fastest the signals can switch (the shortest minimum hold): samples
    # closer than that are not independent, and N counts independent samples.
    dt = max(plan.scan_s, min(mv.min_hold_s for mv in plan.mvs))
    dt = round(dt / plan.scan_s) * plan.scan_s
    lags = max(1, round(settle / dt))
    n = min(len(s.sample(dt)) for s in scheds)
    bound = 2.0 / math.sqrt(n)
    worst = correlation_bound(scheds, dt, lags)
    if worst >= bound:
        raise SignalDesignError(
            f"the MVs' schedules correlate up to {worst:.3f} over {lags} lags of {dt:g} s, "
            f"above 2/√N = {bound:.3f}; use PRBS (shifted copies) or GBN for several MVs"
        )
