"""The automatic structure choice pinned on seeded records of every structure (issue 28):
a change made for speed must leave what is chosen and estimated where it was.

Each record is fitted with ``model="auto"``; the structure chosen, the chosen model's
estimates and every candidate's BIC are the values the search gave when they were
pinned. Each estimate is held to 1e-3 of its 95 % interval's half-width: rounding moves
a well-determined estimate by some 1e-7 half-widths, and one along a flat direction (a
two-lag model's near-zero lead, traded against its deadtime) by some 1e-4, far inside
its interval. The chosen structure's BIC is held to 1e-6, its SSE to about 1e-9: the same
minimum. The losing candidates' estimates are not pinned: a second order fitted to a
first-order record lies in a flat valley (its lag ratio free to 1e-4 at an SSE equal to
1e-11), and an integrator fitted to a second order's record ends where another CPU's
rounding leaves the search (its BIC 1.4e-3 to 4.4e-3 from the pin on an AMD EPYC whose
vector kernels differ from the pinning machine's); their BICs are held to 0.01, two
hundred times inside the difference of 2 the choice weighs.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from agent.identify import ProcessModel, fit

from .signals import prbs

FloatArray = npt.NDArray[np.float64]
TS, N, NOISE = 6.0, 800, 0.05
NAMES = ("gain", "deadtime_s", "lag_s", "lag2_s", "lead_s")

TRUE = {
    "fopdt": ProcessModel("fopdt", 2.0, 60.0, 90.0),
    "fopdt-fractional": ProcessModel("fopdt", -0.7, 15.5, 40.0),
    "integrating": ProcessModel("integrating", 0.004, 30.0, 20.0),
    "inverse": ProcessModel("sopdt", 1.5, 40.0, 90.0, 20.0, -40.0),
    "lead": ProcessModel("sopdt", 0.8, 33.0, 60.0, 15.0, 120.0),
    "two-lags": ProcessModel("sopdt", 1.2, 20.0, 90.0, 30.0, 0.0),
}

#: name: (structure chosen, its estimates, every candidate's BIC), as the search gave them.
PINNED: dict[str, tuple[str, dict[str, float], dict[str, float]]] = {
    "fopdt": (
        "fopdt",
        {
            "gain": 2.0008511597248213,
            "deadtime_s": 59.999999854220086,
            "lag_s": 90.02534983996439,
            "lag2_s": 0.0,
            "lead_s": 0.0,
        },
        {
            "fopdt": -4751.201436890865,
            "integrating": 2133.229254383299,
            "sopdt": -4736.604417285895,
        },
    ),
    "fopdt-fractional": (
        "fopdt",
        {
            "gain": -0.6991067226316372,
            "deadtime_s": 15.506316179944749,
            "lag_s": 39.86903228481188,
            "lag2_s": 0.0,
            "lead_s": 0.0,
        },
        {
            "fopdt": -4750.772464217796,
            "integrating": 1042.4411930532385,
            "sopdt": -4733.641440014027,
        },
    ),
    "integrating": (
        "integrating",
        {
            "gain": 0.003999874759881996,
            "deadtime_s": 29.88081865603725,
            "lag_s": 20.387529804128874,
            "lag2_s": 0.0,
            "lead_s": 0.0,
        },
        {
            "fopdt": -2849.5066404977924,
            "integrating": -4746.515235913446,
            "sopdt": -3489.094746499734,
        },
    ),
    "inverse": (
        "sopdt",
        {
            "gain": 1.500704674163781,
            "deadtime_s": 40.0294777209092,
            "lag_s": 90.28222389294977,
            "lag2_s": 19.900445124809487,
            "lead_s": -39.982871076079626,
        },
        {"fopdt": 6.826546273806173, "integrating": 1884.262660180265, "sopdt": -4697.799232286014},
    ),
    "lead": (
        "sopdt",
        {
            "gain": 0.7987925500548105,
            "deadtime_s": 32.99532023138654,
            "lag_s": 60.40010375616128,
            "lag2_s": 14.974648059431628,
            "lead_s": 120.73660848335696,
        },
        {
            "fopdt": 46.14541422717198,
            "integrating": 2653.5399680712194,
            "sopdt": -4782.450118710742,
        },
    ),
    "two-lags": (
        "sopdt",
        {
            "gain": 1.1995080444729707,
            "deadtime_s": 19.893932272329685,
            "lag_s": 89.38632167856686,
            "lag2_s": 30.451551497556682,
            "lead_s": 1.5993390186763956e-05,
        },
        {
            "fopdt": -2058.067076234095,
            "integrating": 1112.6672011847613,
            "sopdt": -4774.417830556018,
        },
    ),
    "lead-segments": (
        "sopdt",
        {
            "gain": 0.8000939446754242,
            "deadtime_s": 33.01545480010955,
            "lag_s": 60.21509742846027,
            "lag2_s": 14.964631720232068,
            "lead_s": 120.32591498205524,
        },
        {
            "fopdt": 122.98722802900858,
            "integrating": 2466.272542624589,
            "sopdt": -4436.488686747626,
        },
    ),
    "issue-28-250": (
        "fopdt",
        {
            "gain": 1.9888425655416802,
            "deadtime_s": 4.499052464939651,
            "lag_s": 7.952387769125846,
            "lag2_s": 0.0,
            "lead_s": 0.0,
        },
        {
            "fopdt": -1472.5999533124248,
            "integrating": 111.23305035432759,
            "sopdt": -1459.0163036986646,
        },
    ),
}


def _record(name: str) -> tuple[FloatArray, FloatArray, float, list[tuple[int, int]] | None]:
    """The seeded record ``name``: PV, MV, scan interval (s) and segments."""
    if name == "issue-28-250":  # the bench's case: ±1 steps held 20 scans, K 2, θ 4.5, τ 8
        from bench.fit_speed_bench import record

        y, u = record(250)
        return y, u, 1.0, None
    u = 50.0 + prbs(N, 8, 5.0)
    if name == "lead-segments":  # two segments, each from rest at its own start
        rng = np.random.default_rng(40)
        spans = [(0, 380), (420, 800)]
        y = np.full(N, np.nan)
        for (a, b), level in zip(spans, (100.0, 97.0), strict=True):
            y[a:b] = level + TRUE["lead"].simulate(u[a:b] - u[a], TS)
        return y + rng.normal(0.0, NOISE, N), u, TS, spans
    rng = np.random.default_rng(28 + list(TRUE).index(name))
    return 100.0 + TRUE[name].simulate(u - 50.0, TS) + rng.normal(0.0, NOISE, N), u, TS, None


@pytest.mark.parametrize("name", list(PINNED))
def test_the_automatic_choice_stays_where_it_was_pinned(name: str) -> None:
    """The structure chosen, its estimates to 1e-3 of their 95 % half-widths, its BIC to
    1e-6 and each other candidate's to 0.01."""
    y, u, ts, segments = _record(name)
    result = fit(y, {"mv": u}, ts, model="auto", segments=segments)
    chosen, estimates, bic = PINNED[name]
    assert result.choice is not None
    assert result.choice.chosen == chosen, result.choice.reason
    (path,) = result.paths
    for key in NAMES:
        lo, hi = path.ci95.get(key, (0.0, 0.0))
        room = 1e-3 * (hi - lo) / 2.0 if key in path.ci95 else 1e-12
        assert abs(getattr(path.model, key) - estimates[key]) <= room, key
    assert set(result.choice.bic) == set(bic)
    for kind, value in bic.items():
        held = 1e-6 if kind == chosen else 0.01
        assert result.choice.bic[kind] == pytest.approx(value, rel=0.0, abs=held), kind
