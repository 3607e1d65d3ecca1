"""The schedules of one service instance: kept in the database, given to the scheduler,
and fired: a schedule's trigger starts its test only inside its window, clear of
blackouts and under its standing approval, and every fire says what it did.

A schedule that does not validate (an older version's, or put in by SQL) is disabled
with its reason, never fatal to the service's start.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import partial
from typing import Any, Protocol

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.errors import ApprovalError, StepAgentError
from agent.logs import get_logger
from agent.run.kernel.approval import Approval, ApprovalKeys
from agent.run.record.clock import Clock
from agent.service.approvals import runs_left
from agent.service.db import Database
from agent.service.plans import PlanBook
from agent.service.scheduler import Scheduling, checked
from agent.service.schema import ApprovalRow, ScheduleRow
from agent.service.windows import ScheduleSpec, may_start

__all__ = ["ScheduleBook", "ScheduleParts", "StartRun"]

_log = get_logger(__name__)


class StartRun(Protocol):
    """The service's start of a run (:meth:`agent.service.service.Service.start_run`)."""

    async def __call__(
        self, plan_id: str, by: str, *, trigger: str = ..., approval_id: int | None = ...
    ) -> str:
        """Start a run of ``plan_id``; its id."""
        ...


@dataclass(frozen=True)
class ScheduleParts:
    """What the schedules need of their service.

    Attributes
    ----------
    db
        The service's database.
    instance
        Its name.
    plans
        The plans it offers.
    keys
        The key its approvals are signed with.
    clock
        Plant time (a fire's instant).
    start
        Starts a run (its leases, an approval spent).
    audit
        ``(user, action, detail)``: an audit row of the service's own.
    """

    db: Database
    instance: str
    plans: PlanBook
    keys: ApprovalKeys
    clock: Clock
    start: StartRun
    audit: Callable[[str, str, str], None]


class ScheduleBook:
    """The schedules of one instance, and their fires.

    Parameters
    ----------
    parts
        Its service's database, plans, keys, clock, run start and audit.
    """

    def __init__(self, parts: ScheduleParts) -> None:
        self._p = parts
        self.scheduling: Scheduling | None = None

    async def fire(self, schedule_id: int) -> str | None:
        """A schedule's trigger came: start its test if it may start now (inside its
        window, clear of blackouts, under its standing approval); record what happened.
        Never retried: the next fire comes as scheduled. Returns the run's id, if one
        started."""
        p = self._p
        row = await p.db.run(lambda s: s.get(ScheduleRow, schedule_id))
        if row is None or row.instance != p.instance:
            return None
        if row.disabled_reason is not None:  # a job its store kept from before
            if self.scheduling is not None:
                self.scheduling.remove(schedule_id)
            return None
        spec = ScheduleSpec.model_validate(row.spec)
        now = p.clock.now()
        try:
            plan = p.plans.get(spec.plan).valid()
            window = await p.db.run(lambda s: _standing(s, spec.approval_id, p.keys))
            decision = may_start(spec, now, plan.longest_duration_s(), window)
            if not decision.go:
                result = f"not started: {decision.reason}"
                run_id = None
            else:
                run_id = await p.start(
                    spec.plan,
                    "scheduler",
                    trigger=f"schedule {schedule_id}",
                    approval_id=spec.approval_id,
                )
                result = f"started run {run_id}"
        except (StepAgentError, KeyError) as exc:
            run_id, result = None, f"not started: {exc}"
        _log.info("schedule fired", schedule=schedule_id, result=result)
        p.audit("scheduler", f"fire of schedule {schedule_id}", result)  # a run's rows too

        def note(session: Session) -> None:
            r = session.get(ScheduleRow, schedule_id)
            if r is not None:
                r.last_fire_at, r.last_result = now, result

        await p.db.run(note)
        return run_id

    async def add(self, spec: ScheduleSpec, by: str) -> dict[str, Any]:
        """Keep a schedule (its standing approval must exist, for this plan) and set its
        trigger: validated first (:func:`~agent.service.scheduler.checked`: its trigger
        fires at least once), and either both the row and its job are kept or neither.

        Raises
        ------
        ConfigError
            When its trigger never fires.
        ApprovalError
            When the standing approval is not one of this plan.
        """
        await asyncio.to_thread(checked, spec, datetime.now(UTC))
        instance = self._p.instance

        def keep(session: Session) -> int:
            approval = session.get(ApprovalRow, spec.approval_id)
            if approval is None or approval.kind != "standing" or approval.plan != spec.plan:
                raise ApprovalError(
                    f"approval {spec.approval_id} is not a standing approval of {spec.plan}"
                )
            row = ScheduleRow(
                instance=instance,
                plan=spec.plan,
                spec=spec.model_dump(mode="json", by_alias=True),
                created_by=by,
                created_at=datetime.now(UTC),
                last_result="",
            )
            session.add(row)
            session.flush()
            return row.id

        schedule_id = await self._p.db.run(keep)
        if self.scheduling is not None:
            try:
                self.scheduling.put(schedule_id, spec)
            except Exception:  # its job store refused it: the row goes too, then it raises
                await self._p.db.run(lambda s: _drop_schedule(s, schedule_id))
                raise
        return {
            "id": schedule_id,
            **spec.model_dump(mode="json", by_alias=True),
            "next_fire_at": self.next_fire(schedule_id),
            "disabled_reason": None,
        }

    async def remove(self, schedule_id: int) -> bool:
        """Forget a schedule of this instance; False when there is none."""
        instance = self._p.instance

        def drop(session: Session) -> bool:
            row = session.get(ScheduleRow, schedule_id)
            if row is None or row.instance != instance:
                return False
            session.delete(row)
            return True

        gone = await self._p.db.run(drop)
        if gone and self.scheduling is not None:
            self.scheduling.remove(schedule_id)
        return gone

    def next_fire(self, schedule_id: int) -> str | None:
        """When a schedule's trigger comes next, if the scheduler runs."""
        return self.scheduling.next_fire(schedule_id) if self.scheduling is not None else None

    async def schedule_all(self, scheduling: Scheduling) -> int:
        """Give the scheduler every schedule of this instance that validates; returns how
        many. One that does not is disabled with its reason, shown by ``GET /schedules``:
        never fatal to the service's start."""
        self.scheduling = scheduling
        now = datetime.now(UTC)
        instance = self._p.instance

        def load(session: Session) -> list[tuple[int, Any, str | None]]:
            query = select(ScheduleRow).where(ScheduleRow.instance == instance)
            return [(r.id, r.spec, r.disabled_reason) for r in session.scalars(query)]

        given = 0
        for schedule_id, doc, disabled in await self._p.db.run(load):
            if disabled is not None:
                continue
            try:
                spec = await asyncio.to_thread(checked, doc, now)
                scheduling.put(schedule_id, spec)
            except Exception as exc:  # whatever it holds, the service starts without it
                why = (
                    str(exc) if isinstance(exc, StepAgentError) else f"{type(exc).__name__}: {exc}"
                )
                await self._p.db.run(partial(_disable, schedule_id=schedule_id, why=why))
                _log.warning(
                    "schedule disabled: it does not validate", schedule=schedule_id, why=why
                )
                continue
            given += 1
        return given


def _drop_schedule(session: Session, schedule_id: int) -> None:
    row = session.get(ScheduleRow, schedule_id)
    if row is not None:
        session.delete(row)


def _disable(session: Session, schedule_id: int, why: str) -> None:
    row = session.get(ScheduleRow, schedule_id)
    if row is not None:
        row.disabled_reason = why


def _standing(
    session: Session, approval_id: int, keys: ApprovalKeys
) -> tuple[datetime, datetime, int] | None:
    """A standing approval's window and runs left, as signed."""
    row = session.get(ApprovalRow, approval_id)
    if row is None or row.kind != "standing":
        return None
    signed = Approval.from_dict(row.doc)
    return signed.begins_at, signed.expires_at, runs_left(row, keys)
