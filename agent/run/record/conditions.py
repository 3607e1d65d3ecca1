"""The tuning a test's models hold for, read from the DCS: KC, TI and TD of every loop the
plan keeps in AUTO or CAS, at the start of the test and again at its end, into
``conditions.json`` (``{"start": ..., "end": ...}``).

Reads only, never a write. A DCS need not expose a loop's tuning: a node the server does
not have is ``"not exposed"``, one that reads bad ``"not read (STATUS)"``, and a read
that fails altogether is said the same way for each node — never a failure of the run.
The loops' modes are not read here: the gate and the monitor hold every loop of
:meth:`~agent.plan.Plan.wanted_modes` in its mode for the whole test.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from agent.dcs.client import DcsClient, Reading
from agent.dcs.reading import UNKNOWN_NODE
from agent.errors import StepAgentError
from agent.logs import get_logger
from agent.plan import Plan
from agent.run.record.rundir import RunDir

__all__ = [
    "CONDITIONS_FILE",
    "NOT_EXPOSED",
    "TUNING_PARAMS",
    "RunConditions",
    "TuningRead",
    "read_tuning",
    "tuned_loops",
]

_log = get_logger(__name__)

#: The run directory's file of the tuning read at the start and the end of the test.
CONDITIONS_FILE = "conditions.json"
#: A loop's tuning parameters, as logical tags ``TAG.KC``, ``TAG.TI``, ``TAG.TD``.
TUNING_PARAMS = ("KC", "TI", "TD")
#: What a tuning parameter the DCS has no node for reads as.
NOT_EXPOSED = "not exposed"

#: A tuning parameter as read: its value (KC dimensionless, TI and TD s), or why there is
#: none (``"not exposed"``, ``"not read (BadTimeout)"``).
Value = float | str


def tuned_loops(plan: Plan) -> list[str]:
    """The loops whose tuning the test's models depend on: those the plan keeps in AUTO
    or CAS (its MVs' loops and ``required_modes``), in the plan's order."""
    return [tag for tag, mode in plan.wanted_modes().items() if mode in ("AUTO", "CAS")]


@dataclass(frozen=True)
class TuningRead:
    """The tuning of the loops a plan keeps in AUTO or CAS, as read at one instant.

    Attributes
    ----------
    at
        When it was read (plant time, UTC).
    loops
        ``{loop: {"KC": value, "TI": value, "TD": value}}``: KC dimensionless (%/%),
        TI and TD in s; a parameter the DCS does not give is ``"not exposed"`` or
        ``"not read (STATUS)"``.
    """

    at: datetime | None
    loops: Mapping[str, Mapping[str, Value]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "at": self.at.isoformat() if self.at is not None else None,
            "loops": {loop: dict(params) for loop, params in self.loops.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TuningRead:
        """The read :meth:`to_dict` wrote."""
        at = data.get("at")
        loops = data.get("loops") or {}
        return cls(
            datetime.fromisoformat(at) if at else None,
            {str(lp): {str(p): v for p, v in params.items()} for lp, params in loops.items()},
        )


@dataclass(frozen=True)
class RunConditions:
    """The tuning read for a record: at the test's start and at its end.

    Attributes
    ----------
    start
        Read before the first move (``None``: not read, a run made before it was).
    end
        Read at the end of the test, after the return (``None``: not read).
    read
        When the reads were made, in words (a history fit reads the tuning at the fit,
        not over its window).
    """

    start: TuningRead | None
    end: TuningRead | None = None
    read: str = "at the start of the test and at its end"

    @classmethod
    def of_run(cls, rd: RunDir) -> RunConditions:
        """The run directory's ``conditions.json`` (a run without one: nothing read)."""
        if not (rd.path / CONDITIONS_FILE).is_file():
            return cls(None, None, "not read (a run recorded before the tuning was)")
        data = rd.read_json(CONDITIONS_FILE)
        start, end = data.get("start"), data.get("end")
        return cls(
            TuningRead.from_dict(start) if start else None,
            TuningRead.from_dict(end) if end else None,
            cls.read if end else "at the start of the test, not at its end",
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (``models.json``'s ``run.tuning``)."""
        return {
            "read": self.read,
            "start": self.start.to_dict() if self.start is not None else None,
            "end": self.end.to_dict() if self.end is not None else None,
        }


def _value(reading: Reading) -> Value:
    """A tuning node's reading as its value, or why it has none."""
    if reading.good and math.isfinite(reading.value):
        return float(reading.value)
    if reading.status in UNKNOWN_NODE:
        return NOT_EXPOSED
    return f"not read ({reading.status})"


async def read_tuning(plan: Plan, dcs: DcsClient, at: datetime) -> TuningRead:
    """KC, TI and TD of the loops ``plan`` keeps in AUTO or CAS, read now (one batch).

    Never raises for the DCS: a read that fails is ``"not read (why)"`` for each node,
    and the connection is not marked lost by it (the run's own reads judge that).

    Parameters
    ----------
    plan
        The plan (its loops' modes; its tag map is the client's).
    dcs
        A connected client.
    at
        The plant time of the read, UTC.
    """
    loops = tuned_loops(plan)
    tags = [f"{loop}.{p}" for loop in loops for p in TUNING_PARAMS]
    if not tags:
        return TuningRead(at, {})
    try:
        readings = await dcs.read(tags, marks_lost=False)
    except StepAgentError as exc:  # the run goes on: its tuning is said not read
        _log.warning("tuning not read", error=str(exc))
        why = f"not read ({exc})"
        return TuningRead(at, {loop: dict.fromkeys(TUNING_PARAMS, why) for loop in loops})
    return TuningRead(
        at,
        {loop: {p: _value(readings[f"{loop}.{p}"]) for p in TUNING_PARAMS} for loop in loops},
    )
