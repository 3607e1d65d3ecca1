"""Soft CV limits' rules without a plant: the prediction one deadtime ahead, and when a
move is held, reversed or made as designed."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.errors import PlanError
from agent.identify.models import ProcessModel
from agent.plan import Plan, parse_plan
from agent.run.kernel.relief import SoftState, model_map, predicted_change, relieve, reversal

PLANS = Path(__file__).resolve().parents[3] / "config" / "plans"
MODEL = ProcessModel("fopdt", 0.8, 22.7, 45.0)
PV, OP = "TIC-601.PV", "TIC-601.OP"


def _plan(**cv: Any) -> Plan:
    data = yaml.safe_load((PLANS / "pure_deadtime_open_loop.yaml").read_text())
    data["cvs"] = [{"tag": PV, "low": 40.0, "high": 80.0, **cv}]
    return parse_plan(data, "plan.yaml")


def _step(t: float) -> float:
    """TIC-601's unit-step response at t s (gain 0.8, θ 22.7 s, τ 45 s)."""
    return 0.8 * (1.0 - math.exp(-(t - 22.7) / 45.0)) if t > 22.7 else 0.0


def test_the_prediction_is_what_the_moves_already_made_will_still_do() -> None:
    """A +3 move 9 s ago: one deadtime (rounded up to 24 s) ahead the PV will have moved
    3·(S(33) − S(9)); a move long settled adds nothing."""
    history = [(0.0, 50.0), (300.0, 53.0)]
    got = predicted_change(MODEL, history, 309.0, 3.0)
    assert got == pytest.approx(3.0 * (_step(33.0) - _step(9.0)), rel=1e-6)
    assert predicted_change(MODEL, history, 3000.0, 3.0) == pytest.approx(0.0, abs=1e-9)


def _relieve(plan: Plan, asked: float, current: float, value: float, **kw: Any) -> Any:
    mv = plan.mvs[0]
    models = kw.pop("models", model_map(plan))
    history = kw.pop("history", [(0.0, 50.0)])
    state = SoftState({PV: value}, {OP: history}, models, 600.0)
    return relieve(plan, mv, asked, current, 50.0, state)


def test_a_move_that_would_push_a_cv_beyond_its_soft_limit_further_is_held() -> None:
    """PV 62.6 above a soft high of 62.5: the move up (gain +0.8) is held, whose mirror
    is where the MV already is; the move down is made as designed; inside the soft
    limits nothing is changed."""
    plan = _plan(soft_high=62.5)
    held = _relieve(plan, 53.0, 47.0, 62.6)
    assert held is not None
    assert held.made is None
    assert "held at 47" in held.why
    assert _relieve(plan, 47.0, 53.0, 62.6) is None
    assert _relieve(plan, 53.0, 47.0, 61.0) is None


def test_a_move_up_from_the_base_is_reversed_to_the_other_side() -> None:
    """A step signal at its base: the move up becomes the move down by the same step."""
    plan = _plan(soft_high=62.5)
    relief = _relieve(plan, 53.0, 50.0, 62.6)
    assert relief is not None
    assert relief.made == 47.0


def test_the_prediction_one_deadtime_ahead_counts_too() -> None:
    """PV 62.0 is under the soft high of 62.5, but a +6 move 12 s ago will raise it by
    about 1.3 within one deadtime (the plan's prior: θ 22 s, τ 45 s): the next move up
    is changed already."""
    plan = _plan(soft_high=62.5)
    history = [(0.0, 47.0), (588.0, 53.0)]
    relief = _relieve(plan, 56.0, 53.0, 62.0, history=history)
    assert relief is not None
    assert relief.predicted == pytest.approx(62.0 + 6 * 0.8 * (1 - math.exp(-14 / 45)), rel=1e-6)
    assert relief.predicted > 62.5 > relief.value


def test_a_cv_whose_model_for_the_mv_is_unknown_holds_the_move() -> None:
    """No model of the PV against the OP: the agent does not move what it cannot judge."""
    plan = _plan(soft_low=58.0)
    relief = _relieve(plan, 47.0, 53.0, 57.0, models={})
    assert relief is not None
    assert relief.made is None
    assert relief.side == "low"


def test_between_moves_the_level_pushing_a_cv_is_reversed_inside_the_envelope() -> None:
    """At +3 with the PV beyond its soft high: reversed to −3; at the base nothing; a
    mirror outside the MV's limits is no reversal."""
    plan = _plan(soft_high=62.5)
    mv = plan.mvs[0]
    models = model_map(plan)
    hist = {OP: [(0.0, 50.0), (300.0, 53.0)]}
    state = SoftState({PV: 62.7}, hist, models, 900.0)
    r = reversal(plan, mv, 53.0, 50.0, state)
    assert r is not None
    assert r.made == 47.0
    assert reversal(plan, mv, 50.0, 50.0, state) is None
    assert reversal(plan, mv, 53.0, 42.0, state) is None  # its mirror 31 is below 40


@pytest.mark.parametrize(
    ("cv", "why"),
    [
        ({"soft_high": 85.0}, "inside the hard limits"),
        ({"soft_low": 40.0}, "inside the hard limits"),
        ({"soft_low": 70.0, "soft_high": 60.0}, "below soft_high"),
    ],
)
def test_soft_limits_outside_the_hard_ones_are_refused(cv: dict[str, Any], why: str) -> None:
    with pytest.raises(PlanError) as info:
        _plan(**cv)
    assert why in str(info.value)


def test_an_integrating_cvs_prediction_goes_on_ramping_from_a_move_long_made() -> None:
    """A level (0.01 /s per %, θ 15 s, τ 30 s): a +5 move made an hour ago still raises
    it by 0.01 · 5 · 15 (its ramp over the next deadtime, five scans of 3 s)."""
    level = ProcessModel("integrating", 0.01, 15.0, 30.0)
    history = [(0.0, 50.0), (60.0, 55.0)]
    got = predicted_change(level, history, 3660.0, 3.0)
    assert got == pytest.approx(0.01 * 5.0 * 15.0, rel=1e-3)


def test_an_early_refit_of_doubtful_sign_does_not_replace_the_prior() -> None:
    """A refit whose gain interval reaches 0, or whose intervals are not trusted, is not
    what soft limits predict with; a confident one is."""
    from agent.run.fits.sufficiency import PairStatus
    from agent.run.kernel.relief import trusted_models

    wrong = ProcessModel("fopdt", -0.3, 22.0, 45.0)

    def pair(gain_rel: float, trusted: bool) -> PairStatus:
        return PairStatus(PV, OP, -0.3, gain_rel, 0.1, None, "C", False, "", wrong, trusted)

    assert trusted_models([pair(1.4, True)]) == {}
    assert trusted_models([pair(0.2, False)]) == {}
    assert trusted_models([pair(0.2, True)]) == {(PV, OP): wrong}
    plan = _plan(soft_high=62.5)
    assert model_map(plan, trusted_models([pair(1.4, True)]))[(PV, OP)].gain == 0.8
