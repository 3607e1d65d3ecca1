"""The step response's band and the grade's dynamics term drawn from a path's covariance."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify import fit
from agent.identify.band import draw_models, dynamics_width, step_band, unit_steps
from agent.identify.models import ProcessModel
from agent.identify.quality import grade


def test_a_deadtime_known_to_plus_minus_delta_alone_gives_delta_over_the_settling_scale() -> None:
    """Only the deadtime uncertain (sd σ): the shape's band is two steps shifted by
    ±1.96σ, whose area is 1.96σ — the width is 1.96σ/(θ + τ), as the old interval rule."""
    model = ProcessModel("fopdt", 2.0, 30.0, 60.0)
    sd = 3.0
    cov = np.diag([sd**2, 0.0, 0.0])
    width = dynamics_width(model, ("deadtime_s", "lag_s", "gain"), cov)
    assert width == pytest.approx(1.96 * sd / 90.0, rel=0.1)


def test_the_gain_alone_does_not_widen_the_shape_and_the_same_seed_draws_the_same() -> None:
    """The shape is each drawn model at its own gain: a gain-only uncertainty leaves it
    exact. The draws are seeded."""
    model = ProcessModel("fopdt", 2.0, 30.0, 60.0)
    cov = np.diag([0.0, 0.0, 0.3**2])
    assert dynamics_width(model, ("deadtime_s", "lag_s", "gain"), cov) == pytest.approx(0.0)
    wide = np.diag([4.0, 9.0, 0.01])
    names = ("deadtime_s", "lag_s", "gain")
    assert dynamics_width(model, names, wide) == dynamics_width(model, names, wide)


def test_a_lead_counts_in_the_dynamics_where_parameter_intervals_ignored_it() -> None:
    """A second order whose only uncertainty is its lead (through gain × lead, the
    parameter the fit is linear in): the lags' intervals are exact, the response is not —
    the width says so, and a lead known to ±50 s on 60 + 20 s of lags is not grade A."""
    model = ProcessModel("sopdt", 2.0, 20.0, 60.0, 20.0, 150.0)
    names = ("deadtime_s", "lag_s", "lag2_s", "gain", "gain_x_lead")
    sd_kl = 2.0 * 25.0  # lead sd 25 s, at gain 2
    cov = np.diag([0.0, 0.0, 0.0, 0.0, sd_kl**2])
    width = dynamics_width(model, names, cov)
    assert width > 0.1
    assert grade(2.0, (1.99, 2.01), width, capped_at_c=False) != "A"


def test_draws_are_physical() -> None:
    """Drawn models never have a negative deadtime, a lag at or below 0 or τ2 > τ1."""
    model = ProcessModel("sopdt", 1.0, 2.0, 10.0, 8.0, 0.0)
    names = ("deadtime_s", "lag_s", "lag2_s", "gain", "gain_x_lead")
    cov = np.diag([9.0, 36.0, 36.0, 0.01, 1.0])
    for m in draw_models(model, names, cov, draws=500):
        assert m.deadtime_s >= 0.0
        assert 0.0 < m.lag2_s <= m.lag_s


def test_a_fitted_second_order_has_a_band_and_it_holds_the_truth() -> None:
    """The report's band of a second-order fit is drawn (it was the nominal curve when
    the lead's parameter was missing from the draws), and holds the true response."""
    rng = np.random.default_rng(7)
    u = np.r_[np.zeros(60), np.repeat(rng.choice([-1.0, 1.0], 80), 20)]
    true = ProcessModel("sopdt", 2.0, 20.0, 60.0, 20.0, 150.0)
    y = true.simulate(u, 3.0) + 0.1 * rng.standard_normal(u.size)
    result = fit(y, {"OP": u}, 3.0, model="sopdt")
    path = result.paths[0]
    band = step_band(path, 3.0)
    assert np.max(band.high - band.low) > 0.0
    truth = np.asarray(true.step_response(3.0, band.time_s[-1]).coefficients[: band.time_s.size])
    inside = (band.low - 1e-9 <= truth) & (truth <= band.high + 1e-9)
    assert inside.mean() > 0.9
    assert path.parameters == ("deadtime_s", "lag_s", "lag2_s", "gain", "gain_x_lead")


def test_unit_steps_in_closed_form_equal_the_simulated_responses() -> None:
    """The closed forms (first order; two distinct lags with a lead, an inverse response
    and an overshoot) and the fallback (equal lags) give what simulation gives."""
    from agent.identify.band import unit_steps

    models = [
        ProcessModel("fopdt", 2.0, 22.7, 45.0),
        ProcessModel("fopdt", -0.5, 0.0, 3.1),
        ProcessModel("sopdt", 1.5, 12.0, 60.0, 20.0, 0.0),
        ProcessModel("sopdt", 1.0, 5.0, 40.0, 10.0, -15.0),
        ProcessModel("sopdt", 0.7, 0.4, 30.0, 8.0, 90.0),
        ProcessModel("sopdt", 1.0, 3.0, 20.0, 20.0, 0.0),
    ]
    dt, n = 1.7, 300
    got = unit_steps(models, dt * np.arange(1, n + 1, dtype=float))
    for row, m in zip(got, models, strict=True):
        np.testing.assert_allclose(row, m.simulate(np.ones(n + 1), dt)[1:], rtol=1e-9, atol=1e-9)


def test_a_covariance_with_a_slightly_negative_eigenvalue_draws_without_a_warning() -> None:
    """A HAC covariance can round to a tiny negative eigenvalue: it counts as 0, the
    draws do not warn, and they keep the spread of the other direction."""
    import warnings

    cov = np.array([[4.0, 2.0], [2.0, 1.0 - 1e-5]])  # eigenvalues 5 and about -8e-6
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        drawn = draw_models(ProcessModel("fopdt", 1.0, 10.0, 20.0), ("deadtime_s", "gain"), cov)
    thetas = np.array([m.deadtime_s for m in drawn])
    assert np.std(thetas) == pytest.approx(2.0, rel=0.15)


@pytest.mark.parametrize(
    "model",
    [ProcessModel("fopdt", 2.0, 30.0, 60.0), ProcessModel("integrating", -0.01, 0.0, 45.0)],
)
def test_a_first_order_width_is_that_of_the_drawn_models_own_shapes(model: ProcessModel) -> None:
    """A first order's (and an integrating model's) width, drawn as arrays, is the width
    of the models draw_models draws, each at unit gain, to the last bit."""
    names = ("deadtime_s", "lag_s", "gain")
    cov = np.array([[16.0, -6.0, 0.01], [-6.0, 64.0, 0.02], [0.01, 0.02, 0.04]])
    scale = model.deadtime_s + model.lag_s
    unit = ProcessModel("fopdt", 1.0, model.deadtime_s, model.lag_s)
    dt = (2.0 * unit.settling_time_s() + scale) / 400
    shapes = unit_steps(
        [ProcessModel("fopdt", 1.0, m.deadtime_s, m.lag_s) for m in draw_models(model, names, cov)],
        dt * np.arange(1, 401, dtype=float),
    )
    low, high = np.percentile(shapes, [2.5, 97.5], axis=0)
    assert dynamics_width(model, names, cov) == float(np.sum(high - low) / 2.0 * dt / scale)
