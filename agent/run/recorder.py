"""The run's recorder: every plan tag at each scan, with its status, flushed per row.

``data.csv`` in the run directory: a ``time`` column (ISO 8601 UTC, the scan time), then
for each tag its value, ``<tag>.status`` and ``<tag>.source_time`` (the DCS's source
timestamp, ISO 8601 UTC, empty when the server sent none). A bad status leaves the value
empty (NaN) and names the status; a missed scan is written as a row whose statuses are
``Gap`` with the reason, so a gap is visible in the data and not interpolated away.
Each row is flushed and fsynced: a crash loses at most the scan being written.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path

import pandas as pd

from agent.dcs.client import Reading

__all__ = ["Recorder"]


class Recorder:
    """Append rows of readings to a CSV file.

    Parameters
    ----------
    path
        ``data.csv`` (created, with its header, when missing; appended to otherwise).
    tags
        The tags, in column order.
    """

    def __init__(self, path: Path, tags: Sequence[str]) -> None:
        self.path = path
        self.tags = list(tags)
        new = not path.exists()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("a", encoding="utf-8", newline="")
        self.rows = 0
        if new:
            header = ["time"]
            for t in self.tags:
                header += [t, f"{t}.status", f"{t}.source_time"]
            self._write(header)

    def _write(self, row: list[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerow(row)
        self._fh.write(buf.getvalue())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def record(self, when: datetime, readings: Mapping[str, Reading]) -> None:
        """One scan: every tag's value and status (a tag missing from ``readings`` is a gap)."""
        row = [when.isoformat()]
        for t in self.tags:
            r = readings.get(t)
            if r is None:
                row += ["", "Gap: not read", ""]
                continue
            stamp = r.source_time.isoformat() if r.source_time is not None else ""
            value = repr(r.value) if r.good and math.isfinite(r.value) else ""
            row += [value, r.status, stamp]
        self._write(row)
        self.rows += 1

    def gap(self, when: datetime, reason: str) -> None:
        """A scan that could not be read (lost connection, ...)."""
        row = [when.isoformat()]
        for _ in self.tags:
            row += ["", f"Gap: {reason}", ""]
        self._write(row)
        self.rows += 1

    def close(self) -> None:
        """Close the file."""
        self._fh.close()

    @staticmethod
    def read(path: Path) -> pd.DataFrame:
        """The recorded data, ``time`` parsed as UTC timestamps."""
        df = pd.read_csv(path)
        df["time"] = pd.to_datetime(df["time"], utc=True)
        return df
