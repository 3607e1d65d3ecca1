"""Soft CV limits: a designed move held or reversed to keep a CV inside them.

Beside its hard limits (which abort the test and return the MVs), a CV may have soft
limits. A CV is in trouble when it is beyond a soft limit, measured or predicted one
deadtime ahead from the moves already made (:func:`predicted_change`). Before each
designed move the writer asks :func:`relieve`: a move that would push a CV in trouble
further is *reversed* (the MV goes to the other side of its base instead, when that is
inside the MV's envelope and relieves every CV in trouble) or else *held* (not made).
Between designed moves it asks :func:`reversal` every scan: an MV whose level pushes a
CV in trouble is moved to the other side of its base (its minimum hold kept). A CV whose
model for that MV is unknown counts as pushed: the agent does not move what it cannot
judge while a CV is near its limit.

The models are the latest online refit's (a plan with ``stop_when``) or the priors: an
open-loop MV's prior for its PV (``prior.pv``, default the loop's own), and for a
closed-loop MV its own PV following the SP with the loop's timing (gain 1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import pandas as pd

from agent.identify.models import ProcessModel
from agent.identify.results import finite_or_none
from agent.plan import CvPlan, MvPlan, Plan
from agent.signals.analysis import max_cross_correlation

__all__ = [
    "Relief",
    "SoftState",
    "as_written",
    "model_map",
    "predicted_change",
    "relieve",
    "reversal",
    "trusted_models",
]


@dataclass(frozen=True)
class Relief:
    """A designed move changed for a soft limit.

    Attributes
    ----------
    node
        The MV written.
    asked
        The designed value.
    made
        The value written instead (a reversal), or ``None``: held.
    cv, side, limit
        The CV in trouble (the first, when several), ``high`` or ``low``, its soft limit.
    value, predicted
        The CV now and one deadtime ahead, PV units (NaN when no model predicts it).
    why
        In words.
    """

    node: str
    asked: float
    made: float | None
    cv: str
    side: str
    limit: float
    value: float
    predicted: float
    why: str

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (NaN as ``None``)."""

        return {
            "node": self.node,
            "asked": self.asked,
            "made": self.made,
            "cv": self.cv,
            "side": self.side,
            "limit": self.limit,
            "value": finite_or_none(self.value),
            "predicted": finite_or_none(self.predicted),
            "why": self.why,
        }


@dataclass(frozen=True)
class SoftState:
    """What the soft limits judge a move on, at one scan.

    Attributes
    ----------
    values
        The latest good value of each CV (a CV missing is not judged).
    histories
        Every MV's changes in force, as for :func:`predicted_change`.
    models
        :func:`model_map`.
    now_s
        Now, s from the run's start (the histories' clock).
    """

    values: Mapping[str, float]
    histories: Mapping[str, Sequence[tuple[float, float]]]
    models: Mapping[tuple[str, str], ProcessModel]
    now_s: float


def model_map(
    plan: Plan, fitted: Mapping[tuple[str, str], ProcessModel] | None = None
) -> dict[tuple[str, str], ProcessModel]:
    """``{(CV, MV node): model of the CV against the MV as written}``: the priors, then
    the online refit's models (``fitted``, keyed by CV and ``TAG.OP``) over them.

    Parameters
    ----------
    plan
        The plan (its MVs' priors and timing).
    fitted
        The latest refit's models, if any.
    """
    out: dict[tuple[str, str], ProcessModel] = {}
    for mv in plan.mvs:
        own = f"{mv.tag}.PV"
        if mv.write == "SP":
            timing = mv.timing(plan.scan_s)
            out[(own, mv.node)] = ProcessModel("fopdt", 1.0, timing.deadtime_s, timing.lag_s)
        elif mv.prior is not None:
            out[(mv.prior.pv or own, mv.node)] = mv.prior.model()
    for (cv, node), model in (fitted or {}).items():
        if node in {m.node for m in plan.mvs if m.write == "OP"}:
            out[(cv, node)] = model
    return out


def trusted_models(pairs: Sequence[Any]) -> dict[tuple[str, str], ProcessModel]:
    """The refit's models soft limits may predict with: those whose gain is known to be
    of its sign (the 95 % interval does not reach 0) and whose intervals are trusted; an
    early or doubtful refit could have the sign wrong, and a relief would then push.

    Parameters
    ----------
    pairs
        The latest verdict's :class:`~agent.run.fits.sufficiency.PairStatus` entries.
    """
    return {
        (p.pv, p.mv): p.model
        for p in pairs
        if p.model is not None and p.trusted and p.gain_rel < 1.0
    }


@lru_cache(maxsize=256)
def _steps(model: ProcessModel, scan_s: float, n: int) -> tuple[float, ...]:
    """The model's unit-step response at ``k·scan_s``, ``k = 0..n``."""
    return tuple(float(v) for v in model.simulate(np.ones(n + 1), scan_s))


def predicted_change(
    model: ProcessModel,
    history: Sequence[tuple[float, float]],
    now_s: float,
    scan_s: float,
) -> float:
    """How much the CV will still move one deadtime from now (rounded up to a scan) from
    the moves already made, the MV held from now on, PV units.

    Parameters
    ----------
    model
        The CV against this MV.
    history
        ``(t_s, value)`` of every change of the MV in force, from its value before the
        test at 0, in time order, on the scan grid.
    now_s
        Now, s on the same clock.
    scan_s
        Scan interval, s.
    """
    ahead = max(1, math.ceil(model.deadtime_s / scan_s - 1e-9))
    horizon = math.ceil((model.deadtime_s + 8.0 * (model.lag_s + model.lag2_s)) / scan_s)
    steps = _steps(model, scan_s, horizon + ahead)
    total = 0.0
    for i in range(1, len(history)):
        t_i, v_i = history[i]
        k = round((now_s - t_i) / scan_s)
        if k < 0 or (k > horizon and model.type != "integrating"):
            continue  # not made yet, or settled: nothing more to come of it
        # An integrating response goes on at the rate it has reached.
        k = min(k, horizon)
        total += (v_i - history[i - 1][1]) * (steps[k + ahead] - steps[k])
    return total


def _trouble(cv: CvPlan, value: float, ahead: float) -> tuple[str, float] | None:
    """The soft limit the CV is beyond, now or one deadtime ahead (NaN: not predicted)."""
    worst_high = max(value, ahead) if math.isfinite(ahead) else value
    worst_low = min(value, ahead) if math.isfinite(ahead) else value
    if cv.soft_high is not None and worst_high > cv.soft_high:
        return "high", cv.soft_high
    if cv.soft_low is not None and worst_low < cv.soft_low:
        return "low", cv.soft_low
    return None


@dataclass(frozen=True)
class _Trouble:
    cv: CvPlan
    side: str
    limit: float
    value: float
    ahead: float  # one deadtime ahead (NaN: no model predicts it)


def _troubles(plan: Plan, state: SoftState) -> list[_Trouble]:
    """Every CV beyond a soft limit, now or one deadtime ahead."""
    values, histories, models, now_s = state.values, state.histories, state.models, state.now_s
    out: list[_Trouble] = []
    for cv in plan.cvs:
        if not cv.has_soft or cv.tag not in values:
            continue
        value = values[cv.tag]
        if not math.isfinite(value):
            continue
        known = [(node, m) for (tag, node), m in models.items() if tag == cv.tag]
        scan = plan.scan_s
        ahead = (
            value + sum(predicted_change(m, histories.get(n, ()), now_s, scan) for n, m in known)
            if known
            else math.nan
        )
        trouble = _trouble(cv, value, ahead)
        if trouble is not None:
            out.append(_Trouble(cv, trouble[0], trouble[1], value, ahead))
    return out


def _pushes(
    troubles: Sequence[_Trouble],
    node: str,
    move: float,
    models: Mapping[tuple[str, str], ProcessModel],
) -> bool:
    """A change ``move`` of MV ``node`` worsens (or may worsen) a CV in trouble."""
    for t in troubles:
        model = models.get((t.cv.tag, node))
        if model is None:
            return True  # its effect unknown: it may
        effect = model.gain * move
        if (t.side == "high" and effect > 0.0) or (t.side == "low" and effect < 0.0):
            return True
    return False


def _where(t: _Trouble) -> str:
    later = f" (one deadtime ahead {t.ahead:.4g})" if math.isfinite(t.ahead) else ""
    return f"{t.cv.tag} {t.value:.4g}{later} beyond its soft {t.side} limit {t.limit:g}"


def _mirror(mv: MvPlan, current: float, base: float, level: float) -> float | None:
    """``level`` mirrored about the base, when that is a move inside the MV's envelope."""
    mirror = 2.0 * base - level
    inside = mv.low <= mirror <= mv.high and abs(mirror - current) <= mv.max_move
    return mirror if inside and mirror != current else None


def relieve(
    plan: Plan, mv: MvPlan, asked: float, current: float, base: float, state: SoftState
) -> Relief | None:
    """Whether a designed move must be held or reversed for a soft CV limit.

    Parameters
    ----------
    plan
        The plan (its CVs' soft limits, the scan).
    mv
        The MV of the move.
    asked, current, base
        The designed value, the MV's value in force, and its value before the test
        (the signal's centre), MV units.
    state
        The CVs, the MVs' histories and the models, now.

    Returns
    -------
    Relief or None
        ``None``: make the move as designed.
    """
    step = asked - current
    if step == 0.0:
        return None
    models = state.models
    troubles = _troubles(plan, state)
    if not troubles or not _pushes(troubles, mv.node, step, models):
        return None
    t = troubles[0]
    mirror = _mirror(mv, current, base, asked)
    if mirror is not None and not _pushes(troubles, mv.node, mirror - current, models):
        why = f"{_where(t)}: the move to {asked:g} reversed to {mirror:g}"
        return Relief(mv.node, asked, mirror, t.cv.tag, t.side, t.limit, t.value, t.ahead, why)
    why = f"{_where(t)}: the move to {asked:g} held at {current:g}"
    return Relief(mv.node, asked, None, t.cv.tag, t.side, t.limit, t.value, t.ahead, why)


def reversal(
    plan: Plan, mv: MvPlan, current: float, base: float, state: SoftState
) -> Relief | None:
    """Between designed moves: whether an MV whose level pushes a CV beyond a soft
    limit (its deviation from the base worsens it) must be reversed now, to the other
    side of its base (when that is inside its envelope and relieves every CV in
    trouble). The caller keeps the MV's minimum hold.

    Parameters
    ----------
    plan, mv, current, base, state
        As for :func:`relieve`.

    Returns
    -------
    Relief or None
        The reversal (``asked`` is the level it leaves), or ``None``.
    """
    if current == base:
        return None
    models = state.models
    troubles = _troubles(plan, state)
    if not troubles or not _pushes(troubles, mv.node, current - base, models):
        return None
    mirror = _mirror(mv, current, base, current)
    if mirror is None or _pushes(troubles, mv.node, mirror - current, models):
        return None  # nothing it can do within its envelope; the hard limit still holds
    t = troubles[0]
    why = f"{_where(t)}: {mv.node} reversed from {current:g} to {mirror:g}"
    return Relief(mv.node, current, mirror, t.cv.tag, t.side, t.limit, t.value, t.ahead, why)


def as_written(
    plan: Plan, df: pd.DataFrame, reliefs: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """The test signal as it was written, after soft limits changed it: per MV the
    designed moves held and reversed, and for several MVs their largest
    cross-correlation (on the in-force values of the test's rows, at the shortest
    minimum hold, over one settling time of lags) against the 2/√N bound the design
    kept them under.

    Parameters
    ----------
    plan
        The plan.
    df
        ``data.csv``.
    reliefs
        The journal's relief records, as :meth:`Relief.to_dict` (``made`` ``None``: held).
    """
    per_mv = {
        mv.node: {
            "held": sum(1 for r in reliefs if r["node"] == mv.node and r["made"] is None),
            "reversed": sum(1 for r in reliefs if r["node"] == mv.node and r["made"] is not None),
        }
        for mv in plan.mvs
    }
    out: dict[str, Any] = {"mvs": per_mv, "cross_correlation": None, "bound": None}
    test = df[df["phase"] == "test"] if "phase" in df else df
    nodes = [mv.node for mv in plan.mvs if mv.node in test]
    if len(nodes) < 2 or test.empty:
        return out
    dt = max(plan.scan_s, min(mv.min_hold_s for mv in plan.mvs))
    every = max(1, round(dt / plan.scan_s))
    values = test[nodes].to_numpy(dtype=float)[::every]
    values = values[np.all(np.isfinite(values), axis=1)]
    if len(values) < 10:
        return out
    settle = plan.settling_time_s() or 10.0 * plan.scan_s
    lags = max(1, round(settle / (every * plan.scan_s)))
    worst = max(
        max_cross_correlation(values[:, i], values[:, j], lags)
        for i in range(len(nodes))
        for j in range(i + 1, len(nodes))
    )
    out.update(cross_correlation=worst, bound=2.0 / math.sqrt(len(values)))
    return out
