"""Historian compression: exception test then swinging door, as PI-type historians do.

Pure functions and a small streaming state machine; no I/O. ``exc_dev`` is the exception
deviation (a new value is passed on only if it differs from the last passed one by more
than this); ``comp_dev`` is the swinging-door compression deviation: the archive keeps a
point only when the straight line from the last archived point can no longer pass
within ``comp_dev`` of every value since. Both are in engineering units.

The guarantee (tested as a property): linear interpolation between archived points is
within ``comp_dev`` of every value that passed the exception test.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["CompressionSpec", "Compressor", "compress"]


@dataclass(frozen=True)
class CompressionSpec:
    """Compression settings of one historised tag.

    Attributes
    ----------
    compressing
        Compression on (PI's ``compressing`` attribute). Off: every scan is archived.
    exc_dev
        Exception deviation, engineering units.
    comp_dev
        Compression deviation, engineering units.
    """

    compressing: bool = False
    exc_dev: float = 0.0
    comp_dev: float = 0.0


@dataclass
class Compressor:
    """Streaming exception + swinging-door compressor for one tag.

    ``offer`` returns the points to archive now (zero, one or two); ``pending`` are the
    points held back (a historian serves them as the latest values).
    """

    spec: CompressionSpec
    _last_exc: tuple[float, float] | None = None
    _anchor: tuple[float, float] | None = None
    _held: tuple[float, float] | None = None
    _slope_lo: float = -math.inf
    _slope_hi: float = math.inf
    _skipped_exc: tuple[float, float] | None = None

    @property
    def pending(self) -> list[tuple[float, float]]:
        """Points not archived yet, oldest first (a historian serves them as the newest)."""
        return [p for p in (self._held, self._skipped_exc) if p is not None]

    def flush(self) -> list[tuple[float, float]]:
        """Archive what is held (a change of settings or status, or the end of a series)."""
        out = self.pending
        self._last_exc = self._anchor = self._held = self._skipped_exc = None
        self._slope_lo, self._slope_hi = -math.inf, math.inf
        return out

    def reset(self, spec: CompressionSpec) -> list[tuple[float, float]]:
        """Change the settings; returns the held points, which must be archived first."""
        out = self.flush()
        self.spec = spec
        return out

    def offer(self, t: float, v: float) -> list[tuple[float, float]]:
        """Offer one scan ``(t, v)`` (time strictly increasing); return points to archive."""
        spec = self.spec
        if not spec.compressing:
            return [(t, v)]
        out: list[tuple[float, float]] = []
        # Exception test. When a value passes after others were dropped, the last dropped
        # one is passed too (PI does the same) so a step is not drawn as a ramp.
        if self._last_exc is not None and abs(v - self._last_exc[1]) <= spec.exc_dev:
            self._skipped_exc = (t, v)
            return out
        if self._skipped_exc is not None:
            out.extend(self._door(*self._skipped_exc))
            self._skipped_exc = None
        self._last_exc = (t, v)
        out.extend(self._door(t, v))
        return out

    def _door(self, t: float, v: float) -> list[tuple[float, float]]:
        cd = self.spec.comp_dev
        if self._anchor is None:
            self._anchor = (t, v)
            return [(t, v)]
        ta, va = self._anchor
        dt = t - ta
        slope = (v - va) / dt
        if self._slope_lo <= slope <= self._slope_hi:
            # The line from the anchor to this point passes every point since: hold it.
            self._slope_lo = max(self._slope_lo, (v - cd - va) / dt)
            self._slope_hi = min(self._slope_hi, (v + cd - va) / dt)
            self._held = (t, v)
            return []
        # Outside the doors: archive the held point and restart the doors from it.
        assert self._held is not None  # the first point after the anchor is always held
        archived = self._held
        self._anchor = archived
        ta, va = archived
        dt = t - ta
        self._slope_lo = (v - cd - va) / dt
        self._slope_hi = (v + cd - va) / dt
        self._held = (t, v)
        return [archived]


def compress(
    points: Iterable[tuple[float, float]], spec: CompressionSpec
) -> list[tuple[float, float]]:
    """Compress a whole series; the last held point is archived at the end.

    Parameters
    ----------
    points
        ``(time_s, value)`` pairs, time strictly increasing.
    spec
        The compression settings.

    Returns
    -------
    list of (float, float)
        The archived points, in time order.
    """
    c = Compressor(spec)
    out: list[tuple[float, float]] = []
    for t, v in points:
        out.extend(c.offer(t, v))
    out.extend(c.flush())
    return out
