"""Models from the historian: a plan's tags read over any window of the plant's past.

An engineer with months of plant data (or a test interrupted and resumed) fits it here
as a run is fitted: each of the plan's recorded tags is read as raw history, a window at
a time and always with both time bounds, put on the scan grid
(:class:`agent.records.Grid`: memory is the grid's, however long the window), and the
rows where a loop the plan depends on was in another mode, or that the engineer
excluded, are not fitted. History the historian compressed is refused (a compressed
archive's straight lines between stored points are not the plant's response), or with
``allow_compressed`` fitted with a warning in every model.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.checks.compression import compression_from_data, compression_from_properties
from agent.checks.result import Status
from agent.dcs.client import DcsClient
from agent.errors import DataFileError
from agent.identify import FitWarning
from agent.identify.models import ModelType
from agent.logs import get_logger
from agent.plan import Plan
from agent.records import Grid, HeldMeans, TimeSlice, excluded_rows, held_column, joined
from agent.run.fits.fitting import fit_plan, write_fit
from agent.run.record.conditions import RunConditions, read_tuning

__all__ = [
    "HISTORY_CHUNK_ROWS",
    "History",
    "HistoryRecords",
    "Progress",
    "RecordedHistory",
    "ServedHistory",
    "TagFacts",
    "fit_history",
    "fit_records",
    "mode_rows",
    "read_history",
]

_log = get_logger(__name__)

#: Scans of one tag per history read: 50,000 readings (about 10 MB as asyncua holds
#: them) whatever the window's length.
HISTORY_CHUNK_ROWS = 50_000

BoolArray = npt.NDArray[np.bool_]
Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class HistoryRecords:
    """A plan's tags on the scan grid over a window, with what the history said of them.

    Attributes
    ----------
    frame
        ``time`` and one column per recorded tag (its reading at each scan's instant),
        NaN where no good value; and each OP's mean over each scan, and each DV's whose
        history holds at least two points a scan (:func:`~agent.records.held_column`:
        what the plant saw of it between scans, the input a fit takes), where its history
        is not compressed.
    compressed
        ``{tag: why}`` of the tags whose history is compressed.
    meta
        ``{tag: {"units", "eu_range"}}``, as a run's ``tags.json``.
    as_compressed
        ``{tag: record}`` of the compressed tags read as their archive is meant to be
        (:meth:`agent.records.Grid.reconstructed`: lines between the points kept for a
        PV, steps for an OP, SP or mode).
    """

    frame: pd.DataFrame
    compressed: dict[str, str]
    meta: dict[str, Any]
    as_compressed: dict[str, npt.NDArray[np.float64]]


class TagFacts:
    """What the server says of each tag apart from its history — whether its properties
    say it is compressed, its units and EU range — read once per tag and remembered, for
    a reader that reads the same tags many times (a discovery: every chunk of the window,
    then every pair's episodes).

    Parameters
    ----------
    dcs
        A connected client.
    """

    def __init__(self, dcs: DcsClient) -> None:
        self._dcs = dcs
        self._compressed: dict[str, str | None] = {}
        self._meta: dict[str, dict[str, Any]] = {}

    async def compressed(self, tag: str) -> str | None:
        """Why the server's properties say ``tag``'s history is compressed now, or
        ``None`` (the stored points' spacing is judged chunk by chunk as they are read)."""
        if tag not in self._compressed:
            info = await self._dcs.compression(tag)
            why = None
            if info.compressing is not None:
                now = compression_from_properties(tag, info.compressing, info.comp_dev or 0.0)
                why = now.message if now.status is Status.FAIL else None
            self._compressed[tag] = why
        return self._compressed[tag]

    async def meta(self, tag: str) -> dict[str, Any]:
        """``{"units", "eu_range"}`` of ``tag``, as a run's ``tags.json`` has them."""
        if tag not in self._meta:
            info = await self._dcs.meta(tag)
            self._meta[tag] = {
                "units": info.units,
                "eu_range": list(info.eu_range) if info.eu_range else None,
            }
        return dict(self._meta[tag])


async def read_history(
    plan: Plan,
    dcs: DcsClient,
    start: datetime,
    end: datetime,
    *,
    max_hold_s: float | None = None,
    progress: Progress | None = None,
    facts: TagFacts | None = None,
) -> HistoryRecords:
    """Read the plan's recorded tags over ``[start, end]`` and put them on the scan grid.

    Parameters
    ----------
    plan
        Its tags, scan and loops.
    dcs
        A connected client.
    start, end
        The window (UTC).
    max_hold_s
        Longest a stored value holds without a newer one, s; default three scans (a
        historian that stores every scan misses none; raise it for one that stores on
        change).
    progress
        Called with the fraction read and the tag being read.
    facts
        The tags' compression settings and metadata, as read before (default: read
        here, once per tag).

    Raises
    ------
    DataFileError
        When the window is empty or too long for memory, or a tag has no history.
    """
    if end <= start:
        raise DataFileError("history", "--end", end.isoformat(), "must be after --start")
    ts = plan.scan_s
    rows = math.floor((end - start).total_seconds() / ts) + 1
    tags = plan.recorded_tags()
    if rows * len(tags) > 400_000_000:  # 3.2 GB of float64
        raise DataFileError(
            "history", "--start/--end", f"{rows} scans × {len(tags)} tags", "too long a window"
        )
    hold = max_hold_s if max_hold_s is not None else 3.0 * ts
    grid = Grid(start, ts, rows, hold)
    # Each input as the plant saw it between scans: every OP, and each DV whose points
    # come at least twice a scan (one stored once a scan is sampled, not held: the fit
    # places its changes mid-scan, agent/run/fits/sampled.py).
    held = HeldMeans(start, ts, rows, hold)
    dvs = set(plan.dvs)
    sparse: set[str] = set()
    chunk_s = HISTORY_CHUNK_ROWS * ts
    chunks = math.ceil((end - start).total_seconds() / chunk_s) or 1
    compressed: dict[str, str] = {}
    stepped: list[str] = []  # mode nodes stored on change: exact as steps
    loops = plan.loop_map()
    mode_nodes = {n for t in tags for n in loops.loop(t.rsplit(".", 1)[0]).mode_nodes}
    meta: dict[str, Any] = {}
    facts = facts or TagFacts(dcs)
    done = 0
    for tag in tags:
        points = 0
        spaced: str | None = None  # the first chunk whose stored points are far apart
        async for samples in dcs.history_chunks(tag, start, end, chunk_s):
            grid.add(tag, samples)
            if tag.endswith(".OP") or tag in dvs:
                held.add(tag, samples)
            times = samples.seconds_from(start)[samples.stamped()]
            points += len(times)
            if spaced is None and len(times) > 1:
                data = compression_from_data(tag, np.asarray(times), ts)
                spaced = data.message if data.status is Status.FAIL else None
            done += 1
            if progress is not None:
                progress(done / (chunks * len(tags)), tag)
        if not points:
            raise DataFileError("history", tag, None, "the server holds no history in the window")
        if tag in dvs and points < 2 * rows:
            sparse.add(tag)
        why = await facts.compressed(tag) or spaced
        if why is not None and tag in mode_nodes:
            stepped.append(tag)  # a mode is a step signal: its stored changes are all of it
        elif why is not None:
            compressed[tag] = why
        meta[tag] = await facts.meta(tag)
    frame = pd.DataFrame(
        {
            "time": pd.date_range(start, periods=rows, freq=pd.Timedelta(seconds=ts)),
            **grid.columns,
            **{
                held_column(t): c
                for t, c in held.columns.items()
                if t not in compressed and t not in sparse
            },
        }
    )
    for tag in stepped:
        frame[tag] = grid.reconstructed(tag, interpolate=False)
    as_compressed = {t: grid.reconstructed(t, t.endswith(".PV")) for t in compressed}
    return HistoryRecords(frame, compressed, meta, as_compressed)


def mode_rows(plan: Plan, frame: pd.DataFrame) -> dict[str, BoolArray]:
    """``{"TAG not in MODE": rows}`` for each loop the plan depends on, from its mode
    history (a row whose mode is not known good counts as not in it)."""
    loops = plan.loop_map()
    out: dict[str, BoolArray] = {}
    for tag, want in plan.wanted_modes().items():
        wrong = np.zeros(len(frame), dtype=bool)
        for node in loops.loop(tag).mode_nodes:
            if node not in frame:
                continue
            # One name per distinct value (a mode takes a few), not one per row.
            values, row_of = np.unique(frame[node].to_numpy(dtype=float), return_inverse=True)
            named = np.array([loops.coding.name(v) != want for v in values], dtype=bool)
            wrong |= named[row_of.reshape(-1)]
        if wrong.any():
            out[f"{tag} not in {want}"] = wrong
    return out


async def _held_now(plan: Plan, dcs: DcsClient) -> RunConditions:
    """What the models hold for: the tuning as it reads now (its history is not read)."""
    now = await read_tuning(plan, dcs, datetime.now(UTC))
    return RunConditions(now, None, "at the fit, not over the window")


def _history_run(windows: Sequence[TimeSlice], excluded: Sequence[TimeSlice]) -> dict[str, Any]:
    """What ``models.json`` says of the history a fit is of: its windows and exclusions."""
    spans = [{"start": w.start.isoformat(), "end": w.end.isoformat()} for w in windows]
    return {
        "id": "history " + ", ".join(f"{w['start']} .. {w['end']}" for w in spans),
        "state": None,
        "source": "history",
        "windows": spans,
        "excluded": [{"start": e.start.isoformat(), "end": e.end.isoformat()} for e in excluded],
    }


async def fit_history(
    plan: Plan,
    dcs: DcsClient,
    windows: Sequence[TimeSlice],
    out: Path,
    *,
    model: ModelType | str = "auto",
    excluded: Sequence[TimeSlice] = (),
    allow_compressed: bool = False,
    max_hold_s: float | None = None,
    progress: Progress | None = None,
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
    facts: TagFacts | None = None,
) -> dict[str, Any]:
    """Fit a plan's models from the historian over one or more windows and write the
    files a run's fit writes into ``out``.

    Several windows (a test interrupted and resumed, tests on different days) are one
    fit: each window's good stretches are segments of it, a row of nothing between two
    windows.

    Parameters
    ----------
    plan
        The plan (its tags, modes and scan; it is not run).
    dcs
        A connected client.
    windows
        The windows (UTC), in the order their records are joined.
    out
        Directory for ``models.json``, ``step_responses.csv``, ``report.png``,
        ``summary.txt`` (created).
    model
        ``auto`` or one structure for every path.
    excluded
        Time slices not to fit.
    allow_compressed
        Fit history the historian compressed (each model then says so) instead of
        refusing it.
    max_hold_s, progress
        As for :func:`read_history` (the progress is per window).
    pvs, mvs
        Only these outputs and inputs (empty: all the plan's).
    facts
        The tags' compression settings and metadata, as read before (default: read
        here, once per tag for all the windows).

    Returns
    -------
    dict
        The ``models.json`` document.

    Raises
    ------
    DataFileError
        No window, compressed history (without ``allow_compressed``), no MV moved in
        the windows, no good stretch to fit.
    """
    if not windows:
        raise DataFileError("history", "--start/--end", None, "give a window to fit")
    facts = facts or TagFacts(dcs)
    parts = [
        await read_history(
            plan, dcs, w.start, w.end, max_hold_s=max_hold_s, progress=progress, facts=facts
        )
        for w in windows
    ]
    held = await _held_now(plan, dcs)
    # The fit is numerics for seconds or minutes: off the event loop, so the session's
    # keep-alive goes on.
    return await asyncio.to_thread(
        fit_records,
        plan,
        parts,
        windows,
        out,
        held=held,
        model=model,
        excluded=excluded,
        allow_compressed=allow_compressed,
        pvs=pvs,
        mvs=mvs,
    )


def fit_records(
    plan: Plan,
    parts: Sequence[HistoryRecords],
    windows: Sequence[TimeSlice],
    out: Path,
    *,
    held: RunConditions,
    model: ModelType | str = "auto",
    excluded: Sequence[TimeSlice] = (),
    allow_compressed: bool = False,
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
) -> dict[str, Any]:
    """:func:`fit_history` of windows already read (``parts``, one per window, as
    :func:`read_history` returns them), with the tuning ``held`` read for them."""
    compressed = {tag: why for p in parts for tag, why in p.compressed.items()}
    if compressed and not allow_compressed:
        tag, why = next(iter(compressed.items()))
        raise DataFileError("history", tag, None, f"{why} (fit it anyway with --allow-compressed)")
    for p in parts:
        for tag, record in p.as_compressed.items():
            p.frame[tag] = record
    frame, between = joined([p.frame for p in parts])
    meta = {tag: m for p in parts for tag, m in p.meta.items()}
    unusable = {"excluded by hand": excluded_rows(frame["time"], excluded)}
    if len(parts) > 1:
        unusable["between two windows"] = between
    unusable |= mode_rows(plan, frame)
    run = _history_run(windows, excluded)
    warnings = {
        tag: FitWarning(
            "compressed-history",
            f"{why} — fitted from it all the same (--allow-compressed), read as straight "
            "lines between the points the archive kept",
        )
        for tag, why in compressed.items()
    }
    first, last = windows[0], windows[-1]
    title = (
        f"{plan.name} — history {first.start:%Y-%m-%d %H:%M} .. {last.end:%Y-%m-%d %H:%M} UTC"
        + (f", {len(windows)} windows" if len(windows) > 1 else "")
    )

    fitted = fit_plan(
        plan,
        frame,
        meta,
        model,
        source="history",
        run=run,
        unusable=unusable,
        tag_warnings=warnings,
        pvs=pvs,
        mvs=mvs,
        held=held,
        dvs_alone=True,  # the feed stepping while the OPs stood still: its model
    )
    out.mkdir(parents=True, exist_ok=True)
    write_fit(out, plan, fitted, title)
    _log.info("fitted from history", plan=plan.name, out=str(out), rows=len(frame))
    return fitted.doc


class History(Protocol):
    """Where a discovery reads a plan's history: a chunk of it on the scan grid, and a
    fit over windows of it."""

    async def read(self, start: datetime, end: datetime) -> HistoryRecords: ...

    async def fit(
        self, windows: Sequence[TimeSlice], out: Path, *, pvs: Sequence[str], mvs: Sequence[str]
    ) -> dict[str, Any]: ...


@dataclass(frozen=True)
class ServedHistory:
    """A plan's history as the DCS's server holds it (OPC UA Historical Access):
    :func:`read_history` and :func:`fit_history`, each tag's settings and units read once
    for all the reads and fits (``facts``)."""

    plan: Plan
    dcs: DcsClient
    facts: TagFacts

    async def read(self, start: datetime, end: datetime) -> HistoryRecords:
        """The plan's tags over ``[start, end]`` on the scan grid."""
        return await read_history(self.plan, self.dcs, start, end, facts=self.facts)

    async def fit(
        self, windows: Sequence[TimeSlice], out: Path, *, pvs: Sequence[str], mvs: Sequence[str]
    ) -> dict[str, Any]:
        """The plan's pairs fitted over ``windows`` into ``out``."""
        return await fit_history(
            self.plan, self.dcs, windows, out, pvs=pvs, mvs=mvs, facts=self.facts
        )


@dataclass(frozen=True)
class RecordedHistory:
    """A plan's tags already on its scan grid (a frame recorded straight off a simulated
    plant, or read from a file: ``time`` and one column per tag), read and fitted as the
    served history is, with no tuning read for it."""

    plan: Plan
    frame: pd.DataFrame
    meta: dict[str, Any]

    async def read(self, start: datetime, end: datetime) -> HistoryRecords:
        """The frame's rows over ``[start, end]``."""
        times = self.frame["time"]
        rows = self.frame[(times >= start) & (times <= end)].reset_index(drop=True)
        return HistoryRecords(rows, {}, self.meta, {})

    async def fit(
        self, windows: Sequence[TimeSlice], out: Path, *, pvs: Sequence[str], mvs: Sequence[str]
    ) -> dict[str, Any]:
        """The plan's pairs fitted over ``windows`` into ``out``."""
        parts = [await self.read(w.start, w.end) for w in windows]
        held = RunConditions(None, None, "not read (history recorded before)")
        return await asyncio.to_thread(
            fit_records, self.plan, parts, windows, out, held=held, pvs=pvs, mvs=mvs
        )
