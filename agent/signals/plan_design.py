"""Design every MV's schedule of a plan, and compare the signal kinds.

The one place that turns a plan's ``signal`` section into a :class:`Schedule`; the run
(later) and ``stepagent design`` both call it.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.errors import SignalDesignError
from agent.plan import MvPlan, Plan
from agent.signals.analysis import DesignReport, report
from agent.signals.designs import doublets, gbn, prbs, steps
from agent.signals.schedule import Schedule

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
    """

    mv: str
    schedule: Schedule
    report: DesignReport
    alternatives: dict[str, DesignReport | str]


def design_mv(
    plan: Plan, mv: MvPlan, kind: str, base: float, duration_s: float | None = None
) -> Schedule:
    """The schedule of one kind for one MV of the plan, centred on ``base``.

    Raises
    ------
    SignalDesignError
        When the kind cannot fit the MV's envelope.
    """
    env = mv.envelope(plan.scan_s, plan.max_duration_s)
    sig = mv.signal
    theta = mv.prior.deadtime_s if mv.prior else 0.0
    lag = mv.prior.lag_s if mv.prior else plan.scan_s
    length = duration_s if duration_s is not None else plan.max_duration_s
    name = mv.node
    if kind == "prbs":
        return prbs(name, base, sig.amplitude, env, theta, lag, periods=sig.periods)
    if kind == "gbn":
        return gbn(name, base, sig.amplitude, env, theta, lag, length, seed=sig.seed)
    if kind == "steps":
        return steps(name, base, sig.amplitude, env, theta, lag, length, seed=sig.seed)
    if kind == "doublets":
        if mv.prior is None or sig.pv_margin is None:
            raise SignalDesignError(f"{name}: doublets need a prior and signal.pv_margin")
        return doublets(name, base, sig.amplitude, env, mv.prior.gain, theta, lag, sig.pv_margin)
    raise SignalDesignError(f"{name}: unknown signal kind {kind!r}")


def design_plan(plan: Plan, bases: dict[str, float] | None = None) -> list[MvDesign]:
    """Schedules of every MV, each centred on its current value (default: mid-range).

    Parameters
    ----------
    plan
        The plan.
    bases
        ``{node: current value}`` read from the DCS; offline, the middle of the limits.

    Raises
    ------
    SignalDesignError
        When the plan's own signal kind cannot fit.
    """
    out = []
    for mv in plan.mvs:
        base = (bases or {}).get(mv.node, (mv.low + mv.high) / 2.0)
        # The prior is PV against OP: it predicts an open-loop test. In a closed-loop
        # test the PV follows the SP, so no prediction is made from it.
        open_loop = mv.prior is not None and mv.write == "OP"
        prior = mv.prior.model() if open_loop and mv.prior else None
        noise = mv.prior.noise_sd if open_loop and mv.prior else None
        chosen = design_mv(plan, mv, mv.signal.kind, base)
        rep = report(mv.node, chosen, plan.scan_s, prior, noise)
        alternatives: dict[str, DesignReport | str] = {}
        kinds = ["prbs", "gbn", "steps"] + (["doublets"] if mv.signal.pv_margin else [])
        for kind in kinds:
            if kind == mv.signal.kind:
                continue
            try:
                alt = design_mv(plan, mv, kind, base, chosen.duration_s)
                alternatives[kind] = report(mv.node, alt, plan.scan_s, prior, noise)
            except SignalDesignError as exc:
                alternatives[kind] = str(exc)
        out.append(MvDesign(mv.node, chosen, rep, alternatives))
    return out
