"""A closed-loop (SP) test is timed from the loop's settling time, not the process's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.errors import PlanError
from agent.identify import ProcessModel
from agent.plan import load_plan, parse_plan
from agent.signals.closed_loop import ASSUMED_LAG_FACTOR, closed_loop_settling_s
from agent.signals.plan_design import design_plan

from ..identify.signals import closed_loop_pi

PLANS = Path(__file__).resolve().parents[2] / "config" / "plans"
HEATER = ProcessModel("fopdt", 2.0, 270.0, 180.0)  # the closed-loop plan's prior
SCAN_S = 6.0


def _settling_by_another_loop(model: ProcessModel, kc: float, ti_s: float) -> float:
    """The 5 % settling time from the tests' own PI loop (exact sampling, its own code)."""
    sp = np.ones(2000)
    pv, _ = closed_loop_pi(model, sp, SCAN_S, kc=kc, ti_s=ti_s)
    outside = np.nonzero(np.abs(pv - 1.0) > 0.05)[0]
    return float((outside[-1] + 1) * SCAN_S)


@pytest.mark.parametrize(("kc", "ti_s"), [(0.35, 200.0), (0.2, 180.0), (0.5, 400.0)])
def test_the_settling_time_agrees_with_an_independent_loop(kc: float, ti_s: float) -> None:
    got = closed_loop_settling_s(HEATER, kc, ti_s, 0.0, SCAN_S)
    want = _settling_by_another_loop(HEATER, kc, ti_s)
    assert got is not None
    assert abs(got - want) <= 2 * SCAN_S, (got, want)


def test_a_loop_that_does_not_settle_has_no_settling_time() -> None:
    assert closed_loop_settling_s(HEATER, 5.0, 200.0, 0.0, SCAN_S) is None  # unstable


def test_the_heater_plan_holds_its_sp_steps_for_the_closed_loop() -> None:
    """TIC-101 under its PI settles in 37 min, the process alone in 13.5: the steps are
    held from θ + τ_cl and one for θ + 5τ_cl of the closed loop, and the rule says why."""
    plan = load_plan(PLANS / "heater_tic101_closed_loop.yaml")
    (design,) = design_plan(plan)
    settle = closed_loop_settling_s(HEATER, 0.35, 200.0, 0.0, SCAN_S)
    assert settle is not None
    assert settle > 2.0 * (270.0 + 3 * 180.0)
    holds = np.diff(design.schedule.times_s)
    assert holds.min() >= settle / 3.0  # θ + τ_cl, with τ_cl = (settle - θ)/3
    assert holds.max() >= 270.0 + 5.0 * (settle - 270.0) / 3.0 - SCAN_S
    assert "closed loop: settles to 5 % in 37" in design.schedule.rule


def test_without_tuning_the_closed_loop_is_assumed_slower_and_says_so() -> None:
    text = (PLANS / "heater_tic101_closed_loop.yaml").read_text()
    plan = parse_plan(yaml.safe_load(text.replace("    tuning: {kc: 0.35, ti_s: 200.0}\n", "")))
    timing = plan.mvs[0].timing(plan.scan_s)
    assert timing.lag_s == pytest.approx(ASSUMED_LAG_FACTOR * (270.0 + 180.0))
    assert "no tuning given" in timing.note


def test_tuning_on_an_open_loop_mv_is_refused() -> None:
    text = (PLANS / "heater_tic101_open_loop.yaml").read_text()
    bad = text.replace("    prior:", "    tuning: {kc: 0.35, ti_s: 200.0}\n    prior:", 1)
    with pytest.raises(PlanError, match="tuning times a closed-loop"):
        parse_plan(yaml.safe_load(bad))
