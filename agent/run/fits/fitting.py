"""At the end of a test: the run's records fitted (:mod:`agent.run.fits.planfit`), what the
test's own record adds to the models (the moves held or reversed for soft limits, how a
``stop_when`` test ended), and the exports written beside them."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import DataFileError
from agent.export import summary_text, write_report, write_step_responses
from agent.identify import FitWarning
from agent.identify.models import ModelType
from agent.plan import Plan
from agent.records import (
    TimeSlice,
    excluded_rows,
    joined,
)
from agent.run.fits.landing import held_over
from agent.run.fits.planfit import PlanFit, fit_plan
from agent.run.fits.sufficiency import Sufficiency, ToCome, periods_s, target_status
from agent.run.kernel.relief import as_written
from agent.run.record.conditions import RunConditions
from agent.run.record.events import ReliefEvent, StateEvent
from agent.run.record.journal import Journal
from agent.run.record.recorder import Recorder
from agent.run.record.rundir import RunDir, write_json_file
from agent.run.record.runstate import RunState

__all__ = ["PlanFit", "fit_plan", "fit_run", "fit_runs", "plan_status", "write_fit"]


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
    write_step_responses(directory / "step_responses.csv", fitted.doc, plan.scan_s)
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
    events = Journal.read(rd.journal) if rd.journal.is_file() else []
    df = held_over(Recorder.read(rd.data), events, _written(plan), plan.scan_s)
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
        held=RunConditions.of_run(rd),
    )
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
        (:class:`~agent.run.fits.sufficiency.ToCome`). Of the whole test, with it, the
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


def _written(plan: Plan) -> list[str]:
    """The MVs the run writes (their columns in data.csv)."""
    return [mv.node for mv in plan.mvs]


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
        events = Journal.read(rd.journal) if rd.journal.is_file() else []
        frames.append(held_over(Recorder.read(rd.data), events, _written(plan), plan.scan_s))
        if (rd.path / "tags.json").is_file():
            meta = {**rd.read_json("tags.json"), **meta}
    df, between = joined(frames)
    run = {"id": "+".join(rd.path.name for rd in rds), "runs": [rd.path.name for rd in rds]}
    source = ", ".join(str(rd.data) for rd in rds)
    unusable = {"between two runs": between, **_by_hand(df, excluded)}
    # The tuning at the first run's start, checked at the last one's end.
    first, last = RunConditions.of_run(rds[0]), RunConditions.of_run(rds[-1])
    held = RunConditions(first.start, last.end, "at the first run's start and the last one's end")
    fitted = fit_plan(
        plan,
        df,
        meta,
        model,
        source=source,
        run=run,
        unusable=unusable,
        pvs=pvs,
        mvs=mvs,
        held=held,
    )
    out.mkdir(parents=True, exist_ok=True)
    write_fit(out, plan, fitted, f"{plan.name} — {len(rds)} runs merged")
    return fitted.doc


def _by_hand(df: pd.DataFrame, excluded: Sequence[TimeSlice]) -> dict[str, npt.NDArray[np.bool_]]:
    """The rows excluded by hand, as :func:`fit_plan`'s ``unusable``."""
    if not excluded:
        return {}
    return {"excluded by hand": excluded_rows(df["time"], excluded)}
