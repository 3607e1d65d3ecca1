"""How well a pair's episodes can identify it: its moves against the noise, and the
Cramér-Rao bound of its episodes at the fitted model (issue 28: identifiability, said
honestly).

The figures are of the episodes the fit took (at most
:data:`~agent.records.MAX_SEGMENTS` of a pair's kept ones), the data its intervals are
of: a bound over episodes the fit never saw would promise a precision its model does not
have. The bound is of those episodes as the fit took them, each a segment with its own
bias and initial state, with the input rebuilt from its moves (held between them, as an
OP is), at the fitted model and the fit's noise. A pair whose bound leaves the gain
wider than :data:`GAIN_TARGET_REL` says what it would need: more moves of the sizes
seen, or larger ones, and the test that would give them (``stepagent design``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from agent.history.episodes import Episode
from agent.identify import ProcessModel
from agent.identify.crb import cramer_rao_segments

__all__ = ["GAIN_TARGET_REL", "excitation"]

#: The gain's 95 % half-width, relative, a pair is identified to (as a test's stop_when).
GAIN_TARGET_REL = 0.10

Z95 = 1.959963984540054


def _inputs(episodes: Sequence[Episode], ts: float) -> list[np.ndarray]:
    """Each episode's input deviation from its start, rebuilt from its moves."""
    out = []
    for e in episodes:
        rows = round((e.stop - e.start).total_seconds() / ts) + 1
        u = np.zeros(rows)
        for m in e.moves:
            u[max(round((m.time - e.start).total_seconds() / ts), 0) :] += m.size
        out.append(u)
    return out


def excitation(
    episodes: Sequence[Episode],
    model: Mapping[str, Any],
    ts: float,
    plan_file: str,
    *,
    kept: int | None = None,
) -> dict[str, Any]:
    """The excitation figures of the episodes a pair was fitted over, at its model.

    Parameters
    ----------
    episodes
        The episodes its fit took (see :func:`agent.history.discover.fitted_episodes`).
    model
        Its model, as ``models.json`` has it (``type``, ``gain``, ``deadtime_s``, ``lag_s``,
        ``fit.noise_sd``).
    ts
        The scan, s.
    plan_file
        The plan, for the command that would design a test.
    kept
        The pair's kept episodes in the window, when more than the fit took (``needs``
        then says its figures are of the fit's, not of the window's).

    Returns
    -------
    dict
        ``episodes`` and ``moves`` (their numbers), ``effect_sd`` (the median move's
        effect on the PV, in its noise SDs: ``|K·Δu|/σ``), ``crb`` (the standard errors'
        bound of the gain, deadtime and lag), ``gain_ci95_rel_bound`` (the narrowest 95 %
        half-width of the gain, relative) and ``needs`` (what would identify the gain to
        :data:`GAIN_TARGET_REL`, or ``None``).
    """
    sizes = [abs(m.size) for e in episodes for m in e.moves]
    gain, noise = float(model["gain"]), float(model["fit"]["noise_sd"])
    out: dict[str, Any] = {
        "episodes": len(episodes),
        "moves": len(sizes),
        "effect_sd": float(np.median([abs(gain) * s / noise for s in sizes]))
        if noise > 0
        else None,
        "crb": None,
        "gain_ci95_rel_bound": None,
        "needs": None,
    }
    if model["type"] not in ("fopdt", "integrating") or noise <= 0 or gain == 0:
        return out  # the bound is of a first order (or integrating) process
    at = ProcessModel(model["type"], gain, float(model["deadtime_s"]), float(model["lag_s"]))
    bound = cramer_rao_segments(at, _inputs(episodes, ts), ts, noise)
    rel = Z95 * bound.gain / abs(gain)
    out["crb"] = {"gain": bound.gain, "deadtime_s": bound.deadtime_s, "lag_s": bound.lag_s}
    out["gain_ci95_rel_bound"] = rel if math.isfinite(rel) else None
    if not math.isfinite(rel) or rel > GAIN_TARGET_REL:
        source = "this window"
        if kept is not None and kept > len(episodes):
            source = f"the {len(episodes)} of this window's {kept} episodes one fit takes"
        out["needs"] = _needs(rel, len(sizes), float(np.median(sizes)), plan_file, source)
    return out


def _needs(rel: float, moves: int, size: float, plan_file: str, source: str) -> str:
    design = f"a test designed for it: stepagent design {plan_file}"
    if not math.isfinite(rel):
        return f"not identifiable from {source}: the gain is not determined; it needs {design}"
    factor = rel / GAIN_TARGET_REL
    return (
        f"not identifiable from {source} to ±{100 * GAIN_TARGET_REL:g} % in gain (at best "
        f"±{100 * rel:.3g} %): it needs about {math.ceil(moves * factor**2)} moves of "
        f"{size:.3g} (or moves {factor:.2g} times larger), or {design}"
    )
