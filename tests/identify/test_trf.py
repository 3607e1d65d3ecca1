"""The fit's trust-region search is SciPy's least_squares to the last bit, and so are
the fit's shortcuts around it (remembered responses, the SVD's gufunc)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest
from scipy import optimize

from agent.identify import ProcessModel, fit
from agent.identify.problem import Separable
from agent.identify.search import search_bounds
from agent.identify.structures import structure
from agent.identify.trf import least_squares

from .signals import prbs

SECOND = ProcessModel("sopdt", 1.5, 3.0, 12.0, 4.0, 2.0)


@pytest.mark.parametrize("kind", ["fopdt", "sopdt", "integrating"])
def test_the_search_is_scipys_least_squares_step_for_step(kind: str) -> None:
    """From starts spread over the bounds (some on a bound's doorstep, where the
    differences turn back), on a fitted second-order record's own residuals, the search
    tries the points SciPy tries: the same point, residuals, counts and status (with this
    SciPy, the search's own steps: not SciPy's, which a failed probe would put back)."""
    from agent.identify import trf

    assert trf._H is not None, "this SciPy's trust-region steps were not found"
    u = prbs(300, 6, 1.0, nbits=7)
    y = SECOND.simulate(u, 1.0) + np.random.default_rng(5).normal(0.0, 0.05, 300)
    s = structure(kind)  # type: ignore[arg-type]  # a ModelType here
    prob = Separable(y, [u - u[0]], 1.0, [s])
    lo, hi = search_bounds(prob, 150.0, 600.0)
    rng = np.random.default_rng(8)
    for trial in range(6):
        q0 = np.array([rng.uniform(a, b) for a, b in zip(lo, hi, strict=True)])
        if trial == 0:
            q0[0] = lo[0]  # a deadtime on its bound
        if trial == 1:
            q0[1] = hi[1]  # a lag on its bound: the differences turn back
        tol = 1e-13 if trial % 2 else 1e-8
        nfev = 400 if trial % 3 else 25
        want = optimize.least_squares(
            prob.residual_q,
            q0,
            bounds=(lo, hi),
            method="trf",
            ftol=tol,
            xtol=tol,
            gtol=tol,
            max_nfev=nfev,
        )
        got = least_squares(
            prob.residual_q, q0, (lo, hi), ftol=tol, xtol=tol, gtol=tol, max_nfev=nfev
        )
        assert np.array_equal(got.x, want.x)
        assert np.array_equal(got.fun, want.fun)
        assert (got.nfev, got.njev, got.status) == (want.nfev, want.njev, want.status)


def test_a_start_outside_the_bounds_is_refused_as_scipy_refuses_it() -> None:
    """A start outside the bounds, or bounds the wrong way round, raise ValueError."""

    def resid(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        out: npt.NDArray[np.float64] = q - 1.0
        return out

    with pytest.raises(ValueError, match="outside"):
        least_squares(resid, np.array([3.0]), ([0.0], [2.0]))
    with pytest.raises(ValueError, match="strictly less"):
        least_squares(resid, np.array([1.0]), ([2.0], [0.0]))


def test_a_fit_with_scipys_own_functions_is_the_same_to_the_last_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With SciPy's least_squares in place of the search's steps, NumPy's svd in place of
    its gufunc and nothing remembered, the automatic choice (a second order among its
    candidates) fits the same, to the last bit."""
    from agent.identify import linalg, memo, trf

    n = memo.MEMO_FROM_ROWS  # long enough to remember responses
    u = prbs(n, 6, 1.0, nbits=7)
    y = SECOND.simulate(u, 1.0) + np.random.default_rng(3).normal(0.0, 0.05, n)
    fast = fit(y, {"mv": u}, 1.0)
    monkeypatch.setattr(trf, "_H", None)
    monkeypatch.setattr(linalg, "_svd_values", None)
    monkeypatch.setattr(linalg, "_det", None)
    monkeypatch.setattr(memo, "MEMO_SIZE", 0)
    slow = fit(y, {"mv": u}, 1.0)
    assert slow.paths[0].model.type == "sopdt"
    assert repr(slow) == repr(fast)


def test_a_wider_design_is_found_well_conditioned_as_the_svd_finds_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Four to six scaled columns: wherever the determinant's bound finds the matrix
    well conditioned, the SVD does too; matrices it leaves undecided go to the SVD, and
    the SVD's gufunc gives numpy.linalg.svd's values to the last bit."""
    from agent.identify import linalg

    assert linalg._det is not None
    assert linalg._svd_values is not None
    rng = np.random.default_rng(21)
    decided = undecided = 0
    for trial in range(1500):
        m = 4 + trial % 3
        x = rng.normal(size=(60, m)) * rng.uniform(1e-3, 1e3, m)
        if trial % 4 == 0:  # nearly dependent columns
            x[:, -1] = x[:, 0] + rng.uniform(1e-7, 1e-1) * rng.normal(size=60)
        g = x.T @ x
        scale = np.sqrt(g.diagonal())
        gram = g / (scale[:, None] * scale)
        svd = np.linalg.svd(gram, compute_uv=False)
        assert np.array_equal(linalg._svd_values(gram, signature="d->d"), svd)
        by_svd = svd[-1] > 0.0 and svd[0] / svd[-1] < linalg._MAX_COND
        assert linalg.well_conditioned(gram) == by_svd
        with monkeypatch.context() as mp:
            mp.setattr(linalg, "_svd_values", None)  # the SVD alone decides
            assert linalg.well_conditioned(gram) == by_svd
            mp.setattr(linalg, "_svd_values", lambda *a, **k: np.array([1.0, 0.0]))
            bound = linalg.well_conditioned(gram)  # True only where the bound decides
        decided += bound
        undecided += not bound and by_svd
        assert not bound or by_svd
    assert decided > 500
    assert undecided > 20


def test_a_wider_design_is_solved_as_the_general_code_solves_it() -> None:
    """Four to six columns scaled on Python floats give the general code's (NumPy's)
    coefficients to the last bit, zero columns included, and leave a matrix the bound
    does not find well conditioned to the general code."""
    from agent.identify.linalg import gram_solve, scaled_solve

    rng = np.random.default_rng(22)
    undecided = 0
    for trial in range(1500):
        m = 4 + trial % 3
        x = rng.normal(size=(50, m)) * rng.uniform(1e-3, 1e3, m)
        if trial % 7 == 0:
            x[:, trial % m] = 0.0
        if trial % 5 == 0:  # nearly dependent columns
            x[:, -1] = x[:, 1] + rng.uniform(1e-9, 1e-3) * rng.normal(size=50)
        y = rng.normal(size=50)
        g = x.T @ x
        scale = np.sqrt(g.diagonal())
        scale[scale == 0.0] = 1.0
        gram = g / (scale[:, None] * scale)
        got = scaled_solve(g, x.T @ y)
        if got is None:
            undecided += 1
            continue
        assert np.array_equal(got, gram_solve(gram, (x.T @ y) / scale) / scale)
    assert 0 < undecided < 1500
