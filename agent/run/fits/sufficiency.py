"""The rule that ends a test once its models are good enough (a plan's ``stop_when``).

:func:`target_status` judges a fit (of the data so far, while the test runs, or of the
whole test after it) as a :class:`Sufficiency`: every CV/MV pair with its gain and
dynamics half-widths, the gain's predicted at the planned end, and whether the target is
met. A pair counts as known when

- its gain's 95 % half-width is within ``gain_ci95_rel`` of the gain and its step
  response's within ``dynamics_ci95_rel`` (the grade's two terms,
  :attr:`~agent.identify.PathResult.gain_ci95_rel` and ``dynamics_ci95_rel``);
- no warning says its intervals do not hold what they are about (:data:`UNTRUSTED`);
- the test has run ``min_duration_s`` and one full period of the MV's signal (a PRBS),
  and the record holds one settling time of the pair's current model (deadtime + 4
  lags).

While the test runs, with ``count_return`` (:class:`ToCome`), the record judged is the
one the test will leave: the data so far, then the MV back at its value before the test
and the settle recorded after it, which the final fit sees too. Its intervals are the
present ones narrowed as the Cramér-Rao bound of the current model says the return and
the settle narrow them (:func:`agent.identify.crb.narrowing`), and the settle counts
toward the settling time. That is a prediction from a linearised model, so it is counted
on only for a pair whose present intervals are within :data:`NARROWING_LIMIT` times the
target, and only for an MV written as its OP (a set-point's return moves the OP as the
loop decides). The fit of the whole test is judged on its own data, where with
``count_return`` the settle recorded after the return counts toward the settling time.

A CV left unfitted, or an MV not yet moved (or dropped from the fit), is a pair not
known. Controlled PVs (a loop the test keeps in AUTO) are judged through their loop's
OP, which is fitted beside them; a DV's feedforward model is not the test's to finish.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.identify import FitResult, PathResult, ProcessModel
from agent.identify.crb import NARROWING_LIMIT, Narrowing, narrowing
from agent.identify.models import ModelType
from agent.identify.results import finite_or_none
from agent.plan import Plan, StopPlan

__all__ = [
    "NARROWING_LIMIT",
    "PairStatus",
    "Sufficiency",
    "ToCome",
    "earliest_stop_s",
    "periods_s",
    "refit_instants",
    "target_status",
]

#: Warnings that say a path's intervals do not hold what they are about: no stop on them.
UNTRUSTED = frozenset({"deadtime-ambiguity", "short-data", "gain-undetermined", "controlled-pv"})


@dataclass(frozen=True)
class ToCome:
    """What a running test's record will still hold after its stop (``count_return``):
    each MV written as its OP back at its value before the test, then ``after_s``
    recorded.

    Attributes
    ----------
    after_s
        Recorded after the return, s (the plan's ``after_duration_s``).
    scan_s
        The scan interval, s.
    moves
        ``{MV node: its deviations from its value before the test, one per row of the
        data so far}``, MV units; an MV not here (a set-point) is judged on the data so
        far alone.
    """

    after_s: float
    scan_s: float
    moves: Mapping[str, npt.NDArray[np.float64]] = field(default_factory=dict)

    def narrowing(self, path: PathResult) -> Narrowing | None:
        """How the return and the settle narrow ``path``'s intervals, by the bound of
        its current model (a FOPDT of its deadtime and summed lags, or an integrator);
        ``None`` when its MV's return is not this test's to count."""
        u = self.moves.get(path.mv)
        if u is None or len(u) == 0:
            return None
        m = path.model
        kind: ModelType = "integrating" if m.type == "integrating" else "fopdt"
        point = ProcessModel(kind, m.gain, m.deadtime_s, m.lag_s + m.lag2_s)
        return narrowing(point, u, self.scan_s, round(self.after_s / self.scan_s))


@dataclass(frozen=True)
class PairStatus:
    """How well one CV/MV pair is known.

    Attributes
    ----------
    pv, mv
        The pair (an MV as its OP node, the column fitted).
    gain
        The current gain, PV units per MV unit (NaN when not fitted).
    gain_rel, dynamics_rel
        Its gain's and its step response's 95 % half-widths, fractions (``inf`` when
        not fitted).
    gain_rel_at_end
        The gain's half-width predicted at the planned end (shrinking as 1/√time), or
        ``None`` once the planned end has passed.
    grade
        The current grade (``-`` when not fitted).
    met
        The target is met for this pair.
    short
        What it still lacks, in words (empty when met).
    model
        The current model (``None`` when not fitted): what soft CV limits predict with.
    trusted
        No warning says its intervals do not hold what they are about.
    gain_rel_after_return, dynamics_rel_after_return
        The half-widths predicted once the MV is back and the plant has settled
        (:class:`ToCome`), fractions; ``None`` when the return is not counted.
    """

    pv: str
    mv: str
    gain: float
    gain_rel: float
    dynamics_rel: float
    gain_rel_at_end: float | None
    grade: str
    met: bool
    short: str = ""
    model: ProcessModel | None = None
    trusted: bool = False
    gain_rel_after_return: float | None = None
    dynamics_rel_after_return: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (a figure that is not finite is ``null``)."""

        return {
            "pv": self.pv,
            "mv": self.mv,
            "gain": finite_or_none(self.gain),
            "gain_ci95_rel": finite_or_none(self.gain_rel),
            "dynamics_ci95_rel": finite_or_none(self.dynamics_rel),
            "gain_ci95_rel_at_end": finite_or_none(self.gain_rel_at_end),
            "gain_ci95_rel_after_return": finite_or_none(self.gain_rel_after_return),
            "dynamics_ci95_rel_after_return": finite_or_none(self.dynamics_rel_after_return),
            "grade": self.grade,
            "met": self.met,
            "short": self.short,
            "model": self.model.to_dict() if self.model is not None else None,
        }

    def text(self) -> str:
        """``TIC-101.PV/TIC-101.OP K 1.6 ±3.2 % (end ±1.4 %) dyn ±8 % A``, with the
        figures predicted after the return when they are counted (``(returned ±2.1 %)``)."""
        if not math.isfinite(self.gain):
            return f"{self.pv}/{self.mv} not fitted"
        end = f" (end ±{_pct(self.gain_rel_at_end)} %)" if self.gain_rel_at_end else ""
        gain_back = dyn_back = ""
        if self.gain_rel_after_return is not None:
            gain_back = f" (returned ±{_pct(self.gain_rel_after_return)} %)"
        if self.dynamics_rel_after_return is not None:
            dyn_back = f" (returned ±{_pct(self.dynamics_rel_after_return)} %)"
        return (
            f"{self.pv}/{self.mv} K {self.gain:.4g} ±{_pct(self.gain_rel)} %{end}{gain_back} "
            f"dyn ±{_pct(self.dynamics_rel)} %{dyn_back} {self.grade}"
        )


@dataclass(frozen=True)
class Sufficiency:
    """The verdict of one refit: is every pair known well enough to stop?

    Attributes
    ----------
    data_until
        The fit took the rows recorded before this plant instant.
    tested_s
        Test time in those rows (from the first move), s.
    pairs
        Every CV/MV pair the test is for.
    sufficient
        Every pair meets the target.
    reason
        Why (not), in words.
    """

    data_until: datetime
    tested_s: float
    pairs: tuple[PairStatus, ...]
    sufficient: bool
    reason: str

    def line(self) -> str:
        """The verdict in one line, for the progress display."""
        head = "sufficient" if self.sufficient else "not yet"
        return f"model {head}: " + "; ".join(p.text() for p in self.pairs)

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "data_until": self.data_until.isoformat(),
            "tested_s": self.tested_s,
            "sufficient": self.sufficient,
            "reason": self.reason,
            "pairs": [p.to_dict() for p in self.pairs],
        }


def _pct(fraction: float) -> str:
    """A fraction as a percentage to three figures (``0.00208`` -> ``0.208``)."""
    return f"{100.0 * fraction:.3g}"


def _settling_s(path: PathResult) -> float:
    m = path.model
    return m.deadtime_s + 4.0 * (m.lag_s + m.lag2_s)


def _pair(
    path: PathResult,
    pv: str,
    target: StopPlan,
    tested_s: float,
    planned_s: float,
    period_s: float,
    to_come: ToCome | None,
    settled_s: float,
) -> PairStatus:
    gain_rel, dyn_rel = path.gain_ci95_rel, path.dynamics_ci95_rel
    short: list[str] = []
    narrowed = to_come.narrowing(path) if to_come is not None else None
    counted = narrowed is not None and (
        gain_rel <= NARROWING_LIMIT * target.gain_ci95_rel
        and dyn_rel <= NARROWING_LIMIT * target.dynamics_ci95_rel
    )
    gain_back = dyn_back = None
    judged_gain, judged_dyn, when = gain_rel, dyn_rel, ""
    if narrowed is not None:
        gain_back, dyn_back = gain_rel * narrowed.gain, dyn_rel * narrowed.dynamics
        if counted:
            judged_gain, judged_dyn, when = gain_back, dyn_back, " once returned"
    if not judged_gain <= target.gain_ci95_rel:
        short.append(f"gain ±{_pct(judged_gain)} %{when} > ±{_pct(target.gain_ci95_rel)} %")
    if not judged_dyn <= target.dynamics_ci95_rel:
        short.append(f"dynamics ±{_pct(judged_dyn)} %{when} > ±{_pct(target.dynamics_ci95_rel)} %")
    if narrowed is not None and not counted:
        short.append(
            "the return is not counted on while the present intervals are more than "
            f"{NARROWING_LIMIT:g}× the target"
        )
    # The settle recorded after the return is what "short-data" finds missing: with it
    # counted, the settling-time rule below judges the record that will be left.
    unheld = UNTRUSTED - {"short-data"} if counted else UNTRUSTED
    untrusted = sorted({w.code for w in path.warnings} & unheld)
    if untrusted:
        short.append("its intervals are not trusted (" + ", ".join(untrusted) + ")")
    settle = _settling_s(path)
    recorded_s = tested_s + settled_s
    if counted and to_come is not None:
        recorded_s += to_come.after_s
    if recorded_s < settle:
        held = "tested" if recorded_s == tested_s else "tested and recorded after the return"
        short.append(
            f"{recorded_s / 60:.1f} min {held}, less than one settling time ({settle / 60:.1f} min)"
        )
    if tested_s < period_s:
        short.append(
            f"{tested_s / 60:.1f} min tested, less than one signal period ({period_s / 60:.1f} min)"
        )
    at_end = None
    if tested_s < planned_s and math.isfinite(gain_rel) and tested_s > 0:
        at_end = gain_rel * math.sqrt(tested_s / planned_s)
    return PairStatus(
        pv,
        path.mv,
        path.model.gain,
        gain_rel,
        dyn_rel,
        at_end,
        path.grade,
        not short,
        "; ".join(short),
        path.model,
        not untrusted,
        gain_back,
        dyn_back,
    )


def _missing(pv: str, mv: str, why: str) -> PairStatus:
    return PairStatus(pv, mv, math.nan, math.inf, math.inf, None, "-", False, why)


def target_status(
    plan: Plan,
    results: Sequence[FitResult],
    outputs: Sequence[str],
    not_fitted: Mapping[str, str],
    *,
    tested_s: float,
    planned_s: float,
    periods_s: Mapping[str, float],
    data_until: datetime,
    to_come: ToCome | None = None,
    settled_s: float = 0.0,
) -> Sufficiency:
    """Every pair of a refit judged against the plan's ``stop_when``.

    Parameters
    ----------
    plan
        The plan (its ``stop_when``, MVs and CVs).
    results, outputs
        The fit's results and the outputs they are of.
    not_fitted
        ``{output: why}`` of the outputs the fit could not fit.
    tested_s
        Test time in the data, from the first move, s.
    planned_s
        The test's planned length from its first move, s.
    periods_s
        ``{MV node: one period of its signal, s}`` (0 for a signal without one).
    data_until
        The plant instant the data end before.
    to_come
        What the record will still hold after the stop (a running test of a plan
        with ``count_return``); ``None``: the data are the whole record.
    settled_s
        Recorded after the test's return, s (the whole test's record, with
        ``count_return``): it counts toward the settling time, as ``to_come`` does.
    """
    target = plan.stop_when
    assert target is not None  # only a plan with a stop_when is judged
    controlled = {
        r.pv for r in results if any(w.code == "controlled-pv" for p in r.paths for w in p.warnings)
    }
    judged = [o for o in outputs if o not in controlled]
    judged += [pv for pv in not_fitted if pv not in judged]
    by_pv = {r.pv: r for r in results}
    pairs: list[PairStatus] = []
    for pv in judged:
        for mv in plan.mvs:
            node = f"{mv.tag}.OP"
            result = by_pv.get(pv)
            if result is None:
                pairs.append(_missing(pv, node, not_fitted.get(pv, "not fitted")))
                continue
            path = next((p for p in result.paths if p.mv == node), None)
            if path is None:
                pairs.append(_missing(pv, node, f"{node} has not moved within the data yet"))
                continue
            period = periods_s.get(mv.node, 0.0)
            pairs.append(_pair(path, pv, target, tested_s, planned_s, period, to_come, settled_s))
    if tested_s < target.min_duration_s:
        reason = (
            f"{tested_s / 60:.1f} min tested of the {target.min_duration_s / 60:g} min "
            "the plan asks for at least"
        )
        return Sufficiency(data_until, tested_s, tuple(pairs), False, reason)
    shortfall = [p for p in pairs if not p.met]
    if shortfall:
        reason = "; ".join(f"{p.pv}/{p.mv}: {p.short}" for p in shortfall)
        return Sufficiency(data_until, tested_s, tuple(pairs), False, reason)
    returned = any(p.gain_rel_after_return is not None for p in pairs)
    reason = (
        f"every gain within ±{_pct(target.gain_ci95_rel)} % and every response within "
        f"±{_pct(target.dynamics_ci95_rel)} % after {tested_s / 60:.1f} min of test"
        + (" and the return with its settle" if returned else "")
    )
    return Sufficiency(data_until, tested_s, tuple(pairs), True, reason)


def periods_s(plan: Plan, kinds: Mapping[str, tuple[str, float]]) -> dict[str, float]:
    """One period of each MV's signal, s: a PRBS's length over its periods; 0 for a
    signal without one.

    Parameters
    ----------
    plan
        The plan (each MV's ``signal.periods``).
    kinds
        ``{MV node: (signal kind, designed length s)}``.
    """
    out: dict[str, float] = {}
    for mv in plan.mvs:
        kind, length = kinds.get(mv.node, ("", 0.0))
        out[mv.node] = length / mv.signal.periods if kind == "prbs" else 0.0
    return out


def earliest_stop_s(stop: StopPlan, periods: Mapping[str, float]) -> float:
    """The test time before which no verdict can say "sufficient", whatever the fit:
    the plan's ``min_duration_s`` and one period of every MV's signal, s (the settling
    rule depends on the models, so it is not known in advance)."""
    return max([stop.min_duration_s, *periods.values()])


def refit_instants(
    first_s: float, every_s: float, earliest_s: float, scan_s: float, allowance_s: float
) -> Iterator[float]:
    """When the data so far are taken for a refit, s from the run's start.

    Every ``every_s`` after the first move (at ``first_s``), and once more as soon as
    the data can hold ``earliest_s`` of test (:func:`earliest_stop_s`): the test time
    fitted is the rows stamped from the first move to one scan before the instant, so
    that instant is ``first_s + earliest_s`` rounded up to a scan, plus a scan. A test
    that its models allow to end then is not kept waiting for the next instant of the
    grid. An instant of the grid less than ``allowance_s`` (a refit's time to run)
    before or after it is left out.

    Parameters
    ----------
    first_s
        The first move, s from the start (the baseline's length).
    every_s
        The plan's refit interval (:meth:`~agent.plan.Plan.refit_interval_s`), s.
    earliest_s
        Test time before which no verdict can be sufficient, s (0: no extra instant).
    scan_s
        The scan interval, s.
    allowance_s
        Plant time a refit has before its verdict is applied, s.

    Yields
    ------
    float
        Instants in increasing order, s from the run's start, without end.
    """
    extra: float | None = None
    if earliest_s > 0.0:
        extra = first_s + (math.ceil(earliest_s / scan_s - 1e-9) + 1) * scan_s
    last = -math.inf
    k = 1
    while True:
        grid = first_s + k * every_s
        if extra is not None and extra < grid - 1e-9:
            last, extra = extra, None
            yield last
            continue
        k += 1
        if extra is not None and abs(extra - grid) <= 1e-9:
            extra = None
        if grid < last + allowance_s - 1e-9:
            continue
        if extra is not None and grid > extra - allowance_s + 1e-9:
            continue  # its verdict would come after the extra instant's data are taken
        last = grid
        yield grid
