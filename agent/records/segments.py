"""The rows a fit takes: the stretches where every column it needs is good
(:func:`good_segments`, :func:`fit_rows`), a stuck instrument's rows
(:func:`frozen_rows`), and the rest, each with why (:func:`unused_slices`)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "MAX_SEGMENTS",
    "STEADY_CHANCE",
    "FitRows",
    "Unused",
    "fit_rows",
    "frozen_rows",
    "good_segments",
    "unused_slices",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Below this chance of so many unchanged scans, an instrument that changes elsewhere is
#: stuck there (the gate's frozen check and the fit's both).
STEADY_CHANCE = 1e-3


def good_segments(ok: BoolArray, min_samples: int = 20) -> list[tuple[int, int]]:
    """Stretches ``[start, stop)`` of ``True`` rows at least ``min_samples`` long.

    Parameters
    ----------
    ok
        Each row is usable.
    min_samples
        Shortest stretch kept (a shorter one adds its own bias and initial state to the
        fit and little else).
    """
    padded = np.r_[False, np.asarray(ok, dtype=bool), False]
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    pairs = zip(edges[::2], edges[1::2], strict=True)
    return [(int(a), int(b)) for a, b in pairs if b - a >= min_samples]


#: Fewest repeats of one value that can count as stuck.
FROZEN_MIN_REPEATS = 10
#: Scans on each side of a still stretch its instrument's liveliness is judged from.
FROZEN_CONTEXT = 100


def frozen_rows(
    x: FloatArray,
    chance: float = STEADY_CHANCE,
    moves: BoolArray | None = None,
    answer_rows: int = 0,
) -> BoolArray:
    """Rows where a live instrument's value stood exactly still for longer than chance
    allows (a stuck transmitter, a held last value): each repeat after the first.

    With ``moves`` (rows where an input changed), a still stretch counts only if an
    input moved in it at least ``answer_rows`` before its end: a live PV must have
    answered that move, and a PV without noise, settled between moves, is not stuck.

    The instrument's liveliness is judged beside each still stretch: if, in the
    :data:`FROZEN_CONTEXT` scans before it *and* those after it, the value changed from
    one scan to the next in a fraction ``p`` of them (the smaller of the two), ``n``
    unchanged scans in a row have a chance ``(1 − p)^n``; below ``chance`` (and at least
    :data:`FROZEN_MIN_REPEATS` repeats) they are stuck. So a quiet or quantised PV
    that stands still in its baseline or in the deadtime after a step is not taken for
    stuck because it changes every scan during a transient.

    Parameters
    ----------
    x
        The record (NaN where bad).
    chance
        The chance below which a still stretch is stuck.
    moves
        Rows where an input (MV, DV) changed; ``None``: judged on the noise alone.
    answer_rows
        Rows within which a PV answers a move (its deadtime, and a little).
    """
    v = np.asarray(x, dtype=float)
    out = np.zeros(len(v), dtype=bool)
    moved_at = np.flatnonzero(moves) if moves is not None else None
    both = np.isfinite(v[1:]) & np.isfinite(v[:-1])
    same = both & (v[1:] == v[:-1])
    padded = np.r_[False, same, False]
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        n = int(b - a)  # same[a:b]: rows a+1 .. b repeat row a
        if n < FROZEN_MIN_REPEATS:
            continue
        if moved_at is not None and not np.any((moved_at >= a) & (moved_at <= b - answer_rows)):
            continue  # nothing it had to answer
        sides = []
        for lo, hi in ((max(0, a - FROZEN_CONTEXT), a), (b, b + FROZEN_CONTEXT)):
            judged = both[lo:hi]
            if judged.sum() >= 20:
                sides.append(float(np.mean(~same[lo:hi][judged])))
        if not sides or min(sides) == 0.0:
            continue
        p = min(sides)
        if p >= 1.0 or n * math.log1p(-p) < math.log(chance):
            out[a + 1 : b + 1] = True
    return out


@dataclass(frozen=True)
class FitRows:
    """Which rows of a record a fit takes: its segments, and the PVs it does not weigh.

    Attributes
    ----------
    segments
        Rows ``[start, stop)`` where every input is good and nothing blocks them.
    lead_in
        Rows at each segment's start whose PV still answers moves made before it (the
        fit does not weigh a PV there; the MVs drive the model).
    dropped
        Rows of good stretches beyond the :data:`MAX_SEGMENTS` longest.
    """

    segments: tuple[tuple[int, int], ...]
    lead_in: BoolArray
    dropped: BoolArray

    def ignore(self, pv: FloatArray) -> BoolArray:
        """The rows of ``pv`` the fit does not weigh: its lead-ins and its bad values."""
        out: BoolArray = self.lead_in | ~np.isfinite(pv)
        return out


#: Most segments one fit takes (the longest): each brings its own bias, initial state and
#: columns over the whole record, so the fit's cost grows with their number.
MAX_SEGMENTS = 20


def fit_rows(
    inputs_good: BoolArray, blocked: BoolArray, lead_in_rows: int, min_samples: int = 20
) -> FitRows:
    """The segments and lead-ins of a record, the same for a run, a data file and history.

    Parameters
    ----------
    inputs_good
        Each row has every input (MV, DV) good: a segment never spans a row without.
    blocked
        Rows not to fit at all (excluded by hand, a loop in another mode, between runs).
    lead_in_rows
        Rows at each segment's start whose PV is not weighed (about the deadtime: moves
        made before the segment are still arriving).
    min_samples
        Shortest segment.
    """
    segments = good_segments(np.asarray(inputs_good, dtype=bool) & ~blocked, min_samples)
    dropped = np.zeros(len(blocked), dtype=bool)
    if len(segments) > MAX_SEGMENTS:
        longest = sorted(segments, key=lambda ab: ab[0] - ab[1])[:MAX_SEGMENTS]
        for a, b in segments:
            if (a, b) not in longest:
                dropped[a:b] = True
        segments = sorted(longest)
    lead_in = np.zeros(len(blocked), dtype=bool)
    for a, b in segments:
        lead_in[a : min(b, a + lead_in_rows)] = True
    return FitRows(tuple(segments), lead_in, dropped)


@dataclass(frozen=True)
class Unused:
    """Rows of a record the fit did not use, and why.

    Attributes
    ----------
    start, stop
        Rows ``[start, stop)``.
    reason
        The first reason that applies to the stretch's first row.
    """

    start: int
    stop: int
    reason: str


def unused_slices(
    rows: int,
    segments: Sequence[tuple[int, int]],
    reasons: Mapping[str, BoolArray],
) -> list[Unused]:
    """The rows outside ``segments``, in stretches of one reason each.

    Parameters
    ----------
    rows
        Rows of the record.
    segments
        The rows used.
    reasons
        ``{reason: rows it applies to}``, in order of precedence; a row no reason names
        was in a stretch too short to fit.
    """
    used = np.zeros(rows, dtype=bool)
    for a, b in segments:
        used[a:b] = True
    label = np.full(rows, len(reasons), dtype=int)
    for j, mask in reversed(list(enumerate(reasons.values()))):
        label[np.asarray(mask, dtype=bool)] = j
    names = [*reasons, "a good stretch too short to fit"]
    label[used] = -1
    out: list[Unused] = []
    change = [int(c) for c in np.flatnonzero(np.r_[True, label[1:] != label[:-1], True])]
    for a, b in itertools.pairwise(change):
        if label[a] >= 0:
            out.append(Unused(a, b, names[int(label[a])]))
    return out
