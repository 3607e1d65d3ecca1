"""Is anything cycling? Thornhill's regularity and a Hägglund-style second opinion.

Thornhill, Huang and Zhang (2003), "Detection of multiple oscillations in control loops",
J. Process Control 13: the zero crossings of the autocorrelation function of an
oscillating signal are evenly spaced; with ``T_p`` the period estimates from successive
crossings, the regularity ``r = mean(T_p) / (3 std(T_p))`` exceeds 1 for a regular
oscillation. Hägglund (1995), "A control-loop performance monitor", Control Eng.
Practice 3: a load disturbance is an interval between zero crossings of the control
error whose integrated absolute error exceeds a limit; many of them in a supervision
window mean the loop oscillates.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.checks.result import CheckResult, Status

__all__ = ["Oscillation", "hagglund_count", "oscillation", "regularity"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Oscillation:
    """What the autocorrelation says.

    Attributes
    ----------
    regularity
        Thornhill's ``r`` (> 1: a regular oscillation).
    period_s
        Mean period, s (NaN when fewer than three crossings).
    amplitude
        Peak amplitude estimate ``√2 σ`` of the detrended signal, its units.
    """

    regularity: float
    period_s: float
    amplitude: float


def regularity(x: npt.ArrayLike, ts: float, max_lag: int | None = None) -> Oscillation:
    """Thornhill's regularity, period and amplitude of a signal.

    Parameters
    ----------
    x
        Evenly spaced samples.
    ts
        Sample interval, s.
    max_lag
        Lags of the autocorrelation searched (default: half the record).
    """
    v = np.asarray(x, dtype=float)
    n = len(v)
    k = np.arange(n)
    v = v - np.polyval(np.polyfit(k, v, 1), k)
    denom = float(v @ v)
    if denom == 0.0:
        return Oscillation(0.0, math.nan, 0.0)
    lags = max_lag or n // 2
    spec = np.fft.rfft(v, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[: lags + 1] / denom
    crossings = np.nonzero(np.signbit(acf[:-1]) != np.signbit(acf[1:]))[0]
    # Interpolated crossing times; the first ten at most (Thornhill uses those).
    times = [(c + acf[c] / (acf[c] - acf[c + 1])) * ts for c in crossings[:11]]
    amplitude = math.sqrt(2.0) * float(np.std(v))
    if len(times) < 3:
        return Oscillation(0.0, math.nan, amplitude)
    periods = 2.0 * np.diff(times)
    period = float(np.mean(periods))
    # Noise is not an oscillation: the autocorrelation of white noise crosses zero at
    # random lags one or two samples apart, which can look "regular". An oscillation
    # needs a period of four samples at least and an autocorrelation beyond the first
    # crossing that stands out of the white-noise band (3/sqrt(N)).
    beyond = acf[crossings[0] + 1 :]
    if period < 4.0 * ts or float(np.max(np.abs(beyond), initial=0.0)) < 3.0 / math.sqrt(n):
        return Oscillation(0.0, period, amplitude)
    spread = float(np.std(periods))
    r = period / (3.0 * spread) if spread > 0 else math.inf
    return Oscillation(r, period, amplitude)


def hagglund_count(error: npt.ArrayLike, ts: float, iae_limit: float) -> int:
    """Load disturbances: intervals between error zero crossings with IAE above the limit."""
    e = np.asarray(error, dtype=float)
    sign_change = np.nonzero(np.signbit(e[:-1]) != np.signbit(e[1:]))[0]
    edges = [0, *list(sign_change + 1), len(e)]
    count = 0
    for a, b in itertools.pairwise(edges):
        if float(np.sum(np.abs(e[a:b]))) * ts > iae_limit:
            count += 1
    return count


def oscillation(
    tag: str,
    x: npt.ArrayLike,
    ts: float,
    *,
    regularity_limit: float = 1.0,
    error: npt.ArrayLike | None = None,
    iae_limit: float | None = None,
    count_limit: int = 10,
) -> CheckResult:
    """FAIL on a regular oscillation, WARN when only the load-disturbance count says so.

    Parameters
    ----------
    tag
        The tag checked (PV, OP or SP).
    x
        Its samples over the window.
    ts
        Sample interval, s.
    regularity_limit
        Thornhill's threshold (1 in the paper).
    error, iae_limit, count_limit
        Control error (SP − PV) for the second opinion, its IAE limit (units·s), and the
        number of load disturbances in the window that means oscillation.
    """
    o = regularity(x, ts)
    if o.regularity > regularity_limit:
        return CheckResult(
            "oscillation",
            tag,
            Status.FAIL,
            o.regularity,
            regularity_limit,
            "",
            f"{tag} oscillates regularly: period {o.period_s:.0f} s ({o.period_s / 60:.1f} min), "
            f"amplitude "
            f"{o.amplitude:.3g} (regularity {o.regularity:.2f} > {regularity_limit:g})",
        )
    if error is not None and iae_limit is not None:
        count = hagglund_count(error, ts, iae_limit)
        if count >= count_limit:
            return CheckResult(
                "oscillation",
                tag,
                Status.WARN,
                float(count),
                float(count_limit),
                "",
                f"{tag}: {count} load disturbances in the window (Hägglund), a loop that "
                "may be cycling irregularly",
            )
    return CheckResult(
        "oscillation",
        tag,
        Status.PASS,
        o.regularity,
        regularity_limit,
        "",
        f"{tag} shows no regular oscillation (regularity {o.regularity:.2f})",
    )
