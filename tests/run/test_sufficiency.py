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
from agent.identify.models import ProcessModel
from agent.plan import Plan, StopPlan, parse_plan
from agent.run.sufficiency import earliest_stop_s, periods_s, refit_instants, target_status
from agent.signals.schedule import Schedule

PLANS = Path(__file__).resolve().parents[2] / "config" / "plans"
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
    )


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
