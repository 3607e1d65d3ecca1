"""The stop rule of a plan's stop_when, judged on fits of known processes (no plant)."""

from __future__ import annotations

import itertools
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from agent.identify import FitResult, FitWarning, fit
from agent.identify.crb import narrowing
from agent.identify.models import ProcessModel
from agent.plan import Plan, StopPlan, parse_plan
from agent.run.fits.sufficiency import (
    NARROWING_LIMIT,
    ToCome,
    earliest_stop_s,
    periods_s,
    refit_instants,
    target_status,
)
from agent.signals.schedule import Schedule

PLANS = Path(__file__).resolve().parents[3] / "config" / "plans"
T = datetime(2026, 1, 1, tzinfo=UTC)
PV, MV = "TIC-601.PV", "TIC-601.OP"


def _plan(**stop: Any) -> Plan:
    data = yaml.safe_load((PLANS / "pure_deadtime_open_loop.yaml").read_text())
    data["stop_when"] = {"gain_ci95_rel": 0.05, "dynamics_ci95_rel": 0.25, **stop}
    return parse_plan(data, "pure_deadtime_open_loop.yaml")


def _fit(noise: float, n: int = 1200, seed: int = 3) -> FitResult:
    """TIC-601's process (K 0.8, θ 22.7 s, τ 45 s, 3 s scan) under ±3 random steps."""
    rng = np.random.default_rng(seed)
    u = 50.0 + 3.0 * np.repeat(rng.choice([-1.0, 1.0], n // 20 + 1), 20)[:n]
    y = 60.0 + ProcessModel("fopdt", 0.8, 22.7, 45.0).simulate(u - 50.0, 3.0)
    y = y + noise * rng.standard_normal(n)
    return fit(y, {MV: u}, 3.0, model="fopdt", pv=PV)


def _status(plan: Plan, results: list[FitResult], tested_s: float = 3600.0, **kw: Any) -> Any:
    return target_status(
        plan,
        results,
        kw.pop("outputs", [r.pv for r in results]),
        kw.pop("not_fitted", {}),
        tested_s=tested_s,
        planned_s=kw.pop("planned_s", 7200.0),
        periods_s=kw.pop("periods_s", {MV: 1800.0}),
        data_until=T,
        to_come=kw.pop("to_come", None),
    )


TRUE = ProcessModel("fopdt", 0.8, 22.7, 45.0)
#: The rig's settle after the return (its prior's θ + 4τ = 202 s), in 3 s scans.
AFTER = 68


def _short_test(seed: int, moves: int = 80, noise: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The rig's MV (deviations) and PV: 20 scans at base, ``moves`` scans of ±3 steps
    held 20 scans, then back at base for :data:`AFTER` scans."""
    rng = np.random.default_rng(seed)
    steps = 3.0 * np.repeat(rng.choice([-1.0, 1.0], moves // 20 + 1), 20)[:moves]
    u = np.concatenate((np.zeros(20), steps, np.zeros(AFTER)))
    y = 60.0 + TRUE.simulate(u, 3.0) + noise * rng.standard_normal(len(u))
    return u, y


def test_a_well_known_pair_is_sufficient_and_its_end_interval_is_predicted() -> None:
    """Low noise: gain and response known far better than asked; the gain's half-width
    at the planned end is the present one shrunk as 1/√time."""
    result = _fit(0.05)
    status = _status(_plan(), [result])
    assert status.sufficient, status.reason
    (pair,) = status.pairs
    assert pair.met
    path = result.paths[0]
    assert pair.gain_rel == pytest.approx(path.gain_ci95_rel)
    assert pair.dynamics_rel == pytest.approx(path.dynamics_ci95_rel)
    assert pair.gain_rel_at_end == pytest.approx(pair.gain_rel * np.sqrt(3600.0 / 7200.0))


def test_a_noisy_pair_is_not_sufficient_and_says_which_figure_is_short() -> None:
    """Noise 40 times the rig's: the gain's interval is wider than ±0.5 %, and the
    verdict names the pair, the figure and the target."""
    status = _status(_plan(gain_ci95_rel=0.005), [_fit(2.0)])
    assert not status.sufficient
    assert "TIC-601.PV/TIC-601.OP" in status.reason
    assert "gain ±" in status.reason
    assert "> ±0.5 %" in status.reason


def test_time_rules_hold_back_a_model_good_enough() -> None:
    """The same good fit: not sufficient before min_duration_s, before one signal period,
    nor before one settling time of the pair's model (θ + 4τ = 203 s)."""
    result = _fit(0.05)
    early = _status(_plan(min_duration_s=1800.0), [result], tested_s=1200.0)
    assert not early.sufficient
    assert "the plan asks for at least" in early.reason
    period = _status(_plan(), [result], tested_s=1200.0, periods_s={MV: 1800.0})
    assert not period.sufficient
    assert "less than one signal period" in period.reason
    settle = _status(_plan(), [result], tested_s=150.0, periods_s={MV: 0.0})
    assert not settle.sufficient
    assert "less than one settling time" in settle.reason


def test_untrusted_intervals_never_stop_a_test() -> None:
    """A deadtime-ambiguity warning: the intervals do not hold what they are about."""
    result = _fit(0.05)
    path = result.paths[0]
    warned = replace(
        result,
        paths=(replace(path, warnings=(FitWarning("deadtime-ambiguity", "two deadtimes"),)),),
    )
    status = _status(_plan(), [warned])
    assert not status.sufficient
    assert "deadtime-ambiguity" in status.reason


def test_a_pair_not_fitted_or_an_mv_not_moved_is_not_known() -> None:
    """Two MVs in the plan, one fitted; and a CV the fit could not fit."""
    data = yaml.safe_load((PLANS / "pure_deadtime_open_loop.yaml").read_text())
    second = {**data["mvs"][0], "tag": "TIC-602"}
    data["mvs"].append(second)
    data["cvs"].append({"tag": "TIC-602.PV", "low": 0.0, "high": 100.0})
    data["stop_when"] = {"gain_ci95_rel": 0.05}
    plan = parse_plan(data, "two.yaml")
    status = _status(
        plan,
        [_fit(0.05)],
        outputs=[PV],
        not_fitted={"TIC-602.PV": "the PV is bad throughout"},
    )
    assert not status.sufficient
    texts = {(p.pv, p.mv): p for p in status.pairs}
    assert texts[(PV, MV)].met
    assert "TIC-602.OP has not moved" in texts[(PV, "TIC-602.OP")].short
    assert texts[("TIC-602.PV", MV)].short == "the PV is bad throughout"
    assert len(status.pairs) == 4


def test_a_controlled_pv_is_judged_through_its_loops_op() -> None:
    """A PV held at SP (controlled-pv) is not a pair of the target; the others are."""
    result = _fit(0.05)
    held = replace(
        result,
        pv="TIC-602.PV",
        paths=tuple(
            replace(p, warnings=(FitWarning("controlled-pv", "held at SP"),)) for p in result.paths
        ),
    )
    status = _status(_plan(), [result, held])
    assert status.sufficient, status.reason
    assert [p.pv for p in status.pairs] == [PV]


def test_a_prbs_period_is_its_length_over_its_periods() -> None:
    """The plan's PRBS has 2 periods; a GBN has none."""
    plan = _plan()
    assert periods_s(plan, {MV: ("prbs", 3780.0)}) == {MV: 1890.0}
    assert periods_s(plan, {MV: ("gbn", 3780.0)}) == {MV: 0.0}


def test_a_schedule_played_again_repeats_its_moves_and_ends_where_asked() -> None:
    """A 100 s schedule played to 250 s: its changes again at +100 s and +200 s, none at
    or past the end, its rule saying so."""
    sch = Schedule("prbs", 50.0, (0.0, 30.0, 60.0), (53.0, 47.0, 53.0), 100.0, "rule")
    longer = sch.repeated(250.0)
    assert longer.times_s == (0.0, 30.0, 60.0, 100.0, 130.0, 160.0, 200.0, 230.0)
    assert longer.values == (53.0, 47.0, 53.0) * 2 + (53.0, 47.0)
    assert longer.duration_s == 250.0
    assert "played again up to 4.2 min" in longer.rule
    assert sch.repeated(80.0) is sch


def test_a_shorter_schedule_played_again_keeps_its_planned_part_and_the_common_cycle() -> None:
    """A 100 s schedule in a 120 s planned test, played to 300 s: its planned part as
    designed, back at its base from 100 s to 120 s, again from 120 s and 240 s."""
    sch = Schedule("prbs", 50.0, (0.0, 30.0, 60.0), (53.0, 47.0, 53.0), 100.0, "rule")
    longer = sch.repeated(300.0, 120.0)
    assert longer.times_s == (0.0, 30.0, 60.0, 100.0, 120.0, 150.0, 180.0, 220.0, 240.0, 270.0)
    assert longer.values == (53.0, 47.0, 53.0, 50.0) * 2 + (53.0, 47.0)


def test_refits_come_every_interval_and_once_as_soon_as_a_stop_is_allowed() -> None:
    """The grid every 300 s after the first move, plus one instant whose data hold the
    earliest test time a stop needs (rounded up to a scan, one scan of rows still to be
    written); a grid instant less than the allowance before or after it is left out."""
    first = list(itertools.islice(refit_instants(120.0, 300.0, 1890.0, 6.0, 60.0), 8))
    assert first == [420.0, 720.0, 1020.0, 1320.0, 1620.0, 1920.0, 2016.0, 2220.0]
    # the rows stamped from the first move to one scan before hold 1890 s of test
    assert 2016.0 - 6.0 - 120.0 == 1890.0
    # a period on the scan grid: the extra instant 6 s after a grid one that is too
    # early for it, which is then left out
    near = list(itertools.islice(refit_instants(120.0, 300.0, 1800.0, 6.0, 60.0), 7))
    assert near == [420.0, 720.0, 1020.0, 1320.0, 1620.0, 1926.0, 2220.0]
    # a grid instant within the allowance after the extra one is left out
    after = list(itertools.islice(refit_instants(120.0, 300.0, 1760.0, 6.0, 60.0), 7))
    assert after == [420.0, 720.0, 1020.0, 1320.0, 1620.0, 1890.0, 2220.0]
    # no time rule: the grid alone
    grid = list(itertools.islice(refit_instants(120.0, 300.0, 0.0, 6.0, 60.0), 3))
    assert grid == [420.0, 720.0, 1020.0]


def test_the_earliest_stop_is_the_longest_of_min_duration_and_the_signal_periods() -> None:
    stop = StopPlan(gain_ci95_rel=0.1, min_duration_s=1800.0)
    assert earliest_stop_s(stop, {"A.OP": 1890.0, "B.OP": 0.0}) == 1890.0
    assert earliest_stop_s(stop, {"A.OP": 600.0}) == 1800.0
    assert earliest_stop_s(StopPlan(gain_ci95_rel=0.1), {}) == 0.0


def test_the_return_and_its_settle_narrow_the_intervals_as_the_bound_predicts() -> None:
    """Monte Carlo over 20 noise records: 4 min of ±3 steps fitted alone, and with the
    MV's return and 3.4 min of settle after it. The fitted gain's half-width narrows by
    the factor the Cramér-Rao bound of the first fit's model predicts (about 0.7: the
    median of actual over predicted within 15 %, where a prediction of no narrowing
    would be 30 % off), and the response's too (within 25 %)."""
    gain, dynamics, narrowed = [], [], []
    for seed in range(20):
        u, y = _short_test(seed)
        k = len(u) - AFTER
        so_far = fit(y[:k], {MV: 50.0 + u[:k]}, 3.0, model="fopdt", pv=PV).paths[0]
        whole = fit(y, {MV: 50.0 + u}, 3.0, model="fopdt", pv=PV).paths[0]
        n = narrowing(so_far.model, u[:k], 3.0, AFTER)
        narrowed.append(n.gain)
        gain.append(whole.gain_ci95_rel / so_far.gain_ci95_rel / n.gain)
        dynamics.append(whole.dynamics_ci95_rel / so_far.dynamics_ci95_rel / n.dynamics)
    assert np.median(narrowed) < 0.75  # the settle is worth much: not a 1 against 1
    assert 0.85 < np.median(gain) < 1.15
    assert 0.75 < np.median(dynamics) < 1.25


def test_a_record_followed_by_nothing_does_not_narrow() -> None:
    u, _ = _short_test(1)
    assert narrowing(TRUE, u, 3.0, 0) == (1.0, 1.0)
    # the noise cancels and the PV's answer scales with the moves: so does nothing else
    assert narrowing(TRUE, 2.0 * u, 3.0, AFTER) == pytest.approx(narrowing(TRUE, u, 3.0, AFTER))
    # before the PV has answered, nothing is determined: nothing is counted on
    assert narrowing(TRUE, np.zeros(40), 3.0, AFTER) == (1.0, 1.0)


def _counted(u: np.ndarray, y: np.ndarray, gain_ci95_rel: float) -> tuple[Any, Any]:
    """The verdict on the data so far alone and with the return to come."""
    k = len(u) - AFTER
    result = fit(y[:k], {MV: 50.0 + u[:k]}, 3.0, model="fopdt", pv=PV)
    plan = _plan(gain_ci95_rel=gain_ci95_rel)
    tested = (k - 20) * 3.0
    to_come = ToCome(AFTER * 3.0, 3.0, {MV: u[:k]})
    alone = _status(plan, [result], tested_s=tested, periods_s={MV: 0.0})
    later = _status(plan, [result], tested_s=tested, periods_s={MV: 0.0}, to_come=to_come)
    return alone, later


def test_a_test_may_stop_when_the_record_it_leaves_will_meet_the_target() -> None:
    """2 min of steps: the gain is known to about ±4 %, the record is short of one
    settling time (short-data). Asked for ±3 %, the data so far alone do not meet it;
    with the return and its 3.4 min settle to come the gain is predicted within it, the
    settle completes the settling time, and the verdict is sufficient, saying both."""
    u, y = _short_test(4, moves=40)
    alone, later = _counted(u, y, 0.03)
    (now,) = alone.pairs
    assert 0.03 < now.gain_rel < 2 * 0.03
    assert not alone.sufficient
    assert "short-data" in alone.reason
    assert "less than one settling time" in alone.reason
    (pair,) = later.pairs
    assert later.sufficient, later.reason
    assert pair.met
    k = len(u) - AFTER
    predicted = narrowing(pair.model or TRUE, u[:k], 3.0, AFTER)
    assert pair.gain_rel_after_return == pytest.approx(pair.gain_rel * predicted.gain)
    assert pair.dynamics_rel_after_return == pytest.approx(pair.dynamics_rel * predicted.dynamics)
    assert pair.gain_rel_after_return is not None
    assert pair.gain_rel_after_return <= 0.03
    assert "and the return with its settle" in later.reason
    assert "(returned ±" in pair.text()
    assert pair.to_dict()["gain_ci95_rel_after_return"] == pair.gain_rel_after_return


def test_the_return_is_not_counted_on_from_a_fit_far_from_the_target() -> None:
    """The same 2 min asked for ±1 %: its ±4 % is more than twice that, so the predicted
    figure is shown but not judged, and the verdict says why."""
    u, y = _short_test(4, moves=40)
    _, later = _counted(u, y, 0.01)
    (pair,) = later.pairs
    assert pair.gain_rel > NARROWING_LIMIT * 0.01
    assert pair.gain_rel_after_return is not None
    assert pair.gain_rel_after_return < pair.gain_rel
    assert not later.sufficient
    assert "the return is not counted on while the present intervals are more than 2×" in (
        later.reason
    )
    assert "short-data" in later.reason  # not counted on: its settle is not either
    assert "once returned" not in later.reason


def test_the_settle_to_come_counts_toward_the_settling_time_but_not_the_signal_period() -> None:
    """A fit good enough with the return: 1 min tested plus a settle of 1.5 min is less
    than θ + 4τ (3.4 min); a settle of 3.4 min makes it; a PRBS period still waits for
    the test itself."""
    result = _fit(0.05)
    plan = _plan()
    u = np.concatenate((np.zeros(20), 3.0 * np.ones(20)))
    short = ToCome(90.0, 3.0, {MV: u})
    held = _status(plan, [result], tested_s=60.0, periods_s={MV: 0.0}, to_come=short)
    assert not held.sufficient
    assert "2.5 min tested and recorded after the return, less than one settling" in (held.reason)
    enough = ToCome(AFTER * 3.0, 3.0, {MV: u})
    met = _status(plan, [result], tested_s=60.0, periods_s={MV: 0.0}, to_come=enough)
    assert met.sufficient, met.reason
    period = _status(plan, [result], tested_s=60.0, periods_s={MV: 1800.0}, to_come=enough)
    assert not period.sufficient
    assert "less than one signal period" in period.reason


def test_a_set_point_or_count_return_false_is_judged_on_the_data_so_far() -> None:
    """An MV with no moves in the record to come (a set-point: the loop decides how
    its OP returns) gets no prediction; a plan with count_return false builds none."""
    result = _fit(0.05)
    status = _status(_plan(), [result], to_come=ToCome(AFTER * 3.0, 3.0, {}))
    (pair,) = status.pairs
    assert pair.gain_rel_after_return is None
    assert "(returned" not in pair.text()
    assert StopPlan(gain_ci95_rel=0.1).count_return is True
    assert StopPlan(gain_ci95_rel=0.1, count_return=False).count_return is False
