"""The simulated plant's historian: every tag stored at the scan interval.

The simulation itself records each scan (not a data-change subscription, so unchanged
values are stored too). With compression off a tag's archive holds every scan; with it
on, the archive holds what the exception and swinging-door tests keep
(:mod:`agent.sim.compression`), so history reads are really distorted, as on a plant
whose historian was never set up for step testing. The held (not yet archived) points are
served as the newest values, as PI serves its snapshot.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from agent.sim.compression import CompressionSpec, Compressor

__all__ = ["Historian", "HistoryPoint", "TagArchive"]


@dataclass(frozen=True)
class HistoryPoint:
    """One archived value.

    Attributes
    ----------
    t_s
        Simulation time, s since the plant's start.
    value
        Engineering units (NaN when the status was bad).
    good
        Status was good.
    """

    t_s: float
    value: float
    good: bool


@dataclass
class TagArchive:
    """Archive of one tag."""

    spec: CompressionSpec
    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)
    good: list[bool] = field(default_factory=list)
    _compressor: Compressor = field(init=False)
    _last_good: bool = True

    def __post_init__(self) -> None:
        self._compressor = Compressor(self.spec)

    def _append(self, t: float, v: float, good: bool) -> None:
        if self.times and t <= self.times[-1]:
            return  # a point already archived (the held point flushed twice)
        self.times.append(t)
        self.values.append(v)
        self.good.append(good)

    def record(self, t: float, value: float, good: bool) -> None:
        """Store one scan."""
        if good != self._last_good:
            # A change of status is always archived, with the held point before it.
            for pt, pv in self._compressor.reset(self.spec):
                self._append(pt, pv, self._last_good)
            self._last_good = good
        if not good:
            self._append(t, float("nan"), False)
            return
        for pt, pv in self._compressor.offer(t, value):
            self._append(pt, pv, True)

    def note_change(self, t: float, value: float, good: bool) -> None:
        """A value changed at ``t`` between scans (a client's write): with compression
        off, archived at ``t`` — replacing the scan archived at that very instant, which
        showed the value before the change. A compressing archive goes on as it does."""
        if self.spec.compressing:
            return
        if self.times and self.times[-1] == t:
            self.values[-1], self.good[-1] = (value if good else float("nan")), good
        elif not self.times or t > self.times[-1]:
            self._append(t, value if good else float("nan"), good)

    def set_spec(self, spec: CompressionSpec) -> None:
        """Change the compression settings; applies to scans from now on."""
        for pt, pv in self._compressor.reset(spec):
            self._append(pt, pv, self._last_good)
        self.spec = spec

    def read(self, start_s: float, end_s: float, last: int | None = None) -> list[HistoryPoint]:
        """Points with ``start_s <= t <= end_s``, in time order, snapshot included; only
        the ``last`` latest of them when given (a backward read of a few values: the
        value in force at an instant, read before every chunk, made a point of each
        stored one back to the lookback's start)."""
        lo = bisect.bisect_left(self.times, start_s)
        hi = bisect.bisect_right(self.times, end_s)
        if last is not None:  # the compressor's pending points are later than any stored
            lo = max(lo, hi - last)
        out = [HistoryPoint(self.times[i], self.values[i], self.good[i]) for i in range(lo, hi)]
        final = self.times[-1] if self.times else -math.inf
        out.extend(
            HistoryPoint(t, v, True)
            for t, v in self._compressor.pending
            if start_s <= t <= end_s and t > final
        )
        return out if last is None else out[max(len(out) - last, 0) :]


class Historian:
    """Archives of every historised tag of a plant, keyed by ``TAG.PARAM``."""

    def __init__(self, specs: dict[str, CompressionSpec]) -> None:
        self.archives = {tag: TagArchive(spec) for tag, spec in specs.items()}

    def note_change(self, tag: str, t: float, value: float, good: bool) -> None:
        """A client changed ``tag`` at ``t``: see :meth:`TagArchive.note_change`."""
        self.archives[tag].note_change(t, value, good)

    def record(self, t: float, snapshot: dict[str, tuple[float, bool]]) -> None:
        """Store one scan of every historised tag from ``{tag: (value, good)}``."""
        for tag, archive in self.archives.items():
            value, good = snapshot[tag]
            archive.record(t, value, good)
