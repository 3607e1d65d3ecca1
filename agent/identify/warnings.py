"""What a fit warns of: short data, small or no response, a set-point as MV, a deadtime
ambiguity, an undetermined gain, correlated MVs and coloured residuals."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agent.identify.intervals import GainProfile, SlowMode
from agent.identify.models import ProcessModel
from agent.identify.options import FitOptions
from agent.identify.problem import Separable
from agent.identify.results import FitWarning
from agent.identify.search import Scan, local_minima
from agent.identify.structures import Structure

__all__ = [
    "CAPPING",
    "NO_RESPONSE_REL",
    "global_warnings",
    "hidden_slow_mode",
    "path_warnings",
    "undetermined_gain",
]

FloatArray = npt.NDArray[np.float64]

#: Warnings that cap a grade at C: the intervals do not hold what they are about.
CAPPING = frozenset({"deadtime-ambiguity", "short-data"})
#: A path's response smaller than this fraction of the PV's magnitude is none (warning
#: ``no-response``, grade D): below the smallest difference the agent tells apart on a
#: Double node (the write gateway's 1e-9 relative), and far above the fit's own rounding
#: (about 1e-16 relative, which a PV that never moved leaves as its "gain").
NO_RESPONSE_REL = 1e-9


def path_warnings(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    s: Structure,
    pm: ProcessModel,
    response: FloatArray,
    scan: Scan | None,
    noise: float,
    opts: FitOptions,
    name: str,
) -> tuple[list[FitWarning], ProcessModel | None]:
    """Path ``i``'s warnings, and the competing model of a deadtime ambiguity.

    ``response`` is the path's fitted response, PV units; ``scan`` its deadtime scan;
    ``noise`` the residuals' standard deviation, PV units.
    """
    out: list[FitWarning] = []
    out += _short_data(prob, i, pm, name)
    out += _response_size(prob, pm, response, noise, name)
    if name.upper().endswith(".SP"):
        out.append(
            FitWarning(
                "mv-is-sp",
                f"{name} looks like a set-point; the model must be PV against the "
                "controller output (OP), never against SP",
            )
        )
    alternative = None
    # A path the PV did not respond to has no deadtime to be ambiguous about: its scan
    # is a profile of rounding error, whose minima are as near the fit as chance makes
    # them — unless the record is met exactly (a PV that never moved), where every
    # deadtime fits exactly as well and the ambiguity says so.
    ignorable = scan is not None and scan.reference > 0.0
    if ignorable and any(w.code == "no-response" for w in out):
        scan = None
    if scan is not None:
        ambiguity = _ambiguity(prob, nats, i, s, pm, scan, opts)
        if ambiguity is not None:
            warning, alternative = ambiguity
            out.append(warning)
    return out, alternative


def _short_data(prob: Separable, i: int, pm: ProcessModel, name: str) -> list[FitWarning]:
    """``short-data``: less response after the MV's first move than deadtime + 4 lags."""
    out: list[FitWarning] = []
    ts = prob.ts
    du = prob.dus[i]
    after = 0.0  # the longest response after a first move, over the segments
    for a, b in prob.spans:
        moved = np.nonzero(du[a:b] != 0.0)[0]
        if moved.size:
            after = max(after, (b - a - int(moved[0])) * ts)
    taus = pm.lag_s + pm.lag2_s
    needed = pm.deadtime_s + 4.0 * taus
    if after < needed:
        out.append(
            FitWarning(
                "short-data",
                f"{name} moved {after / 60:.1f} min before the record ends, less than "
                f"deadtime + 4 lags = {needed / 60:.1f} min of response",
                {"response_s": after, "needed_s": needed},
            )
        )
    return out


def _response_size(
    prob: Separable, pm: ProcessModel, response: FloatArray, noise: float, name: str
) -> list[FitWarning]:
    """``no-response`` (a response of rounding error) or ``small-moves`` (under five
    times the noise)."""
    out: list[FitWarning] = []
    amplitude = float(np.ptp(response))
    finite = prob.y[np.isfinite(prob.y)]
    scale = float(np.max(np.abs(finite))) if finite.size else 0.0
    if amplitude <= NO_RESPONSE_REL * scale:
        # Numerically nothing: a gain of rounding error, with an interval as narrow when
        # the PV has no noise either; the relative width a grade rests on means nothing.
        out.append(
            FitWarning(
                "no-response",
                f"the PV did not respond to {name}: the fitted response moves it by "
                f"{amplitude:.3g}, rounding error against its value {scale:.4g} (at most "
                f"{NO_RESPONSE_REL:.0e} of it), so the gain {pm.gain:.3g} measures nothing; "
                "check that the PV is live and the right tag, and that the MV reaches the "
                "process",
                {"pv_movement": amplitude, "pv_scale": scale},
            )
        )
    elif noise > 0 and amplitude < 5.0 * noise:
        out.append(
            FitWarning(
                "small-moves",
                f"{name} moved the PV by {amplitude:.3g}, {amplitude / noise:.1f} times the "
                f"noise (sd {noise:.3g}); King asks for at least five",
                {"pv_movement": amplitude, "noise_sd": noise},
            )
        )
    return out


def _ambiguity(
    prob: Separable,
    nats: list[FloatArray],
    i: int,
    s: Structure,
    pm: ProcessModel,
    scan: Scan,
    opts: FitOptions,
) -> tuple[FitWarning, ProcessModel] | None:
    """``deadtime-ambiguity``: another minimum of the scan, apart from the fitted deadtime,
    within ``opts.ambiguity_tolerance`` of the fit; with that minimum's model."""
    ts = prob.ts
    theta_hat = float(nats[i][0])
    sep = max(3.0 * ts, 0.25 * (theta_hat + pm.lag_s))
    best_alt: tuple[float, int] | None = None
    for j in local_minima(scan.sse):
        th = float(scan.thetas[j])
        near = scan.sse[j] <= scan.reference * (1.0 + opts.ambiguity_tolerance)
        if abs(th - theta_hat) > sep and near and (best_alt is None or scan.sse[j] < best_alt[0]):
            best_alt = (float(scan.sse[j]), j)
    if best_alt is None:
        return None
    alt_nats = scan.nats[best_alt[1]]
    beta, _, slices = prob.solve(alt_nats)
    alternative = s.model(alt_nats[i], beta[slices[i]])
    # A record the model meets exactly (a PV that never moved): every deadtime does.
    ratio = best_alt[0] / scan.reference if scan.reference > 0.0 else 1.0
    warning = FitWarning(
        "deadtime-ambiguity",
        f"gain {alternative.gain:.3g}, deadtime {alternative.deadtime_s / 60:.1f} "
        f"min, lag {alternative.lag_s / 60:.1f} min fits almost as well (residual "
        f"{ratio:.3f} times the best) as gain {pm.gain:.3g}, deadtime "
        f"{pm.deadtime_s / 60:.1f} min; move the MV less regularly (King Fig. 2.12)",
        {
            "gain": alternative.gain,
            "deadtime_s": alternative.deadtime_s,
            "lag_s": alternative.lag_s,
            "residual_ratio": ratio,
        },
    )
    return warning, alternative


def undetermined_gain(name: str, pm: ProcessModel, prof: GainProfile, tau_max: float) -> FitWarning:
    """The warning of a steady-state gain the record cannot determine."""
    return FitWarning(
        "gain-undetermined",
        f"a lag of {tau_max / 3600:.3g} h (the longest searched) with a gain of "
        f"{prof.gain_at_longest:.3g} fits {name}'s record as well as the "
        f"{pm.lag_s / 60:.3g} min and {pm.gain:.3g} fitted, and slower lags with larger "
        "gains would too: the record holds the start of a slower response, not its steady "
        f"state. It does determine the initial slope, {prof.slope * 60:.3g} PV units per "
        "min per MV unit (an integrating model). An open-loop step held until "
        "the PV settles, or a longer hold of the steps, would determine the gain",
        {
            "longest_lag_s": tau_max,
            "gain_at_longest_lag": prof.gain_at_longest,
            "initial_slope_per_s": prof.slope,
        },
    )


def hidden_slow_mode(name: str, pm: ProcessModel, mode: SlowMode) -> FitWarning:
    """The warning of a slow mode the first order fitted hides (its gain undetermined)."""
    return FitWarning(
        "gain-undetermined",
        f"a slow mode of lag {mode.lag_s / 3600:.3g} h beside the {pm.lag_s / 60:.3g} min "
        f"fitted, with a steady-state gain of {mode.gain:.3g} against the {pm.gain:.3g} "
        f"fitted, fits {name}'s record as well, and slower modes with larger gains would "
        "too: the record holds the fast part of the response and the start of a slower "
        "one (in closed loop, the OP's slow drift), not its steady state. An open-loop "
        "step held until the PV settles, or a longer hold of the steps, would determine "
        "the gain",
        {
            "slow_lag_s": mode.lag_s,
            "gain_with_slow_lag": mode.gain,
            "sse_rise": mode.rise,
        },
    )


def global_warnings(prob: Separable, names: list[str], white_p: float) -> list[FitWarning]:
    out: list[FitWarning] = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            da, db = prob.moves(a), prob.moves(b)
            if np.std(da) > 0 and np.std(db) > 0:
                r = float(np.corrcoef(da, db)[0, 1])
                level = float(np.corrcoef(prob.dus[a], prob.dus[b])[0, 1])
                if abs(r) > 0.5 or abs(level) > 0.8:
                    out.append(
                        FitWarning(
                            "correlated-mvs",
                            f"{names[a]} and {names[b]} moved together (correlation of "
                            f"moves {r:.2f}, of values {level:.2f}); their gains cannot be "
                            "told apart well",
                            {"move_correlation": r, "value_correlation": level},
                        )
                    )
    if white_p < 0.01:
        out.append(
            FitWarning(
                "coloured-residuals",
                "the residuals are autocorrelated (unmeasured disturbance or model error); "
                "the intervals are corrected for it",
                {"residual_white_p": white_p},
            )
        )
    return out
