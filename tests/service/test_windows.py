"""Schedule windows, pure: a test starts only if it can also end inside its window,
clear of blackouts, under a standing approval with a run left."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from pydantic import ValidationError

from agent.errors import ConfigError
from agent.service.scheduler import checked
from agent.service.windows import ScheduleSpec, may_start

SPEC = ScheduleSpec.model_validate(
    {
        "plan": "heater_tic101_open_loop",
        "trigger": {"cron": "0 9 * * mon-fri"},
        "windows": [
            {"days": ["mon", "tue", "wed", "thu", "fri"], "start": "09:00", "end": "15:00"}
        ],
        "blackouts": [{"from": "2026-01-07T00:00:00Z", "until": "2026-01-08T00:00:00Z"}],
        "approval_id": 1,
    }
)
MON = datetime(2026, 1, 5, tzinfo=UTC)  # a Monday
APPROVED = (MON - timedelta(days=1), MON + timedelta(days=30), 5)
HOUR = 3600.0


@pytest.mark.parametrize(
    ("now", "duration_s", "approval", "go", "why"),
    [
        (MON.replace(hour=9), 4 * HOUR, APPROVED, True, "inside its window"),
        (MON.replace(hour=11), 4 * HOUR, APPROVED, True, "inside its window"),
        (MON.replace(hour=11, minute=1), 4 * HOUR, APPROVED, False, "after its window closes"),
        (MON.replace(hour=8, minute=59), HOUR, APPROVED, False, "outside every window"),
        (MON.replace(hour=15), HOUR, APPROVED, False, "outside every window"),
        (MON.replace(day=10, hour=10), HOUR, APPROVED, False, "outside every window"),  # Sat
        (MON.replace(day=7, hour=10), HOUR, APPROVED, False, "blackout"),
        (MON.replace(day=6, hour=10), 14 * HOUR, APPROVED, False, "after its window"),
        (MON.replace(hour=10), HOUR, None, False, "no standing approval"),
        (MON.replace(hour=10), HOUR, (APPROVED[0], APPROVED[1], 0), False, "no runs left"),
        (
            MON.replace(hour=10),
            HOUR,
            (MON, MON.replace(hour=10, minute=30), 5),
            False,
            "not the whole",
        ),
    ],
)
def test_a_test_starts_only_inside_its_window(
    now: datetime,
    duration_s: float,
    approval: tuple[datetime, datetime, int] | None,
    go: bool,
    why: str,
) -> None:
    """Each case: whether a test may start, and the reason given."""
    d = may_start(SPEC, now, duration_s, approval)
    assert d.go is go
    assert why in d.reason


def test_windows_follow_the_schedules_time_zone() -> None:
    """09:00-15:00 in Europe/Amsterdam is 08:00-14:00 UTC in winter."""
    spec = SPEC.model_copy(update={"timezone": "Europe/Amsterdam", "blackouts": []})
    assert may_start(spec, MON.replace(hour=8), HOUR, APPROVED).go
    assert not may_start(spec, MON.replace(hour=13, minute=30), HOUR, APPROVED).go


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"trigger": {"cron": "0 9 * *"}}, "cron needs 5 fields"),
        ({"trigger": {}}, "exactly one of"),
        ({"windows": []}, "at least 1"),
        ({"windows": [{"start": "15:00", "end": "09:00"}]}, "must be before end"),
        ({"timezone": "Mars/Olympus"}, "unknown time zone"),
        (
            {"blackouts": [{"from": "2026-01-07T00:00:00", "until": "2026-01-08T00:00:00"}]},
            "time zone",
        ),
        (
            {"blackouts": [{"from": "2026-01-08T00:00:00Z", "until": "2026-01-07T00:00:00Z"}]},
            "must end after it starts",
        ),
        ({"trigger": {"cron": "99 99 99 99 99"}}, "higher than the maximum"),
        ({"trigger": {"cron": "a b c d e"}}, "is not a crontab"),
        ({"trigger": {"cron": "0 9 * * nope"}}, "is not a crontab"),
        ({"trigger": {"every_s": 1e300}}, "less than or equal to 31622400"),
        ({"trigger": {"every_s": float("inf")}}, "finite number"),
        ({"trigger": {"every_s": float("nan")}}, "finite number"),
        ({"trigger": {"every_s": 0}}, "greater than or equal to 60"),
        ({"trigger": {"every_s": -3600}}, "greater than or equal to 60"),
        ({"windows": [{"days": [], "start": "09:00", "end": "15:00"}]}, "at least one day"),
        ({"timezone": "a" * 60}, "unknown time zone"),  # too long for a zone file's name
        ({"timezone": "Europe"}, "unknown time zone"),  # a directory of zones
        ({"approval_id": 2**63}, "less than or equal to 9223372036854775807"),
    ],
)
def test_a_bad_schedule_is_refused_naming_what(change: dict[str, object], field: str) -> None:
    """One message naming what is wrong."""
    data = SPEC.model_dump(mode="json", by_alias=True) | change
    with pytest.raises(ValidationError, match=field):
        ScheduleSpec.model_validate(data)


def test_a_cron_that_never_fires_is_refused_by_the_check() -> None:
    """February 30th never comes: the check refuses it, naming the cron; a weekday cron
    passes."""
    never = SPEC.model_dump(mode="json", by_alias=True) | {"trigger": {"cron": "0 0 30 2 *"}}
    with pytest.raises(ConfigError, match=r"trigger.cron = '0 0 30 2 \*': it never fires"):
        checked(never, MON)
    assert checked(SPEC.model_dump(mode="json", by_alias=True), MON) == SPEC


def test_the_check_of_a_stored_spec_says_what_in_one_sentence() -> None:
    """A stored spec that no longer validates is a ConfigError naming its field and
    value (what the service disables it with), not a pydantic traceback."""
    stored = SPEC.model_dump(mode="json", by_alias=True) | {"trigger": {"every_s": 1e300}}
    with pytest.raises(ConfigError) as got:
        checked(stored, MON)
    assert str(got.value) == (
        "schedule: trigger.every_s = 1e+300: Input should be less than or equal to 31622400"
    )
