"""Slices of time: a window of history to fit or one excluded by hand
(:class:`TimeSlice`, :func:`parse_slice`, :func:`excluded_rows`), and records end to end
(:func:`joined`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError

__all__ = ["TimeSlice", "excluded_rows", "joined", "parse_slice"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class TimeSlice:
    """A slice of time: a window of history to fit, or one excluded by hand.

    Attributes
    ----------
    start, end
        The slice (UTC), both ends in it.
    """

    start: datetime
    end: datetime


def parse_slice(value: str, flag: str = "--exclude") -> TimeSlice:
    """``START/END`` (ISO 8601, UTC when no zone is given) as a :class:`TimeSlice`.

    Parameters
    ----------
    value
        The text.
    flag
        The option it came with, for the message.

    Raises
    ------
    DataFileError
        When it is not two times in order.
    """
    a, _, b = value.partition("/")
    try:
        start, end = _utc(datetime.fromisoformat(a)), _utc(datetime.fromisoformat(b))
    except ValueError:
        start = end = datetime.min.replace(tzinfo=UTC)
    if end <= start:
        raise DataFileError(
            "command line", flag, value, "give START/END, two ISO 8601 times in order"
        )
    return TimeSlice(start, end)


def _utc(when: datetime) -> datetime:
    return when if when.tzinfo is not None else when.replace(tzinfo=UTC)


def excluded_rows(times: pd.Series, excluded: Sequence[TimeSlice]) -> BoolArray:
    """Rows whose time lies in one of the slices (a row without a time in none).

    Parameters
    ----------
    times
        Each row's timestamp (UTC).
    excluded
        The slices.
    """
    out = np.zeros(len(times), dtype=bool)
    for e in excluded:
        inside = (times >= pd.Timestamp(e.start)) & (times <= pd.Timestamp(e.end))
        out |= inside.fillna(False).to_numpy(dtype=bool)
    return out


def joined(frames: Sequence[pd.DataFrame]) -> tuple[pd.DataFrame, BoolArray]:
    """Records end to end (several runs, several windows), a row of nothing between two
    of them so that no segment spans the join; and which rows are those.

    Parameters
    ----------
    frames
        Each with a ``time`` column (UTC) and the same other columns.
    """
    parts: list[pd.DataFrame] = []
    between: list[bool] = []
    for frame in frames:
        if parts:
            parts.append(pd.DataFrame({"time": [pd.NaT]}))
            between.append(True)
        parts.append(frame)
        between += [False] * len(frame)
    out = pd.concat(parts, ignore_index=True)
    out["time"] = pd.to_datetime(out["time"], utc=True)
    return out, np.array(between, dtype=bool)
