"""A pair's verdict over the windows monitoring judged (issue 28: models kept true).

``drifting`` after ``windows`` excited windows in a row differ from the model, ``holds``
once excited windows agree (as many in a row to leave ``drifting``), ``not excited`` until
a window is excited, and again after ``stale_windows`` windows without one. Windows that
do not excite the pair neither count nor break a run. With ``z`` 3 and ``windows`` 3 an
unchanged pair did not drift in 30 days of hourly windows on any seed tried
(``python -m bench.monitor_bench`` counts the false alarms).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, Protocol

__all__ = ["DriftRule", "Judged", "PairState", "Verdict", "next_state"]

Verdict = Literal["holds", "drifting", "not excited"]


class Judged(Protocol):
    """What a verdict reads of a window's judgement
    (:class:`agent.history.monitor.WindowCheck`)."""

    @property
    def excited(self) -> bool: ...
    @property
    def differs(self) -> bool | None: ...
    @property
    def figure(self) -> str: ...


@dataclass(frozen=True)
class DriftRule:
    """When a window differs from a model, and when a pair drifts.

    Attributes
    ----------
    z
        Standard errors (the window's and the model's together) a preferred gain or
        deadtime must be off by.
    min_rel
        And by more than this fraction of the model's gain; a deadtime by more than this
        fraction of its deadtime and lag, and two scans (a change too small to matter to
        a controller is not drift, however sure).
    determined_rel
        An excited window must determine the gain to this (its 95 % half-width, relative):
        one that cannot is ``not excited`` whatever moved.
    windows
        Excited windows in a row that must differ for ``drifting`` (and agree to leave it).
    stale_windows
        Windows in a row without excitation after which a pair is ``not excited`` again.
    move_sd
        A move excites the pair when its effect on the PV (``|K·Δu|``) is this many PV
        noise SDs.
    """

    z: float = 3.0
    min_rel: float = 0.05
    determined_rel: float = 0.25
    windows: int = 3
    stale_windows: int = 168
    move_sd: float = 5.0


@dataclass(frozen=True)
class PairState:
    """A pair's verdict over its windows.

    Attributes
    ----------
    verdict
        ``holds``, ``drifting`` or ``not excited``.
    differing, agreeing
        Excited windows in a row that differ from the model, that agree with it.
    quiet
        Windows in a row without excitation.
    figure
        What the last differing window preferred (empty when none).
    """

    verdict: Verdict = "not excited"
    differing: int = 0
    agreeing: int = 0
    quiet: int = 0
    figure: str = ""


def next_state(state: PairState | None, check: Judged, rule: DriftRule | None = None) -> PairState:
    """The pair's verdict after one more window (see the module's description)."""
    rule = rule or DriftRule()
    s = state or PairState()
    if not check.excited:
        quiet = s.quiet + 1
        verdict: Verdict = "not excited" if quiet >= rule.stale_windows else s.verdict
        return replace(s, quiet=quiet, verdict=verdict)
    if check.differs:
        differing = s.differing + 1
        verdict = "drifting" if differing >= rule.windows else s.verdict
        return PairState(verdict, differing, 0, 0, check.figure)
    agreeing = s.agreeing + 1
    verdict = s.verdict
    if s.verdict != "drifting" or agreeing >= rule.windows:
        verdict = "holds"
    return PairState(verdict, 0, agreeing, 0, s.figure if verdict == "drifting" else "")
