"""A stepped signal's mean over each scan (:class:`HeldMeans`): what the plant saw of an
OP between two scans, from a history that stores it faster than the scan.

The fit takes an input as held over each scan, ``u[k]`` in force over ``[t_k, t_k+ts)``
(:mod:`agent.lti`). An OP an operator moves at any second, or a controller moves every
second, is not: read at ``t_k`` and held, each change is placed up to a scan late or
early, and the deadtime comes out short by about half a scan (an exact FOPDT, θ = 31 s,
steps at random seconds, stored each second and read on a 6 s grid: 28.3 s [27.9, 28.7]).
Its mean over the scan is the held value with the same integral, as a run takes a write
landing inside a scan (:func:`agent.run.fits.landing.held_over`): 31.0 s [30.9, 31.1].

The mean is of the value each reading holds until the next (an OP is a staircase), and
uses only the readings inside the scan: no value after ``t_{k+1}`` enters row ``k``, so
the controller's answer to the PV at ``t_{k+1}`` is never part of the input that drives
it.
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
import numpy.typing as npt

from agent.records.samples import Samples

__all__ = ["HELD_SUFFIX", "HeldMeans", "held_column"]

FloatArray = npt.NDArray[np.float64]

#: The suffix of a record's column holding a tag's mean over each scan (``TIC-101.OP.held``)
#: beside the tag's own column, its reading at each scan's instant.
HELD_SUFFIX = ".held"

#: A scan counts as known when all but this fraction of it is (a stamp's microseconds).
_COVERED = 1.0 - 1e-6


def held_column(tag: str) -> str:
    """The column of a record holding ``tag``'s mean over each scan."""
    return tag + HELD_SUFFIX


class HeldMeans:
    """Each stepped column's mean over each grid interval, filled chunk by chunk.

    Row ``k`` is the mean over ``[start + k·ts, start + (k+1)·ts)`` of the value each
    reading holds until the next one (or for :attr:`max_hold_s` at most); NaN where any
    part of the interval is unknown (before the first reading, after a hold runs out, a
    bad reading in force).

    Parameters
    ----------
    start
        The instant of row 0 (UTC).
    ts
        Grid interval, s.
    rows
        Rows of the grid.
    max_hold_s
        Longest a stored value holds without a newer one, s.
    """

    def __init__(self, start: datetime, ts: float, rows: int, max_hold_s: float) -> None:
        if not (ts > 0 and rows > 0):
            raise ValueError(f"held means need ts > 0 and rows > 0, got {ts!r}, {rows!r}")
        self.start, self.ts, self.rows, self.max_hold_s = start, ts, rows, max_hold_s
        self.columns: dict[str, FloatArray] = {}
        # Per column: the integral of the value and the time known, per row, of the
        # pieces closed so far (a piece closes when the reading after it arrives).
        self._sum: dict[str, FloatArray] = {}
        self._known: dict[str, FloatArray] = {}
        # Per column: the last reading (its time from the start, s, and value): its
        # piece is open until the next chunk, or holds to the end.
        self._open: dict[str, tuple[float, float]] = {}

    def add(self, name: str, samples: Samples) -> None:
        """Put a chunk of a column's readings (after any chunk before) on the grid.

        Parameters
        ----------
        name
            The column (created on the first chunk).
        samples
            The chunk; readings without a timestamp are not placed.
        """
        if name not in self.columns:
            self.columns[name] = np.full(self.rows, np.nan)
            self._sum[name] = np.zeros(self.rows)
            self._known[name] = np.zeros(self.rows)
        keep = samples.stamped()
        t = samples.seconds_from(self.start)[keep]
        v = samples.values[keep]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        opened = self._open.get(name)
        if opened is not None:  # a reading older than the open one is placed already
            later = t >= opened[0]  # (of equal stamps the later holds, as in a chunk)
            t, v = np.r_[opened[0], t[later]], np.r_[opened[1], v[later]]
        if not t.size:
            return
        last = np.r_[t[1:] != t[:-1], True]  # of equal stamps, the later reading holds
        t, v = t[last], v[last]
        self._open[name] = (float(t[-1]), float(v[-1]))
        if t.size > 1:
            self._accumulate(self._sum[name], self._known[name], t[:-1], t[1:], v[:-1])
        self._refresh(name)

    def _accumulate(
        self, total: FloatArray, known: FloatArray, lo: FloatArray, hi: FloatArray, v: FloatArray
    ) -> None:
        """Add the pieces ``[lo_i, min(hi_i, lo_i + hold))`` of value ``v_i`` (a NaN
        value: not known) to each row's integral and known time."""
        hi = np.minimum(hi, lo + self.max_hold_s)
        ok = np.isfinite(v)
        lo, hi, v = lo[ok], hi[ok], v[ok]
        if not lo.size:
            return
        # The integrals from the first piece's start, as lines through each piece's ends
        # (flat between pieces): evaluated at the row edges, their differences are each
        # row's share.
        width = hi - lo
        x = np.empty(2 * lo.size)
        x[0::2], x[1::2] = lo, hi
        k_end = np.cumsum(width)
        s_end = np.cumsum(width * v)
        k_at = np.empty_like(x)
        s_at = np.empty_like(x)
        k_at[0::2], k_at[1::2] = k_end - width, k_end
        s_at[0::2], s_at[1::2] = s_end - width * v, s_end
        first = max(0, int(np.floor(lo[0] / self.ts)))
        after = min(self.rows, int(np.floor(hi[-1] / self.ts)) + 1)
        if after <= first:
            return
        edges = np.arange(first, after + 1) * self.ts
        total[first:after] += np.diff(np.interp(edges, x, s_at))
        known[first:after] += np.diff(np.interp(edges, x, k_at))

    def _refresh(self, name: str) -> None:
        """The column from the closed pieces and, holding to the hold's end or the
        grid's, the open one; rows the open piece reaches are recomputed with each
        chunk (its end is known only when the next reading arrives)."""
        t0, v0 = self._open[name]
        total, known = self._sum[name].copy(), self._known[name].copy()
        end = min(t0 + self.max_hold_s, self.rows * self.ts)
        if end > t0:
            self._accumulate(total, known, np.array([t0]), np.array([end]), np.array([v0]))
        col = self.columns[name]
        full = known >= _COVERED * self.ts
        col[:] = np.where(full, total / np.where(full, known, 1.0), np.nan)
