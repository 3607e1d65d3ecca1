"""The grade counts structure error (issue 27 item 11): a model whose step response leaves
its band where a richer structure the record supports goes is not grade A.

The heater's closed-loop test with the O2 trim in AUTO (the fuel's response less the air
the trim adds, a lead-lag on the first order) chose a first order 6.9 % of K off the true
response, graded A; this is its shape, closed by its own PI."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify import ProcessModel, fit

from .signals import closed_loop_pi

TS = 6.0
#: SP steps of the shipped closed-loop plan's kind: (sample, SP change from the start).
SP_STEPS = [
    (100, -6.0),
    (690, 2.0),
    (876, -4.4),
    (1098, 1.6),
    (1433, -5.2),
    (1707, 2.5),
    (2026, -5.5),
    (2252, 2.2),
    (2473, -5.8),
    (2657, 1.6),
]


def _closed_loop(true: ProcessModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    sp = np.zeros(3000)
    for at, value in SP_STEPS:
        sp[at:] = value
    noise = np.random.default_rng(seed).normal(0.0, 0.25, sp.size)
    return closed_loop_pi(true, sp, TS, kc=0.35, ti_s=200.0, noise=noise)


def test_a_second_order_fitted_as_first_order_with_a_visible_structure_error_is_not_a() -> None:
    """A lead-lag process (K 1.6, θ 267 s, lags 186 s and 60 s, lead 75 s): BIC keeps the
    first order, but the second order the choice fitted beside it fits better by AIC and
    its response is further from the first order's than both bands — grade B,
    ``structure-error`` with the difference in % of K."""
    pv, op = _closed_loop(ProcessModel("sopdt", 1.6, 267.0, 186.0, 60.0, 75.0), seed=1)
    result = fit(pv, {"op": op}, TS)
    (path,) = result.paths
    assert path.model.type == "fopdt"
    assert path.grade == "B"
    (w,) = [w for w in path.warnings if w.code == "structure-error"]
    assert "a sopdt fits the record better" in w.message
    assert 1.0 < w.numbers["difference_pct_of_gain"] < 10.0
    assert w.numbers["beyond_bands_pct_of_gain"] > 0.0
    assert w.numbers["aic_richer"] < w.numbers["aic_chosen"]


def test_a_first_order_process_keeps_its_grade_a() -> None:
    """The same loop around a true first order: no structure error, grade A."""
    pv, op = _closed_loop(ProcessModel("fopdt", 1.6, 267.0, 186.0), seed=1)
    result = fit(pv, {"op": op}, TS)
    (path,) = result.paths
    assert path.model.type == "fopdt"
    assert path.model.gain == pytest.approx(1.6, rel=0.01)
    assert path.grade == "A"
    assert not [w for w in path.warnings if w.code == "structure-error"]
