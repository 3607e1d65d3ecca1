"""How fast a loop in AUTO follows its SP: the timing of a closed-loop (SP) test.

A closed-loop test moves the SP, and the PV follows it at the pace of the loop — the
process *and* its controller — not of the process alone. A loop tuned gently (or a lag
dominant process under a PI with a long integral time) settles several times slower
than the open-loop ``θ + 3τ``: SP steps held for the open-loop time leave the PV short
of the SP at every step, and the record shows a loop that never settles.

:func:`closed_loop_timing` gives the dynamics a closed-loop test's signal is timed
from: the prior's deadtime, and a lag that makes ``θ + 3τ`` the loop's own 95 %
settling time, found by simulating an SP step through the prior model under the
loop's PID (ideal form, the derivative on the PV, velocity form, at the scan). Without
the tuning the loop is assumed to settle as a first order with lag ``2(θ + τ)``, and
the timing says so.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from agent.identify.models import ProcessModel

__all__ = ["ASSUMED_LAG_FACTOR", "SignalTiming", "closed_loop_settling_s", "closed_loop_timing"]

#: Without the tuning, a closed loop's lag is taken as this many times ``θ + τ``.
ASSUMED_LAG_FACTOR = 2.0
_SETTLED = 0.05  # within 5 % of the SP step


@dataclass(frozen=True)
class SignalTiming:
    """The dynamics a signal is timed from.

    Attributes
    ----------
    deadtime_s, lag_s
        Deadtime and lag, s: ``θ + 3τ`` is the 95 % settling time.
    note
        Where they come from, in words (empty for an open-loop prior).
    """

    deadtime_s: float
    lag_s: float
    note: str = ""

    @property
    def settling_time_s(self) -> float:
        """``θ + 4τ``, s: settled to 2 %."""
        return self.deadtime_s + 4.0 * self.lag_s


@functools.lru_cache(maxsize=256)  # a plan asks for its timing many times; pure in its args
def closed_loop_settling_s(
    process: ProcessModel, kc: float, ti_s: float, td_s: float, scan_s: float
) -> float | None:
    """Time for the PV to stay within 5 % of an SP step's final value, s.

    Parameters
    ----------
    process
        The process, PV against OP (gain in PV units per % OP).
    kc
        Controller gain, % OP per PV unit, > 0 (its action opposes the process gain).
    ti_s
        Integral time, s (0: proportional only, and the PV settles with an offset).
    td_s
        Derivative time, s, on the PV.
    scan_s
        The controller's execution interval, s.

    Returns
    -------
    float or None
        The settling time; ``None`` when the loop does not settle within thirty
        open-loop settling times (unstable, or cycling: the gate's oscillation check
        would refuse such a loop) or within the last tenth of them.
    """
    kc_signed = kc if process.gain >= 0 else -kc
    open_settle = max(process.deadtime_s + 4.0 * (process.lag_s + process.lag2_s), scan_s)
    # At the scan (a timing, not a model: the deadtime to the nearest scan will do),
    # over thirty open-loop settling times.
    dt = max(scan_s, open_settle / 2000.0)
    n = min(math.ceil(30.0 * open_settle / dt), 60_000)
    b, a = replace(process, deadtime_s=0.0).discrete_tf(dt)
    delay = round(process.deadtime_s / dt)
    nb, na = len(b), len(a)
    pv = np.zeros(n)
    op = np.zeros(n)
    e_prev = pv_prev = pv_prev2 = 0.0
    for k in range(n):
        acc = 0.0
        for j in range(1, nb):
            if k - j - delay >= 0:
                acc += b[j] * op[k - j - delay]
        for j in range(1, na):
            if k - j >= 0:
                acc -= a[j] * pv[k - j]
        pv[k] = acc
        e = 1.0 - acc
        integral = dt / ti_s * e if ti_s > 0 else 0.0
        deriv = -td_s / dt * (acc - 2.0 * pv_prev + pv_prev2) if td_s > 0 else 0.0
        op[k] = (op[k - 1] if k else 0.0) + kc_signed * ((e - e_prev) + integral + deriv)
        e_prev, pv_prev2, pv_prev = e, pv_prev, acc
    final = float(np.mean(pv[-max(1, n // 20) :]))
    if not math.isfinite(final) or abs(final) < 1e-6:
        return None
    outside = np.nonzero(np.abs(pv - final) > _SETTLED * abs(final))[0]
    if outside.size and outside[-1] >= n - n // 10:
        return None  # still moving at the end: not a loop that settles
    return (int(outside[-1]) + 1) * dt if outside.size else dt


def closed_loop_timing(
    process: ProcessModel,
    scan_s: float,
    kc: float | None = None,
    ti_s: float = 0.0,
    td_s: float = 0.0,
) -> SignalTiming:
    """The dynamics a closed-loop test of a loop around ``process`` is timed from.

    Parameters
    ----------
    process
        The prior, PV against OP.
    scan_s
        The controller's (and the test's) scan, s.
    kc, ti_s, td_s
        The loop's tuning (see :func:`closed_loop_settling_s`); ``kc`` ``None`` when not
        known.
    """
    theta = process.deadtime_s
    open_lag = process.lag_s + process.lag2_s
    if kc is not None:
        settle = closed_loop_settling_s(process, kc, ti_s, td_s, scan_s)
        if settle is not None:
            lag = max((settle - theta) / 3.0, scan_s)
            return SignalTiming(
                theta,
                lag,
                f"closed loop: settles to 5 % in {settle / 60:.1f} min under its tuning "
                f"(open loop {(theta + 3.0 * open_lag) / 60:.1f} min)",
            )
        note = "closed loop: does not settle under the tuning given; timed as if"
    else:
        note = "closed loop: no tuning given; timed as if"
    lag = ASSUMED_LAG_FACTOR * (theta + open_lag)
    return SignalTiming(
        theta,
        max(lag, scan_s),
        f"{note} its lag were {ASSUMED_LAG_FACTOR:g}(θ + τ) = {lag / 60:.1f} min",
    )
