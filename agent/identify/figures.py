"""The figures of a fit: covariance corrected for coloured residuals, intervals,
validation, metrics, grades and warnings, assembled into the FitResult."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import special

from agent.identify.band import dynamics_width
from agent.identify.intervals import gain_profile, jacobian, profile_ci, slow_mode
from agent.identify.models import ProcessModel
from agent.identify.options import FitOptions, search_limits
from agent.identify.problem import Separable
from agent.identify.quality import grade, hac_covariance, metrics
from agent.identify.results import FitResult, FitWarning, PathResult, StructureChoice
from agent.identify.search import Scan, nls, search_bounds
from agent.identify.warnings import (
    CAPPING,
    global_warnings,
    hidden_slow_mode,
    path_warnings,
    undetermined_gain,
)

__all__ = ["fit_result"]

FloatArray = npt.NDArray[np.float64]

_CHI2_95 = 3.841458820694124  # chi-square, one degree of freedom, 95 %
#: Chi-square, two degrees of freedom, 99.9 %: a slow mode (its lead and second lag
#: beside the first order's) must improve the fit by this many residual variances to be
#: taken as shown by the record, not fitted to its noise.
_CHI2_2_999 = 13.815510557964274


def fit_result(
    prob: Separable,
    nats: list[FloatArray],
    sse: float,
    scans: list[Scan | None],
    names: list[str],
    pv: str,
    ranges: Mapping[str, tuple[float, float]],
    opts: FitOptions,
    choice: StructureChoice | None,
) -> FitResult:
    """The result of a fit of ``prob`` at dynamics ``nats``: every path's model, its
    standard errors and 95 % intervals (Wald, widened by the profiles), warnings and
    grade; the metrics, with validation on the last part of the record; the
    correlations of all the parameters.

    Parameters
    ----------
    prob
        The fitted problem.
    nats
        Each path's natural dynamics (deadtime and lags, s) at the fit.
    sse
        The fit's sum of squared residuals, PV units squared.
    scans
        Each path's deadtime scan, or ``None`` where none was made.
    names
        The MVs, one per path.
    pv
        The PV's name.
    ranges
        Instrument ranges ``{name: (low, high)}``, for dimensionless gains.
    opts
        The fit's settings.
    choice
        How the structure was chosen, when it was.
    """
    ts = prob.ts
    theta_max, tau_max = search_limits(opts, max(b - a for a, b in prob.spans) * ts)
    beta, x, slices = prob.solve(nats)
    rows = prob.rows
    keep = prob.counted()  # the rows weighed: a PV not fitted is not a residual
    y_fit = prob.y[rows][keep]
    y_hat = (x @ beta)[keep]
    resid = y_fit - y_hat
    n = len(y_fit)
    jac = jacobian(prob, nats, beta)[keep]
    n_par = jac.shape[1]
    dof = max(n - n_par, 1)
    sigma2 = sse / dof
    cov = hac_covariance(jac, resid)
    naive = sigma2 * np.linalg.pinv(jac.T @ jac)
    se_all = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # Student's t quantile: scipy.stats.t.ppf's own function, without the distribution
    # machinery around it (forty times the cost of the function, twice per fit).
    tq = float(special.stdtrit(dof, 0.975))
    pnames = _parameter_names(prob, names, slices, x.shape[1])
    std = np.where(se_all > 0, se_all, 1.0)
    corr = cov / np.outer(std, std)
    lo, hi = search_bounds(prob, theta_max, tau_max)
    fit_metrics = metrics(y_fit, y_hat, _validation(prob, nats, lo, hi, opts))
    at = _Fit(prob, nats, sse, beta, x, cov, naive, se_all, sigma2, tq, theta_max, tau_max, lo, hi)
    paths: list[PathResult] = []
    offset, n_nat = 0, sum(prob.sizes)
    for i, (name, nat, sl) in enumerate(zip(names, nats, slices, strict=True)):
        idx_nat = list(range(offset, offset + len(nat)))
        offset += len(nat)
        gains = (ranges[name], ranges[pv]) if name in ranges and pv in ranges else None
        idx_k = n_nat + sl.start
        noise = fit_metrics.noise_sd
        paths.append(_path(at, i, name, sl, idx_nat, idx_k, scans[i], noise, opts, gains))
    return FitResult(
        pv=pv,
        ts=ts,
        method="output-error",
        paths=tuple(paths),
        bias=float(beta[0]),
        metrics=fit_metrics,
        parameter_names=tuple(pnames),
        correlation=tuple(tuple(float(v) for v in row) for row in corr),
        warnings=tuple(global_warnings(prob, names, fit_metrics.residual_white_p)),
        choice=choice,
        fitted=prob.design(nats)[0] @ beta,
    )


@dataclass(frozen=True)
class _Fit:
    """The fit as each path's figures read it.

    Attributes
    ----------
    prob, nats, sse
        The problem, the dynamics fitted and the fit's sum of squared residuals.
    beta, x
        The linear parameters and the design (weighed) at the fit.
    cov
        The parameters' covariance corrected for coloured residuals, Jacobian order.
    naive
        ``σ² (JᵀJ)⁺``: the covariance white residuals would give.
    se
        The standard errors, ``sqrt(diag(cov))``.
    sigma2
        The residuals' variance, PV units squared.
    tq
        Student's t quantile of a 95 % interval at the fit's degrees of freedom.
    theta_max, tau_max
        The largest deadtime and lag searched, s.
    lo, hi
        The bounds of the search in its internal parameters.
    """

    prob: Separable
    nats: list[FloatArray]
    sse: float
    beta: FloatArray
    x: FloatArray
    cov: FloatArray
    naive: FloatArray
    se: FloatArray
    sigma2: float
    tq: float
    theta_max: float
    tau_max: float
    lo: list[float]
    hi: list[float]

    def inflation(self, j: int) -> float:
        """How much wider parameter ``j``'s HAC variance is than the white one's (≥ 1)."""
        return max(1.0, self.cov[j, j] / self.naive[j, j]) if self.naive[j, j] > 0 else 1.0


def _parameter_names(
    prob: Separable, names: list[str], slices: list[slice], n_linear: int
) -> list[str]:
    """Every parameter's name, in Jacobian order: each path's dynamics, then the biases,
    the gains (and gain × lead) and the initial states."""
    pnames: list[str] = []
    for name, s in zip(names, prob.structs, strict=True):
        pnames += [f"{name}.{p}" for p in s.names]
    n_seg = len(prob.starts)
    lin_names = ["bias"] if n_seg == 1 else [f"bias.{j}" for j in range(n_seg)]
    lin_names += [""] * (n_linear - n_seg)
    for name, s, sl in zip(names, prob.structs, slices, strict=True):
        lin_names[sl.start] = f"{name}.gain"
        if s.kind == "sopdt":
            lin_names[sl.start + 1] = f"{name}.gain_x_lead"
    lin_names = [ln or f"initial_state.{j}" for j, ln in enumerate(lin_names)]
    return pnames + lin_names


def _validation(
    prob: Separable, nats: list[FloatArray], lo: list[float], hi: list[float], opts: FitOptions
) -> float | None:
    """Fit of the record less its last part, %, on that last part (``None`` when the
    record is too short to hold one back, or the fit without it fails)."""
    # The rows held back lie in the last segment, which keeps 20 weighed rows in the fit
    # (its bias and initial state are estimated there); counted in weighed rows.
    first = prob.rows.start or 0
    weighed = np.flatnonzero(prob.counted(slice(first, None))) + first
    last_seg = weighed[weighed >= prob.starts[-1]]
    n_val = min(round(opts.validation_fraction * len(weighed)), len(last_seg) - 20)
    if not (n_val >= opts.min_validation_samples and len(weighed) - n_val >= 20):
        return None
    v_rows = slice(first, int(weighed[-n_val]))
    held = slice(v_rows.stop, None)
    try:
        v_nats = nls(prob, nats, lo, hi, v_rows)
        v_beta, _, _ = prob.solve(v_nats, v_rows)
        v_x, _ = prob.design(v_nats, held)
        v_keep = prob.counted(held)
        yv, yv_hat = prob.y[held][v_keep], (v_x @ v_beta)[v_keep]
        denom = float(np.linalg.norm(yv - yv.mean())) if yv.size else 0.0
        if denom > 0:
            return 100.0 * (1.0 - float(np.linalg.norm(yv - yv_hat)) / denom)
    except (ValueError, np.linalg.LinAlgError):
        return None
    return None


def _path(
    at: _Fit,
    i: int,
    name: str,
    sl: slice,
    idx_nat: list[int],
    idx_k: int,
    scan: Scan | None,
    noise: float,
    opts: FitOptions,
    ranges: tuple[tuple[float, float], tuple[float, float]] | None,
) -> PathResult:
    """Path ``i``'s result: its model, intervals, warnings and grade.

    ``sl`` is its columns in the design, ``idx_nat`` its dynamics' and ``idx_k`` its
    gain's rows in the covariance; ``ranges`` the MV's and the PV's instrument ranges.
    """
    prob, nats, beta = at.prob, at.nats, at.beta
    s = prob.structs[i]
    pm = s.model(nats[i], beta[sl])
    se, ci = _wald(at, s.kind == "sopdt", pm, sl, idx_nat, idx_k)
    # Profile interval of the deadtime, its threshold widened as the HAC variance is.
    threshold = _CHI2_95 * at.sigma2 * at.inflation(idx_nat[0])
    prof = profile_ci(prob, nats, i, at.sse, threshold, se["deadtime_s"], at.theta_max, at.tau_max)
    warnings, alternative = path_warnings(
        prob, nats, i, s, pm, at.x[:, sl] @ beta[sl], scan, noise, opts, name
    )
    if s.kind != "integrating":
        threshold = _CHI2_95 * at.sigma2 * at.inflation(idx_nat[1])
        se_log_tau = se["lag_s"] / pm.lag_s
        prof_k = gain_profile(
            prob, nats, i, at.sse, threshold, se_log_tau, at.tau_max, at.lo, at.hi
        )
        for p, (a, b) in (("gain", prof_k.gain), ("lag_s", prof_k.lag_s)):
            ci[p] = (min(ci[p][0], a), max(ci[p][1], b))
        if prof_k.open_ended:
            warnings.append(undetermined_gain(name, pm, prof_k, at.tau_max))
        elif s.kind == "fopdt":
            warnings += _slow_mode(at, i, name, pm, threshold, ci)
    capped = any(w.code in CAPPING for w in warnings)
    responded = not any(w.code == "no-response" for w in warnings)
    own = idx_nat + [idx_k] + ([idx_k + 1] if s.kind == "sopdt" else [])
    own_names = (*s.names, "gain") + (("gain_x_lead",) if s.kind == "sopdt" else ())
    own_cov = at.cov[np.ix_(own, own)]
    gfrac = None if ranges is None else pm.gain_fraction(*ranges)
    dyn = dynamics_width(pm, own_names, own_cov)
    return PathResult(
        mv=name,
        model=pm,
        stderr={p: float(v) for p, v in se.items()},
        ci95={p: (float(a), float(b)) for p, (a, b) in ci.items()},
        deadtime_profile_ci95=(float(prof[0]), float(prof[1])),
        grade=grade(pm.gain, ci["gain"], dyn, capped, responded=responded),
        warnings=tuple(warnings),
        alternative=alternative,
        gain_fraction=gfrac,
        parameters=own_names,
        covariance=tuple(tuple(float(v) for v in row) for row in own_cov),
        dynamics_ci95_rel=dyn,
    )


def _slow_mode(
    at: _Fit,
    i: int,
    name: str,
    pm: ProcessModel,
    threshold: float,
    ci: dict[str, tuple[float, float]],
) -> list[FitWarning]:
    """``gain-undetermined`` for a slow mode the record shows beside a first order's lag,
    with a larger gain (:func:`agent.identify.intervals.slow_mode`); the gain's interval
    then open on that side, in ``ci``. ``threshold`` is the gain profile's, PV units
    squared (95 %, one degree of freedom, widened as the HAC variance is)."""
    record_s = max(b - a for a, b in at.prob.spans) * at.prob.ts
    evidence = threshold * _CHI2_2_999 / _CHI2_95
    mode = slow_mode(at.prob, at.nats, i, at.sse, evidence, ci["gain"], record_s, threshold)
    if mode is None:
        return []
    lo, hi = ci["gain"]
    ci["gain"] = (lo, math.inf) if mode.gain > 0 else (-math.inf, hi)
    return [hidden_slow_mode(name, pm, mode)]


def _wald(
    at: _Fit, second: bool, pm: ProcessModel, sl: slice, idx_nat: list[int], idx_k: int
) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """A path's standard errors and Wald 95 % intervals (times at least 0), by name;
    a second-order path's lead by the delta method from its gain and gain × lead."""
    se_all, beta = at.se, at.beta
    est = {"gain": pm.gain, "deadtime_s": pm.deadtime_s, "lag_s": pm.lag_s}
    se = {"gain": se_all[idx_k], "deadtime_s": se_all[idx_nat[0]], "lag_s": se_all[idx_nat[1]]}
    if second:
        est["lag2_s"] = pm.lag2_s
        se["lag2_s"] = se_all[idx_nat[2]]
        k, kt = float(beta[sl.start]), float(beta[sl.start + 1])
        i1, i2 = idx_k, idx_k + 1
        est["lead_s"] = pm.lead_s
        se["lead_s"] = math.inf  # a gain of exactly 0 (a flat PV): the lead is anything
        if k != 0.0:
            grad = np.array([-kt / k**2, 1.0 / k])
            sub = at.cov[np.ix_([i1, i2], [i1, i2])]
            se["lead_s"] = float(math.sqrt(max(grad @ sub @ grad, 0.0)))
    ci = {p: (est[p] - at.tq * se[p], est[p] + at.tq * se[p]) for p in est}
    for p in ("deadtime_s", "lag_s", "lag2_s"):
        if p in ci:
            ci[p] = (max(ci[p][0], 0.0), ci[p][1])
    return se, ci
