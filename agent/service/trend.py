"""A run's trend for the page: its recorded series from ``data.csv``, downsampled to the
screen (:func:`agent.records.downsample.min_max_columns`: no move and no one-scan spike
lost), each series with its role, engineering units and limits, the moves from the
journal, and the phases (baseline, test, the return and the settle after it).

Times are plant time: the recorder stamps each row with the plant's clock (UTC), the
journal its writes the same way. Every instant goes out as ISO 8601 with its offset and
as seconds from the first row recorded (the baseline's start), with the zone said.

Reading is blocking work for a worker thread (:class:`TrendReader`): a run's files
opened by the route (without following a symlink), ``data.csv`` parsed a chunk at a time
to its last full line (a live run's recorder may be writing the next), never one above
:data:`~agent.records.datafile.MAX_CSV_BYTES`.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import math
import os
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
import pandas as pd

from agent.errors import DataFileError
from agent.plan import Plan, parse_plan
from agent.records.datafile import MAX_CSV_BYTES
from agent.records.downsample import Downsampled, min_max_columns
from agent.run.record.events import (
    IntentEvent,
    StateEvent,
    UnconfirmedEvent,
    UnreadableRecordError,
    WrittenEvent,
    parse_event,
)
from agent.run.record.runstate import RunState
from agent.service.workers import Workers

__all__ = [
    "CHUNK_ROWS",
    "TREND_ZONE",
    "TrendFiles",
    "TrendReader",
    "TrendSeries",
    "empty_trend",
    "read_trend",
    "trend_series",
]

#: The zone the plant's clock (and so every time of a trend) is kept in.
TREND_ZONE = "UTC"
#: Rows of data.csv parsed at a time (a chunk's times are parsed holding the interpreter:
#: 5000 take a few milliseconds).
CHUNK_ROWS = 5_000


@dataclass(frozen=True)
class TrendSeries:
    """One series drawn, and the chart it is drawn on.

    Attributes
    ----------
    tag
        Its logical tag (a ``data.csv`` column).
    role
        ``MV`` (an open-loop test's OP), ``SP`` and ``PV`` (a closed-loop test's loop,
        drawn together), ``OP`` (what a closed loop's controller did), ``CV``, ``DV``.
    chart
        The chart's key: series with the same key are drawn on one chart.
    low, high
        Hard limits (an MV's approved range, a CV's abort limits), or ``None``.
    soft_low, soft_high
        A CV's soft limits, or ``None``.
    """

    tag: str
    role: str
    chart: str
    low: float | None = None
    high: float | None = None
    soft_low: float | None = None
    soft_high: float | None = None


@dataclass(frozen=True)
class TrendFiles:
    """A run's files as the route opened them (each ``None`` when absent): read and
    closed by :func:`read_trend`."""

    data: int | None
    journal: int | None
    plan: int | None
    tags: int | None

    def close(self) -> None:
        """Close the files (once read, or a request refused before its read)."""
        for fd in (self.data, self.journal, self.plan, self.tags):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)


def trend_series(plan: Plan) -> list[TrendSeries]:
    """The series of a run of ``plan``, in the order drawn: each MV (a closed-loop MV's SP
    with its loop's PV on one chart, then the loop's OP), the other CVs, the DVs."""
    cvs = {c.tag: c for c in plan.cvs}
    out: list[TrendSeries] = []
    seen: set[str] = set()

    def add(s: TrendSeries) -> None:
        if s.tag not in seen:
            seen.add(s.tag)
            out.append(s)

    for mv in plan.mvs:
        if mv.write == "OP":
            add(TrendSeries(mv.node, "MV", mv.node, mv.low, mv.high))
            continue
        add(TrendSeries(mv.node, "SP", mv.tag, mv.low, mv.high))
        pv = f"{mv.tag}.PV"
        cv = cvs.get(pv)
        if cv is None:
            add(TrendSeries(pv, "PV", mv.tag))
        else:
            add(TrendSeries(pv, "PV", mv.tag, cv.low, cv.high, cv.soft_low, cv.soft_high))
        add(TrendSeries(f"{mv.tag}.OP", "OP", f"{mv.tag}.OP"))
    for c in plan.cvs:
        add(TrendSeries(c.tag, "CV", c.tag, c.low, c.high, c.soft_low, c.soft_high))
    for d in plan.dvs:
        add(TrendSeries(d, "DV", d))
    return out


def _read_fd(fd: int | None, limit: int) -> bytes:
    """The bytes of ``fd`` up to ``limit`` and one more (left open); empty for ``None``."""
    if fd is None:
        return b""
    chunks: list[bytes] = []
    got = 0
    while got <= limit and (chunk := os.read(fd, min(1 << 20, limit + 1 - got))):
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _full_lines(raw: bytes) -> bytes:
    """``raw`` to its last newline: a line being written is not read half."""
    cut = raw.rfind(b"\n")
    return raw[: cut + 1] if cut >= 0 else b""


@dataclass(frozen=True)
class _Table:
    """``data.csv`` as read: each row's plant time, phase, and the series' values."""

    times: pd.DatetimeIndex
    phases: list[str]
    values: dict[str, np.ndarray[Any, np.dtype[np.float64]]]


class _Upto(io.RawIOBase):
    """The bytes of ``fd`` from its start up to ``end`` (a file read to a line's end)."""

    def __init__(self, fd: int, end: int) -> None:
        self._fd, self._at, self._end = fd, 0, end

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        n = min(len(buffer), self._end - self._at)
        if n <= 0:
            return 0
        got = os.pread(self._fd, n, self._at)
        buffer[: len(got)] = got
        self._at += len(got)
        return len(got)


def _line_end(fd: int, size: int) -> int:
    """Where the last full line of ``fd`` ends (0: none): the recorder may be writing
    the next."""
    at = size
    while at > 0:
        start = max(0, at - 65536)
        cut = os.pread(fd, at - start, start).rfind(b"\n")
        if cut >= 0:
            return start + cut + 1
        at = start
    return 0


def _no_rows(tags: list[str]) -> _Table:
    return _Table(pd.DatetimeIndex([], tz="UTC"), [], {t: np.empty(0) for t in tags})


def _table(fd: int | None, tags: list[str]) -> _Table:
    """The rows of ``data.csv`` (their time, phase and the ``tags`` it has), parsed
    :data:`CHUNK_ROWS` at a time with the numbers as numbers (no text object a cell:
    the parser lets go of the interpreter between chunks and while it tokenizes).

    Raises
    ------
    DataFileError
        A file above the size limit, or one that cannot be parsed.
    """
    if fd is None:
        return _no_rows(tags)
    size = os.fstat(fd).st_size
    if size > MAX_CSV_BYTES:
        mb = 1024 * 1024
        raise DataFileError(
            "data.csv",
            "",
            f"{size / mb:.0f} MB",
            f"above the {MAX_CSV_BYTES / mb:g} MB a trend reads",
        )
    end = _line_end(fd, size)
    header = os.pread(fd, min(end, 65536), 0).split(b"\n", 1)[0].decode("utf-8", "replace")
    columns = header.strip().split(",")
    if end == 0 or columns[0] != "time":
        return _no_rows(tags)
    have = [t for t in tags if t in columns]
    phased = "phase" in columns
    wanted = ["time"] + (["phase"] if phased else []) + have
    types: dict[str, Any] = {"time": str, "phase": str, **dict.fromkeys(have, np.float64)}
    times: list[pd.DatetimeIndex] = []
    phases: list[str] = []
    parts: dict[str, list[np.ndarray[Any, np.dtype[np.float64]]]] = {t: [] for t in have}
    try:
        with pd.read_csv(
            io.BufferedReader(_Upto(fd, end)), usecols=wanted, dtype=types, chunksize=CHUNK_ROWS
        ) as chunks:
            for df in chunks:
                times.append(
                    pd.DatetimeIndex(pd.to_datetime(df["time"], utc=True, format="ISO8601"))
                )
                phases += list(df["phase"].fillna("")) if phased else ["test"] * len(df)
                for t in have:
                    parts[t].append(df[t].to_numpy(dtype=np.float64))
    except (ValueError, pd.errors.ParserError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataFileError("data.csv", "", "", f"cannot read it: {reason}") from None
    if not times:
        return _no_rows(tags)
    index = pd.DatetimeIndex(np.concatenate([t.as_unit("ns").asi8 for t in times]), tz="UTC")
    values = {
        t: np.concatenate(parts[t]) if t in have else np.full(len(index), np.nan) for t in tags
    }
    return _Table(index, phases, values)


def _phases(table: _Table, t_s: np.ndarray[Any, np.dtype[np.float64]]) -> list[dict[str, Any]]:
    """The stretches of one phase each, in order: ``{phase, from_s, to_s, from, to}``."""
    if not table.phases:
        return []
    names = np.asarray(table.phases, dtype=object)
    starts = [0, *(np.nonzero(names[1:] != names[:-1])[0] + 1).tolist()]
    ends = [*(k - 1 for k in starts[1:]), len(names) - 1]
    return [
        {
            "phase": str(names[a]),
            "from_s": float(t_s[a]),
            "to_s": float(t_s[b]),
            "from": table.times[a].isoformat(),
            "to": table.times[b].isoformat(),
        }
        for a, b in zip(starts, ends, strict=True)
    ]


@dataclass(frozen=True)
class _Journal:
    """What a trend shows of the journal: the MV writes, and the return's stretch."""

    moves: list[dict[str, Any]]
    returned: dict[str, Any] | None


def _span(t0: datetime, t1: datetime, start: datetime | None) -> dict[str, Any]:
    def s(t: datetime) -> float | None:
        return (t - start).total_seconds() if start is not None else None

    return {"from": t0.isoformat(), "from_s": s(t0), "to": t1.isoformat(), "to_s": s(t1)}


def _journal(raw: bytes, start: datetime | None) -> _Journal:
    """Each MV write of the journal (confirmed, or its outcome unknown), in order —
    ``{node, value, time, t_s, returning, confirmed}``, ``t_s`` from ``start`` — and the
    return: from the run's entering RETURNING (or its first write back) to its last
    write back (``None`` when there was none)."""
    moves: list[dict[str, Any]] = []
    returning: dict[str, bool] = {}
    began: datetime | None = None
    last: datetime | None = None
    for line in _full_lines(raw).split(b"\n"):
        if not line.strip():
            continue
        try:
            event = parse_event(json.loads(line.decode("utf-8")))
        except (UnicodeDecodeError, json.JSONDecodeError, UnreadableRecordError):
            continue  # a torn or unknown record: the journal's reader warns of it
        if isinstance(event, StateEvent) and event.state is RunState.RETURNING:
            began = began or event.t
        elif isinstance(event, IntentEvent):
            returning[event.node] = event.returning
        elif isinstance(event, WrittenEvent | UnconfirmedEvent):
            back = returning.get(event.node, False)
            if back:
                began, last = began or event.t, event.t
            span = _span(event.t, event.t, start)
            moves.append(
                {
                    "node": event.node,
                    "value": _finite(event.value),
                    "time": span["from"],
                    "t_s": span["from_s"],
                    "returning": back,
                    "confirmed": isinstance(event, WrittenEvent),
                }
            )
    returned = _span(began, last or began, start) if began is not None else None
    return _Journal(moves, returned)


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _points(d: Downsampled, tags: list[str]) -> dict[str, list[float | None]]:
    return {t: [_finite(float(v)) for v in d.values[t]] for t in tags}


def _units(raw: bytes) -> dict[str, Any]:
    try:
        meta = json.loads(raw.decode("utf-8")) if raw else {}
    except (UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _series_dicts(series: list[TrendSeries], meta: dict[str, Any]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for s in series:
        m = meta.get(s.tag)
        units = m.get("units") if isinstance(m, dict) else None
        out.append({**s.__dict__, "units": units if isinstance(units, str) else None})
    return out


def empty_trend() -> dict[str, Any]:
    """The trend of a run that has recorded nothing yet (no directory, no rows)."""
    return {
        "zone": TREND_ZONE,
        "clock": "plant",
        "start": None,
        "end": None,
        "rows": 0,
        "columns": 0,
        "t_s": [],
        "series": [],
        "phases": [],
        "moves": [],
        "return": None,
        "settle": None,
        "end_s": None,
    }


def read_trend(files: TrendFiles, width: int) -> dict[str, Any]:
    """A run's trend, from its files (each closed here).

    Parameters
    ----------
    files
        The run's ``data.csv``, ``journal.jsonl``, ``plan.json`` and ``tags.json``.
    width
        Pixel columns of the screen, 1 .. :data:`~agent.records.downsample.MAX_WIDTH`.

    Returns
    -------
    dict
        ``zone``, ``clock`` (``plant``), ``start`` and ``end`` (the first and last rows'
        plant times, ISO 8601), ``rows`` read, ``columns`` drawn, ``t_s`` (each point's
        seconds from ``start``), ``series`` (tag, role, chart, units, limits, and their
        points' ``values``, ``null`` in a gap), ``phases``, ``moves``, ``return`` and
        ``settle`` (the return's and the settle's stretches, or ``null``).

    Raises
    ------
    DataFileError
        No readable plan, or a ``data.csv`` that cannot be read.
    """
    try:
        raws = {
            "plan": _read_fd(files.plan, MAX_CSV_BYTES),
            "tags": _read_fd(files.tags, MAX_CSV_BYTES),
            "journal": _read_fd(files.journal, MAX_CSV_BYTES),
        }
        try:
            plan = parse_plan(json.loads(raws["plan"].decode("utf-8")), "plan.json")
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise DataFileError("plan.json", "", "", "the run has no readable plan") from None
        series = trend_series(plan)
        tags = [s.tag for s in series]
        table = _table(files.data, tags)
    finally:
        files.close()
    start = table.times[0].to_pydatetime() if len(table.times) else None
    t_s = (
        (table.times - table.times[0]).total_seconds().to_numpy(dtype=float)
        if start is not None
        else np.empty(0)
    )
    down = min_max_columns(t_s, table.values, width)
    phases = _phases(table, t_s)
    journal = _journal(raws["journal"], start)
    settle = [p for p in phases if p["phase"] == "after"]
    return {
        "zone": TREND_ZONE,
        "clock": "plant",
        "start": start.isoformat() if start is not None else None,
        "end": table.times[-1].isoformat() if start is not None else None,
        "rows": down.rows,
        "columns": down.columns,
        "width": width,
        "t_s": [round(float(t), 3) for t in down.t_s],
        "series": [
            {**s, "values": v}
            for s, v in zip(
                _series_dicts(series, _units(raws["tags"])),
                _points(down, tags).values(),
                strict=True,
            )
        ],
        "phases": phases,
        "moves": journal.moves,
        "return": journal.returned,
        "settle": settle[0] if settle else None,
        "scan_s": plan.scan_s,
        "end_s": float(t_s[-1]) if start is not None else None,
    }


class TrendReader:
    """Reads trends in a worker thread of their own: a big ``data.csv`` never holds the
    event loop or the default pool's threads (the token checks every request makes); once
    :data:`WAITING` reads are under way it is :attr:`busy` (the route refuses more at
    once rather than queue them).

    The thread keeps the normal priority: it holds the interpreter's lock between the
    parser's chunks, and at ``nice`` 19 on a loaded machine it was descheduled holding it
    (the event loop, STOP's, waited 0.2 s behind a 100 MB file, against 10 ms at the
    normal priority; ``bench/trend_bench.py``).

    Parameters
    ----------
    workers
        Threads reading.
    """

    #: Trend reads waiting or running at which the reader is busy.
    WAITING = 8

    def __init__(self, workers: int = 1) -> None:
        self._workers = Workers(workers, "trend")
        self._open = 0

    @property
    def busy(self) -> bool:
        """:data:`WAITING` reads are under way."""
        return self._open >= self.WAITING

    async def read(self, files: TrendFiles, width: int) -> dict[str, Any]:
        """:func:`read_trend` in the reader's thread (``files`` closed by it).

        Raises
        ------
        DataFileError
            As :func:`read_trend`.
        """
        self._open += 1
        future = self._workers.submit(lambda: read_trend(files, width))
        try:
            return await asyncio.wrap_future(future)
        except asyncio.CancelledError:
            if future.cancelled():  # never started: its files are still open
                files.close()
            raise
        finally:
            self._open -= 1

    def close(self) -> None:
        """Waiting reads cancelled, the threads ended after what they read."""
        self._workers.shutdown()
