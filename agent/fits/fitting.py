"""At the end of a test: each CV fitted against the moved MVs, and the exports written.

The model is always PV against OP: in a closed-loop test (SP moved) the loop's recorded OP
is the input, never the SP. A DV that moved during the test is an input too, fitted
jointly with the MVs (its model is feedforward, ``"input": "dv"``). A loop the test keeps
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
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError
from agent.export import models_document, summary_text, write_report, write_step_responses
from agent.fits.sufficiency import Sufficiency, ToCome, periods_s, target_status
from agent.identify import FitResult, FitWarning, IdentificationError, PathResult, fit
from agent.identify.models import ModelType
from agent.identify.report import describe_response
from agent.plan import Plan
from agent.record.events import ReliefEvent, StateEvent
from agent.record.journal import Journal
from agent.record.recorder import Recorder
from agent.record.rundir import RunDir, write_json_file
from agent.record.runstate import RunState
from agent.records import (
    MAX_SEGMENTS,
    STEADY_CHANCE,
    TimeSlice,
    Unused,
    excluded_rows,
    fit_rows,
    frozen_rows,
    joined,
    unused_slices,
)
from agent.safety.relief import as_written

__all__ = ["PlanFit", "fit_plan", "fit_run", "fit_runs", "plan_status", "write_fit"]


#: Shortest stretch of good scans fitted as a segment.
MIN_SEGMENT_SCANS = 20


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


def dv_moved(x: npt.NDArray[np.float64], window: int = 10) -> bool:
    """Whether a DV's record moved beyond its noise.

    The noise is estimated from the scan-to-scan differences (MAD, robust to the steps
    themselves) and floored at the smallest change (a quantised instrument); the DV
    moved when the 1-99 % range of its ``window``-scan moving median exceeds
    :data:`DV_MOVED_NOISE_SDS` of them. A steady DV with noise has a smoothed range of
    about two noise sds; a step of the feed does not.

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
    noise = max(noise, float(changes.min()))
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


def _add_context(
    model: dict[str, Any],
    path: PathResult,
    plan: Plan,
    meta: dict[str, Any],
    good: pd.DataFrame,
) -> None:
    """What an MPC engineer needs beside the parameters: the units, the time to steady
    state and the coefficient count at the scan, the loops' modes the model holds for,
    and the operating point (the baseline's median PV, the MV before the first move)."""
    pv, mv = model["pv"], model["mv"]
    model["units"] = {"pv": meta.get(pv, {}).get("units"), "mv": meta.get(mv, {}).get("units")}
    settle = path.model.settling_time_s()
    model["settling_time_s"] = settle
    model["coefficients"] = len(path.model.step_response(plan.scan_s, settle).coefficients)
    model["conditions"] = dict(plan.wanted_modes())
    model["response"] = describe_response(path.model, pv, mv)
    base = good[good["phase"] == "baseline"] if "phase" in good else good.iloc[:0]
    source = "baseline"
    if base.empty:  # data without a baseline (an older run, a file): the first scan
        base, source = good.iloc[:1], "first scan"
    secondary = plan.secondary_of(mv.rsplit(".", 1)[0]) if mv.endswith(".OP") else None
    if secondary is not None and f"{secondary}.SP" in good:
        factor = _op_to_sp(good[mv].to_numpy(dtype=float), good[f"{secondary}.SP"].to_numpy())
        if factor is not None:  # an MPC moves the secondary's SP, in its units
            model["secondary"] = {
                "sp": f"{secondary}.SP",
                "sp_per_op": factor,
                "gain_per_sp": model["gain"] / factor,
                "units": meta.get(f"{secondary}.SP", {}).get("units"),
            }
    pvs, mvs = base[pv].dropna(), base[mv].dropna()
    if pvs.empty or mvs.empty:  # no good PV in the baseline's rows: the first good scan
        pvs, mvs, source = good[pv].dropna().iloc[:1], good[mv].dropna().iloc[:1], "first scan"
    model["operating_point"] = {"pv": float(pvs.median()), "mv": float(mvs.iloc[0]), "from": source}


def _op_to_sp(op: npt.NDArray[np.float64], sp: npt.NDArray[np.float64]) -> float | None:
    """The secondary's SP per % of the primary's OP, by least squares over the test (the
    DCS maps the OP onto the secondary's range); ``None`` when the OP did not move or the
    SP did not follow it (r² below 0.99: not a cascade in CAS over the test).

    Only scans whose OP in force equals the one before are used: the SP is *read*, and a
    scan's read may come before that scan's move (then it shows the SP of the OP before).
    """
    held = np.r_[False, op[1:] == op[:-1]]
    ok = np.isfinite(op) & np.isfinite(sp) & held
    x, y = op[ok], np.asarray(sp, dtype=float)[ok]
    if x.size < 3 or np.ptp(x) == 0.0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    spread = float(np.sum((y - y.mean()) ** 2))
    if spread == 0.0 or 1.0 - float(resid @ resid) / spread < 0.99:
        return None
    return float(slope)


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

    Raises
    ------
    DataFileError
        When no MV moved, or no stretch of good rows is long enough to fit.
    """
    inputs = [f"{mv.tag}.OP" for mv in plan.mvs]
    blocked = np.zeros(len(df), dtype=bool)
    for mask in (unusable or {}).values():
        blocked |= np.asarray(mask, dtype=bool)
    open_rows = df[~blocked]
    moved = [c for c in inputs if c in df and open_rows[c].dropna().nunique() > 1]
    if not moved:
        raise DataFileError(source, "", inputs, "no MV moved during the recorded test")
    cvs = [cv.tag for cv in plan.cvs if cv.tag in df]
    controlled = {pv: loop for pv, loop in _controlled(plan).items() if pv in cvs}
    # A CV held at SP by a loop in AUTO: its OP is what moves, the model an MPC needs of
    # it (the PV's steady-state gain is 0). Fitted beside the CV.
    outputs = cvs + [
        op for op in (f"{t}.OP" for t in controlled.values()) if op in df and op not in cvs
    ]
    # A DV that moved beyond its noise is fitted jointly with the MVs (a feedforward
    # model, and MV models not biased by it); one that stood still explains nothing.
    dvs = [d for d in plan.dvs if d in df and dv_moved(open_rows[d].to_numpy(dtype=float))]
    if pvs:
        outputs = _chosen(pvs, outputs, "--pv", source)
        cvs = [c for c in cvs if c in outputs]
    if mvs:
        chosen = _chosen(mvs, moved + dvs, "--mv", source)
        moved, dvs = [m for m in moved if m in chosen], [d for d in dvs if d in chosen]
    inputs_fitted = moved + dvs
    df = _past_the_test_checked(df, plan)
    # Segments are where every input is known; a CV's bad value is only not fitted (the
    # MVs go on driving its model), and a segment's first scans, whose PV still answers
    # moves made before it, are not fitted either.
    # An input that moves only outside every segment (between two runs, in a stretch too
    # short) explains nothing there: dropped, and the segments found again without it.
    for _ in range(2):
        finite = np.all(np.isfinite(df[inputs_fitted].to_numpy(dtype=float)), axis=1)
        rows = fit_rows(finite, blocked, _lead_in_scans(plan), MIN_SEGMENT_SCANS)
        moving = [c for c in inputs_fitted if _moves_within(df[c], rows.segments, c in dvs)]
        if moving == inputs_fitted:
            break
        inputs_fitted = moving
    moved, dvs = [m for m in moved if m in inputs_fitted], [d for d in dvs if d in inputs_fitted]
    segments = list(rows.segments)
    if not segments:
        raise DataFileError(source, "", 0, "too few good consecutive samples to fit")
    if not moved:
        raise DataFileError(source, "", inputs, "no MV moved within a good stretch of the data")
    used = np.zeros(len(df), dtype=bool)
    for a, b in segments:
        used[a:b] = True
    good = df[used].reset_index(drop=True)
    ranges = {
        t: tuple(meta[t]["eu_range"])
        for t in inputs_fitted + outputs
        if meta.get(t, {}).get("eu_range")
    }
    u = df[inputs_fitted].to_numpy(dtype=float)
    moves = np.r_[False, np.any(u[1:] != u[:-1], axis=1) & np.all(np.isfinite(u[1:]), axis=1)]
    results: list[FitResult] = []
    not_fitted: list[dict[str, str]] = []
    for cv in outputs:
        y = df[cv].to_numpy(dtype=float)
        # A PV that stands still where a live one would not (over the whole record, so
        # the chance is per record); an OP at a limit is a real value, not a stuck one.
        stuck = np.zeros(len(y), dtype=bool)
        if not cv.endswith(".OP"):
            stuck = frozen_rows(y, STEADY_CHANCE / max(len(y), 1), moves, _lead_in_scans(plan))
        try:
            result = fit(
                y,
                {u: df[u].to_numpy(dtype=float) for u in inputs_fitted},
                plan.scan_s,
                model=model,  # type: ignore[arg-type]  # a name; fit validates it
                pv=cv,
                ranges=ranges,
                segments=segments,
                ignore=rows.ignore(y) | stuck,
                warm=(warm or {}).get(cv),
            )
        except IdentificationError as exc:
            # One CV that cannot be fitted (its PV bad throughout, ...) does not cost the
            # others their models: it is named in run.not_fitted.
            not_fitted.append({"pv": cv, "reason": str(exc)})
            continue
        if cv in controlled:
            result = _mark_controlled(result, controlled[cv], plan.required_modes[controlled[cv]])
        if stuck.any():
            result = _with_frozen(result, stuck, df["time"])
        results.append(_with_tag_warnings(result, tag_warnings or {}))
    if not results:
        raise DataFileError(source, "", not_fitted[0]["pv"], not_fitted[0]["reason"])
    outputs = [r.pv for r in results]
    reasons = {
        **(unusable or {}),
        "an input's value bad or missing": ~finite,
        f"beyond the {MAX_SEGMENTS} longest good stretches one fit takes": rows.dropped,
    }
    times = df["time"]
    unused = unused_slices(len(df), segments, reasons)
    run = {
        **run,
        "plan": plan.name,
        "scan_s": plan.scan_s,
        "start": good["time"].iloc[0].isoformat(),
        "end": good["time"].iloc[-1].isoformat(),
        "samples": len(good),
        "inputs": moved,
        "dvs": dvs,
        "not_fitted": not_fitted,
        "segments": [
            {
                "start": times.iloc[a].isoformat(),
                "end": times.iloc[b - 1].isoformat(),
                "rows": b - a,
            }
            for a, b in segments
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
    doc = models_document(run, results)
    paths = [p for r in results for p in r.paths]  # in the document's order
    for m, path in zip(doc["models"], paths, strict=True):
        _add_context(m, path, plan, meta, good)
        m["input"] = "dv" if m["mv"] in dvs else "mv"  # a DV's model is feedforward
        if m["pv"] in controlled:
            m["expected_gain"] = 0.0
    return PlanFit(
        doc,
        tuple(results),
        df,
        tuple(outputs),
        tuple(inputs_fitted),
        tuple(segments),
        tuple(unused),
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


def write_fit(directory: Path, plan: Plan, fitted: PlanFit, title: str) -> None:
    """Write ``models.json``, ``step_responses.csv``, ``report.png`` and ``summary.txt``.

    Parameters
    ----------
    directory
        Where they go (a run directory, or a fit's own directory).
    plan
        The plan fitted.
    fitted
        What :func:`fit_plan` gave.
    title
        The report's heading.
    """
    df = fitted.frame
    write_json_file(directory / "models.json", fitted.doc)
    write_step_responses(directory / "step_responses.csv", list(fitted.results), plan.scan_s)
    # The report's time is the records' own (rows × scan: records end to end side by
    # side); what was not fitted is not drawn (NaN breaks the lines) and is shaded.
    t_s = plan.scan_s * np.arange(len(df), dtype=float)
    used = np.zeros(len(df), dtype=bool)
    for a, b in fitted.segments:
        used[a:b] = True

    def shown(col: str) -> npt.NDArray[np.float64]:
        return np.where(used, df[col].to_numpy(dtype=float), np.nan)

    write_report(
        directory / "report.png",
        list(fitted.results),
        t_s,
        {cv: shown(cv) for cv in fitted.outputs},
        {u: shown(u) for u in fitted.inputs},
        title,
        sps={
            f"{mv.tag}.PV": shown(mv.node)
            for mv in plan.mvs
            if mv.write == "SP" and f"{mv.tag}.PV" in fitted.outputs and mv.node in df
        },
        left_out=[(u.start * plan.scan_s, u.stop * plan.scan_s, u.reason) for u in fitted.unused],
    )
    (directory / "summary.txt").write_text(
        summary_text(fitted.doc["run"], list(fitted.results)), encoding="utf-8"
    )


def fit_run(
    rd: RunDir,
    model: ModelType | str = "auto",
    excluded: Sequence[TimeSlice] = (),
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
) -> dict[str, Any]:
    """Fit a run directory's data and write ``models.json``, ``step_responses.csv``,
    ``report.png`` and ``summary.txt`` into it.

    Parameters
    ----------
    rd
        The run directory.
    model
        ``auto`` (structure chosen per CV) or one structure for every path.
    excluded
        Time slices not to fit.
    pvs, mvs
        Only these outputs and inputs (empty: all).

    Returns
    -------
    dict
        The ``models.json`` document.

    Raises
    ------
    DataFileError
        When the directory has no usable data, or no MV moved.
    """
    plan = rd.plan()
    if not rd.data.is_file():
        raise DataFileError(str(rd.data), "", None, "no recorded data in this run directory")
    df = Recorder.read(rd.data)
    meta: dict[str, Any] = rd.read_json("tags.json") if (rd.path / "tags.json").is_file() else {}
    state = rd.state()  # fitted as the run completes (FITTING, then DONE), or refitted later
    if state is RunState.FITTING:
        state = RunState.DONE
    run = {"id": rd.path.name, "state": state.value if state is not None else None}
    fitted = fit_plan(
        plan,
        df,
        meta,
        model,
        source=str(rd.data),
        run=run,
        unusable=_by_hand(df, excluded),
        pvs=pvs,
        mvs=mvs,
    )
    events = Journal.read(rd.journal) if rd.journal.is_file() else []
    reliefs = [e for e in events if isinstance(e, ReliefEvent)]
    if reliefs:
        fitted = _with_reliefs(plan, fitted, reliefs)
    if plan.stop_when is not None:
        fitted = _with_stop_status(rd, plan, fitted, events)
    write_fit(rd.path, plan, fitted, f"{plan.name} — {rd.path.name}")
    return fitted.doc


def _with_reliefs(plan: Plan, fitted: PlanFit, events: Sequence[ReliefEvent]) -> PlanFit:
    """A test whose signal soft CV limits changed: the moves held and reversed, and the
    MVs' cross-correlation as written, in ``run.signal_as_written``; each model of a
    relieved MV warns of it with the numbers (its intervals are the data's: honest, but
    the design's statistics no longer hold as planned)."""
    reliefs = [
        {
            "t": e.t.isoformat(),
            "node": e.node,
            "asked": e.asked,
            "made": e.made if math.isfinite(e.made) else None,
            "cv": e.cv,
            "side": e.side,
            "limit": e.limit,
            "why": e.why,
        }
        for e in events
    ]
    written = as_written(plan, fitted.frame, reliefs)
    cross, bound = written["cross_correlation"], written["bound"]
    warnings: dict[str, FitWarning] = {}
    for node, counts in written["mvs"].items():
        if not (counts["held"] or counts["reversed"]):
            continue
        extra = (
            f"; the MVs as written correlate up to {cross:.3f} (bound 2/√N {bound:.3f})"
            if cross is not None
            else ""
        )
        figures = {"held": counts["held"], "reversed": counts["reversed"]}
        if cross is not None:
            figures |= {"cross_correlation": cross, "bound": bound}
        warnings[node] = FitWarning(
            "soft-limit-relief",
            f"{counts['held']} designed moves of {node} were held and {counts['reversed']} "
            f"reversed for soft CV limits: the signal was not the one designed{extra}",
            figures,
        )
    results = tuple(
        replace(
            r,
            paths=tuple(
                replace(p, warnings=(*p.warnings, warnings[p.mv])) if p.mv in warnings else p
                for p in r.paths
            ),
        )
        for r in fitted.results
    )
    for m in fitted.doc["models"]:  # the document's models, in the results' order
        if m["mv"] in warnings:
            m["warnings"] = [*m["warnings"], warnings[m["mv"]].to_dict()]
    doc = dict(fitted.doc)
    doc["run"] = {**doc["run"], "signal_as_written": {**written, "reliefs": reliefs}}
    return replace(fitted, doc=doc, results=results)


def plan_status(
    plan: Plan,
    fitted: PlanFit,
    *,
    planned_s: float,
    periods_s: Mapping[str, float],
    data_until: datetime,
    running: bool = False,
) -> Sufficiency:
    """A plan's fit judged against its ``stop_when``, pair by pair (while the test runs,
    or on the whole test after it).

    Parameters
    ----------
    plan
        The plan, with a ``stop_when``.
    fitted
        The fit; its frame's ``test`` rows are the test time judged.
    planned_s
        The test's planned length from its first move, s.
    periods_s
        ``{MV node: one period of its signal, s}``.
    data_until
        The plant instant the data end before.
    running
        The data so far of a running test: with ``stop_when.count_return`` the record
        judged is the one it will leave, its MVs back and the plant settled
        (:class:`~agent.fits.sufficiency.ToCome`). Of the whole test, with it, the
        settle recorded after the return counts toward the settling time.
    """
    frame = fitted.frame
    rows = (frame["phase"] == "test").sum() if "phase" in frame else len(frame)
    not_fitted = {str(n["pv"]): str(n["reason"]) for n in fitted.doc["run"]["not_fitted"]}
    stop = plan.stop_when
    counting = stop is not None and stop.count_return
    to_come, settled = None, 0.0
    if running and counting:
        to_come = ToCome(plan.after_duration_s(), plan.scan_s, _moves(plan, frame))
    elif counting and "phase" in frame:
        settled = float(frame["phase"].isin(["return", "after"]).sum()) * plan.scan_s
    return target_status(
        plan,
        fitted.results,
        fitted.outputs,
        not_fitted,
        tested_s=float(rows) * plan.scan_s,
        planned_s=planned_s,
        periods_s=periods_s,
        data_until=data_until,
        to_come=to_come,
        settled_s=settled,
    )


def _moves(plan: Plan, frame: pd.DataFrame) -> dict[str, npt.NDArray[np.float64]]:
    """Each MV written as its OP, as deviations from its value in the first row (before
    the test), one per row of ``frame``; a row not good takes the value before it."""
    out: dict[str, npt.NDArray[np.float64]] = {}
    for mv in plan.mvs:
        if mv.write != "OP" or mv.node not in frame:
            continue
        column = pd.to_numeric(frame[mv.node], errors="coerce").ffill().bfill()
        values = column.to_numpy(dtype=float)
        if len(values) and np.isfinite(values[0]):
            out[mv.node] = values - values[0]
    return out


def _with_stop_status(rd: RunDir, plan: Plan, fitted: PlanFit, events: Sequence[object]) -> PlanFit:
    """A run of a plan with ``stop_when``: how its test ended (the journal's ``ended``:
    ``sufficient``, ``planned_end``, ``extended_end``; ``None`` for an aborted test) and
    the target judged on the fit of the whole test, pair by pair."""
    stop = plan.stop_when
    assert stop is not None  # only called for such a plan
    ended = None
    for event in events:
        if isinstance(event, StateEvent) and event.state is RunState.RETURNING:
            ended = event.extra.get("ended")
    schedule = rd.read_json("schedule.json") if (rd.path / "schedule.json").is_file() else {}
    kinds = {mv: (str(d["kind"]), float(d["duration_s"])) for mv, d in schedule.items()}
    planned = max((d for _, d in kinds.values()), default=0.0)
    status = plan_status(
        plan,
        fitted,
        planned_s=planned,
        periods_s=periods_s(plan, kinds),
        data_until=fitted.frame["time"].iloc[-1].to_pydatetime(),
    )
    doc = dict(fitted.doc)
    doc["run"] = {
        **doc["run"],
        "ended": ended,
        "stop_when": {
            "target": stop.model_dump(),
            "met": status.sufficient,
            "reason": status.reason,
            "pairs": [p.to_dict() for p in status.pairs],
        },
    }
    return replace(fitted, doc=doc)


def fit_runs(
    rds: list[RunDir],
    out: Path,
    model: ModelType | str = "auto",
    excluded: Sequence[TimeSlice] = (),
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
) -> dict[str, Any]:
    """Fit several run directories of one plan as one record (a test interrupted and
    resumed, tests on different days): each run's good stretches are segments of one fit.

    Parameters
    ----------
    rds
        The run directories, in the order their records are joined.
    out
        Directory for the merged fit's files (created; not one of the runs').
    model
        ``auto`` or one structure for every path.
    excluded
        Time slices not to fit.
    pvs, mvs
        Only these outputs and inputs (empty: all).

    Raises
    ------
    DataFileError
        When the runs are of different plans, or one has no data.
    """
    plans = [rd.plan() for rd in rds]
    plan = plans[0]
    for rd, other in zip(rds[1:], plans[1:], strict=True):
        if other.recorded_tags() != plan.recorded_tags() or other.scan_s != plan.scan_s:
            raise DataFileError(
                str(rd.path), "plan", other.name, f"records other tags or scan than {plan.name}"
            )
    frames: list[pd.DataFrame] = []
    meta: dict[str, Any] = {}
    for rd in rds:
        if not rd.data.is_file():
            raise DataFileError(str(rd.data), "", None, "no recorded data in this run directory")
        frames.append(Recorder.read(rd.data))
        if (rd.path / "tags.json").is_file():
            meta = {**rd.read_json("tags.json"), **meta}
    df, between = joined(frames)
    run = {"id": "+".join(rd.path.name for rd in rds), "runs": [rd.path.name for rd in rds]}
    source = ", ".join(str(rd.data) for rd in rds)
    unusable = {"between two runs": between, **_by_hand(df, excluded)}
    fitted = fit_plan(
        plan, df, meta, model, source=source, run=run, unusable=unusable, pvs=pvs, mvs=mvs
    )
    out.mkdir(parents=True, exist_ok=True)
    write_fit(out, plan, fitted, f"{plan.name} — {len(rds)} runs merged")
    return fitted.doc


def _by_hand(df: pd.DataFrame, excluded: Sequence[TimeSlice]) -> dict[str, npt.NDArray[np.bool_]]:
    """The rows excluded by hand, as :func:`fit_plan`'s ``unusable``."""
    if not excluded:
        return {}
    return {"excluded by hand": excluded_rows(df["time"], excluded)}
