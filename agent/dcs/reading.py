"""One value as the server gave it (:class:`Reading`): value, status and timestamps
together, made from an OPC UA DataValue in one place (:func:`reading_of`); a
history read's DataValues as arrays (:func:`samples_of`), by the same rules."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from asyncua import ua

from agent.records.samples import Samples

__all__ = ["NOT_A_NUMBER", "UNKNOWN_NODE", "Reading", "reading_of", "samples_of"]

#: The status of a reading whose status was Good but whose value is not a finite number.
NOT_A_NUMBER = "GoodButNotANumber"

#: The statuses of a read of a node the server does not have (a read answers them per
#: node, as any bad status; the request itself succeeds).
UNKNOWN_NODE = frozenset({"BadNodeIdUnknown", "BadNodeIdInvalid"})


@dataclass(frozen=True)
class Reading:
    """One value as the server gave it.

    Attributes
    ----------
    value
        The value (NaN when the status is bad or the value is not a number).
    status
        Status code name (``Good``, ``BadSensorFailure``, ...).
    good
        The status is good.
    source_time
        Source timestamp (UTC), or ``None`` when the server sent none (or a null one,
        the DateTime 0: 1601-01-01).
    uncertain
        The value an Uncertain status came with (``UncertainEngineeringUnitsExceeded``,
        ``UncertainLastUsableValue``, ...), NaN otherwise: not good enough to record,
        fit or judge a takeover on (``value`` is NaN), but the plant's best word on
        where a CV is — one past its limit ends the test.
    server_time
        Server timestamp (UTC): when the DCS's server last had the value, by its clock;
        ``None`` when it sent none. Some servers send only this.
    """

    value: float
    status: str
    good: bool
    source_time: datetime | None
    uncertain: float = math.nan
    server_time: datetime | None = None


#: OPC UA's MinDateTime: a DateTime at or before it is none (Part 6, 5.2.2.5) — the
#: DateTime 0 some stacks send for a value they have no time for.
_NO_TIME = ua.get_win_epoch()


def _time(t: datetime | None) -> datetime | None:
    """A DataValue's timestamp, ``None`` when it is none or null (at or before 1601)."""
    return None if t is None or t <= _NO_TIME else t


def _number(dv: ua.DataValue) -> tuple[float, bool, str]:
    """A DataValue's value, whether it is good, and its status name: a Good status
    without a finite number (null, a string, NaN) is bad, :data:`NOT_A_NUMBER`."""
    code = dv.StatusCode
    good = code is None or code.is_good()
    raw = dv.Value.Value if dv.Value is not None else None
    try:
        value = float(raw) if good and raw is not None else math.nan
    except (TypeError, ValueError):
        value = math.nan
    if good and not math.isfinite(value):
        # Good status, but no number (null, a string, NaN): unusable, so bad — never a
        # value to judge a limit, a mode or a takeover on.
        return math.nan, False, NOT_A_NUMBER
    return value, good, "Good" if code is None else code.name


def _uncertain(dv: ua.DataValue) -> float:
    """The finite number an Uncertain status came with; NaN for any other."""
    code = dv.StatusCode
    if code is None or not code.is_uncertain() or dv.Value is None:
        return math.nan
    try:
        value = float(dv.Value.Value)
    except (TypeError, ValueError):
        return math.nan
    return value if math.isfinite(value) else math.nan


def reading_of(dv: ua.DataValue) -> Reading:
    """A DataValue as a :class:`Reading`: a Good status without a finite number (null, a
    string, NaN) is bad, :data:`NOT_A_NUMBER`, and never a value to judge on; an
    Uncertain one is not good, its value kept apart (:attr:`Reading.uncertain`)."""
    value, good, name = _number(dv)
    return Reading(
        value, name, good, _time(dv.SourceTimestamp), _uncertain(dv), _time(dv.ServerTimestamp)
    )


def samples_of(dvs: Sequence[ua.DataValue]) -> Samples:
    """A history read's DataValues as :class:`~agent.records.samples.Samples`, by
    :func:`reading_of`'s rules (the status names are not kept: a history read's
    consumers take the good flags): the one pass in Python per value after asyncua's
    own decoding, at the DCS edge."""
    numbers = [_number(dv) for dv in dvs]
    return Samples.of(
        [_time(dv.SourceTimestamp) for dv in dvs],
        [v for v, _, _ in numbers],
        [g for _, g, _ in numbers],
    )
