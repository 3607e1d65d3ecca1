"""The deadtime scan of a first-order path on a grid of lags, against the one-dimensional
search per deadtime it replaced, and the structure choice's fits made once."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify.choice import choose
from agent.identify.grid import first_order_profile
from agent.identify.options import FitOptions
from agent.identify.problem import Layout
from agent.identify.search import fit_structures, profile_point
from agent.identify.structures import structure
from agent.lti import first_order_response

TS = 1.0


def _record(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PV and two MVs' deviations: random ±1 levels held 20 and 13 scans, K 2 and -0.7."""
    rng = np.random.default_rng(seed)
    u1 = np.repeat(rng.choice([-1.0, 1.0], n // 20 + 1), 20)[:n]
    u2 = np.repeat(rng.choice([-1.0, 1.0], n // 13 + 1), 13)[:n]
    u1[:20] = u2[:13] = 0.0
    y = 2.0 * first_order_response(8.0, 4.5, TS, u1) - 0.7 * first_order_response(
        20.0, 11.0, TS, u2
    )
    return 50.0 + y + rng.normal(0.0, 0.05, n), u1, u2


@pytest.mark.parametrize("case", ["one path", "segments and ignored rows", "second of two paths"])
def test_the_grid_profile_is_as_good_as_the_searched_profile(case: str) -> None:
    """At every deadtime of the scan, the fit at the grid's lag is within 0.1 % of the
    bounded search's best over the same lags, or better (the search can stop in a local
    minimum of the lag: here at ts/50 where the grid finds the longest lag, up to 27 %
    better), and the grid's SSE (its parabola's vertex) is within 0.5 % of the fit at its
    lag: on one segment, on two with rows not weighed, and for one path of two with the
    other held."""
    y, u1, u2 = _record(600, 3)
    layout = Layout()
    dus = [u1]
    if case == "segments and ignored rows":
        counted = np.ones(600, dtype=bool)
        counted[100:140] = False
        y = np.where(counted, y, 0.0)
        layout = Layout((0, 350), counted)
        dus = [np.concatenate([u1[:350] - u1[0], u1[350:] - u1[350]])]
    structs = [structure("fopdt")] * (2 if case == "second of two paths" else 1)
    if len(structs) == 2:
        dus = [u1, u2]
    fitted = fit_structures(y, dus, TS, structs, FitOptions(), scan=False, layout=layout)
    prob, nats = fitted[0], fitted[1]
    i = len(structs) - 1
    thetas = np.arange(0.0, 60.0, 2.5)
    tau_max = 1200.0
    grid = first_order_profile(prob, nats, i, thetas, tau_max, prob.rows)
    points = [profile_point(prob, nats, i, float(t), tau_max) for t in thetas]
    searched = np.array([sse for sse, _ in points])
    at_lag = np.array(
        [
            prob.sse([*nats[:i], np.array([t, lag]), *nats[i + 1 :]])
            for t, lag in zip(thetas, grid.lag_s, strict=True)
        ]
    )
    assert np.all(at_lag <= searched * (1.0 + 1e-3)), at_lag / searched
    assert np.all(np.abs(grid.sse / at_lag - 1.0) < 5e-3), grid.sse / at_lag
    assert np.any(at_lag < 0.9 * searched)  # the case where the search stopped short
    # Near the fitted deadtime both find the same lag.
    j = int(np.argmin(np.abs(thetas - float(nats[i][0]))))
    assert grid.lag_s[j] == pytest.approx(float(points[j][1][i][1]), rel=0.05)


def test_the_choice_returns_the_fit_a_scanned_fit_of_its_structure_makes() -> None:
    """The fit the structure choice returns (its candidate, scanned once) is the fit of
    the chosen structure made from scratch with its scan: nothing is fitted twice, and
    nothing changes for it."""
    y, u1, _ = _record(300, 11)
    opts = FitOptions()
    structs, choice, fitted = choose(y, [u1], TS, opts)
    assert fitted is not None
    again = fit_structures(y, [u1], TS, structs, opts, scan=True)
    assert choice.chosen == "fopdt"
    np.testing.assert_array_equal(fitted[1][0], again[1][0])
    assert fitted[2] == again[2]
    scan, scan_again = fitted[3][0], again[3][0]
    assert scan is not None
    assert scan_again is not None
    np.testing.assert_array_equal(scan.sse, scan_again.sse)
