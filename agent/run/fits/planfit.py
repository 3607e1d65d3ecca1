"""A plan's models from records on the scan grid: what is fitted against what, over which
rows, and what each model carries.

The model is always PV against OP: in a closed-loop test (SP moved) the loop's recorded OP
is the input, never the SP. A DV that moved during the test is an input too, fitted
jointly with the MVs (its model is feedforward, ``"input": "dv"``); history in which
only DVs moved is fitted for them alone (``dvs_alone``), a test's records never (a
test is about its MVs). A loop the test keeps
in AUTO (``required_modes``) whose PV is a CV has its OP fitted too (what an MPC needs of
it); its PV's model is marked ungraded, its steady-state gain expected 0. Every stretch of
the records with every needed value good (at least :data:`MIN_SEGMENT_SCANS` scans) is
a segment of one fit, with its own initial state (gaps and bad quality are never
interpolated); what was not used is listed in ``run.unused`` with why.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError
from agent.export import models_document
from agent.identify import FitResult, FitWarning, IdentificationError, fit
from agent.identify.models import ModelType
from agent.plan import Plan
from agent.records import (
    MAX_SEGMENTS,
    STEADY_CHANCE,
    FitRows,
    Unused,
    fit_rows,
    frozen_rows,
    unused_slices,
)
from agent.run.fits.conditions import with_conditions
from agent.run.fits.context import add_context
from agent.run.fits.sampled import fitted_input, input_column, with_sampling_time
from agent.run.record.conditions import RunConditions

__all__ = [
    "DV_MOVED_NOISE_SDS",
    "MIN_SEGMENT_SCANS",
    "QUANTISED_CHANGES",
    "PlanFit",
    "dv_moved",
    "fit_plan",
]

#: Shortest stretch of good scans fitted as a segment.
MIN_SEGMENT_SCANS = 20


@dataclass(frozen=True)
class PlanFit:
    """A plan's models fitted from its records, before anything is written.

    Attributes
    ----------
    doc
        The ``models.json`` document.
    results
        One fit per output (CV, or the OP of a loop in AUTO), in the document's order.
    frame
        The records fitted from, one row per scan (NaN where not good).
    outputs, inputs
        The columns fitted as outputs and as inputs (moved MVs, then moved DVs).
    segments
        Rows ``[start, stop)`` of ``frame`` that were fitted.
    unused
        The rows not fitted, in slices, each with why.
    """

    doc: dict[str, Any]
    results: tuple[FitResult, ...]
    frame: pd.DataFrame
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    segments: tuple[tuple[int, int], ...]
    unused: tuple[Unused, ...] = ()


def fit_plan(
    plan: Plan,
    df: pd.DataFrame,
    meta: dict[str, Any],
    model: ModelType | str = "auto",
    *,
    source: str,
    run: dict[str, Any],
    unusable: dict[str, npt.NDArray[np.bool_]] | None = None,
    tag_warnings: dict[str, FitWarning] | None = None,
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
    warm: Mapping[str, FitResult] | None = None,
    held: RunConditions | None = None,
    dvs_alone: bool = False,
) -> PlanFit:
    """Fit a plan's CVs against its moved MVs (and DVs) from records on the scan grid.

    Parameters
    ----------
    plan
        The plan (its tags, loops, modes and scan).
    df
        ``time`` and a column per recorded node, one row per scan, NaN where no good
        value (a run's ``data.csv``, history on the grid, several end to end with a NaN
        row between them); optionally ``phase``.
    meta
        ``{tag: {"units": ..., "eu_range": [lo, hi]}}`` as ``tags.json`` has it.
    model
        ``auto`` or one structure for every path.
    source
        Where the records came from, for messages.
    run
        The document's ``run`` entry (id, plan, state, ...); the rows' figures are
        added to it.
    unusable
        ``{reason: rows}`` not to fit (excluded by hand, a loop in the wrong mode, ...),
        in the order the report names them.
    tag_warnings
        ``{tag: warning}``: added to every model of which the tag is the PV or the MV
        (history that was compressed, ...); such a model's grade is at most C (what
        the warning is about is not in its intervals).
    pvs, mvs
        Only these outputs and inputs (``--pv``, ``--mv``; empty: all the plan's).
    warm
        ``{output: an earlier fit}`` of the same records' first part (a refit while the
        test runs): each output's fit starts from it (see :func:`agent.identify.fit`).
    held
        The tuning read for the records (a run's start and end): each model says what
        it holds for (:func:`~agent.run.fits.conditions.with_conditions`).
    dvs_alone
        When no MV moved, fit the DVs that moved, alone: routine history in which the
        feed stepped while every loop's OP stood still identifies the feed's
        (feedforward) model, and the MVs that did not move are no inputs. A test's
        records (``False``) are about its MVs: with none moved they raise, as a refit
        early in a test relies on (:mod:`agent.run.fits.online`).

    Raises
    ------
    DataFileError
        When no MV moved (with ``dvs_alone``: no MV and no DV), or no stretch of good
        rows is long enough to fit.
    """
    blocked = np.zeros(len(df), dtype=bool)
    for mask in (unusable or {}).values():
        blocked |= np.asarray(mask, dtype=bool)
    chosen = _what_to_fit(plan, df[~blocked], pvs, mvs, source, dvs_alone)
    df = _past_the_test_checked(df, plan)
    found = _stretches(plan, df, blocked, chosen, source, dvs_alone)
    segments, moved, dvs = list(found.rows.segments), found.moved, found.dvs
    inputs_fitted = moved + dvs
    used = np.zeros(len(df), dtype=bool)
    for a, b in segments:
        used[a:b] = True
    good = df[used].reset_index(drop=True)
    ranges = {
        t: tuple(meta[t]["eu_range"])
        for t in inputs_fitted + chosen.outputs
        if meta.get(t, {}).get("eu_range")
    }
    fitted = _fit_outputs(
        plan,
        df,
        chosen,
        found,
        model,
        ranges=ranges,
        tag_warnings=tag_warnings or {},
        warm=warm or {},
    )
    results = list(fitted.results)
    if not results:
        miss = fitted.not_fitted[0]
        raise DataFileError(source, "", miss["pv"], miss["reason"])
    reasons = {
        **(unusable or {}),
        "an input's value bad or missing": ~found.finite,
        f"beyond the {MAX_SEGMENTS} longest good stretches one fit takes": found.rows.dropped,
    }
    unused = unused_slices(len(df), segments, reasons)
    entry = _run_entry(run, plan, df["time"], good, found, unused, fitted.not_fitted)
    doc = models_document(entry, results)
    paths = [p for r in results for p in r.paths]  # in the document's order
    for m, path in zip(doc["models"], paths, strict=True):
        add_context(m, path, plan, meta, good)
        m["input"] = "dv" if m["mv"] in dvs else "mv"  # a DV's model is feedforward
        if m["pv"] in chosen.controlled:
            m["expected_gain"] = 0.0
    doc, held_results = with_conditions(doc, results, plan, held)
    return PlanFit(
        doc,
        held_results,
        df,
        tuple(r.pv for r in results),
        tuple(inputs_fitted),
        tuple(segments),
        tuple(unused),
    )


@dataclass(frozen=True)
class _Chosen:
    """What a plan's records are fitted for: the moved MVs' OPs and the DVs that moved
    (the inputs), the outputs (CVs, and the OP of each loop kept in AUTO whose PV is a
    CV) and ``{PV: loop}`` of those loops."""

    moved: list[str]
    dvs: list[str]
    outputs: list[str]
    controlled: dict[str, str]


def _what_to_fit(
    plan: Plan,
    open_rows: pd.DataFrame,
    pvs: Sequence[str],
    mvs: Sequence[str],
    source: str,
    dvs_alone: bool,
) -> _Chosen:
    """The inputs and outputs of the fit, from the rows no reason blocks, narrowed to
    ``pvs`` and ``mvs`` when given; with ``dvs_alone`` the moved DVs alone when no MV
    moved."""
    inputs = [f"{mv.tag}.OP" for mv in plan.mvs]
    moved = [c for c in inputs if c in open_rows and open_rows[c].dropna().nunique() > 1]
    if not moved and not dvs_alone:
        raise DataFileError(source, "", inputs, "no MV moved during the recorded test")
    cvs = [cv.tag for cv in plan.cvs if cv.tag in open_rows]
    controlled = {pv: loop for pv, loop in _controlled(plan).items() if pv in cvs}
    # A CV held at SP by a loop in AUTO: its OP is what moves, the model an MPC needs of
    # it (the PV's steady-state gain is 0). Fitted beside the CV.
    outputs = cvs + [
        op for op in (f"{t}.OP" for t in controlled.values()) if op in open_rows and op not in cvs
    ]
    # A DV that moved beyond its noise is fitted jointly with the MVs (a feedforward
    # model, and MV models not biased by it); one that stood still explains nothing.
    dvs = [d for d in plan.dvs if d in open_rows and dv_moved(open_rows[d].to_numpy(dtype=float))]
    if not moved and not dvs:
        raise DataFileError(source, "", [*inputs, *plan.dvs], "no MV and no DV moved")
    if pvs:
        outputs = _chosen(pvs, outputs, "--pv", source)
    if mvs:
        chosen = _chosen(mvs, moved + dvs, "--mv", source)
        moved, dvs = [m for m in moved if m in chosen], [d for d in dvs if d in chosen]
    return _Chosen(moved, dvs, outputs, controlled)


@dataclass(frozen=True)
class _Stretches:
    """The rows a fit takes (its segments and the rows each output ignores), which rows
    have every input good, and the inputs that move inside the segments."""

    rows: FitRows
    finite: npt.NDArray[np.bool_]
    moved: list[str]
    dvs: list[str]


def _stretches(
    plan: Plan,
    df: pd.DataFrame,
    blocked: npt.NDArray[np.bool_],
    chosen: _Chosen,
    source: str,
    dvs_alone: bool,
) -> _Stretches:
    """The segments: where every input is known. A CV's bad value is only not fitted (the
    MVs go on driving its model), and a segment's first scans, whose PV still answers
    moves made before it, are not fitted either. An input that moves only outside every
    segment (between two runs, in a stretch too short) explains nothing there: dropped,
    and the segments found again without it. No MV left moving is no fit, unless
    ``dvs_alone`` and a DV is."""
    inputs_fitted = chosen.moved + chosen.dvs
    for _ in range(2):
        taken = [input_column(df, c) for c in inputs_fitted]  # a row any of them misses
        finite = np.all(np.isfinite(df[taken].to_numpy(dtype=float)), axis=1)
        rows = fit_rows(finite, blocked, _lead_in_scans(plan), MIN_SEGMENT_SCANS)
        moving = [c for c in inputs_fitted if _moves_within(df[c], rows.segments, c in chosen.dvs)]
        if moving == inputs_fitted:
            break
        inputs_fitted = moving
    moved = [m for m in chosen.moved if m in inputs_fitted]
    dvs = [d for d in chosen.dvs if d in inputs_fitted]
    if not rows.segments:
        raise DataFileError(source, "", 0, "too few good consecutive samples to fit")
    if not moved and not (dvs_alone and dvs):
        inputs = [f"{mv.tag}.OP" for mv in plan.mvs]
        if dvs_alone:
            inputs += plan.dvs
        what = "no MV and no DV" if dvs_alone else "no MV"
        raise DataFileError(source, "", inputs, f"{what} moved within a good stretch of the data")
    return _Stretches(rows, finite, moved, dvs)


@dataclass(frozen=True)
class _Fitted:
    """One fit per output that could be fitted, and why each other could not."""

    results: tuple[FitResult, ...]
    not_fitted: list[dict[str, str]]


def _fit_outputs(
    plan: Plan,
    df: pd.DataFrame,
    chosen: _Chosen,
    found: _Stretches,
    model: ModelType | str,
    *,
    ranges: dict[str, tuple[Any, ...]],
    tag_warnings: dict[str, FitWarning],
    warm: Mapping[str, FitResult],
) -> _Fitted:
    """Each output fitted against the inputs over the segments; one that cannot be fitted
    (its PV bad throughout, ...) does not cost the others their models."""
    inputs_fitted = found.moved + found.dvs
    u = df[[input_column(df, c) for c in inputs_fitted]].to_numpy(dtype=float)
    moves = np.r_[False, np.any(u[1:] != u[:-1], axis=1) & np.all(np.isfinite(u[1:]), axis=1)]
    results: list[FitResult] = []
    not_fitted: list[dict[str, str]] = []
    for cv in chosen.outputs:
        # No model of a variable against itself: an output that is an input too (the OP
        # of a loop in AUTO listed as a DV) is fitted against the other inputs only.
        own = [c for c in inputs_fitted if c != cv]
        if not own:
            not_fitted.append({"pv": cv, "reason": "its only input is itself"})
            continue
        y = df[cv].to_numpy(dtype=float)
        # A PV that stands still where a live one would not (over the whole record, so
        # the chance is per record); an OP at a limit is a real value, not a stuck one.
        stuck = np.zeros(len(y), dtype=bool)
        if not cv.endswith(".OP"):
            stuck = frozen_rows(y, STEADY_CHANCE / max(len(y), 1), moves, _lead_in_scans(plan))
        try:
            result = fit(
                y,
                {u: fitted_input(df, u, u in found.dvs, found.rows.segments) for u in own},
                plan.scan_s,
                model=model,  # type: ignore[arg-type]  # a name; fit validates it
                pv=cv,
                ranges=ranges,
                segments=list(found.rows.segments),
                ignore=found.rows.ignore(y) | stuck,
                warm=warm.get(cv),
            )
        except IdentificationError as exc:  # named in run.not_fitted
            not_fitted.append({"pv": cv, "reason": str(exc)})
            continue
        if cv in chosen.controlled:
            loop = chosen.controlled[cv]
            result = _mark_controlled(result, loop, plan.required_modes[loop])
        if stuck.any():
            result = _with_frozen(result, stuck, df["time"])
        # A DV's changes are known to the scan only where it is read at the scans.
        sampled = [d for d in found.dvs if input_column(df, d) == d]
        result = with_sampling_time(result, sampled, plan.scan_s)
        results.append(_with_tag_warnings(result, tag_warnings))
    return _Fitted(tuple(results), not_fitted)


def _run_entry(
    run: dict[str, Any],
    plan: Plan,
    times: pd.Series,
    good: pd.DataFrame,
    found: _Stretches,
    unused: Sequence[Unused],
    not_fitted: list[dict[str, str]],
) -> dict[str, Any]:
    """The document's ``run`` entry: what was given, and the rows' figures — the good
    stretches fitted and the rows not used, each with why."""
    return {
        **run,
        "plan": plan.name,
        "scan_s": plan.scan_s,
        "start": good["time"].iloc[0].isoformat(),
        "end": good["time"].iloc[-1].isoformat(),
        "samples": len(good),
        "inputs": found.moved,
        "dvs": found.dvs,
        "not_fitted": not_fitted,
        "segments": [
            {
                "start": times.iloc[a].isoformat(),
                "end": times.iloc[b - 1].isoformat(),
                "rows": b - a,
            }
            for a, b in found.rows.segments
        ],
        "unused": [
            {
                "start": times.iloc[u.start].isoformat() if pd.notna(times.iloc[u.start]) else None,
                "end": _last_time(times, u.start, u.stop),
                "rows": u.stop - u.start,
                "reason": u.reason,
            }
            for u in unused
        ],
    }


def _past_the_test_checked(df: pd.DataFrame, plan: Plan) -> pd.DataFrame:
    """The ``return`` and ``after`` rows with the written MVs' columns blanked where the
    plant shows otherwise.

    Past the test no monitor watches: an operator who takes an MV (or a loop's mode)
    during the walk back or the settle, or a DCS watchdog that puts it back, changes
    what the plant had — but a written MV's column is what the agent put in force. A
    row there counts only while every written MV's read equals its value in force (this
    row's or, a write in flight, the last row's) and every loop of ``required_modes``
    keeps the mode it had at the test's last row.
    """
    if "phase" not in df:
        return df
    past = df["phase"].isin(["return", "after"]).to_numpy()
    if not past.any():
        return df
    bad = np.zeros(len(df), dtype=bool)
    for mv in plan.mvs:
        col, read = mv.node, f"{mv.node}.read"
        if col not in df or read not in df:
            continue
        v, r = df[col].to_numpy(dtype=float), df[read].to_numpy(dtype=float)
        before = np.concatenate([[np.nan], v[:-1]])
        tol = 1e-6 * np.maximum(1.0, np.abs(v))
        bad |= ~((np.abs(r - v) <= tol) | (np.abs(r - before) <= tol))
    test = np.flatnonzero(df["phase"].to_numpy() == "test")
    for loop in plan.required_modes:
        col = f"{loop}.MODE"
        if col in df and test.size:
            held = df[col].to_numpy(dtype=float)
            bad |= held != held[test[-1]]
    bad &= past
    if not bad.any():
        return df
    out = df.copy()
    for mv in plan.mvs:
        if mv.node in out:
            out.loc[bad, mv.node] = np.nan  # the stretch the fit takes ends before them
    return out


#: A DV moved when its smoothed range exceeds this many noise standard deviations.
DV_MOVED_NOISE_SDS = 5.0
#: A DV whose record changes in fewer than this fraction of its scans has no noise (each
#: change is a step of it), and its smallest change is no quantum to floor the noise at.
QUANTISED_CHANGES = 0.05


def dv_moved(x: npt.NDArray[np.float64], window: int = 10) -> bool:
    """Whether a DV's record moved beyond its noise.

    The noise is estimated from the scan-to-scan differences (MAD, robust to the steps
    themselves) and floored at the smallest change when the record changes often (a
    quantised instrument, its noise flicking it by a quantum: in at least
    :data:`QUANTISED_CHANGES` of its scans); the DV moved when the 1-99 % range of its
    ``window``-scan moving median exceeds :data:`DV_MOVED_NOISE_SDS` of them. A steady
    DV with noise has a smoothed range of about two noise sds; a step of the feed does
    not. A record that changes rarely is noise-free, its changes its steps (a tag the
    historian stores by exception, a simulated indicator without noise): floored at the
    smallest change, the heater's feed stepping 4-10 m3/h within a band of 20 never
    moved by five of its smallest steps, and was left out of every fit.

    Parameters
    ----------
    x
        The DV's record, its units (NaN for bad scans).
    window
        Scans in the moving median.
    """
    v = x[np.isfinite(x)]
    if v.size < 3 * window:
        return False
    d = np.diff(v)
    changes = np.abs(d[d != 0.0])
    if changes.size == 0:
        return False
    noise = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0)
    if changes.size >= QUANTISED_CHANGES * d.size:
        noise = max(noise, float(changes.min()))
    # A noise-free record (no noise, no quantum): a change beyond rounding is a move.
    noise = max(noise, 1e-9 * max(float(np.max(np.abs(v))), 1.0) / DV_MOVED_NOISE_SDS)
    smooth = pd.Series(v).rolling(window, center=True).median().dropna().to_numpy()
    spread = float(np.quantile(smooth, 0.99) - np.quantile(smooth, 0.01))
    return spread > DV_MOVED_NOISE_SDS * noise


def _controlled(plan: Plan) -> dict[str, str]:
    """``{PV: loop}`` of the loops the test keeps in AUTO or CAS (not an MV's own loop):
    their PVs are held at SP by integral action."""
    own = {mv.tag for mv in plan.mvs}
    return {
        f"{tag}.PV": tag
        for tag, mode in plan.required_modes.items()
        if mode in ("AUTO", "CAS") and tag not in own
    }


def _mark_controlled(result: FitResult, loop: str, mode: str) -> FitResult:
    """A controlled PV's models are not graded: its steady-state gain is 0 by design, and
    a non-zero fitted one is the loop's transient, not a process gain. Marked on the fit
    itself, so models.json, summary.txt and the report say the same."""
    return replace(
        result,
        paths=tuple(
            replace(
                p,
                grade="-",
                warnings=(
                    *p.warnings,
                    FitWarning(
                        "controlled-pv",
                        f"{loop} is in {mode}: its controller holds {result.pv} at SP, so "
                        "its steady-state gain is 0 and this model only describes the "
                        f"transient; the model of {loop} an MPC needs is {loop}.OP against "
                        f"{p.mv} (fitted beside it)",
                        {"expected_gain": 0.0},
                    ),
                ),
            )
            for p in result.paths
        ),
    )


def _moves_within(x: pd.Series, segments: Sequence[tuple[int, int]], dv: bool) -> bool:
    """An MV takes more than one value inside some segment; a DV moves beyond its noise
    inside one (:func:`dv_moved`: a level that differs between segments is no move)."""
    if dv:
        values = x.to_numpy(dtype=float)
        return any(dv_moved(values[a:b]) for a, b in segments)
    return any(x.iloc[a:b].nunique() > 1 for a, b in segments)


def _chosen(names: Sequence[str], among: list[str], flag: str, source: str) -> list[str]:
    """``names`` in the order of ``among``, each checked to be one of them."""
    for name in names:
        if name not in among:
            raise DataFileError(
                source, flag, name, f"not one the plan fits here (it fits {', '.join(among)})"
            )
    return [a for a in among if a in names]


def _lead_in_scans(plan: Plan) -> int:
    """Scans at a segment's start whose PVs still answer moves made before it: the
    longest prior deadtime, half again (a prior is a guess), and a scan."""
    theta = max((mv.prior.deadtime_s for mv in plan.mvs if mv.prior is not None), default=0.0)
    return math.ceil(1.5 * theta / plan.scan_s) + 1


def _with_frozen(result: FitResult, stuck: npt.NDArray[np.bool_], times: pd.Series) -> FitResult:
    """Each path with a ``frozen-pv`` warning: the PV stood still where a live one would
    not, and those scans were not fitted."""
    first = int(np.flatnonzero(stuck)[0])
    warning = FitWarning(
        "frozen-pv",
        f"{result.pv} stood exactly still for {int(stuck.sum())} scans in all (first from "
        f"{times.iloc[first]:%Y-%m-%d %H:%M:%S}), longer than its own changes make likely: "
        "a stuck transmitter or a held value, not fitted there",
        {"scans": float(stuck.sum())},
    )
    return replace(
        result, paths=tuple(replace(p, warnings=(*p.warnings, warning)) for p in result.paths)
    )


def _with_tag_warnings(result: FitResult, warnings: dict[str, FitWarning]) -> FitResult:
    """Each path with the warnings of its PV and its MV, its grade then at most C."""
    paths = []
    for p in result.paths:
        extra = tuple(warnings[t] for t in (result.pv, p.mv) if t in warnings)
        grade = "C" if extra and p.grade in ("A", "B") else p.grade
        paths.append(replace(p, warnings=(*p.warnings, *extra), grade=grade))
    return replace(result, paths=tuple(paths))


def _last_time(times: pd.Series, start: int, stop: int) -> str | None:
    """The last timestamp of rows ``[start, stop)`` (a separator row has none)."""
    stamps = times.iloc[start:stop].dropna()
    return stamps.iloc[-1].isoformat() if len(stamps) else None
