"""Reading a data file to fit: a historian export or a recorded run (CSV or parquet).

The edge between files and the pure numerics of :mod:`agent.identify`: every problem
with the file becomes one :class:`agent.errors.DataFileError` naming the file, the
column and the reason.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError
from agent.identify import FitResult, IdentificationError, fit
from agent.records import FitRows, fit_rows

__all__ = ["MAX_CSV_BYTES", "Records", "fit_records", "read_records", "read_table"]

FloatArray = npt.NDArray[np.float64]

# Largest CSV read, bytes. pandas needs several times a CSV's size in memory while it
# parses it; a 500 MB export ran out of memory after 14 s. Parquet is not capped: typed
# and compressed, the same data is several times smaller and reads without a parser.
MAX_CSV_BYTES = 200 * 1024 * 1024


@dataclass(frozen=True)
class Records:
    """Regularly sampled records of a PV and its MVs.

    Attributes
    ----------
    pv
        PV record, shape ``(N,)``.
    mvs
        ``{column: record}``, in the order asked.
    ts
        Sample interval, s.
    """

    pv: FloatArray
    mvs: dict[str, FloatArray]
    ts: float


def fit_records(records: Records, model: str = "auto", pv: str = "pv") -> FitResult:
    """Fit a data file's records as a run's are fitted (:func:`agent.records.fit_rows`):
    each stretch where every MV is known is a segment, a missing PV is not fitted.

    A file brings no prior deadtime, so when the record has more than one segment (an
    MV missing somewhere), it is fitted twice: the second time without the first 1.5
    fitted deadtimes of each segment, whose PV still answers moves made before it.

    Parameters
    ----------
    records
        From :func:`read_records` (NaN where a cell was missing).
    model
        ``auto`` or one structure for every path.
    pv
        The PV's name, for the result.

    Raises
    ------
    IdentificationError
        As :func:`agent.identify.fit`, or no stretch of known MVs long enough.
    """
    good = np.all(np.isfinite(np.column_stack(list(records.mvs.values()))), axis=1)
    blocked = np.zeros(len(records.pv), dtype=bool)
    rows = fit_rows(good, blocked, 0)
    if not rows.segments:
        raise IdentificationError("no stretch of 20 samples with every MV known")

    def once(fr: FitRows) -> FitResult:
        return fit(
            records.pv,
            records.mvs,
            records.ts,
            model=model,  # type: ignore[arg-type]  # a name; fit validates it
            pv=pv,
            segments=fr.segments,
            ignore=fr.ignore(records.pv),
        )

    result = once(rows)
    if len(rows.segments) > 1:
        theta = max(p.model.deadtime_s for p in result.paths)
        # When the lead-ins leave too little (a long first deadtime), the first pass stands.
        with contextlib.suppress(IdentificationError):
            result = once(fit_rows(good, blocked, math.ceil(1.5 * theta / records.ts) + 1))
    return result


def _is_parquet(path: Path) -> bool:
    return path.suffix.lower() in (".parquet", ".pq")


def _check_csv_size(path: Path) -> None:
    """Refuse a CSV above :data:`MAX_CSV_BYTES` before reading a byte of it."""
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        mb = 1024 * 1024
        raise DataFileError(
            str(path),
            "",
            f"{size / mb:.0f} MB",
            f"above the limit of {MAX_CSV_BYTES / mb:g} MB for a CSV file; "
            "convert it to parquet, or export a shorter time window or fewer columns",
        )


def read_table(path: Path) -> pd.DataFrame:
    """Read a CSV or parquet file (by its suffix).

    A CSV above :data:`MAX_CSV_BYTES` is refused unread.

    Raises
    ------
    DataFileError
        When the file is missing, too large, or cannot be parsed.
    """
    source = str(path)
    if not path.is_file():
        raise DataFileError(source, "", source, "no such file")
    try:
        if _is_parquet(path):
            return pd.read_parquet(path)
        _check_csv_size(path)
        return pd.read_csv(path)
    except (ValueError, OSError, pd.errors.ParserError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataFileError(source, "", path.name, f"cannot read it: {reason}") from None


def _column(df: pd.DataFrame, name: str, source: str) -> FloatArray:
    """A column as numbers: a missing cell (blank, ``n/a``, ``NaN``) is a gap (NaN), a
    cell of other text is refused (a wrong column, or an export's error text)."""
    if name not in df.columns:
        shown = ", ".join(map(str, list(df.columns)[:12]))
        raise DataFileError(source, "column", name, f"no such column (columns: {shown})")
    values = pd.to_numeric(df[name], errors="coerce")
    text = values.isna() & df[name].notna()
    bad = int(text.sum())
    if bad:
        first = int(np.nonzero(text.to_numpy())[0][0])
        raise DataFileError(source, name, df[name].iloc[first], f"{bad} value(s) not numeric")
    out: FloatArray = values.to_numpy(dtype=float)
    return out


def _interval(df: pd.DataFrame, time_col: str, source: str) -> float:
    if time_col not in df.columns:
        shown = ", ".join(map(str, list(df.columns)[:12]))
        raise DataFileError(source, "--time-col", time_col, f"no such column (columns: {shown})")
    raw = df[time_col]
    if pd.api.types.is_numeric_dtype(raw):
        seconds = raw.to_numpy(dtype=float)
    else:
        stamps = pd.to_datetime(raw, utc=True, errors="coerce")
        if stamps.isna().any():
            first = int(np.nonzero(stamps.isna().to_numpy())[0][0])
            raise DataFileError(source, time_col, raw.iloc[first], "not a timestamp")
        seconds = (stamps - stamps.iloc[0]).dt.total_seconds().to_numpy(dtype=float)
    steps = np.diff(seconds)
    if steps.size == 0 or np.any(steps <= 0):
        raise DataFileError(source, time_col, "", "times must increase from row to row")
    ts = float(np.median(steps))
    worst = float(np.max(np.abs(steps - ts)))
    if worst > 0.01 * ts:
        raise DataFileError(
            source, time_col, f"{worst + ts:g} s", f"irregular sampling (median {ts:g} s): resample"
        )
    return ts


def read_records(
    path: Path, pv: str, mvs: Sequence[str], time_col: str | None, ts: float | None
) -> Records:
    """The PV and MV records and the sample interval from a data file.

    Parameters
    ----------
    path
        CSV or parquet file.
    pv, mvs
        Column names.
    time_col
        Column of timestamps (ISO 8601) or seconds; its spacing gives the interval.
    ts
        Sample interval, s, when there is no time column.

    Raises
    ------
    DataFileError
        No rows, unknown columns, non-numeric values, irregular or missing times.
    """
    source = str(path)
    df = read_table(path)
    if df.empty:
        shown = ", ".join(map(str, list(df.columns)[:12]))
        raise DataFileError(
            source, "rows", 0, f"the file has no rows of data (only the columns {shown})"
        )
    if time_col is not None:
        interval = _interval(df, time_col, source)
    elif ts is not None and ts > 0:
        interval = ts
    else:
        raise DataFileError(source, "--time-col", None, "give a time column or --ts SECONDS")
    return Records(
        pv=_column(df, pv, source),
        mvs={m: _column(df, m, source) for m in mvs},
        ts=interval,
    )
