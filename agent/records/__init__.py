"""The records pipeline: readings, history and data files → what the checks and the fit take.

One module turns what the plant gave into records, so the gate, a run's fit and
``stepagent fit`` agree on what a value at an instant is:

- :func:`series` — readings as they came (history, scans): times from an origin, values
  (NaN where the status is bad), the good flags. The gate's checks take these: the
  compression test reads the spacing of the stored points itself.
- :class:`Samples` — a tag's history readings as arrays (source times, values, good
  flags), as the DCS client's history read hands them over: nothing after it spends
  Python per reading.
- :class:`Grid` — readings put on a regular grid at the scan, chunk by chunk (history
  of days is read a window at a time; memory is the grid's): row ``k`` holds the value
  in force at ``start + k·ts`` — of the readings within half a scan of that instant the
  nearest (a stored point rounds to its nearest instant and holds), NaN where that
  reading is bad or older than the longest hold allowed (a gap in the archive is never
  bridged).
- :class:`HeldMeans` — a stepped signal (an OP) as the plant saw it between scans: its
  mean over each ``[t_k, t_k+ts)``, from a history that stores it faster than the scan;
  a record holds it in the tag's :func:`held_column` beside the reading at ``t_k``.
- :func:`good_segments` — the stretches of rows where every column a fit needs is good,
  and :func:`unused_slices` — the rest, each with why it was not used; time slices an
  engineer excludes by hand (:func:`parse_slice`, :func:`excluded_rows`).
"""

from agent.records.held import HeldMeans, held_column
from agent.records.readings import Grid, Series, series
from agent.records.samples import Samples
from agent.records.segments import (
    MAX_SEGMENTS,
    STEADY_CHANCE,
    FitRows,
    Unused,
    fit_rows,
    frozen_rows,
    good_segments,
    unused_slices,
)
from agent.records.slices import TimeSlice, excluded_rows, joined, parse_slice

__all__ = [
    "MAX_SEGMENTS",
    "STEADY_CHANCE",
    "FitRows",
    "Grid",
    "HeldMeans",
    "Samples",
    "Series",
    "TimeSlice",
    "Unused",
    "excluded_rows",
    "fit_rows",
    "frozen_rows",
    "good_segments",
    "held_column",
    "joined",
    "parse_slice",
    "series",
    "unused_slices",
]
