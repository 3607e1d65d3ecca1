"""Model-quality monitoring in the service (issue 28): every ``monitor_every_s`` of plant
time, each model approved for use (each pair's current model) is judged on the last
window of routine history, read through OPC UA Historical Access with the plan that
fitted it (:func:`agent.history.window.read_history`; rows where a loop the plan depends
on was out of its mode are no data, :func:`~agent.history.window.mode_rows`).

Each judgement is kept (:class:`~agent.service.schema.MonitorRow`: the window, the
figures, the pair's verdict after it); a pair whose verdict changes gets an audit row;
a pair that turns ``drifting`` gets a **proposed re-test**: a plan file beside the
others, for just the drifting MVs of the plan that fitted them, their priors the models
in use and its ``stop_when`` the precision those models had, which an operator sees,
approves and starts as any other plan. Nothing here writes to a plant or starts a run.

The hourly job is an APScheduler interval job in the service's job store
(:func:`monitor_job`, importable by name); ``POST /api/v1/monitor/check`` judges now.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from typing import Any

import numpy as np
import yaml
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.errors import StepAgentError
from agent.history.monitor import DriftRule, PairState, PathModel, WindowCheck, check_window
from agent.history.verdicts import next_state
from agent.history.window import mode_rows, read_history
from agent.logs import get_logger
from agent.plan import Plan, parse_plan
from agent.service.model_use import approved_models, pair_text
from agent.service.schema import ModelRow, MonitorRow, RetestRow, RunRow, as_utc, iso
from agent.service.service import Service
from agent.signals.plan_design import design_plan

__all__ = ["Judged", "Monitor", "latest_verdicts", "monitor_job", "monitor_of"]

_log = get_logger(__name__)
_MONITORS: dict[str, Monitor] = {}  # instance -> its monitor, for the scheduler's job


@dataclass(frozen=True)
class Judged:
    """One model's judgement in a check: the model, the window's figures, its verdict
    before and after."""

    model_id: int
    pair: str
    check: WindowCheck
    before: str
    after: PairState


class Monitor:
    """The monitoring of one service instance.

    Parameters
    ----------
    service
        The service (its database, plans, DCS, clock and audit log).
    every_s
        The window judged, s of plant time (the job's interval too).
    rule
        When a window differs and a pair drifts.
    """

    def __init__(self, service: Service, every_s: float, rule: DriftRule | None = None) -> None:
        self.service, self.every_s, self.rule = service, every_s, rule or DriftRule()
        self._busy = asyncio.Lock()
        self._last_end: datetime | None = None

    def register(self) -> None:
        """Be the instance's monitor for the scheduler's job."""
        _MONITORS[self.service.instance] = self

    async def check(self, by: str = "monitor") -> list[Judged]:
        """Judge every model in use on the rows since the last check (at most ``every_s``
        of them, plant time; none when less than a tenth of it is new, as when plant time
        has not moved: no row is judged twice); one check at a time."""
        async with self._busy:
            end = self.service.clock.now()
            if self._last_end is None:
                self._last_end = await self.service.db.run(
                    lambda s: _last_end(s, self.service.instance)
                )
            span = self.every_s
            if self._last_end is not None:
                span = min(span, (end - self._last_end).total_seconds())
            if span < 0.1 * self.every_s:
                return []
            groups = await self.service.db.run(lambda s: _groups(s, self.service.instance))
            out: list[Judged] = []
            for plan_id, rows in groups.items():
                try:
                    out.extend(await self._judge_plan(plan_id, rows, end, span))
                except StepAgentError as exc:  # one plan's history unreadable: the others go on
                    _log.warning(
                        "monitoring: a plan's models not judged", plan=plan_id, why=str(exc)
                    )
            await self._record(out, end, by)
            self._last_end = end
            return out

    async def _judge_plan(
        self, plan_id: str, rows: Sequence[_Model], end: datetime, span_s: float
    ) -> list[Judged]:
        """The models of one plan judged on the ``span_s`` before ``end``."""
        entry = self.service.plans.get(plan_id)
        if entry.plan is None:
            raise StepAgentError(f"plan {plan_id}: {entry.error}")
        plan: Plan = entry.plan
        warmup_s = max(r.model.deadtime_s + 4.0 * r.model.lag_s for r in rows)
        start = end - timedelta(seconds=span_s + warmup_s)
        async with self.service.parts.dcs(plan) as dcs:
            records = await read_history(plan, dcs, start, end)
        frame = records.frame
        wrong = mode_rows(plan, frame)
        in_mode = ~np.logical_or.reduce([*wrong.values(), np.zeros(len(frame), dtype=bool)])
        warmup = round(warmup_s / plan.scan_s)
        out = []
        by_pv: dict[str, list[_Model]] = {}
        for r in rows:
            if r.model.pv in frame and r.model.mv in frame:
                by_pv.setdefault(r.model.pv, []).append(r)
        for group in by_pv.values():
            models = [r.model for r in group]
            checks = await asyncio.to_thread(
                check_window, frame, models, plan.scan_s, warmup_rows=warmup, in_mode=in_mode,
                rule=self.rule,
            )  # fmt: skip
            for r, c in zip(group, checks, strict=True):
                before = r.state.verdict if r.state is not None else "not excited"
                out.append(Judged(r.id, r.pair, c, before, next_state(r.state, c, self.rule)))
        return out

    async def _record(self, judged: list[Judged], end: datetime, by: str) -> None:
        """Keep the judgements, audit the changes of verdict, propose the re-tests."""
        instance = self.service.instance

        def keep(session: Session) -> None:
            for j in judged:
                session.add(
                    MonitorRow(
                        instance=instance,
                        model_id=j.model_id,
                        window_start=j.check.start or end,
                        window_end=end,
                        checked_by=by,
                        verdict=j.after.verdict,
                        check=j.check.to_dict(),
                        state=asdict(j.after),
                    )
                )

        await self.service.db.run(keep)
        drifting = []
        for j in judged:
            if j.after.verdict != j.before:
                figure = f": {j.after.figure}" if j.after.verdict == "drifting" else ""
                self.service.audit.put(
                    by, f"model {j.model_id} verdict", 0,
                    f"{j.pair}: {j.before} -> {j.after.verdict}{figure}",
                )  # fmt: skip
                if j.after.verdict == "drifting":
                    drifting.append(j)
        if drifting:
            await self._propose(drifting, end, by)

    async def _propose(self, drifting: list[Judged], end: datetime, by: str) -> None:
        """A re-test plan per source plan, for its drifting MVs."""
        ids = [j.model_id for j in drifting]
        rows = await self.service.db.run(lambda s: _sources(s, ids))
        by_plan: dict[str, list[tuple[ModelRow, Judged]]] = {}
        for j in drifting:
            row, plan_id = rows[j.model_id]
            by_plan.setdefault(plan_id, []).append((row, j))
        for plan_id, pairs in by_plan.items():
            entry = self.service.plans.get(plan_id)
            drifts = [(r.doc, j.after.figure) for r, j in pairs]
            proposal = retest_plan(entry.path.read_text(), drifts)
            if proposal is None:
                continue
            new_id = f"retest_{plan_id}_{end:%Y%m%dT%H%M}"
            try:
                doc, reason = await asyncio.to_thread(_designed, proposal, new_id)
            except StepAgentError as exc:
                self.service.audit.put(by, f"re-test of plan {plan_id} not proposed", 0, str(exc))
                continue
            path = self.service.plans.directory / f"{new_id}.yaml"
            part = path.with_suffix(".part")  # a whole file or none: the plan book lists *.yaml
            part.write_text(yaml.safe_dump(doc, sort_keys=False))
            part.replace(path)
            model_ids = [r.id for r, _ in pairs]

            def note(session: Session, new_id: str = new_id, model_ids: list[int] = model_ids,
                     reason: str = reason, plan_id: str = plan_id) -> None:  # fmt: skip
                session.add(RetestRow(instance=self.service.instance, plan_id=new_id,
                                      source_plan=plan_id, model_ids=model_ids, reason=reason,
                                      proposed_at=end))  # fmt: skip

            await self.service.db.run(note)
            self.service.audit.put(by, f"re-test proposed: plan {new_id}", 0, reason)

    def unregister(self) -> None:
        """No longer the instance's monitor (the service stops)."""
        if _MONITORS.get(self.service.instance) is self:
            del _MONITORS[self.service.instance]


def _designed(proposal: tuple[dict[str, Any], str], plan_id: str) -> tuple[dict[str, Any], str]:
    """The proposed plan validated, and its reason with what its design predicts (each
    MV's recommendation, :func:`agent.signals.plan_design.design_plan`).

    Raises
    ------
    StepAgentError
        The plan is not valid, or its signals cannot be designed inside its limits.
    """
    doc, reason = proposal
    designs = design_plan(parse_plan(doc, plan_id))
    said = "; ".join(f"{d.mv}: {d.recommendation}" for d in designs if d.recommendation)
    return doc, f"{reason}. Design: {said}" if said else reason


@dataclass(frozen=True)
class _Model:
    id: int
    pair: str
    model: PathModel
    state: PairState | None


def _groups(session: Session, instance: str) -> dict[str, list[_Model]]:
    """The instance's models in use by the plan that fitted them, each with its pair's
    state after its last judgement."""
    out: dict[str, list[_Model]] = {}
    for row in approved_models(session, instance).rows:
        run = session.get(RunRow, row.run_id)
        if run is None:
            continue
        try:
            model = PathModel.from_entry(row.doc)
        except StepAgentError:
            continue  # a structure monitoring does not know: left unjudged
        last = session.scalars(
            select(MonitorRow).where(MonitorRow.model_id == row.id).order_by(MonitorRow.id.desc())
        ).first()
        state = PairState(**last.state) if last is not None else None
        out.setdefault(run.plan, []).append(_Model(row.id, pair_text(row), model, state))
    return out


def _last_end(session: Session, instance: str) -> datetime | None:
    """When the instance's last check's window ended (``None``: never checked)."""
    last = session.scalars(
        select(MonitorRow.window_end)
        .where(MonitorRow.instance == instance)
        .order_by(MonitorRow.window_end.desc())
    ).first()
    return as_utc(last) if last is not None else None


def _sources(session: Session, ids: list[int]) -> dict[int, tuple[ModelRow, str]]:
    out = {}
    for i in ids:
        row = session.get(ModelRow, i)
        run = session.get(RunRow, row.run_id) if row is not None else None
        if row is not None and run is not None:
            session.expunge(row)
            out[i] = (row, run.plan)
    return out


def retest_plan(
    plan_text: str, drifting: Sequence[tuple[dict[str, Any], str]]
) -> tuple[dict[str, Any], str] | None:
    """The re-test of a plan's drifting MVs: the plan with only those MVs, each one's
    prior the model in use (gain, deadtime, lag, noise), and ``stop_when`` the gain's
    precision the models had (their narrowest 95 % half-width, within 2..50 %), so the
    test ends once it knows the pair as well as the model did; ``None`` when no drifting
    pair's input is one of the plan's MVs (a DV cannot be tested).

    Parameters
    ----------
    plan_text
        The plan file that fitted the models (YAML).
    drifting
        Each drifting model's ``models.json`` entry and the figure that says how it drifts.

    Returns
    -------
    tuple
        The plan (as YAML's data) and the reason, in words.
    """
    doc = yaml.safe_load(plan_text)
    wanted = {str(e["mv"]): (e, figure) for e, figure in drifting}
    mvs, said, rels = [], [], []
    for mv in doc.get("mvs", []):
        node = f"{mv['tag']}.{mv.get('write', 'OP')}"
        hit = wanted.get(node) or wanted.get(f"{mv['tag']}.OP")
        if hit is None:
            continue
        entry, figure = hit
        prior = {"gain": float(entry["gain"]), "deadtime_s": float(entry["deadtime_s"]),
                 "lag_s": float(entry["lag_s"])}  # fmt: skip
        noise = (entry.get("fit") or {}).get("noise_sd")
        if noise:
            prior["noise_sd"] = float(noise)
        mvs.append({**mv, "prior": prior})
        rel = entry.get("gain_ci95_rel")
        if rel:
            rels.append(float(rel))
        said.append(f"{entry['pv']}/{entry['mv']} {figure}")
    if not mvs:
        return None
    target = min(max(min(rels) if rels else 0.10, 0.02), 0.5)
    doc["mvs"] = mvs
    doc["name"] = f"Re-test of {', '.join(m['tag'] for m in mvs)} (model drifting)"
    doc["description"] = "Proposed by the model-quality monitoring: " + "; ".join(said)
    stop = dict(doc.get("stop_when") or {})
    stop["gain_ci95_rel"] = round(target, 4)
    doc["stop_when"] = stop
    reason = (
        f"{'; '.join(said)}: re-test {', '.join(m['tag'] for m in mvs)} to gain "
        f"±{100 * target:.3g} % (the precision the model had), waiting for an operator's "
        "approval"
    )
    return doc, reason


def latest_verdicts(session: Session, model_ids: Sequence[int]) -> dict[int, dict[str, Any]]:
    """Each model's latest judgement: its verdict, the figure, the window and when."""
    out: dict[int, dict[str, Any]] = {}
    for i in model_ids:
        last = session.scalars(
            select(MonitorRow).where(MonitorRow.model_id == i).order_by(MonitorRow.id.desc())
        ).first()
        if last is not None:
            out[i] = verdict_dict(last)
    return out


def verdict_dict(row: MonitorRow) -> dict[str, Any]:
    """A judgement as the API shows it."""
    return {
        "model_id": row.model_id,
        "verdict": row.verdict,
        "figure": row.state.get("figure", ""),
        "window_start": iso(row.window_start),
        "window_end": iso(row.window_end),
        "checked_by": row.checked_by,
        "check": row.check,
    }


def monitor_of(instance: str) -> Monitor | None:
    """The instance's monitor (``None`` before the service registered one)."""
    return _MONITORS.get(instance)


async def monitor_job(instance: str) -> None:
    """The scheduler's hourly job (importable by name, as its store keeps it)."""
    monitor = _MONITORS.get(instance)
    if monitor is None:
        _log.warning("monitoring fired with no service running", instance=instance)
        return
    await monitor.check()
