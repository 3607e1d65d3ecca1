"""How far the dynamics can go: the Jacobian for the covariance, the profile interval of
a deadtime, the profile of a gain over its slowest lag, and a slow mode beside a first
order's lag."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.identify.problem import Separable
from agent.identify.search import profile_point
from agent.identify.structures import structure
from agent.identify.trf import least_squares

__all__ = [
    "SLOW_MODE_REACH",
    "GainProfile",
    "SlowMode",
    "gain_profile",
    "jacobian",
    "profile_ci",
    "slow_mode",
]

FloatArray = npt.NDArray[np.float64]


def jacobian(prob: Separable, nats: list[FloatArray], beta: FloatArray) -> FloatArray:
    """Model output's derivative w.r.t. every parameter: natural dynamics, then linear."""
    rows = prob.rows
    x, _ = prob.design(nats, rows)
    cols = []
    for i, nat in enumerate(nats):
        for j in range(len(nat)):
            h = 1e-5 * max(abs(float(nat[j])), prob.ts)
            up = [n.copy() for n in nats]
            dn = [n.copy() for n in nats]
            up[i][j] += h
            dn[i][j] = max(dn[i][j] - h, 0.0) if j == 0 else dn[i][j] - h
            xu, _ = prob.design(up, rows)
            xd, _ = prob.design(dn, rows)
            cols.append((xu @ beta - xd @ beta) / (up[i][j] - dn[i][j]))
    return np.column_stack([*cols, x]) if cols else x


def profile_ci(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    sse_min: float,
    threshold: float,
    se: float,
    theta_max: float,
    tau_max: float,
) -> tuple[float, float]:
    """Where the deadtime profile rises ``threshold`` above its minimum.

    Each side is probed at 2 and, if needed, 4 standard errors, and the crossing taken
    from a quadratic through the minimum (the profile's shape near it), so an interval
    costs a handful of profile points.
    """
    theta_hat = float(nats[i][0])
    base = 2.0 * se if math.isfinite(se) and se > 0 else prob.ts
    base = max(base, prob.ts / 20.0)
    ends: list[float] = []
    for direction in (-1.0, 1.0):
        end = theta_hat + direction * 2.0 * base
        for mult in (1.0, 2.0):
            t = min(max(theta_hat + direction * mult * base, 0.0), theta_max)
            if t == theta_hat:
                end = t
                break
            sse, _ = profile_point(prob, nats, i, t, tau_max, window=1.0)
            rise = sse - sse_min
            if rise >= threshold or mult == 2.0:
                reach = abs(t - theta_hat) * math.sqrt(threshold / rise) if rise > 0 else math.inf
                end = theta_hat + direction * min(reach, 10.0 * base)
                break
        ends.append(min(max(end, 0.0), theta_max))
    return ends[0], ends[1]


@dataclass(frozen=True)
class GainProfile:
    """How far a path's gain and slowest lag can go and still fit (profile over the lag).

    ``gain`` and ``lag_s`` are ``(low, high)``; a side is infinite when the longest lag
    searched still fits as well (``open_ended``: the record is too short for the steady
    state, and a slower process with a larger gain cannot be told from the one fitted).
    ``slope`` is the gain over the lag there, PV units per s per MV unit: what such a
    record does determine; ``gain_at_longest`` the gain fitted with that lag.
    """

    gain: tuple[float, float]
    lag_s: tuple[float, float]
    open_ended: bool
    slope: float
    gain_at_longest: float


def gain_profile(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    sse_min: float,
    threshold: float,
    se_log_tau: float,
    tau_max: float,
    lo: list[float],
    hi: list[float],
) -> GainProfile:
    """Profile of path ``i``'s slowest lag: held at values further and further from the
    fit (the path's other dynamics re-fitted), until the fit is worse by
    ``threshold``; the gains met on the way bound the gain.

    The Wald interval of the gain holds only where the fit's curvature describes it. A
    record shorter than the process's settling time leaves a slower lag with a larger
    gain almost as good (the start of a slow response is a ramp): the profile shows it,
    and reaching the longest lag searched leaves that side of the gain open.

    Probes are 2 and 4 standard errors of ln τ from the fit, then doubling; a good fit
    crosses the threshold at the first or second probe on each side.
    """
    # long: one profile walk both ways, its probes closures over this fit's parameters
    q_hat = np.concatenate([st.internal(n) for st, n in zip(prob.structs, nats, strict=True)])
    first = sum(prob.sizes[:i])
    j = first + 1  # path i's ln τ (its slowest lag)
    # Path i's own other dynamics re-fitted; the other paths' held (their gains and the
    # initial state are re-solved at every point): with MVs moved independently the
    # paths barely trade, and a MISO profile stays a one- or two-parameter search.
    free = np.array([m for m in range(first, first + prob.sizes[i]) if m != j], dtype=int)
    lo_a, hi_a = np.array(lo), np.array(hi)

    def gain_of(q: FloatArray) -> tuple[float, float]:
        pnats = [st.natural(qi) for st, qi in zip(prob.structs, prob.split(q), strict=True)]
        beta, _, slices = prob.solve(pnats)
        return float(beta[slices[i].start]), float(pnats[i][1])

    def point(log_tau: float, q0: FloatArray) -> tuple[float, FloatArray]:
        q = q0.copy()
        q[j] = log_tau
        if free.size == 0:
            r = prob.residual_q(q)
            return float(r @ r), q

        def resid(qf: FloatArray) -> FloatArray:
            q[free] = qf
            return prob.residual_q(q)

        span = hi_a[free] - lo_a[free]
        start = np.clip(q0[free], lo_a[free] + 1e-9 * span, hi_a[free] - 1e-9 * span)
        sol = least_squares(resid, start, (lo_a[free], hi_a[free]), max_nfev=60)
        q[free] = sol.x
        r = prob.residual_q(q)
        return float(r @ r), q

    k_hat, tau_hat = gain_of(q_hat)
    step = 2.0 * se_log_tau if math.isfinite(se_log_tau) and se_log_tau > 0 else 0.5
    step = min(max(step, 0.02), 2.0)
    gains, logs = [k_hat], [float(q_hat[j])]
    open_ended, slope, top_gain = False, k_hat / tau_hat, k_hat
    for direction in (1.0, -1.0):
        limit = hi[j] if direction > 0 else lo[j]
        q, prev_rise, prev_gain, prev_log = q_hat, 0.0, k_hat, float(q_hat[j])
        d = step
        while True:
            log_tau = float(q_hat[j]) + direction * d
            at_limit = (log_tau >= limit) if direction > 0 else (log_tau <= limit)
            if at_limit:
                log_tau = limit
            sse, q = point(log_tau, q)
            rise = sse - sse_min
            gain, tau = gain_of(q)
            if rise >= threshold:
                f = (threshold - prev_rise) / (rise - prev_rise) if rise > prev_rise else 0.0
                gains.append(prev_gain + f * (gain - prev_gain))
                logs.append(prev_log + f * (log_tau - prev_log))
                break
            gains.append(gain)
            logs.append(log_tau)
            if at_limit:
                if direction > 0:
                    open_ended, slope, top_gain = True, gain / tau, gain
                break
            prev_rise, prev_gain, prev_log = max(rise, 0.0), gain, log_tau
            d *= 2.0
    g_lo, g_hi = min(gains), max(gains)
    t_lo, t_hi = math.exp(min(logs)), math.exp(max(logs))
    if open_ended:
        # A slower process with the same initial slope has a proportionally larger gain:
        # the open side is the gain's own sign.
        t_hi = math.inf
        g_lo, g_hi = (g_lo, math.inf) if top_gain > 0 else (-math.inf, g_hi)
    return GainProfile((g_lo, g_hi), (t_lo, t_hi), open_ended, slope, top_gain)


#: The slow modes tried beside a first order's lag, in lengths of the record: up to ten
#: records, as far as a test's data can say anything of a slower process.
SLOW_MODE_REACH = (2.0, 5.0, 10.0)


@dataclass(frozen=True)
class SlowMode:
    """A slow mode the record shows beside a first order's lag, its gain undetermined.

    ``lag_s`` is the slow mode's lag, s (held); ``gain`` the path's steady-state gain
    with it, PV units per MV unit; ``rise`` its fit's sum of squares above the first
    order's, PV units squared (negative: it fits better).
    """

    lag_s: float
    gain: float
    rise: float


def slow_mode(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    sse_min: float,
    evidence: float,
    gain_ci: tuple[float, float],
    record_s: float,
    as_well: float,
) -> SlowMode | None:
    """The slowest mode beside first-order path ``i``'s lag that the record shows (the
    fit's sum of squares lower by at least ``evidence``, PV units squared) with a gain
    beyond ``gain_ci``, or ``None``.

    The path becomes ``K (T_a s+1) e^{-θs}/((τ1 s+1)(τ2 s+1))`` with ``τ1`` held at
    :data:`SLOW_MODE_REACH` lengths of the record ``record_s`` (s) and ``θ``, ``τ2``
    (from the fitted lag), the lead and the gains re-fitted; the other paths held. A
    first order's own profile over its lag cannot show such a mode: a lag that slow
    alone misses the fast part of the response. In a closed-loop record the fast part
    is most of what the PV shows, and the slow one goes into the OP's slow drift, which
    the first order fits by a smaller gain. A mode that fits as well with a larger gain
    leaves the gain open: the record does not hold its steady state.

    *Fitting as well* is not enough: a mode far slower than the record, with any gain,
    fits a record whose moves average out (a PRBS about its mean) as well as the first
    order does (two more parameters: a little better, by chance). The record shows a
    slow mode where the fit improves by more than such chance makes likely; that mode's
    own gain is then undetermined (its lag is held beyond the record).

    Nor is a better fit than the first order's enough: a response that is no first order
    (a loop's OP under a PI controller, an overshoot) is fitted better by the second
    order with a lead at any of its lags, slow ones included. The slow mode must also
    fit within ``as_well`` (PV units squared: the gain profile's threshold) of the best
    second order whose lags stay within the record: the record then prefers slowness,
    not only another shape.
    """
    # long: the probes' closure and the search over the slow lags, in one place
    structs = list(prob.structs)
    structs[i] = structure("sopdt")
    trial = Separable(prob.y, prob.dus, prob.ts, structs, prob.rows.start or 0, prob.layout)
    theta, tau = float(nats[i][0]), float(nats[i][1])
    found: SlowMode | None = None
    within: float | None = None  # the best second order within the record, once needed
    for reach in SLOW_MODE_REACH:
        slow = reach * record_s
        if slow <= 2.0 * tau:
            continue

        def resid(p: FloatArray, slow: float = slow) -> FloatArray:
            pn = list(nats)
            pn[i] = np.array([p[0], slow, slow * p[1]])
            return trial.residual(pn)

        start = np.array([theta, min(max(tau / slow, 1e-6), 0.5)])
        sol = least_squares(
            resid, start, ([0.0, 1e-6], [theta + max(theta, 10.0 * prob.ts), 0.5]), max_nfev=60
        )
        sse = float(sol.fun @ sol.fun)
        pn = list(nats)
        pn[i] = np.array([sol.x[0], slow, slow * sol.x[1]])
        beta, _, slices = trial.solve(pn)
        gain = float(beta[slices[i].start])
        if sse_min - sse < evidence:
            # A slower mode held is nearer a ramp over the record: it fits no better than
            # this one (the reaches are tried fastest first), so none is shown.
            break
        beyond = gain > gain_ci[1] if gain_ci[1] > 0 else gain < gain_ci[0]
        if beyond:
            if within is None:
                within = _within_record_sse(trial, nats, i, record_s)
            if sse - within <= as_well:
                found = SlowMode(slow, gain, sse - sse_min)
    return found


def _within_record_sse(trial: Separable, nats: list[FloatArray], i: int, record_s: float) -> float:
    """The sum of squares of the best second order with a lead on path ``i`` whose lags
    stay within the record (``record_s``, s), from two starts: the first order's lag
    split, and the record's length beside it."""
    theta, tau = float(nats[i][0]), float(nats[i][1])

    def resid(p: FloatArray) -> FloatArray:
        pn = list(nats)
        pn[i] = np.array([p[0], p[1], p[1] * p[2]])
        return trial.residual(pn)

    lo = [0.0, trial.ts / 10.0, 1e-6]
    hi = [theta + max(theta, 10.0 * trial.ts), record_s, 1.0]
    best = math.inf
    for tau1, ratio in ((min(1.5 * tau, record_s), 0.3), (record_s, min(tau / record_s, 0.9))):
        start = np.clip(np.array([theta, tau1, ratio]), np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        sol = least_squares(resid, start, (lo, hi), max_nfev=80)
        best = min(best, float(sol.fun @ sol.fun))
    return best
