"""Instrument health and room to move (pure functions over recorded values).

Status good, value not frozen, inside its instrument range, the OP not saturated, and a
stiction suspicion (King: a sticky valve spoils the gain) from Horch's cross-correlation
test (Horch 1999, "A simple method for detection of stiction in control valves",
Control Eng. Practice 7): in an oscillating loop, a cross-correlation between OP and PV
that is odd (near zero at lag 0) points to stiction, an even one to tuning or an
external disturbance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from agent.checks.result import CheckResult, Status
from agent.records import STEADY_CHANCE

__all__ = ["frozen", "in_range", "quality", "room_to_move", "saturated", "stiction_suspected"]


def quality(tag: str, good: Sequence[bool], max_bad_fraction: float = 0.0) -> CheckResult:
    """FAIL when more than ``max_bad_fraction`` of the samples had a bad status."""
    n = len(good)
    bad = n - int(sum(bool(g) for g in good))
    frac = bad / n if n else 1.0
    if frac > max_bad_fraction or n == 0:
        return CheckResult(
            "health-status",
            tag,
            Status.FAIL,
            frac,
            max_bad_fraction,
            "",
            f"{tag}: {bad} of {n} samples had a bad status"
            if n
            else f"{tag}: no samples stored in the window: its quality cannot be judged",
        )
    return CheckResult(
        "health-status", tag, Status.PASS, frac, max_bad_fraction, "", f"{tag}: status good"
    )


def frozen(
    tag: str,
    x: npt.ArrayLike,
    resolution: float = 0.0,
    *,
    before: npt.ArrayLike | None = None,
    disturbance: bool = False,
) -> CheckResult:
    """FAIL when the value did not change over the window (a stuck transmitter).

    A steady, quantised instrument (noise below its resolution) also shows one value
    for a while; it is told apart by its history *before* the window: if it changed in
    a fraction ``p`` of the scans there, ``n`` unchanged scans have a chance ``(1 − p)^n``.
    Above :data:`STEADY_CHANCE` it is steady at its resolution (WARN); below, it moved
    as a live instrument does and stopped: stuck (FAIL). A DV that stands still explains
    nothing but endangers nothing (WARN, never a NO-GO).

    Parameters
    ----------
    tag
        The tag.
    x
        Its values over the window, its units.
    resolution
        Changes up to this are no change, its units.
    before
        Its values over a stretch before the window (``None``: not read).
    disturbance
        The tag is a DV (recorded to explain the data, not watched).
    """
    v = np.asarray(x, dtype=float)
    spread = float(np.ptp(v)) if v.size else 0.0
    if spread > resolution:
        return CheckResult(
            "health-frozen", tag, Status.PASS, spread, resolution, "", f"{tag} is live"
        )
    earlier = np.asarray(before if before is not None else [], dtype=float)
    earlier = earlier[np.isfinite(earlier)]
    unchanged = f"{tag} has not changed over the window ({spread:g})"
    if earlier.size > 1:
        p_change = float(np.mean(np.abs(np.diff(earlier)) > resolution))
        chance = (1.0 - p_change) ** max(v.size - 1, 1)
        if p_change > 0.0 and chance >= STEADY_CHANCE:
            why = (
                f"{unchanged}; before it, it changed in {100 * p_change:.2g} % of scans, so "
                f"{v.size} unchanged scans have a {100 * chance:.2g} % chance: steady at its "
                "resolution, not stuck"
            )
            return CheckResult("health-frozen", tag, Status.WARN, chance, STEADY_CHANCE, "", why)
        if p_change > 0.0 and not disturbance:
            return CheckResult(
                "health-frozen",
                tag,
                Status.FAIL,
                chance,
                STEADY_CHANCE,
                "",
                f"{unchanged}; before it, it changed in {100 * p_change:.2g} % of scans: "
                "stuck since",
            )
    if disturbance:
        why = f"{unchanged}: a DV that stands still explains nothing (frozen, or just steady)"
        return CheckResult("health-frozen", tag, Status.WARN, spread, resolution, "", why)
    return CheckResult(
        "health-frozen",
        tag,
        Status.FAIL,
        spread,
        resolution,
        "",
        f"{unchanged}, nor before it: frozen or stuck",
    )


def in_range(tag: str, x: npt.ArrayLike, eu_range: tuple[float, float]) -> CheckResult:
    """FAIL when any value lies outside the instrument range (EURange)."""
    v = np.asarray(x, dtype=float)
    lo, hi = eu_range
    outside = int(np.sum((v < lo) | (v > hi)))
    if outside:
        return CheckResult(
            "health-range",
            tag,
            Status.FAIL,
            float(outside),
            0.0,
            "samples",
            f"{tag}: {outside} values outside its range {lo:g} .. {hi:g}",
        )
    return CheckResult(
        "health-range",
        tag,
        Status.PASS,
        0.0,
        0.0,
        "samples",
        f"{tag} is inside its range {lo:g} .. {hi:g}",
    )


def saturated(
    tag: str, op: npt.ArrayLike, limits: tuple[float, float], max_fraction: float = 0.05
) -> CheckResult:
    """FAIL when the OP sat at a limit for more than ``max_fraction`` of the window."""
    v = np.asarray(op, dtype=float)
    lo, hi = limits
    span = hi - lo
    at = float(np.mean((v <= lo + 1e-3 * span) | (v >= hi - 1e-3 * span))) if v.size else 0.0
    if at > max_fraction:
        return CheckResult(
            "health-saturation",
            tag,
            Status.FAIL,
            at,
            max_fraction,
            "",
            f"{tag} was at a limit {100 * at:.0f} % of the time: no room to move",
        )
    return CheckResult(
        "health-saturation", tag, Status.PASS, at, max_fraction, "", f"{tag} is not saturated"
    )


def stiction_suspected(
    tag: str, op: npt.ArrayLike, pv: npt.ArrayLike, max_lag: int = 200, odd_ratio: float = 0.6
) -> CheckResult:
    """WARN when the OP-PV cross-correlation is odd (Horch): suspect a sticky valve.

    Apply to a loop already found oscillating; ``odd_ratio`` is the largest
    ``|r(0)| / max |r(k)|`` that still counts as odd.
    """
    ra, rb = np.asarray(op, dtype=float), np.asarray(pv, dtype=float)
    a, b = ra - float(np.mean(ra)), rb - float(np.mean(rb))
    n = len(a)
    denom = float(np.sqrt((a @ a) * (b @ b))) or 1.0
    lags = range(-min(max_lag, n - 1), min(max_lag, n - 1) + 1)
    r = np.array(
        [float(a[max(0, -k) : n - max(0, k)] @ b[max(0, k) : n - max(0, -k)]) for k in lags]
    )
    r /= denom
    peak = float(np.max(np.abs(r))) or 1.0
    ratio = abs(float(r[len(r) // 2])) / peak
    if ratio < odd_ratio:
        return CheckResult(
            "health-stiction",
            tag,
            Status.WARN,
            ratio,
            odd_ratio,
            "",
            f"{tag}: OP and PV cycle a quarter period apart (Horch): suspect a sticky valve, "
            "which spoils the gain",
        )
    return CheckResult(
        "health-stiction", tag, Status.PASS, ratio, odd_ratio, "", f"{tag}: no sign of stiction"
    )


def room_to_move(
    tag: str,
    value: float,
    low: float,
    high: float,
    needed: float,
    margin: float = 0.0,
    soft: tuple[float | None, float | None] = (None, None),
) -> CheckResult:
    """FAIL unless ``value ± needed`` (plus ``margin``) fits inside ``low .. high``.

    For an MV, ``needed`` is the planned amplitude; for a CV, the predicted excursion.
    On a side where a CV has a soft limit (``soft``: low and high) the test holds it
    there (:mod:`agent.run.kernel.relief`): that side needs only ``margin`` between the soft
    limit and the hard one, for what is in flight when the soft limit is crossed. The
    result's value is the smallest room (a soft side's counted as passing exactly when
    it has that margin), its threshold ``needed``.
    """
    if not math.isfinite(value):
        return CheckResult(
            "room-to-move",
            tag,
            Status.FAIL,
            value,
            needed,
            "",
            f"{tag} has no good value: cannot tell where it is",
        )
    soft_low, soft_high = soft
    short: list[str] = []
    rooms: list[float] = []
    for side, distance, hard, limit in (
        ("low", value - low, low, soft_low),
        ("high", high - value, high, soft_high),
    ):
        if limit is None:
            room = distance - margin
            rooms.append(room)
            if room < needed:
                short.append(
                    f"{max(room, 0.0):g} of room to its {side} limit {hard:g} (margin "
                    f"{margin:g}); {needed:g} is needed"
                )
        else:
            beyond = abs(hard - limit)
            inside = (value - limit) if side == "low" else (limit - value)
            # As a room, ≥ needed exactly when it passes: inside the soft limit, with
            # the margin between the soft limit and the hard one.
            rooms.append(needed + (inside if inside <= 0 else beyond - margin))
            if inside <= 0:
                short.append(
                    f"it is already beyond its soft {side} limit {limit:g}: the test would "
                    "start by holding its moves"
                )
            elif beyond < margin:
                short.append(
                    f"its soft {side} limit {limit:g} leaves {beyond:g} to the hard one "
                    f"{hard:g}, less than the margin {margin:g} for what is in flight"
                )
    if short:
        return CheckResult(
            "room-to-move",
            tag,
            Status.FAIL,
            min(rooms),
            needed,
            "",
            f"{tag} at {value:g} inside {low:g} .. {high:g}: " + "; ".join(short),
        )
    held = " (held inside its soft limits)" if soft != (None, None) else ""
    return CheckResult(
        "room-to-move",
        tag,
        Status.PASS,
        min(rooms),
        needed,
        "",
        f"{tag} at {value:g} has room for {needed:g}{held}",
    )
