"""When an unattended test may start: the windows a schedule allows, its blackouts, and
the standing approval it runs under. Pure: no clock of its own, no database.

A schedule is validated whole before anything keeps it: its trigger is built here as
APScheduler builds it (a cron string it cannot parse, an interval that is not a finite
number of seconds between a minute and a year, is refused naming the field), every
window opens on at least one day, every blackout ends after it starts, and its time
zone is known.

A test may start at ``now`` only if it can also *end* inside the same window: the window
must still be open at ``now + duration`` (the plan's longest test), no blackout may
overlap ``[now, now + duration]``, and the standing approval must cover the whole of it
with a run left. A fire that comes late (the service was down) is judged the same way,
so it is never started outside its window.
"""

from __future__ import annotations

from datetime import UTC, datetime, time, timedelta, tzinfo
from typing import Annotated, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from apscheduler.triggers.base import BaseTrigger
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = [
    "EVERY_S_MAX",
    "EVERY_S_MIN",
    "INT64_MAX",
    "Blackout",
    "Decision",
    "ScheduleSpec",
    "Trigger",
    "Window",
    "may_start",
]

Day = Literal["mon", "tue", "wed", "thu", "fri", "sat", "sun"]
DAYS: tuple[Day, ...] = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
EVERY_S_MIN = 60.0  # the shortest interval between looks, s (windows are HH:MM)
EVERY_S_MAX = 366 * 86_400.0  # the longest, s: a year and a day
INT64_MAX = 2**63 - 1  # the largest integer either database keeps (an id's bound)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Window(_Strict):
    """Days of the week and a time of day span, in the schedule's time zone."""

    days: list[Day] = Field(default_factory=lambda: list(DAYS[:5]), max_length=7)
    start: time
    end: time

    @field_validator("days")
    @classmethod
    def _some_day(cls, v: list[Day]) -> list[Day]:
        if not v:
            raise ValueError("a window needs at least one day (with none it never opens)")
        return v

    @model_validator(mode="after")
    def _ordered(self) -> Window:
        if not self.start < self.end:
            raise ValueError(f"start {self.start} must be before end {self.end}")
        return self


class Blackout(_Strict):
    """A period when no test may run (a turnaround, a product change)."""

    start: datetime = Field(alias="from")
    end: datetime = Field(alias="until")

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _ordered(self) -> Blackout:
        if self.start.tzinfo is None or self.end.tzinfo is None:
            raise ValueError("give blackout times with their time zone (…Z or +hh:mm)")
        if not self.start < self.end:
            raise ValueError("a blackout must end after it starts")
        return self


class Trigger(_Strict):
    """When the scheduler looks: a cron expression or a fixed interval."""

    cron: str | None = Field(
        default=None, max_length=200, description="crontab fields, e.g. '0 9 * * mon-fri'"
    )
    every_s: Annotated[float, Field(ge=EVERY_S_MIN, le=EVERY_S_MAX, allow_inf_nan=False)] | None = (
        None
    )

    @field_validator("cron")
    @classmethod
    def _crontab(cls, v: str | None) -> str | None:
        if v is None:
            return v
        if len(v.split()) != 5:
            raise ValueError(f"cron needs 5 fields (minute hour day month weekday): {v!r}")
        try:  # refused here, not when the scheduler is given it
            CronTrigger.from_crontab(v, timezone=UTC)
        except (ValueError, TypeError, OverflowError) as exc:
            raise ValueError(f"cron {v!r} is not a crontab: {exc}") from None
        return v

    @model_validator(mode="after")
    def _one(self) -> Trigger:
        if (self.cron is None) == (self.every_s is None):
            raise ValueError("give exactly one of cron or every_s")
        return self

    def built(self, timezone: tzinfo = UTC) -> BaseTrigger:
        """The APScheduler trigger (a cron in ``timezone``, an interval in UTC); a
        validated trigger always builds."""
        if self.cron is None:
            assert self.every_s is not None  # exactly one of them, validated
            return IntervalTrigger(seconds=self.every_s, timezone=UTC)
        return CronTrigger.from_crontab(self.cron, timezone=timezone)


class ScheduleSpec(_Strict):
    """A schedule as an engineer writes it (the API's body, the database's ``spec``)."""

    plan: str = Field(min_length=1, max_length=120)
    trigger: Trigger
    windows: list[Window] = Field(min_length=1)
    blackouts: list[Blackout] = Field(default_factory=list)
    timezone: str = Field(default="UTC", max_length=64)
    approval_id: int = Field(
        ge=1, le=INT64_MAX, description="the standing approval its runs go under"
    )

    @field_validator("timezone")
    @classmethod
    def _zone(cls, v: str) -> str:
        try:
            ZoneInfo(v)
        except (ZoneInfoNotFoundError, ValueError, OSError):  # OSError: not a zone file
            raise ValueError(f"unknown time zone {v!r}") from None
        return v

    def trigger_built(self) -> BaseTrigger:
        """The APScheduler trigger of the schedule, in its time zone."""
        return self.trigger.built(ZoneInfo(self.timezone))


class Decision(BaseModel):
    """Whether a test may start now, and why not."""

    model_config = ConfigDict(frozen=True)

    go: bool
    reason: str


def _window_at(spec: ScheduleSpec, at: datetime) -> tuple[datetime, datetime] | None:
    """The window open at ``at`` (its start and end as aware datetimes), if any."""
    zone = ZoneInfo(spec.timezone)
    local = at.astimezone(zone)
    day = DAYS[local.weekday()]
    for w in spec.windows:
        start = datetime.combine(local.date(), w.start, zone)
        end = datetime.combine(local.date(), w.end, zone)
        if day in w.days and start <= local < end:
            return start, end
    return None


def may_start(
    spec: ScheduleSpec,
    now: datetime,
    duration_s: float,
    approval: tuple[datetime, datetime, int] | None,
) -> Decision:
    """May the schedule's test start at ``now``?

    Parameters
    ----------
    spec
        The schedule.
    now
        Plant time (aware).
    duration_s
        The plan's longest test, s.
    approval
        The standing approval's ``(valid_from, valid_until, runs_left)``, or ``None``.

    Returns
    -------
    Decision
        ``go`` and, when not, the reason in words.
    """
    ends = now + timedelta(seconds=duration_s)
    window = _window_at(spec, now)
    if window is None:
        return Decision(go=False, reason=f"{now.isoformat()} is outside every window")
    if ends > window[1]:
        return Decision(
            go=False,
            reason=(
                f"a test started at {now.isoformat()} would end at {ends.isoformat()}, after "
                f"its window closes at {window[1].isoformat()}"
            ),
        )
    for b in spec.blackouts:
        if now < b.end and b.start < ends:
            return Decision(
                go=False,
                reason=f"blackout {b.start.isoformat()} .. {b.end.isoformat()} overlaps the test",
            )
    if approval is None:
        return Decision(go=False, reason="no standing approval")
    valid_from, valid_until, runs_left = approval
    if runs_left <= 0:
        return Decision(go=False, reason="the standing approval has no runs left")
    if not valid_from <= now or ends > valid_until:
        return Decision(
            go=False,
            reason=(
                f"the standing approval covers {valid_from.isoformat()} .. "
                f"{valid_until.isoformat()}, not the whole test"
            ),
        )
    return Decision(go=True, reason="inside its window, approved")
