"""Textbook step-response methods, and the model objects' responses and exports."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.signal import lfilter

from agent.identify import IdentificationError, ProcessModel
from agent.identify.textbook import METHODS, textbook

from .signals import steps

TRUE = ProcessModel("fopdt", 2.0, 47.3, 60.0)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_textbook_methods_read_a_clean_fopdt_step(method: str) -> None:
    """On a clean, finely sampled FOPDT step each method lands within a few percent."""
    u = 50.0 + steps(900, 20, 5.0)
    y = 10.0 + TRUE.simulate(u - 50.0, 1.0)
    result = textbook(method, y, u, 1.0, pv="TIC-101.PV", mv="TIC-101.OP")  # type: ignore[arg-type]  # method is one of METHODS
    m = result.paths[0].model
    assert result.method == method
    assert m.gain == pytest.approx(2.0, rel=1e-3)
    tol = 0.06 if method in ("tangent", "sundaresan") else 0.01
    assert m.lag_s == pytest.approx(60.0, rel=tol)
    assert m.deadtime_s == pytest.approx(47.3, rel=tol)
    assert result.paths[0].grade == "D"
    assert result.paths[0].warnings[0].code == "no-confidence"
    assert result.metrics.fit_percent > 90.0


def test_textbook_refuses_data_without_a_step() -> None:
    """No MV move, or no PV response, is an IdentificationError."""
    with pytest.raises(IdentificationError, match="never moves"):
        textbook("smith", np.zeros(100), np.ones(100), 1.0)
    with pytest.raises(IdentificationError, match="did not move"):
        textbook("smith", np.zeros(100), steps(100, 10, 1.0), 1.0)


def test_simulate_matches_the_discrete_transfer_function() -> None:
    """simulate() and lfilter on discrete_tf() agree for every structure."""
    u = np.random.default_rng(0).normal(size=300)
    for m in (
        TRUE,
        ProcessModel("integrating", 0.01, 12.5, 20.0),
        ProcessModel("integrating", 0.01, 12.5, 0.0),
        ProcessModel("sopdt", 1.0, 7.7, 30.0, 10.0, -5.0),
    ):
        b, a = m.discrete_tf(2.0)
        np.testing.assert_allclose(m.simulate(u, 2.0), lfilter(b, a, u), atol=1e-12)


def test_step_response_coefficients_settle_at_the_gain() -> None:
    """DMC coefficients: zero during the deadtime, the gain at settling."""
    sr = TRUE.step_response(10.0)
    c = np.array(sr.coefficients)
    assert sr.interval_s == 10.0
    assert len(c) * 10.0 >= TRUE.settling_time_s()
    assert c[3] == 0.0  # at 40 s the 47.3 s deadtime has not passed
    assert c[-1] == pytest.approx(2.0, rel=0.01)
    assert sr.to_dict()["coefficients"][-1] == c[-1]


def test_gain_fraction_uses_the_instrument_ranges() -> None:
    """2 degC/% on a 200 degC PV range and a 100 % MV range is 1.0 (King eq. 2.2)."""
    assert TRUE.gain_fraction((0.0, 100.0), (250.0, 450.0)) == pytest.approx(1.0)


def test_a_deadtime_a_hair_above_zero_is_shown_as_zero() -> None:
    """A fit bounded at zero lands at 6.4e-20 s: shown as 0, not as ``6.417e-20 min``."""
    from agent.identify.report import format_time

    assert format_time(6.417e-20 * 60, "min") == "0 min"
    assert format_time(3.85e-18, "s") == "0 s"
    assert format_time(267.0, "min") == "4.45 min"
    assert format_time(0.5, "s") == "0.5 s"


def test_the_settling_time_is_found_on_the_response_not_stretched_by_a_lead() -> None:
    """FOPDT: θ + τ·ln 100 (to a step of the search). A second order with a 6,073 s lead
    (a spurious fit) settles with its slow lag, ~1,800 s, not θ + 5Στ + lead (7,000 s)."""
    import math

    from agent.identify.models import ProcessModel

    fopdt = ProcessModel("fopdt", 2.0, 270.0, 186.0)
    assert fopdt.settling_time_s() == pytest.approx(270.0 + 186.0 * math.log(100.0), abs=10.0)
    lead = ProcessModel("sopdt", 1.6, 270.0, 186.0, 5.0, 6073.0)
    assert 1500.0 < lead.settling_time_s() < 2000.0
    assert ProcessModel("integrating", 0.01, 8.0, 2.0).settling_time_s() == 18.0


@pytest.mark.parametrize("ratio", [0.999, 0.5, 0.01, 1.0 - 1e-5])
def test_second_order_columns_in_closed_form_match_the_exact_sampler(ratio: float) -> None:
    """The SOPDT fit's columns from two sampled first orders (partial fractions) equal
    the matrix-exponential sampling of the second-order block, to rounding, on either
    side of the distinct-lags threshold."""
    from agent.identify.structures import structure
    from agent.lti import sample

    rng = np.random.default_rng(3)
    du = np.cumsum(rng.normal(0.0, 1.0, 400))
    nat = np.array([37.3, 120.0, 120.0 * ratio])
    got = structure("sopdt").columns(nat, du, 6.0)
    den = [nat[1] * nat[2], nat[1] + nat[2], 1.0]
    want = [sample(n, den, nat[0], 6.0).filter(du) for n in ([1.0], [1.0, 0.0])]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * np.max(np.abs(w)))


@pytest.mark.parametrize(
    "model",
    [
        ProcessModel("fopdt", 2.0, 267.3, 186.0),
        ProcessModel("sopdt", 1.6, 20.0, 186.0, 4.0, 60.0),
        ProcessModel("sopdt", -0.8, 7.5, 90.0, 30.0, -45.0),  # inverse response
        ProcessModel("sopdt", 1.0, 0.0, 50.0, 50.0 * (1 - 1e-6)),  # lags not distinct
    ],
)
def test_a_model_simulates_in_closed_form_as_the_exact_sampler_does(model: ProcessModel) -> None:
    u = np.cumsum(np.random.default_rng(5).normal(0.0, 1.0, 500))
    want = model.sampled(6.0).filter(u)
    np.testing.assert_allclose(model.simulate(u, 6.0), want, rtol=0, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("theta", [0.0, 6.0, 37.3, 5.9999999999999, 600.0, 3000.0])
def test_a_first_order_response_is_the_padded_filters_exactly(theta: float) -> None:
    """The fit's first-order column, filtered without the deadtime's padded zeros, is the
    padded filter's to the last bit (a deadtime beyond the record included)."""
    from agent.lti import filter_delayed, first_order_response, first_order_tf

    u = np.cumsum(np.random.default_rng(7).normal(0.0, 1.0, 400))
    for tau in (0.13, 6.0, 186.0, 86400.0):
        want = filter_delayed(*first_order_tf(tau, theta, 6.0), u)
        assert np.array_equal(first_order_response(tau, theta, 6.0, u), want)


class _Recorded:
    """A function of one float that remembers where it was called."""

    def __init__(self, shape: Callable[[float, float], float], c: float) -> None:
        self.shape, self.c, self.tried = shape, c, list[float]()

    def __call__(self, x: float) -> float:
        self.tried.append(float(x))
        return float(self.shape(float(x), self.c))


def test_the_lag_search_tries_the_points_scipys_bounded_search_tries() -> None:
    """The profile's lag search (Brent's bounded method on Python floats) tries the same
    points in the same order as scipy.optimize.minimize_scalar's and returns the same
    one: on smooth, multimodal, kinked, flat and tied functions, and degenerate bounds."""
    from scipy import optimize

    from agent.identify.brent import bounded_minimum

    rng = np.random.default_rng(0)
    shapes: list[Callable[[float, float], float]] = [
        lambda x, c: (x - c) ** 2,
        lambda x, c: math.sin(3.0 * x + c) + 0.1 * (x - c) ** 2,
        lambda x, c: abs(x - c),
        lambda x, c: round((x - c) ** 2, 2),
        lambda x, c: 1.0,
    ]
    for trial in range(500):
        shape, c = shapes[trial % len(shapes)], float(rng.normal())
        lo = float(rng.uniform(-5.0, 0.0))
        hi = lo + float(rng.choice([0.0, 1e-9, float(rng.uniform(0.0, 10.0))]))
        tol = float(rng.choice([1e-5, 0.02, 0.06, 1.0]))
        theirs, ours = _Recorded(shape, c), _Recorded(shape, c)
        res = optimize.minimize_scalar(
            theirs, bounds=(lo, hi), method="bounded", options={"xatol": tol}
        )
        best = bounded_minimum(ours, lo, hi, tol)
        assert ours.tried == theirs.tried
        assert best == float(res.x)


def test_the_quantiles_the_fit_takes_from_scipy_special_are_scipy_stats_own() -> None:
    """The t quantile of the intervals and the chi-square tail of the whiteness test,
    taken from scipy.special, are scipy.stats' values to the last bit."""
    from scipy import special, stats

    for dof in [*range(1, 400), 1_000, 9_996, 99_996, 1_000_000]:
        assert float(special.stdtrit(dof, 0.975)) == float(stats.t.ppf(0.975, dof))
    rng = np.random.default_rng(3)
    for lags in range(1, 26):
        for q in [0.0, 1e-3, *rng.exponential(2.0 * lags, 40).tolist(), 1e4]:
            assert float(special.chdtrc(lags, q)) == float(stats.chi2.sf(q, lags))


def test_the_fit_solves_as_numpy_linalg_does() -> None:
    """The fit's solves of scaled Gram matrices and its ARX regressions (NumPy's gufuncs,
    called directly) are numpy.linalg.solve's and lstsq's to the last bit, from one to
    six columns, and an SVD that does not converge raises as lstsq does."""
    from agent.identify.linalg import gram_solve, lstsq, lstsq_errors

    rng = np.random.default_rng(11)
    for trial in range(600):
        m = 1 + trial % 6
        x = rng.normal(size=(50 + trial, m)) * rng.uniform(1e-3, 1e3, m)
        y = rng.normal(size=50 + trial)
        g = x.T @ x
        scale = np.sqrt(g.diagonal())
        gram = g / (scale[:, None] * scale)
        rhs = (x.T @ y) / scale
        assert np.array_equal(gram_solve(gram, rhs), np.linalg.solve(gram, rhs))
        with lstsq_errors():
            coef = lstsq(x, y)
        assert np.array_equal(coef, np.linalg.lstsq(x, y, rcond=None)[0])
    bad = np.full((20, 3), np.nan)
    with pytest.raises(np.linalg.LinAlgError), lstsq_errors():
        lstsq(bad, np.ones(20))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.lstsq(bad, np.ones(20), rcond=None)


def test_a_three_column_design_is_solved_as_the_general_code_solves_it() -> None:
    """The normal equations of a three-column design, scaled on Python floats, give the
    general code's (NumPy's) coefficients to the last bit, zero columns included, and
    leave a matrix the bound does not find well conditioned to the SVD."""
    from agent.identify.linalg import scaled_solve_3, well_conditioned

    rng = np.random.default_rng(12)
    undecided = 0
    for trial in range(2000):
        x = rng.normal(size=(40, 3)) * rng.uniform(1e-3, 1e3, 3)
        if trial % 7 == 0:
            x[:, trial % 3] = 0.0
        if trial % 5 == 0:  # nearly dependent columns
            x[:, 2] = x[:, 1] + rng.uniform(1e-9, 1e-3) * rng.normal(size=40)
        y = rng.normal(size=40)
        g = x.T @ x
        scale = np.sqrt(g.diagonal())
        scale[scale == 0.0] = 1.0
        gram = g / (scale[:, None] * scale)
        got = scaled_solve_3(g, x.T @ y)
        if got is None:
            undecided += 1
            continue
        assert well_conditioned(gram)
        assert np.array_equal(got, np.linalg.solve(gram, (x.T @ y) / scale) / scale)
    assert 0 < undecided < 2000


def test_a_fit_without_the_private_shortcuts_is_the_same_to_the_last_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Where NumPy or SciPy moved the gufuncs or the C filter the fit calls directly, it
    falls back to solve, lstsq and lfilter, and fits the same, to the last bit."""
    from agent import lti
    from agent.identify import fit, linalg

    from .signals import prbs

    u = prbs(250, 8, 1.0, nbits=9)
    y = TRUE.simulate(u, 6.0) + np.random.default_rng(2).normal(0.0, 0.05, 250)
    fast = fit(y, {"mv": u}, 6.0, model="fopdt")
    monkeypatch.setattr(linalg, "_solve1", None)
    monkeypatch.setattr(linalg, "_lstsq_m", None)
    monkeypatch.setattr(lti, "_c_filter", None)
    slow = fit(y, {"mv": u}, 6.0, model="fopdt")
    assert repr(slow) == repr(fast)
    assert slow.fitted is not None
    assert fast.fitted is not None
    assert np.array_equal(slow.fitted, fast.fitted)


def test_a_private_shortcut_that_answers_otherwise_is_not_used(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A NumPy or SciPy whose private gufunc or C filter takes or gives something else
    (it raises, or it answers another value) gets the public function instead: the
    probes at import keep only what equals it. This NumPy's and SciPy's pass them."""
    import scipy.signal._sigtools as sigtools
    from numpy.linalg import _umath_linalg

    from agent import lti
    from agent.identify import linalg

    def raises(*args: object, **kwargs: object) -> Any:
        raise TypeError("another signature")

    def wrong(*args: object, **kwargs: object) -> Any:
        return np.zeros(3)

    def wrong_lstsq(*args: object, **kwargs: object) -> Any:
        return (np.zeros((3, 1)),)

    assert linalg._probed(raises, raises) == (None, None)
    assert linalg._probed(wrong, wrong_lstsq) == (None, None)
    assert linalg._solve1 is _umath_linalg.solve1
    assert linalg._lstsq_m is getattr(_umath_linalg, "lstsq", None)
    assert lti._private_filter() is sigtools._linear_filter
    for fake in (raises, wrong):
        monkeypatch.setattr(sigtools, "_linear_filter", fake)
        assert lti._private_filter() is None
