"""The choice of structure: candidates fitted and weighed by BIC (one MV, or greedily per
path), and a forced structure checked against the free choice."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from agent.identify.band import draw_models, unit_steps
from agent.identify.intervals import jacobian
from agent.identify.models import ModelType, ProcessModel
from agent.identify.options import FitOptions
from agent.identify.problem import WHOLE, Layout, Separable
from agent.identify.quality import grade, hac_covariance
from agent.identify.results import FitResult, FitWarning, StructureChoice
from agent.identify.search import Fitted, fit_structures, scanned
from agent.identify.structures import Structure, structure
from agent.identify.warnings import CAPPING
from agent.lti import DISTINCT_LAGS

__all__ = [
    "STRUCTURE_BIC_DECISIVE",
    "STRUCTURE_CHECK_WHITE_P",
    "choose",
    "choose_miso",
    "richer_checked",
    "structure_checked",
]

FloatArray = npt.NDArray[np.float64]

#: BIC lead of another structure over a forced one that counts as decisive (Kass and
#: Raftery 1995: above 10, "very strong").
STRUCTURE_BIC_DECISIVE = 10.0
#: A forced structure is checked against the others when its residuals' Ljung-Box
#: p-value is below this.
STRUCTURE_CHECK_WHITE_P = 0.05


def _aic(sse: float, n: int, p: int, floor: float) -> float:
    return n * math.log(max(sse, floor) / n) + 2.0 * p


def _bic(sse: float, n: int, p: int, floor: float) -> float:
    """Schwarz's criterion: each parameter costs ``ln n`` (AIC's 2 lets a record of a
    thousand samples buy a second lag and a lead for a few hundredths of a percent of
    fit: a structure the process does not have)."""
    return n * math.log(max(sse, floor) / n) + math.log(n) * p


def _n_weighed(y: FloatArray, layout: Layout) -> int:
    """Samples an information criterion counts: the PVs the fit weighs."""
    return len(y) if layout.counted is None else int(layout.counted.sum())


def _n_params(prob: Separable, nats: list[FloatArray]) -> int:
    x, _ = prob.design(nats)
    return int(x.shape[1]) + sum(prob.sizes)


def resolvable_at(model: ProcessModel, ts: float) -> bool:
    """Whether a second order's extra terms show at scan ``ts`` (s): a second lag and a
    lead both under half a scan shape the response only inside a scan, so what they fit
    is where in its scan the input moved, which the scan's readings cannot tell from the
    deadtime (the pure-deadtime rig's history, moves at any half second read on a 3 s
    scan: lag2 0.16 s, lead 1.34 s and a deadtime 1.1 s long, BIC 12.8 better than the
    true FOPDT)."""
    return max(model.lag2_s, abs(model.lead_s)) >= ts / 2.0


def choose(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    opts: FitOptions,
    layout: Layout = WHOLE,
    scan: bool = True,
) -> tuple[list[Structure], StructureChoice, Fitted | None]:
    """Fit the single-path candidates and choose by BIC, preferring the simpler on a tie
    (AIC is reported beside it); with ``scan``, the chosen candidate's fit is returned
    with its deadtime scanned (:func:`~agent.identify.search.scanned`: no fit made
    twice), else ``None`` (only the choice is wanted).

    The FOPDT candidate is fitted in full, its deadtime scanned, before the others, and
    the second order starts from it: from the ARX start alone it can stop in a poor
    minimum — on a slow process a 2 h deadtime with a 4 s lag, 500 BIC worse than the
    integrating model, where the scanned FOPDT is 19 better than it; on the fired
    heater's two steps and their return, 1,700 BIC worse than a second order model with
    a slow lead-lag pair (lag 2 h, gain undetermined), where the scanned FOPDT is 17
    better than it and holds the true process. A second order started from that poor
    first order stopped poorly too: on the heater's noise-free step response its BIC was
    -46,597 against the first order's -79,920, and the first order was chosen (a misfit
    of 0.007 °C); started from the scanned one, -113,801, the second order it is
    (0.0009 °C), as the forced fit finds it.
    """
    n = _n_weighed(y, layout)
    floor = n * (1e-9 * max(float(np.std(y)), 1e-12)) ** 2
    fitted: dict[str, ProcessModel] = {}
    aic: dict[str, float] = {}
    bic: dict[str, float] = {}
    kinds: tuple[ModelType, ...] = ("fopdt", "integrating", "sopdt")
    fits: dict[str, Fitted] = {}

    def candidate(kind: ModelType, one: Fitted | None = None) -> Fitted:
        if one is None:
            # The second order starts from the first order's fit, made first.
            base = first[1] if kind == "sopdt" else None
            s = [structure(kind)]
            one = fit_structures(y, dus, ts, s, opts, scan=False, layout=layout, first_order=base)
        fits[kind] = one
        prob, nats, sse, _ = one
        beta, _, slices = prob.solve(nats)
        fitted[kind] = prob.structs[0].model(nats[0], beta[slices[0]])
        n_params = _n_params(prob, nats)
        aic[kind] = _aic(sse, n, n_params, floor)
        bic[kind] = _bic(sse, n, n_params, floor)
        return one

    unscanned = fit_structures(y, dus, ts, [structure("fopdt")], opts, False, layout)
    first = candidate("fopdt", scanned(unscanned, opts))
    for kind in kinds[1:]:
        candidate(kind)

    def resolvable(kind: str) -> bool:
        return kind != "sopdt" or resolvable_at(fitted[kind], ts)

    def choose() -> ModelType:
        # Lowest BIC, but a candidate earlier in (fopdt, integrating, sopdt) within 2 of
        # it wins: a more complex model must earn its parameters.
        best = min(v for k, v in bic.items() if resolvable(k))
        return next(k for k in kinds if resolvable(k) and bic[k] - best < 2.0)

    chosen = choose()
    model = fitted[chosen]
    others = ", ".join(f"{k} {v:.1f}" for k, v in bic.items() if k != chosen)
    if chosen == "integrating":
        why = "the PV keeps ramping while the MV is held: integrating (non-self-regulating)"
    elif chosen == "sopdt" and model.lead_s < 0:
        why = f"the PV first moves the wrong way: inverse response (lead {model.lead_s:.1f} s)"
    elif chosen == "sopdt" and model.lead_s > model.lag_s:
        why = f"the PV overshoots its final value: lead {model.lead_s:.1f} s above the lag"
    elif chosen == "sopdt":
        why = "a second lag describes the response better than one"
    elif not resolvable("sopdt"):
        sub = fitted["sopdt"]
        why = (
            f"self-regulating; the second order's lag {sub.lag2_s:.2g} s and lead "
            f"{sub.lead_s:.2g} s are both under half the {ts:g} s scan, not resolvable at it"
        )
    else:
        why = "self-regulating; a second lag or a lead does not improve the fit enough"
    reason = f"{why} (BIC {bic[chosen]:.1f}; {others})"
    choice = StructureChoice(chosen, reason, aic, bic, fitted)
    # The fit returned is the chosen candidate's, scanned (the first order's scanned once).
    if chosen == "fopdt":
        return [structure(chosen)], choice, first if scan else None
    return [structure(chosen)], choice, scanned(fits[chosen], opts) if scan else None


def structure_checked(result: FitResult, choice: StructureChoice) -> FitResult:
    """A forced structure checked against the free choice: when another fits decisively
    better, the forced model's intervals do not hold its structure's error — its gain
    interval is widened to hold the better structure's gain, its grade is at most B,
    and a warning says so with the numbers."""
    (path,) = result.paths
    forced = path.model.type
    best = choice.chosen
    lead = choice.bic[forced] - choice.bic[best]
    if best == forced or lead <= STRUCTURE_BIC_DECISIVE:
        return result
    other = choice.candidates[best]
    lo, hi = path.ci95["gain"]
    ci = dict(path.ci95)
    # An integrating gain is a slope (per s): only a steady-state gain widens another.
    comparable = "integrating" not in (forced, best)
    if comparable:
        ci["gain"] = (min(lo, other.gain), max(hi, other.gain))
    capped = any(w.code in CAPPING for w in path.warnings)
    responded = not any(w.code == "no-response" for w in path.warnings)
    letter = grade(path.model.gain, ci["gain"], path.dynamics_ci95_rel, capped, responded=responded)
    warning = FitWarning(
        "structure-error",
        f"{best} fits the record decisively better than the {forced} asked for (BIC "
        f"{choice.bic[best]:.1f} against {choice.bic[forced]:.1f}); its gain is "
        f"{other.gain:.4g} against {path.model.gain:.4g}"
        + (", so the gain interval is widened to hold it" if comparable else "")
        + " and the grade is at most B",
        {
            "bic_better": choice.bic[best],
            "bic_forced": choice.bic[forced],
            "gain_better": other.gain,
            "gain_forced": path.model.gain,
        },
    )
    checked = replace(
        path,
        ci95=ci,
        grade="B" if letter == "A" else letter,
        warnings=(*path.warnings, warning),
    )
    return replace(result, paths=(checked,))


#: The structure richer than each, among the candidates :func:`choose` fits.
RICHER: dict[str, ModelType] = {"fopdt": "sopdt"}


def _covariance(
    other: ProcessModel,
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    opts: FitOptions,
    layout: Layout,
) -> tuple[tuple[str, ...], FloatArray]:
    """A single-path candidate's own parameters and their covariance (corrected for
    coloured residuals) at its fitted dynamics, as the final fit's figures have them: one
    Jacobian, no search."""
    s = structure(other.type)
    prob = Separable(y, dus, ts, [s], start=round(opts.burn_in_s / ts), layout=layout)
    nat = np.array([other.deadtime_s, other.lag_s] + ([other.lag2_s] if s.kind == "sopdt" else []))
    beta, x, slices = prob.solve([nat])
    keep = prob.counted()
    resid = prob.y[prob.rows][keep] - (x @ beta)[keep]
    cov = hac_covariance(jacobian(prob, [nat], beta)[keep], resid)
    k = len(nat) + slices[0].start
    own = [*range(len(nat)), k] + ([k + 1] if s.kind == "sopdt" else [])
    names = (*s.names, "gain") + (("gain_x_lead",) if s.kind == "sopdt" else ())
    return names, cov[np.ix_(own, own)]


def _band(
    model: ProcessModel, names: Sequence[str], cov: FloatArray, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The step response's 95 % band (low, high) at ``times``, from ``cov``. A drawn
    second order whose lags coincide is moved apart by twice the closed form's limit
    (its response changed by at most about 2e-4 of K), so no draw is simulated step by
    step."""
    apart = 1.0 - 2.0 * DISTINCT_LAGS
    drawn = [
        replace(m, lag2_s=min(m.lag2_s, apart * m.lag_s)) if m.type == "sopdt" else m
        for m in draw_models(model, names, cov)
    ]
    low, high = np.percentile(unit_steps(drawn, times), [2.5, 97.5], axis=0)
    return low, high


def richer_checked(
    result: FitResult,
    choice: StructureChoice | None,
    y: FloatArray,
    dus: list[FloatArray],
    opts: FitOptions,
    layout: Layout = WHOLE,
) -> FitResult:
    """A chosen structure checked against the richer candidate fitted beside it (FOPDT
    against the second order with lead): when the record supports the richer one (its
    AIC lower) and its step response differs from the chosen's by more than the chosen
    model's 95 % band *and* more than the richer estimate's own spread beyond it (a
    Hausman comparison: of two estimates of one response, the richer one's variance
    less the chosen's is what their difference has when the chosen structure is right),
    the intervals do not hold the structure's error — the grade is at most B and a
    ``structure-error`` warning gives the largest difference in % of the gain.

    No search: the candidate is the one the choice already fitted; its covariance is
    one Jacobian at it; the bands are drawn with closed-form responses.
    """
    if choice is None or len(result.paths) != 1:
        return result
    (path,) = result.paths
    pm = path.model
    kind = RICHER.get(pm.type)
    other = choice.candidates.get(kind) if kind is not None else None
    if kind is None or other is None or not path.parameters or pm.gain == 0.0:
        return result
    if kind == "sopdt" and not resolvable_at(other, result.ts):
        return result  # it differs only inside a scan
    if not choice.aic.get(kind, math.inf) < choice.aic.get(pm.type, -math.inf):
        return result
    horizon = max(pm.settling_time_s(), other.settling_time_s())
    times = result.ts * np.arange(1, max(10, math.ceil(horizon / result.ts)) + 1, dtype=float)
    low, high = _band(pm, path.parameters, np.asarray(path.covariance, dtype=float), times)
    mine, richer = unit_steps([pm, other], times)
    apart = np.abs(richer - mine)
    half = (high - low) / 2.0
    if not np.any(apart > half):
        return result
    names, cov = _covariance(other, y, dus, result.ts, opts, layout)
    r_low, r_high = _band(other, names, cov, times)
    spread = np.sqrt(np.maximum(((r_high - r_low) / 2.0) ** 2 - half**2, 0.0))
    beyond = apart - np.maximum(half, spread)
    if not np.any(beyond > 0.0):
        return result
    at = int(np.argmax(apart))
    pct = 100.0 * float(apart[at]) / abs(pm.gain)
    past = 100.0 * float(beyond.max()) / abs(pm.gain)
    warning = FitWarning(
        "structure-error",
        f"a {kind} fits the record better (AIC {choice.aic[kind]:.1f} against "
        f"{choice.aic[pm.type]:.1f}) and its step response differs from this {pm.type}'s by "
        f"up to {pct:.1f} % of the gain (at {times[at]:g} s), {past:.1f} % beyond both "
        "estimates' bands: the structure's error is not in the intervals, so the grade is "
        "at most B",
        {
            "difference_pct_of_gain": pct,
            "beyond_bands_pct_of_gain": past,
            "at_s": float(times[at]),
            "aic_richer": choice.aic[kind],
            "aic_chosen": choice.aic[pm.type],
        },
    )
    checked = replace(
        path, grade="B" if path.grade == "A" else path.grade, warnings=(*path.warnings, warning)
    )
    return replace(result, paths=(checked,))


def choose_miso(
    y: FloatArray,
    dus: list[FloatArray],
    ts: float,
    opts: FitOptions,
    layout: Layout = WHOLE,
) -> tuple[list[Structure], Fitted | None]:
    """Greedy per path: FOPDT unless integrating lowers the BIC.

    Before an integrating path is taken, the structures it would replace are fitted in
    full (deadtime scans included; returned when they stay the choice): a gradient fit
    alone can stop in a poor minimum, and an integrating path then "improves" on it by
    fitting what the FOPDT missed (seen on the heater with its feed as a DV: integrating
    chosen for the feed, the residuals' noise three times the truth).
    """
    n = _n_weighed(y, layout)
    floor = n * (1e-9 * max(float(np.std(y)), 1e-12)) ** 2

    def bic_of(fitted: Fitted) -> float:
        prob, nats, sse, _ = fitted
        return _bic(sse, n, _n_params(prob, nats), floor)

    structs = [structure("fopdt") for _ in dus]
    best = bic_of(fit_structures(y, dus, ts, structs, opts, scan=False, layout=layout))
    kept: Fitted | None = None  # the full fit of `structs`, once made
    for i in range(len(dus)):
        trial = list(structs)
        trial[i] = structure("integrating")
        bic = bic_of(fit_structures(y, dus, ts, trial, opts, scan=False, layout=layout))
        if bic < best - 2.0 and kept is None:
            kept = fit_structures(y, dus, ts, structs, opts, scan=True, layout=layout)
            best = min(best, bic_of(kept))
        if bic < best - 2.0:
            structs, best, kept = trial, bic, None
    return structs, kept
