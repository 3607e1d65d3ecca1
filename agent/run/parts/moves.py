"""The designed writes of a test: each :class:`Move`, and :func:`planned_moves`, the
schedules turned into them in time order."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Move", "planned_moves"]


@dataclass(frozen=True)
class Move:
    """One planned write: at ``t_s`` seconds from the start, ``node`` to ``value``."""

    t_s: float
    node: str
    value: float


def planned_moves(
    schedules: dict[str, Any], initial: dict[str, float], *, starts_at_s: float = 0.0
) -> list[Move]:
    """Every write of the designed schedules, in time order (no write that changes nothing).

    Parameters
    ----------
    schedules
        ``{node: Schedule}``.
    initial
        ``{node: value before the test}``.
    starts_at_s
        When the schedules' time 0 falls, s from the run's first scan (the baseline).
    """
    moves: list[Move] = []
    for node, sch in schedules.items():
        level = initial[node]
        for t, v in zip(sch.times_s, sch.values, strict=True):
            if v != level:
                moves.append(Move(starts_at_s + float(t), node, float(v)))
                level = v
    return sorted(moves, key=lambda m: (m.t_s, m.node))
