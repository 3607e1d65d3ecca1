"""The search of the dynamics for fixed structures: output-error least squares from a
start, the deadtime scan, and the refinement from the scan's minima."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.brent import bounded_minimum
from agent.identify.grid import first_order_profile
from agent.identify.moving import alone_segments, moving_segments
from agent.identify.options import FitOptions, search_limits
from agent.identify.problem import WHOLE, Layout, Separable
from agent.identify.quality import residual_acf
from agent.identify.start import initial_dynamics
from agent.identify.structures import Structure, structure
from agent.identify.trf import least_squares

__all__ = [
    "SCAN_XATOL",
    "Fitted",
    "Scan",
    "fit_structures",
    "local_minima",
    "nls",
    "profile_point",
    "scanned",
    "search_bounds",
]

FloatArray = npt.NDArray[np.float64]


def search_bounds(
    prob: Separable, theta_max: float, tau_max: float
) -> tuple[list[float], list[float]]:
    lo: list[float] = []
    hi: list[float] = []
    for s in prob.structs:
        a, b = s.bounds(prob.ts, theta_max, tau_max)
        lo += a
        hi += b
    return lo, hi


def _clip(q: FloatArray, lo: list[float], hi: list[float]) -> FloatArray:
    span = np.array(hi) - np.array(lo)
    return np.clip(q, np.array(lo) + 1e-9 * span, np.array(hi) - 1e-9 * span)


def nls(
    prob: Separable,
    nats: list[FloatArray],
    lo: list[float],
    hi: list[float],
    rows: slice | None = None,
    tol: float = 1e-13,
) -> list[FloatArray]:
    """The dynamics ``nats`` refined by bounded least squares (on ``rows``; ``tol``: the
    cost's, the step's and the gradient's tolerance)."""
    q0 = np.concatenate([s.internal(n) for s, n in zip(prob.structs, nats, strict=True)])
    sol = least_squares(
        lambda q: prob.residual_q(q, rows),
        _clip(q0, lo, hi),
        (lo, hi),
        ftol=tol,
        xtol=tol,
        gtol=tol,
        max_nfev=400,
    )
    return [s.natural(qi) for s, qi in zip(prob.structs, prob.split(sol.x), strict=True)]


def profile_point(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    theta: float,
    tau_max: float,
    window: float | None = None,
    rows: slice | None = None,
    xatol: float = 0.02,
) -> tuple[float, list[FloatArray]]:
    """Best fit with path ``i``'s deadtime held at ``theta`` (its lag re-optimised).

    ``window`` limits the lag search to ``τ·e^{±window}`` around the starting lag (a warm
    start when stepping along a profile); ``xatol`` is the search's tolerance on ln τ.
    """
    s = prob.structs[i]
    trial = [n.copy() for n in nats]
    lo_tau, hi_tau = math.log(prob.ts / 50.0), math.log(tau_max)
    if window is not None:
        centre = math.log(float(nats[i][1]))
        lo_tau, hi_tau = max(lo_tau, centre - window), min(hi_tau, centre + window)

    # The dynamics of each lag tried, to return the best without solving it again (a
    # second lag's ratio to the first is carried from the lag tried last: it is solved
    # again).
    tried: dict[float, tuple[float, FloatArray]] = {}

    second = s.kind == "sopdt"

    def sse_at(log_tau: float) -> float:
        if second:
            nat = trial[i].copy()
            ratio = nat[2] / nat[1]
            nat[0], nat[1] = theta, math.exp(log_tau)
            nat[2] = nat[1] * ratio
        else:  # a new array at every lag tried
            nat = np.array([theta, math.exp(log_tau)])
        trial[i] = nat
        value = prob.sse(trial, rows)
        if not second:
            tried[log_tau] = (value, nat)
        return value

    best = bounded_minimum(sse_at, lo_tau, hi_tau, xatol)
    if best in tried:
        sse, trial[i] = tried[best]
    else:
        sse = sse_at(best)
    return sse, [n.copy() for n in trial]


#: The deadtime scan's tolerance on ln τ at each point: the scan only locates minima (each
#: is then refined by the full fit), so a lag within 6 % is enough there; the profile
#: interval keeps the default 2 %.
SCAN_XATOL = 0.06


#: How many of a first-order scan's lowest minima are evaluated by the fit itself.
EXACT_MINIMA = 8


@dataclass(frozen=True)
class Scan:
    """A deadtime profile on the scan rows; ``reference`` is the fit's SSE on them."""

    thetas: FloatArray
    sse: FloatArray
    nats: list[list[FloatArray]]
    reference: float


#: A fit of fixed structures: the problem, each path's dynamics, the SSE, each path's scan.
Fitted = tuple[Separable, list[FloatArray], float, list[Scan | None]]


def _scan(
    prob: Separable, nats: list[FloatArray], i: int, theta_max: float, tau_max: float, points: int
) -> Scan:
    # At least `points` points, and no coarser than half the fitted lag (up to 100
    # points, 60 for each path of a MISO fit): a minimum narrower than the grid is a
    # minimum the scan cannot see.
    lag = float(nats[i][1])
    cap = 100 if len(nats) == 1 else 60
    step = max(prob.ts, min(theta_max / max(points - 1, 1), lag / 2.0), theta_max / (cap - 1))
    thetas = np.arange(0.0, theta_max + 1e-9, step)
    rows = prob.scan_rows
    if prob.structs[i].kind == "fopdt":  # every deadtime at once, on a grid of lags
        grid = first_order_profile(prob, nats, i, thetas, tau_max, rows)
        at = [
            [*nats[:i], np.array([float(t), float(tau)]), *nats[i + 1 :]]
            for t, tau in zip(thetas, grid.lag_s, strict=True)
        ]
        # The lowest minima, which the refinement and the ambiguity read, are the fit's
        # own SSE at the grid's lag (as the reference is: near an exact fit the grid's
        # projections and the fit's solve differ by more than the residual).
        sse = np.maximum(grid.sse, 0.0)
        for j in sorted(local_minima(sse), key=lambda j: sse[j])[:EXACT_MINIMA]:
            sse[j] = prob.sse(at[j], rows)
        return Scan(thetas, sse, at, prob.sse(nats, rows))
    # Walk out from the fitted deadtime both ways, each point warm-started from its
    # neighbour with a narrow lag window (a profile is smooth between its minima).
    start = int(np.argmin(np.abs(thetas - float(nats[i][0]))))
    results: dict[int, tuple[float, list[FloatArray]]] = {}
    results[start] = profile_point(prob, nats, i, float(thetas[start]), tau_max, rows=rows)
    for direction in (-1, 1):
        j, prev = start + direction, results[start][1]
        while 0 <= j < len(thetas):
            results[j] = profile_point(
                prob, prev, i, float(thetas[j]), tau_max, window=1.5, rows=rows, xatol=SCAN_XATOL
            )
            prev = results[j][1]
            j += direction
    order = range(len(thetas))
    return Scan(
        thetas,
        np.array([results[j][0] for j in order]),
        [results[j][1] for j in order],
        prob.sse(nats, rows),
    )


def local_minima(values: FloatArray) -> list[int]:
    out = []
    for j in range(len(values)):
        left = values[j - 1] if j > 0 else math.inf
        right = values[j + 1] if j + 1 < len(values) else math.inf
        if values[j] <= left and values[j] <= right:
            out.append(j)
    return out


def fit_structures(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    scan: bool,
    layout: Layout = WHOLE,
    start: list[FloatArray] | None = None,
    first_order: list[FloatArray] | None = None,
) -> Fitted:
    """Fit fixed structures: from ``start`` (warm) or the ARX start, then, with ``scan``,
    the deadtime scan of each path and the refinement from its minima (:func:`scanned`).

    ``first_order`` is the dynamics of the same record fitted with FOPDT in place of each
    second-order path (as :func:`fit_structures` finds them without a scan), when that
    fit is made already: a second-order search starts from it.
    """
    # A deadtime or lag is identified within a segment: the longest one bounds them.
    theta_max, tau_max = _limits(len(y), ts, opts, layout)
    prob = Separable(y, dus, ts, structs, start=round(opts.burn_in_s / ts), layout=layout)
    lo, hi = search_bounds(prob, theta_max, tau_max)
    if start is not None:  # warm: from a fit of (part of) the same record
        nats = nls(prob, start, lo, hi)
    elif any(s.kind == "sopdt" for s in structs):
        nats = _initial_second_order(y, dus, ts, structs, opts, prob, lo, hi, first_order)
    elif len(structs) > 1:
        # Single-path fits first (good when the MVs move independently); when that
        # leaves structure in the residuals, the joint ARX start too, the better kept.
        nats = nls(prob, _backfit(y, dus, ts, structs, opts, layout), lo, hi)
        acf = residual_acf(prob.residual(nats), 10)
        if np.max(np.abs(acf)) > 3.0 / math.sqrt(prob.n):
            other = nls(prob, initial_dynamics(y, dus, ts, structs, theta_max, layout), lo, hi)
            nats = min((nats, other), key=prob.sse)
            if len(structs) == 2 and len(layout.starts) > 1:
                grid = nls(prob, _grid_start(prob, theta_max, tau_max), lo, hi)
                nats = min((nats, grid), key=prob.sse)
    else:
        nats = nls(prob, initial_dynamics(y, dus, ts, structs, theta_max, layout), lo, hi)
    fitted: Fitted = (prob, nats, prob.sse(nats), [None] * len(structs))
    return scanned(fitted, opts) if scan else fitted


#: Deadtimes and lags per path on the joint grid of :func:`_grid_start`.
GRID_DEADTIMES, GRID_LAGS = 8, 4


def _grid_start(prob: Separable, theta_max: float, tau_max: float) -> list[FloatArray]:
    """The best point of a coarse joint grid of every path's deadtime and lag (each path
    FOPDT or integrating): :data:`GRID_DEADTIMES` deadtimes from 0 to ``theta_max`` by
    :data:`GRID_LAGS` lags from five samples to ``tau_max`` (geometric), every path's
    point against every other's (1,024 SSEs for two paths, a few tenths of a second
    over an hour and a half of 6 s episodes; a path more would be 32 times that).

    A start for two paths whose episodes are few and short, each input moving in every
    one: the single-path fits then take the other's response for their own, and the
    ARX start its one pole for both, and the joint fit from either stopped where the
    paths cancel (the heater's feed beside its OP over three episodes of an 8 h
    routine, seed 2: the feed's gain 3.61 at 424 s for -0.5 at 120 s, its SSE 66.3
    against 38.2 from this start, which finds the truth's)."""
    thetas = np.linspace(0.0, theta_max, GRID_DEADTIMES)
    taus = np.geomspace(5.0 * prob.ts, tau_max, GRID_LAGS)
    points = [np.array([theta, tau]) for theta in thetas for tau in taus]
    combos = itertools.product(points, repeat=len(prob.structs))
    return min((list(c) for c in combos), key=prob.sse)


def _limits(n: int, ts: float, opts: FitOptions, layout: Layout) -> tuple[float, float]:
    """Largest deadtime and lag searched, s: a deadtime or lag is identified within a
    segment, so the longest one bounds them."""
    starts = layout.starts
    longest = max(b - a for a, b in zip(starts, (*starts[1:], n), strict=True))
    return search_limits(opts, longest * ts)


def scanned(fitted: Fitted, opts: FitOptions) -> Fitted:
    """A fit of fixed structures (as :func:`fit_structures` makes it without a scan) with
    each path's deadtime scanned and refined from the scan's minima: what
    ``fit_structures(..., scan=True)`` returns, without fitting the start again."""
    prob, nats, sse, _ = fitted
    theta_max, tau_max = _limits(prob.n, prob.ts, opts, prob.layout)
    lo, hi = search_bounds(prob, theta_max, tau_max)
    scans: list[Scan | None] = [None] * len(prob.structs)
    for i in range(len(prob.structs)):
        sc = _scan(prob, nats, i, theta_max, tau_max, opts.scan_points)
        # Refine from the three lowest minima of the profile: a grid point beside a
        # narrow minimum can look worse than the fit the gradient found.
        # Minima more than 1.5 times worse than the fit are not worth the refinement.
        minima = sorted(local_minima(sc.sse), key=lambda j: sc.sse[j])[:3]
        minima = [j for j in minima if sc.sse[j] < 1.5 * sc.reference]
        improved = False
        for j in minima:
            if abs(float(sc.thetas[j]) - float(nats[i][0])) <= sc.thetas[1] - sc.thetas[0]:
                continue
            better = nls(prob, sc.nats[j], lo, hi)
            better_sse = prob.sse(better)
            if better_sse < sse:
                nats, sse, improved = better, better_sse, True
        # The profile warm-started from a worse fit; walk it again from the best one
        # so the competitors reported are judged against the fit reported.
        scans[i] = _scan(prob, nats, i, theta_max, tau_max, opts.scan_points) if improved else sc
    return prob, nats, sse, scans


def _backfit(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    layout: Layout,
) -> list[FloatArray]:
    """Start a joint fit from single-path fits, each against what the others leave.

    Two Gauss-Seidel sweeps, integrating paths first: path ``i`` is fitted alone to the
    PV less the other paths' current responses. ARX has one pole for every path and
    starts a joint fit badly; this start brings it to a handful of iterations.

    Of a record in segments, each path is fitted over the segments it moves in
    (:func:`~agent.identify.moving.moving_segments`), and in the first sweep over those
    where it moves alone when it has any, those paths first: where two inputs move
    together (a closed loop's OP answering a feed step), a path fitted there alone takes
    the other's response for its own, and the joint fit from that start stopped in a
    minimum of the two cancelling (the heater's routine: the OP's gain 6.2 against 1.6,
    its SSE 294 against 226 at the truth).
    """
    m = len(dus)
    nats: list[FloatArray | None] = [None] * m
    responses = [np.zeros_like(y) for _ in range(m)]
    moving = moving_segments(dus, layout)
    alone = alone_segments(moving)
    # Paths with segments of their own first; integrating paths first among equals: their
    # ramps would otherwise be taken for a slow lag.
    order = sorted(range(m), key=lambda i: (not alone[i].any(), structs[i].kind != "integrating"))
    segmented = len(layout.starts) > 1
    for sweep in range(2):
        for i in order:
            target = y - sum((responses[j] for j in range(m) if j != i), np.zeros_like(y))
            where = alone[i] if sweep == 0 and alone[i].any() else moving[i]
            rows, part = _segments_of(layout, len(y), where)
            # Of a record in segments, the first sweep's fits scan their deadtime (an ARX
            # start from a few segments of a noisy DV can be far off: the feed over four
            # steps, 1,044 s against 120 s, its SSE eight times the truth's), and the
            # second sweep starts from them.
            prob, nat, _, _ = fit_structures(
                target[rows],
                [dus[i][rows]],
                ts,
                [structs[i]],
                opts,
                scan=segmented and sweep == 0,
                layout=part,
                start=[found] if segmented and (found := nats[i]) is not None else None,
            )
            # The response's gains from the rows it was fitted on (elsewhere they would
            # take up what the other paths do there), over every row.
            beta, _, slices = prob.solve(nat, slice(None))
            if prob.n != len(y):
                prob = Separable(target, [dus[i]], ts, [structs[i]], layout=layout)
            x, every = prob.design(nat)
            responses[i] = x[:, every[0]] @ beta[slices[0]]
            nats[i] = nat[0]
    return [n for n in nats if n is not None]


def _segments_of(
    layout: Layout, n: int, chosen: npt.NDArray[np.bool_]
) -> tuple[slice | npt.NDArray[np.int_], Layout]:
    """The rows of the ``chosen`` segments and their layout (all of them: every row)."""
    if chosen.all() or not chosen.any():
        return slice(None), layout
    spans = list(zip(layout.starts, (*layout.starts[1:], n), strict=True))
    kept = [(a, b) for (a, b), c in zip(spans, chosen, strict=True) if c]
    rows = np.concatenate([np.arange(a, b) for a, b in kept])
    starts = tuple(int(v) for v in np.cumsum([0] + [b - a for a, b in kept[:-1]]))
    counted = None if layout.counted is None else layout.counted[rows]
    return rows, Layout(starts, counted)


def _initial_second_order(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    structs: list[Structure],
    opts: FitOptions,
    prob: Separable,
    lo: list[float],
    hi: list[float],
    first_order: list[FloatArray] | None = None,
) -> list[FloatArray]:
    """Start second-order paths from a first-order fit (``first_order``, when it is made
    already; else the first order fitted here, its deadtime scanned) and a few
    spread-out guesses.

    Without the scan, a first order's fit from the ARX start alone can stop far from its
    best (the heater's O2 against its damper: a lag of 1,624 s for 31 s), every guess
    made from it too, and the second order end worse than the first order nested in it
    (a gain of -16.6 for 0.08, ten times the first order's misfit).

    An inverse response or a second lag shows in a first-order fit as extra deadtime, and
    a lead (overshoot) as a short lag, so the starts take fractions of that deadtime,
    multiples of that lag and several lag ratios; the best three by residual are refined
    to a tolerance of 1e-6 (enough to tell their basins apart) and the best of those
    refined to 1e-8. Refining each of the three to 1e-13 crept along the flat valley of a
    second order fitted to a first-order record for 2.3 s of a 100,000-sample fit's 4.4 s
    (its SSE moving 1.3e-6 relative); the 1e-8 end is 4e-10 relative from that one, a
    BIC 4e-5 away (``python -m bench.fit_speed_bench``: ``auto`` 2.3× / 2.6× / 4.0× the
    FOPDT fit at 250 / 10,000 / 100,000 samples, from 3.5× / 3.0× / 9.6×).
    """
    if first_order is None:
        first = [structure("fopdt") if s.kind == "sopdt" else s for s in structs]
        _, base, _, _ = fit_structures(y, dus, ts, first, opts, scan=True, layout=prob.layout)
    else:
        base = first_order
    nats = [
        np.array([n[0], n[1], 0.3 * n[1]]) if s.kind == "sopdt" else n
        for s, n in zip(structs, base, strict=True)
    ]
    for i, s in enumerate(structs):
        if s.kind != "sopdt":
            continue
        theta_f, tau_f = float(base[i][0]), float(base[i][1])
        starts = []
        for a in (0.0, 0.5, 0.9):
            for b in (0.6, 1.0, 3.0, 8.0):
                for r in (0.1, 0.3, 0.7):
                    trial = [n.copy() for n in nats]
                    trial[i] = np.array([a * theta_f, b * tau_f, b * r * tau_f])
                    starts.append((prob.sse(trial), trial))
        starts.sort(key=lambda st: st[0])
        refined = [nls(prob, st[1], lo, hi, tol=1e-6) for st in starts[:3]]
        nats = nls(prob, min(refined, key=prob.sse), lo, hi, tol=1e-8)
    return nats
