"""Test signals: PRBS, GBN, non-correlated steps and doublets, for one or several MVs.

Pure functions; every design is checked against the approved envelope before it is
returned (:meth:`Schedule.check`), so a design that cannot fit is refused with the
reason rather than clipped.

Rules used (stated in each schedule's ``rule``):

- **PRBS** (``scipy.signal.max_len_seq``): Rivera and Jun (2000),
  ``T_sw ≤ 2.78 τ_L / α`` and ``2ⁿ − 1 ≥ 2π β τ_H / T_sw`` with ``α = 2`` (closed loop
  twice as fast as open) and ``β = 3`` (settling to 95 %), ``τ_L = (1 − δ) τ`` and
  ``τ_H = (1 + δ) τ + θ`` for a prior with relative uncertainty ``δ``; at least two periods.
- **GBN** (Tulleken 1990): a level held at least the minimum hold, switching with
  probability ``p`` at each opportunity, ``p`` chosen so the mean time between switches
  is a third of the settling time ``θ + 4τ``.
- **Steps** (King Fig. 2.13): alternating directions, sizes between half and the full
  amplitude, holds between ``θ + τ`` and ``θ + 3τ``, one held to steady state (``θ + 5τ``).
- **Doublets** for integrating processes: a pulse up then an equal pulse down, so the
  level comes back; the pulse width keeps the excursion inside the CV margin.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.signal import max_len_seq

from agent.errors import SignalDesignError
from agent.signals.schedule import MvEnvelope, Schedule

__all__ = ["doublets", "gbn", "prbs", "prbs_timing", "steps"]

FloatArray = npt.NDArray[np.float64]


def _on_scan(t: float, env: MvEnvelope) -> float:
    return max(env.scan_s, round(t / env.scan_s) * env.scan_s)


def _schedule(kind: str, base: float, slot_s: float, levels: FloatArray, rule: str) -> Schedule:
    """Compress per-slot levels into changes."""
    times: list[float] = [0.0]
    values: list[float] = [base]
    for k, level in enumerate(levels):
        if level != values[-1]:
            times.append(k * slot_s)
            values.append(float(level))
    if len(times) > 1 and times[1] == 0.0:
        times.pop(0)
        values.pop(0)
    return Schedule(kind, base, tuple(times), tuple(values), len(levels) * slot_s, rule)


def _amplitude_fits(
    base: float, amplitude: float, env: MvEnvelope, name: str, swing: float = 2.0
) -> None:
    if amplitude <= 0:
        raise SignalDesignError(f"{name}: the amplitude must be > 0, got {amplitude}")
    if base - amplitude < env.low - 1e-9 or base + amplitude > env.high + 1e-9:
        raise SignalDesignError(
            f"{name}: base {base:g} ± amplitude {amplitude:g} does not fit inside the limits "
            f"{env.low:g} .. {env.high:g}"
        )
    if swing * amplitude > env.max_move + 1e-9:
        raise SignalDesignError(
            f"{name}: a swing of {swing:g} × {amplitude:g} exceeds the maximum move "
            f"{env.max_move:g}; use an amplitude of at most {env.max_move / swing:g}"
        )


def prbs_timing(
    deadtime_s: float, lag_s: float, env: MvEnvelope, uncertainty: float = 0.5
) -> tuple[float, int]:
    """Switching time and register length by Rivera and Jun's rule.

    Parameters
    ----------
    deadtime_s, lag_s
        Prior dynamics, s.
    env
        The envelope (scan and minimum hold bound the switching time).
    uncertainty
        Relative uncertainty ``δ`` of the prior lag.

    Returns
    -------
    tuple
        ``(switch_s, nbits)``.
    """
    tau_l = max((1.0 - uncertainty) * lag_s, env.scan_s)
    tau_h = (1.0 + uncertainty) * lag_s + deadtime_s
    switch = max(_on_scan(2.78 * tau_l / 2.0, env), _on_scan(env.min_hold_s, env))
    switch = math.floor(switch / env.scan_s + 1e-9) * env.scan_s
    switch = max(switch, math.ceil(env.min_hold_s / env.scan_s - 1e-9) * env.scan_s)
    nbits = max(3, math.ceil(math.log2(2.0 * math.pi * 3.0 * tau_h / switch + 1.0)))
    return switch, nbits


def prbs(
    name: str,
    base: float,
    amplitude: float,
    env: MvEnvelope,
    deadtime_s: float,
    lag_s: float,
    *,
    periods: int = 2,
    shift_bits: int = 0,
    uncertainty: float = 0.5,
) -> Schedule:
    """A PRBS of ``base ± amplitude`` timed from the prior dynamics.

    Parameters
    ----------
    name
        The MV, for messages.
    base, amplitude
        Centre and half-swing, MV units.
    env
        The approved envelope.
    deadtime_s, lag_s
        Prior dynamics, s.
    periods
        Whole periods of the sequence (at least two).
    shift_bits
        Circular shift of the sequence, in bits (several MVs: shifted copies are
        uncorrelated at lags shorter than the shift).
    uncertainty
        Relative uncertainty of the prior lag.

    Raises
    ------
    SignalDesignError
        When the amplitude, the switching time or the duration cannot fit.
    """
    if periods < 2:
        raise SignalDesignError(f"{name}: a PRBS needs at least two periods, got {periods}")
    _amplitude_fits(base, amplitude, env, name)
    switch, nbits = prbs_timing(deadtime_s, lag_s, env, uncertainty)
    rule_bits = nbits
    length = 2**nbits - 1
    # Shorten the register when the duration does not allow the rule's length.
    while periods * length * switch > env.max_duration_s and nbits > 3:
        nbits -= 1
        length = 2**nbits - 1
    duration = periods * length * switch
    if duration > env.max_duration_s:
        raise SignalDesignError(
            f"{name}: even a 3-bit PRBS switching every {switch:g} s takes {duration / 60:.1f} "
            f"min, longer than the {env.max_duration_s / 60:.1f} min allowed"
        )
    seq = max_len_seq(nbits)[0].astype(float) * 2.0 - 1.0
    seq = np.roll(seq, shift_bits % length)
    levels = base + amplitude * np.tile(seq, periods)
    bits = (
        f"{nbits} bits (2^n−1 ≥ 6π·τH/Tsw)"
        if nbits == rule_bits
        else f"{nbits} bits, CUT from the {rule_bits} the rule 2^n−1 ≥ 6π·τH/Tsw needs to fit "
        f"the {env.max_duration_s / 60:g} min allowed: its lowest frequency is "
        f"{(2**rule_bits - 1) / (2**nbits - 1):.1f} times the rule's, so the slowest dynamics "
        "and the steady-state gain are less well determined (a longer test, or fewer "
        "periods, keeps the rule)"
    )
    rule = f"Rivera-Jun: switch {switch:g} s (≤ 2.78·τL/2, ≥ min hold), {bits}, {periods} periods"
    sched = _schedule("prbs", base, switch, levels, rule)
    sched.check(env, name)
    return sched


def gbn(
    name: str,
    base: float,
    amplitude: float,
    env: MvEnvelope,
    deadtime_s: float,
    lag_s: float,
    duration_s: float,
    *,
    seed: int = 0,
) -> Schedule:
    """A generalised binary noise of ``base ± amplitude`` (Tulleken 1990).

    Raises
    ------
    SignalDesignError
        When the amplitude or the duration cannot fit.
    """
    _amplitude_fits(base, amplitude, env, name)
    if duration_s > env.max_duration_s + 1e-9:
        raise SignalDesignError(
            f"{name}: {duration_s / 60:.1f} min asked, {env.max_duration_s / 60:.1f} min allowed"
        )
    slot = math.ceil(env.min_hold_s / env.scan_s - 1e-9) * env.scan_s
    settle = deadtime_s + 4.0 * lag_s
    p = min(1.0, max(0.05, slot / (settle / 3.0)))
    n = int(duration_s // slot)
    rng = np.random.default_rng(seed)
    level = 1.0 if rng.random() < 0.5 else -1.0
    out = np.empty(n)
    for k in range(n):
        if k and rng.random() < p:
            level = -level
        out[k] = level
    rule = f"Tulleken: slot {slot:g} s, switching probability {p:.3f} (mean hold = settling/3)"
    sched = _schedule("gbn", base, slot, base + amplitude * out, rule)
    sched.check(env, name)
    return sched


def steps(
    name: str,
    base: float,
    amplitude: float,
    env: MvEnvelope,
    deadtime_s: float,
    lag_s: float,
    duration_s: float,
    *,
    seed: int = 0,
) -> Schedule:
    """Non-correlated steps (King Fig. 2.13): sizes and holds that vary, directions alternate.

    Raises
    ------
    SignalDesignError
        When the duration does not allow one hold to steady state, or the amplitude
        does not fit. A move from one step to the next is limited to the maximum move.
    """
    _amplitude_fits(base, amplitude, env, name, swing=1.0)
    steady = deadtime_s + 5.0 * lag_s
    if steady > duration_s or duration_s > env.max_duration_s + 1e-9:
        raise SignalDesignError(
            f"{name}: one step held to steady state needs {steady / 60:.1f} min; "
            f"{duration_s / 60:.1f} min asked, {env.max_duration_s / 60:.1f} min allowed"
        )
    rng = np.random.default_rng(seed)
    lo_hold = max(env.min_hold_s, deadtime_s + lag_s)
    hi_hold = max(lo_hold, deadtime_s + 3.0 * lag_s)
    times, values = [0.0], [base]
    t, sign = 0.0, 1.0 if rng.random() < 0.5 else -1.0
    first = True
    while True:
        hold = steady if first else float(rng.uniform(lo_hold, hi_hold))
        hold = math.ceil(hold / env.scan_s - 1e-9) * env.scan_s
        if t + hold > duration_s:
            break
        size = amplitude * float(rng.uniform(0.5, 1.0))
        level = base + sign * size
        # Keep each move within the maximum move from where the MV is.
        level = float(np.clip(level, values[-1] - env.max_move, values[-1] + env.max_move))
        times.append(t if t > 0 else 0.0)
        values.append(level)
        t += hold
        sign, first = -sign, False
    if times[1] == 0.0:
        times.pop(0)
        values.pop(0)
    last_hold = duration_s - times[-1]
    if values[-1] != base and abs(values[-1] - base) > env.max_move:
        raise SignalDesignError(f"{name}: the return to base exceeds the maximum move")
    if last_hold < env.min_hold_s:
        duration_s = times[-1] + env.min_hold_s
    rule = (
        f"King Fig. 2.13: alternating steps, 0.5-1 × amplitude, holds {lo_hold:g}-{hi_hold:g} s, "
        f"the first held {steady:g} s to steady state"
    )
    sched = Schedule("steps", base, tuple(times), tuple(values), duration_s, rule)
    sched.check(env, name)
    return sched


def doublets(
    name: str,
    base: float,
    amplitude: float,
    env: MvEnvelope,
    gain_per_s: float,
    deadtime_s: float,
    lag_s: float,
    pv_margin: float,
    count: int = 3,
) -> Schedule:
    """Doublets for an integrating process: pulse up, equal pulse down, rest.

    The pulse width ``T`` keeps the level's excursion ``|K|·a·T`` within ``pv_margin``;
    the rest after each doublet lets the level settle (``θ + 4τ``).

    Parameters
    ----------
    gain_per_s
        Prior integrating gain, PV units per second per MV unit.
    pv_margin
        Largest level excursion allowed, PV units (from the CV limits).
    count
        Number of doublets.

    Raises
    ------
    SignalDesignError
        When even a pulse of the minimum hold moves the level past the margin.
    """
    _amplitude_fits(base, amplitude, env, name)
    width = pv_margin / (abs(gain_per_s) * amplitude) if gain_per_s else env.max_duration_s
    width = math.floor(width / env.scan_s) * env.scan_s
    if width < env.min_hold_s:
        raise SignalDesignError(
            f"{name}: a pulse of {amplitude:g} held the minimum {env.min_hold_s:g} s moves the "
            f"level {abs(gain_per_s) * amplitude * env.min_hold_s:g}, past the margin {pv_margin:g}"
        )
    width = min(width, max(env.min_hold_s, deadtime_s + 2.0 * lag_s))
    width = math.ceil(width / env.scan_s - 1e-9) * env.scan_s
    rest = math.ceil(max(env.min_hold_s, deadtime_s + 4.0 * lag_s) / env.scan_s) * env.scan_s
    times, values, t = [0.0], [base], 0.0
    for k in range(count):
        sign = 1.0 if k % 2 == 0 else -1.0
        for level, hold in ((base + sign * amplitude, width), (base - sign * amplitude, width)):
            times.append(t)
            values.append(level)
            t += hold
        times.append(t)
        values.append(base)
        t += rest
    if times[1] == 0.0:
        times.pop(0)
        values.pop(0)
    rule = f"doublets: pulses of {width:g} s keep the level within ±{pv_margin:g}, rest {rest:g} s"
    sched = Schedule("doublets", base, tuple(times), tuple(values), t, rule)
    sched.check(env, name)
    return sched
