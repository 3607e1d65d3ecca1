"""A planned MV schedule and the envelope an operator approved for it.

A schedule is piecewise constant: the MV is set to ``values[i]`` at ``times_s[i]`` and
held until the next change (the first change is at 0 s: the base value). Times are
seconds from the start of the test; values are in the MV's engineering units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agent.errors import SignalDesignError

__all__ = ["MvEnvelope", "Schedule"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MvEnvelope:
    """What the operator approved for one MV.

    Attributes
    ----------
    low, high
        Absolute limits, MV units.
    max_move
        Largest single change, MV units.
    min_hold_s
        Shortest time between changes, s.
    max_duration_s
        Longest test, s.
    scan_s
        Scan interval; every change falls on a whole scan, s.
    """

    low: float
    high: float
    max_move: float
    min_hold_s: float
    max_duration_s: float
    scan_s: float

    def __post_init__(self) -> None:
        if not self.low < self.high:
            raise SignalDesignError(f"MV limits inverted: low {self.low} >= high {self.high}")
        if not self.max_move > 0:
            raise SignalDesignError(f"max_move must be > 0, got {self.max_move}")
        if not self.scan_s > 0 or self.min_hold_s < self.scan_s:
            raise SignalDesignError(
                f"min_hold_s ({self.min_hold_s} s) must be at least the scan ({self.scan_s} s)"
            )


@dataclass(frozen=True)
class Schedule:
    """One MV's planned moves.

    Attributes
    ----------
    kind
        ``prbs``, ``gbn``, ``steps`` or ``doublets``.
    base
        The MV value before and after the test, MV units.
    times_s
        Times of the changes, s from the start, strictly increasing, the first 0.
    values
        The MV value from each change on, MV units.
    duration_s
        Length of the test, s (the MV returns to ``base`` at the end).
    rule
        How the design's timing was chosen, in words.
    """

    kind: str
    base: float
    times_s: tuple[float, ...]
    values: tuple[float, ...]
    duration_s: float
    rule: str = ""

    def sample(self, ts: float) -> FloatArray:
        """The MV at every scan of the test, shape ``(ceil(duration/ts),)``."""
        n = math.ceil(self.duration_s / ts - 1e-9)
        t = ts * np.arange(n)
        idx = np.searchsorted(np.asarray(self.times_s), t + 1e-9, side="right") - 1
        out: FloatArray = np.asarray(self.values, dtype=float)[np.clip(idx, 0, None)]
        return out

    def repeated(self, duration_s: float, cycle_s: float | None = None) -> Schedule:
        """The schedule played again from its start, up to ``duration_s`` (a test
        extended past its planned end: a PRBS repeated is more of its periods).

        Parameters
        ----------
        duration_s
            Length of the extended schedule, s (no longer than the schedule: itself).
        cycle_s
            When each play starts again, s (default the schedule's length): the test's
            planned length, so that several MVs of different lengths keep their planned
            part as designed, each back at its base from its own end to the cycle's.
        """
        length = self.duration_s
        cycle = max(length, cycle_s or length)
        if duration_s <= length or length <= 0.0:
            return self
        times: list[float] = []
        values: list[float] = []
        k = 0
        while k * cycle < duration_s - 1e-9:
            start = k * cycle
            for t, v in zip(self.times_s, self.values, strict=True):
                if start + t >= duration_s - 1e-9:
                    break
                times.append(start + t)
                values.append(v)
            rest = start + length
            if cycle > length + 1e-9 and rest < duration_s - 1e-9 and values[-1] != self.base:
                times.append(rest)  # at its base until the cycle starts again
                values.append(self.base)
            k += 1
        rule = f"{self.rule}; played again up to {duration_s / 60:.1f} min"
        return replace(
            self, times_s=tuple(times), values=tuple(values), duration_s=duration_s, rule=rule
        )

    @property
    def moves(self) -> FloatArray:
        """Every change, MV units (the return to base at the end included)."""
        levels = np.asarray((self.base, *self.values, self.base), dtype=float)
        steps = np.diff(levels)
        out: FloatArray = steps[steps != 0.0]
        return out

    def check(self, env: MvEnvelope, name: str = "MV") -> None:
        """Refuse a schedule that leaves the envelope, with the reason.

        Raises
        ------
        SignalDesignError
            Naming the MV, what is violated, by how much and where.
        """
        v = np.asarray(self.values)
        if v.min() < env.low - 1e-9 or v.max() > env.high + 1e-9:
            raise SignalDesignError(
                f"{name}: the schedule reaches {v.min():g} .. {v.max():g}, outside the "
                f"limits {env.low:g} .. {env.high:g}"
            )
        if self.moves.size and np.max(np.abs(self.moves)) > env.max_move + 1e-9:
            raise SignalDesignError(
                f"{name}: a move of {np.max(np.abs(self.moves)):g} exceeds the maximum move "
                f"{env.max_move:g}"
            )
        gaps = np.diff(np.asarray((*self.times_s, self.duration_s)))
        if gaps.size and gaps.min() < env.min_hold_s - 1e-9:
            raise SignalDesignError(
                f"{name}: a value is held {gaps.min():g} s, less than the minimum hold "
                f"{env.min_hold_s:g} s"
            )
        if self.duration_s > env.max_duration_s + 1e-9:
            raise SignalDesignError(
                f"{name}: the test takes {self.duration_s / 60:.1f} min, longer than the "
                f"{env.max_duration_s / 60:.1f} min allowed"
            )
        off_scan = [t for t in self.times_s if abs(t / env.scan_s - round(t / env.scan_s)) > 1e-6]
        if off_scan:
            raise SignalDesignError(f"{name}: a change at {off_scan[0]:g} s is not on a scan")
