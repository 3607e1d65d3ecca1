"""Where a running test is, for a display: :class:`Progress`, one judged scan's times,
moves, MVs and CVs against their limits, and the latest refit."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime

from agent.run.fits.sufficiency import Sufficiency
from agent.run.parts.moves import Move

__all__ = ["Progress"]


@dataclass(frozen=True)
class Progress:
    """Where a running test is, for a display.

    Attributes
    ----------
    elapsed_s, remaining_s
        Plant time since the start and until the planned end, s.
    moves_done, moves_total
        Writes made so far, and planned.
    last_move
        The latest write, or ``None`` before the first.
    mvs, cvs
        ``(tag, value, low, high)`` of each MV and CV at this scan (value NaN when bad).
    model
        The latest refit of the data so far (a plan with ``stop_when``), else ``None``.
    soft
        ``{CV tag: (soft low, soft high)}`` of the CVs with a soft limit (``None``: that
        side has none).
    now, started_at
        This scan's plant time and the run's first scan's (the baseline's start), UTC;
        ``None`` when not known.
    next_move
        The next designed write (its ``t_s`` as the schedule now stands, shifted by the
        moves that landed late), or ``None`` when none is left.
    """

    elapsed_s: float
    remaining_s: float
    moves_done: int
    moves_total: int
    last_move: Move | None
    mvs: tuple[tuple[str, float, float, float], ...]
    cvs: tuple[tuple[str, float, float, float], ...]
    model: Sufficiency | None = None
    soft: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)
    now: datetime | None = None
    started_at: datetime | None = None
    next_move: Move | None = None

    def line(self) -> str:
        """One line: time, moves, and every MV and CV against its limits."""
        parts = [
            f"{self.elapsed_s / 60:6.1f} min done, {self.remaining_s / 60:6.1f} left",
            f"move {self.moves_done}/{self.moves_total}",
        ]
        if self.last_move is not None:
            parts.append(f"last {self.last_move.node} -> {self.last_move.value:g}")
        if self.next_move is not None:
            m = self.next_move
            parts.append(f"next {m.node} -> {m.value:g} at {m.t_s / 60:.1f} min")
        for tag, v, lo, hi in self.mvs + self.cvs:
            parts.append(f"{tag} {v:.4g} [{lo:g}..{hi:g}{_soft_text(self.soft.get(tag))}]")
        if self.model is not None:
            parts.append(self.model.line())
        return " | ".join(parts)


def _soft_text(soft: tuple[float | None, float | None] | None) -> str:
    """`` soft 335..365`` (a side without a soft limit as ``-``), or nothing."""
    if soft is None:
        return ""
    lo, hi = ("-" if v is None else f"{v:g}" for v in soft)
    return f" soft {lo}..{hi}"
