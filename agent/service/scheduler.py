"""Schedules on APScheduler 3 (``AsyncIOScheduler``), its SQLAlchemy job store in the
service's own database (a table per instance: each instance fires only its own).

The scheduler only says *when to look*; whether a test may start then is the service's
decision (:meth:`agent.service.service.Service.fire`, against plant time): inside a
window, clear of blackouts, under the standing approval. A fire the scheduler missed
(the service was down) is coalesced into one and dropped after a minute's grace, and
even a late one is judged against its window, so no test starts late outside it.
"""

from __future__ import annotations

import re
from datetime import UTC
from typing import TYPE_CHECKING

from apscheduler.jobstores.sqlalchemy import SQLAlchemyJobStore
from apscheduler.schedulers.asyncio import AsyncIOScheduler
from apscheduler.triggers.base import BaseTrigger
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger

from agent.logs import get_logger
from agent.service.windows import ScheduleSpec

if TYPE_CHECKING:
    from agent.service.service import Service

__all__ = ["Scheduling", "fire_job"]

_log = get_logger(__name__)
_SERVICES: dict[str, Service] = {}  # instance -> service, for jobs restored from the store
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
    if spec.trigger.cron is not None:
        return CronTrigger.from_crontab(spec.trigger.cron, timezone=spec.timezone)
    assert spec.trigger.every_s is not None  # exactly one of them, validated
    return IntervalTrigger(seconds=spec.trigger.every_s, timezone=UTC)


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

    def start(self, service: Service) -> None:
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
