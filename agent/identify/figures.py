"""The figures of a fit: covariance corrected for coloured residuals, intervals,
validation, metrics, grades and warnings, assembled into the FitResult."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
from scipy import special

from agent.identify.band import dynamics_width
from agent.identify.intervals import gain_profile, jacobian, profile_ci
from agent.identify.options import FitOptions, search_limits
from agent.identify.problem import Separable
from agent.identify.quality import grade, hac_covariance, metrics
from agent.identify.results import FitResult, PathResult, StructureChoice
from agent.identify.search import Scan, nls, search_bounds
from agent.identify.warnings import CAPPING, global_warnings, path_warnings, undetermined_gain

__all__ = ["fit_result"]

FloatArray = npt.NDArray[np.float64]

_CHI2_95 = 3.841458820694124  # chi-square, one degree of freedom, 95 %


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

    # Parameter names, in Jacobian order.
    pnames: list[str] = []
    for name, s in zip(names, prob.structs, strict=True):
        pnames += [f"{name}.{p}" for p in s.names]
    n_nat = len(pnames)
    n_seg = len(prob.starts)
    lin_names = ["bias"] if n_seg == 1 else [f"bias.{j}" for j in range(n_seg)]
    lin_names += [""] * (x.shape[1] - n_seg)
    for name, s, sl in zip(names, prob.structs, slices, strict=True):
        lin_names[sl.start] = f"{name}.gain"
        if s.kind == "sopdt":
            lin_names[sl.start + 1] = f"{name}.gain_x_lead"
    lin_names = [ln or f"initial_state.{j}" for j, ln in enumerate(lin_names)]
    pnames += lin_names
    std = np.where(se_all > 0, se_all, 1.0)
    corr = cov / np.outer(std, std)

    # Validation on the last part of the record.
    validation: float | None = None
    # The rows held back lie in the last segment, which keeps 20 weighed rows in the fit
    # (its bias and initial state are estimated there); counted in weighed rows.
    first = prob.rows.start or 0
    weighed = np.flatnonzero(prob.counted(slice(first, None))) + first
    last_seg = weighed[weighed >= prob.starts[-1]]
    n_val = min(round(opts.validation_fraction * len(weighed)), len(last_seg) - 20)
    lo, hi = search_bounds(prob, theta_max, tau_max)
    if n_val >= opts.min_validation_samples and len(weighed) - n_val >= 20:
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
                validation = 100.0 * (1.0 - float(np.linalg.norm(yv - yv_hat)) / denom)
        except (ValueError, np.linalg.LinAlgError):
            validation = None
    fit_metrics = metrics(y_fit, y_hat, validation)
    noise = fit_metrics.noise_sd

    paths: list[PathResult] = []
    offset = 0
    for i, (name, s, nat, sl) in enumerate(zip(names, prob.structs, nats, slices, strict=True)):
        pm = s.model(nat, beta[sl])
        idx_nat = list(range(offset, offset + len(nat)))
        offset += len(nat)
        idx_k = n_nat + sl.start
        est = {"gain": pm.gain, "deadtime_s": pm.deadtime_s, "lag_s": pm.lag_s}
        se = {"gain": se_all[idx_k], "deadtime_s": se_all[idx_nat[0]], "lag_s": se_all[idx_nat[1]]}
        if s.kind == "sopdt":
            est["lag2_s"] = pm.lag2_s
            se["lag2_s"] = se_all[idx_nat[2]]
            k, kt = beta[sl.start], beta[sl.start + 1]
            i1, i2 = idx_k, idx_k + 1
            grad = np.array([-kt / k**2, 1.0 / k])
            sub = cov[np.ix_([i1, i2], [i1, i2])]
            est["lead_s"] = pm.lead_s
            se["lead_s"] = float(math.sqrt(max(grad @ sub @ grad, 0.0)))
        ci = {p: (est[p] - tq * se[p], est[p] + tq * se[p]) for p in est}
        for p in ("deadtime_s", "lag_s", "lag2_s"):
            if p in ci:
                ci[p] = (max(ci[p][0], 0.0), ci[p][1])
        # Profile interval of the deadtime, its threshold widened as the HAC variance is.
        th = idx_nat[0]
        inflation = max(1.0, cov[th, th] / naive[th, th]) if naive[th, th] > 0 else 1.0
        prof = profile_ci(
            prob, nats, i, sse, _CHI2_95 * sigma2 * inflation, se["deadtime_s"], theta_max, tau_max
        )
        warnings, alternative = path_warnings(
            prob, nats, i, s, pm, x[:, sl] @ beta[sl], scans[i], noise, opts, name
        )
        if s.kind != "integrating":
            lag_i = idx_nat[1]
            infl = (
                max(1.0, cov[lag_i, lag_i] / naive[lag_i, lag_i])
                if naive[lag_i, lag_i] > 0
                else 1.0
            )
            prof_k = gain_profile(
                prob,
                nats,
                i,
                sse,
                _CHI2_95 * sigma2 * infl,
                se["lag_s"] / pm.lag_s,
                tau_max,
                lo,
                hi,
            )
            for p, (a, b) in (("gain", prof_k.gain), ("lag_s", prof_k.lag_s)):
                ci[p] = (min(ci[p][0], a), max(ci[p][1], b))
            if prof_k.open_ended:
                warnings.append(undetermined_gain(name, pm, prof_k, tau_max))
        capped = any(w.code in CAPPING for w in warnings)
        responded = not any(w.code == "no-response" for w in warnings)
        own = idx_nat + [idx_k] + ([idx_k + 1] if s.kind == "sopdt" else [])
        own_names = (*s.names, "gain") + (("gain_x_lead",) if s.kind == "sopdt" else ())
        own_cov = cov[np.ix_(own, own)]
        gfrac = None
        if name in ranges and pv in ranges:
            gfrac = pm.gain_fraction(ranges[name], ranges[pv])
        dyn = dynamics_width(pm, own_names, own_cov)
        paths.append(
            PathResult(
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
        )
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
