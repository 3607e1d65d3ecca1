"""The approved envelope: what an approval allows (:class:`Envelope`, the plan's limits as
plain numbers, signed into every approval), and which values a write may leave an MV
holding.

Pure rules, no I/O: the approved limits, the maximum move from the agent's last value,
and on the way back the stretch between that value and the one before the test (which
may leave the limits only to reach it). The guard (:mod:`agent.run.kernel.guard`) asks them
of the value the node will hold — the one sent, not the one asked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agent.errors import GuardRefusedError
from agent.plan import MvPlan, Plan

__all__ = [
    "MOVE_ALLOWANCE",
    "Envelope",
    "check_envelope",
    "check_start",
    "made_by_write",
    "reach",
]

#: A move of exactly the approved maximum is let through despite floating-point noise.
MOVE_ALLOWANCE = 1e-9


@dataclass(frozen=True)
class Envelope:
    """What an approval allows, as plain numbers: the plan's limits.

    Attributes
    ----------
    mvs
        ``(node, low, high, max_move)`` of each MV, engineering units.
    cvs
        ``(tag, low, high)`` of each CV.
    max_duration_s
        The longest test, s (an extension a ``stop_when`` allows included).
    """

    mvs: tuple[tuple[str, float, float, float], ...]
    cvs: tuple[tuple[str, float, float], ...]
    max_duration_s: float

    @classmethod
    def of(cls, plan: Plan) -> Envelope:
        """The envelope of a plan."""
        return cls(
            tuple((m.node, m.low, m.high, m.max_move) for m in plan.mvs),
            tuple((c.tag, c.low, c.high) for c in plan.cvs),
            plan.longest_duration_s(),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "mvs": [
                {"node": n, "low": lo, "high": hi, "max_move": mm} for n, lo, hi, mm in self.mvs
            ],
            "cvs": [{"tag": t, "low": lo, "high": hi} for t, lo, hi in self.cvs],
            "max_duration_s": self.max_duration_s,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Envelope:
        """Back from :meth:`to_dict`."""
        return cls(
            tuple(
                (str(m["node"]), float(m["low"]), float(m["high"]), float(m["max_move"]))
                for m in d["mvs"]
            ),
            tuple((str(c["tag"]), float(c["low"]), float(c["high"])) for c in d["cvs"]),
            float(d["max_duration_s"]),
        )


def reach(mv: MvPlan, last: float) -> tuple[float, float]:
    """The values a designed write (not on the way back) may leave the MV holding.

    Parameters
    ----------
    mv
        The MV's approved plan (limits and maximum move, MV units).
    last
        The agent's last value of it, MV units.

    Returns
    -------
    tuple of float
        ``(low, high)``: the approved limits within the maximum move of ``last``.
    """
    step = mv.max_move * (1 + MOVE_ALLOWANCE)
    return max(mv.low, last - step), min(mv.high, last + step)


def check_start(mv: MvPlan, value: float) -> None:
    """Refuse to start a test from an MV with no good value or outside its limits.

    Parameters
    ----------
    mv
        The MV's approved plan.
    value
        Its value before the test, MV units (NaN when its status is bad).

    Raises
    ------
    GuardRefusedError
        No good value, or outside the approved limits already.
    """
    node = mv.node
    if not math.isfinite(value):
        raise GuardRefusedError(f"{node} has no good value: the test cannot start")
    if not mv.low <= value <= mv.high:
        raise GuardRefusedError(
            f"{node} is {value:g}, outside the approved {mv.low:g} .. {mv.high:g}: "
            "the test cannot start"
        )


def check_envelope(
    mv: MvPlan, value: float, shown: str, last: float, initial: float, *, returning: bool
) -> None:
    """Refuse a value outside the envelope, saying which side of it.

    Parameters
    ----------
    mv
        The MV's approved plan.
    value
        The value the node will hold once written, MV units.
    shown
        How the value is named in a refusal (the value asked, and as sent when rounded).
    last, initial
        The agent's last value and the MV's value before the test, MV units.
    returning
        A move back: it must lie between ``last`` and ``initial``, and may leave the
        approved limits only to reach ``initial``.

    Raises
    ------
    GuardRefusedError
        Not on the way back, outside the approved limits, or a move over the maximum.
    """
    node = mv.node
    low, high = mv.low, mv.high
    if returning:
        a, b = sorted((last, initial))
        if not a <= value <= b:
            raise GuardRefusedError(
                f"{node}: {shown} is not on the way back from {last:g} to {initial:g}"
            )
        low, high = min(low, a), max(high, b)
    if not low <= value <= high:
        raise GuardRefusedError(f"{node}: {shown} is outside the approved {low:g} .. {high:g}")
    if abs(value - last) > mv.max_move * (1 + MOVE_ALLOWANCE):
        raise GuardRefusedError(
            f"{node}: a move of {value - last:+g} to {shown} exceeds the approved maximum "
            f"{mv.max_move:g}"
        )


def made_by_write(mv: MvPlan, shown: float, replaced: float, asked: float, tol: float) -> bool:
    """Whether ``shown`` is what a write may have made of the MV.

    Parameters
    ----------
    mv
        The MV's approved plan.
    shown
        The value read back after the write, MV units.
    replaced, asked
        The value the write replaced and the one it sent, MV units.
    tol
        The node's tolerance of "the same value", MV units.

    Returns
    -------
    bool
        ``shown`` lies between ``replaced`` and ``asked`` (a DCS clamping it), or within
        a thousandth of the approved span of ``asked`` (a DCS rounding it) — and inside
        the limits.
    """
    lo, hi = sorted((replaced, asked))
    between = lo - tol <= shown <= hi + tol
    rounded = abs(shown - asked) <= max(tol, 1e-3 * (mv.high - mv.low))
    return (between or rounded) and mv.low - tol <= shown <= mv.high + tol
