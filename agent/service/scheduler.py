"""Schedules on APScheduler 3 (``AsyncIOScheduler``), its SQLAlchemy job store in the
service's own database (a table per instance: each instance fires only its own).

The scheduler only says *when to look*; whether a test may start then is the service's
decision (:meth:`agent.service.schedule_book.ScheduleBook.fire`, against plant time): inside a
window, clear of blackouts, under the standing approval. A fire the scheduler missed
(the service was down) is coalesced into one and dropped after a minute's grace, and
even a late one is judged against its window, so no test starts late outside it.
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Any, Protocol

from apscheduler.jobstores.sqlalchemy import SQLAlchemyJobStore
from apscheduler.schedulers.asyncio import AsyncIOScheduler
from apscheduler.triggers.base import BaseTrigger
from pydantic import ValidationError

from agent.errors import ConfigError
from agent.logs import get_logger
from agent.service.inputs import first_error
from agent.service.windows import ScheduleSpec

__all__ = ["FireTarget", "Scheduling", "checked", "fire_job", "trigger_of"]


class FireTarget(Protocol):
    """What the scheduler needs of the service: to be told a schedule fired
    (:meth:`agent.service.schedule_book.ScheduleBook.fire`; it decides whether a test
    starts)."""

    async def fire(self, schedule_id: int, /) -> object:
        """A schedule's trigger came; what it returns the scheduler does not read."""
        ...


_log = get_logger(__name__)
_SERVICES: dict[str, FireTarget] = {}  # instance -> service, for jobs restored from the store
MISFIRE_GRACE_S = 60


async def fire_job(instance: str, schedule_id: int) -> None:
    """The scheduler's job (importable by name, as its store keeps it)."""
    service = _SERVICES.get(instance)
    if service is None:
        _log.warning("schedule fired with no service running", schedule=schedule_id)
        return
    await service.fire(schedule_id)


def trigger_of(spec: ScheduleSpec) -> BaseTrigger:
    """The APScheduler trigger of a schedule."""
    return spec.trigger_built()


def checked(doc: Any, now: datetime) -> ScheduleSpec:
    """A schedule (as posted, or as stored), validated as the scheduler will need it: the
    whole spec, and a trigger that fires at least once after ``now``.

    Blocking for up to a second (a cron that can never match, ``0 0 31 2 *``, is searched
    to the end of APScheduler's calendar): call it from a worker thread.

    Raises
    ------
    ConfigError
        Naming the field, the value and why, in one sentence.
    """
    try:
        spec = doc if isinstance(doc, ScheduleSpec) else ScheduleSpec.model_validate(doc)
    except ValidationError as exc:
        field, value, why = first_error(exc.errors())
        raise ConfigError("schedule", field, None if value is ... else value, why) from None
    if trigger_of(spec).get_next_fire_time(None, now) is None:
        raise ConfigError(
            "schedule", "trigger.cron", spec.trigger.cron, "it never fires (no such date)"
        )
    return spec


class Scheduling:
    """The scheduler of one instance.

    Parameters
    ----------
    db_url
        The service's database (its job store goes there).
    instance
        This instance's name.
    """

    def __init__(self, db_url: str, instance: str) -> None:
        self.instance = instance
        table = "apscheduler_jobs_" + re.sub(r"[^a-z0-9]+", "_", instance.lower())[:40]
        self.scheduler = AsyncIOScheduler(
            jobstores={"default": SQLAlchemyJobStore(url=db_url, tablename=table)},
            job_defaults={
                "coalesce": True,
                "misfire_grace_time": MISFIRE_GRACE_S,
                "max_instances": 1,
            },
            timezone=UTC,
        )

    def start(self, service: FireTarget) -> None:
        """Start firing (after the service's recovery)."""
        _SERVICES[self.instance] = service
        self.scheduler.start()

    def shutdown(self) -> None:
        """Stop firing (running tests are the service's to stop)."""
        if self.scheduler.running:
            self.scheduler.shutdown(wait=False)
        _SERVICES.pop(self.instance, None)

    @property
    def running(self) -> bool:
        """The scheduler is firing."""
        return bool(self.scheduler.running)

    def put(self, schedule_id: int, spec: ScheduleSpec) -> None:
        """Add (or replace) a schedule's job."""
        self.scheduler.add_job(
            fire_job,
            trigger_of(spec),
            args=[self.instance, schedule_id],
            id=f"schedule-{schedule_id}",
            replace_existing=True,
        )

    def put_monitoring(self, every_s: float) -> None:
        """The model-quality monitoring's job every ``every_s`` (wall-clock), s; none for 0
        (:func:`agent.service.monitoring.monitor_job`)."""
        job_id = "monitoring"
        if every_s <= 0:
            if self.scheduler.get_job(job_id) is not None:
                self.scheduler.remove_job(job_id)
            return
        self.scheduler.add_job(
            "agent.service.monitoring:monitor_job",
            "interval",
            seconds=every_s,
            args=[self.instance],
            id=job_id,
            replace_existing=True,
        )

    def remove(self, schedule_id: int) -> None:
        """Remove a schedule's job (quietly when it has none)."""
        job = self.scheduler.get_job(f"schedule-{schedule_id}")
        if job is not None:
            job.remove()

    def next_fire(self, schedule_id: int) -> str | None:
        """When the schedule's trigger comes next (ISO), if it is scheduled."""
        job = self.scheduler.get_job(f"schedule-{schedule_id}")
        when = getattr(job, "next_run_time", None) if job is not None else None
        return when.isoformat() if when is not None else None
