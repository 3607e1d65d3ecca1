"""A tag's history readings as arrays (:class:`Samples`): source times, values and good
flags, the shape a history read hands the records pipeline in, so that nothing after the
DCS edge spends Python per reading.

The DCS client makes them from OPC UA DataValues in one place
(:func:`agent.dcs.reading.samples_of`); :meth:`Samples.of_readings` makes them from
:class:`~agent.dcs.reading.Reading` objects (a test's fake, a scan's reads).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

__all__ = ["Samples", "as_datetime64"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
TimeArray = npt.NDArray[np.datetime64]

#: The unit of :attr:`Samples.times`: microseconds, a Python datetime's resolution (so a
#: time difference is exactly the one ``timedelta.total_seconds`` gives).
TIME_UNIT = "datetime64[us]"


class ReadingLike(Protocol):
    """The shape of :class:`agent.dcs.reading.Reading` these are made from (records do
    not import the DCS side, which makes its samples with them)."""

    @property
    def value(self) -> float: ...
    @property
    def good(self) -> bool: ...
    @property
    def source_time(self) -> datetime | None: ...


def as_datetime64(t: datetime) -> np.datetime64:
    """A timezone-aware instant as a ``datetime64[us]`` in UTC (naive: taken as UTC)."""
    naive = t.astimezone(UTC).replace(tzinfo=None) if t.tzinfo is not None else t
    return np.datetime64(naive, "us")


def _stamps(times: Sequence[datetime | None]) -> TimeArray:
    """Source timestamps as ``datetime64[us]`` UTC, NaT where ``None`` (pandas converts
    the datetime objects in C)."""
    if not times:
        return np.empty(0, dtype=TIME_UNIT)
    index = pd.DatetimeIndex(pd.to_datetime(np.array(times, dtype=object), utc=True))
    out: TimeArray = index.tz_convert(None).to_numpy(dtype=TIME_UNIT)
    return out


@dataclass(frozen=True, eq=False)
class Samples:
    """A tag's readings as a history read returns them, in time order, as arrays.

    Attributes
    ----------
    times
        Source timestamps, ``datetime64[us]`` UTC, shape ``(n,)``; NaT where the server
        sent none.
    values
        Values, engineering units, shape ``(n,)``; NaN where the status is bad (or good
        but not a finite number).
    good
        Each reading's status was good (and its value a number), shape ``(n,)``.

    Raises
    ------
    ValueError
        When the three arrays differ in length.
    """

    times: TimeArray
    values: FloatArray
    good: BoolArray

    def __post_init__(self) -> None:
        n = {len(self.times), len(self.values), len(self.good)}
        if len(n) != 1:
            raise ValueError(
                f"samples need times, values and good of one length, got "
                f"{len(self.times)}, {len(self.values)}, {len(self.good)}"
            )

    def __len__(self) -> int:
        return len(self.values)

    @classmethod
    def empty(cls) -> Samples:
        """No readings."""
        return cls(np.empty(0, dtype=TIME_UNIT), np.empty(0), np.empty(0, dtype=bool))

    @classmethod
    def of(
        cls, times: Sequence[datetime | None], values: Sequence[float], good: Sequence[bool]
    ) -> Samples:
        """Samples from parallel lists (a bad reading's value is made NaN).

        Parameters
        ----------
        times
            Source timestamps (UTC), ``None`` where none.
        values
            Values, engineering units.
        good
            Each reading's status was good.
        """
        ok = np.asarray(good, dtype=bool)
        v = np.where(ok, np.asarray(values, dtype=float), math.nan) if len(ok) else np.empty(0)
        return cls(_stamps(times), v, ok)

    @classmethod
    def of_readings(cls, readings: Sequence[ReadingLike]) -> Samples:
        """Samples from :class:`~agent.dcs.reading.Reading` objects (in time order)."""
        return cls.of(
            [r.source_time for r in readings],
            [r.value for r in readings],
            [r.good for r in readings],
        )

    @classmethod
    def joined(cls, parts: Sequence[Samples]) -> Samples:
        """The parts one after the other."""
        if not parts:
            return cls.empty()
        return cls(
            np.concatenate([p.times for p in parts]),
            np.concatenate([p.values for p in parts]),
            np.concatenate([p.good for p in parts]),
        )

    def stamped(self) -> BoolArray:
        """Each reading has a source timestamp."""
        out: BoolArray = ~np.isnat(self.times)
        return out

    def seconds_from(self, origin: datetime) -> FloatArray:
        """Each reading's time from ``origin`` (UTC), s; 0 for a reading without a
        timestamp (it lands on the origin's row)."""
        dt = (self.times - as_datetime64(origin)).astype(np.int64) / 1e6
        out: FloatArray = np.where(self.stamped(), dt, 0.0)
        return out

    def before(self, instant: datetime) -> Samples:
        """The readings stamped before ``instant`` (UTC)."""
        keep = self.stamped() & (self.times < as_datetime64(instant))
        return Samples(self.times[keep], self.values[keep], self.good[keep])
