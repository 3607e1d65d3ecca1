"""Hostile values walked through every route that takes one, on SQLite and PostgreSQL:
NaN and infinities in JSON bodies, integers past int64, NUL bytes in the path, the
query, a body and a form, over-long names. Each is a 4xx with one readable sentence and
an audit row, never a 500."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.service.schema import AuditRow
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import PLAN, service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]
PASSWORD = "eng has a long password"
WINDOW = {"start": "09:00", "end": "15:00"}


@dataclass(frozen=True)
class Case:
    """One hostile request and the status it must get."""

    name: str
    method: str
    path: str
    status: int = 422
    json: Any = None
    content: str | None = None  # a raw JSON body (NaN, Infinity are not JSON Python sends)
    data: dict[str, str] | None = None
    params: dict[str, str] = field(default_factory=dict)
    signed_in: bool = True
    says: str = ""  # a few words the detail must hold


def audit_after(after: int, session: Session) -> list[AuditRow]:
    """The audit rows after row ``after``."""
    return list(session.scalars(select(AuditRow).where(AuditRow.id > after)))


def schedule(**changes: Any) -> dict[str, Any]:
    """A schedule body, with ``changes``."""
    return {
        "plan": PLAN,
        "trigger": {"cron": "0 9 * * mon-fri"},
        "windows": [WINDOW],
        "approval_id": 1,
        **changes,
    }


CASES = [
    Case(
        "cron out of range",
        "POST",
        "/schedules",
        json=schedule(trigger={"cron": "99 99 99 99 99"}),
        says="trigger.cron",
    ),
    Case(
        "cron of words",
        "POST",
        "/schedules",
        json=schedule(trigger={"cron": "a b c d e"}),
        says="trigger.cron",
    ),
    Case(
        "cron that never fires",
        "POST",
        "/schedules",
        json=schedule(trigger={"cron": "0 0 31 2 *"}),
        says="never fires",
    ),
    Case(
        "every_s 1e300",
        "POST",
        "/schedules",
        json=schedule(trigger={"every_s": 1e300}),
        says="trigger.every_s",
    ),
    Case(
        "every_s 0",
        "POST",
        "/schedules",
        json=schedule(trigger={"every_s": 0}),
        says="trigger.every_s",
    ),
    Case(
        "every_s Infinity",
        "POST",
        "/schedules",
        content='{"trigger": {"every_s": Infinity}, "windows": [], "approval_id": 1}',
        says="finite",
    ),
    Case(
        "every_s 1e400",
        "POST",
        "/schedules",
        content='{"trigger": {"every_s": 1e400}}',
        says="too large",
    ),
    Case(
        "a window of no days",
        "POST",
        "/schedules",
        json=schedule(windows=[{**WINDOW, "days": []}]),
        says="at least one day",
    ),
    Case(
        "blackout backwards",
        "POST",
        "/schedules",
        json=schedule(blackouts=[{"from": "2027-01-02T00:00Z", "until": "2027-01-01T00:00Z"}]),
        says="end after",
    ),
    Case(
        "unknown time zone",
        "POST",
        "/schedules",
        json=schedule(timezone="Mars/Olympus"),
        says="time zone",
    ),
    Case(
        "a time zone too long for a file name",
        "POST",
        "/schedules",
        json=schedule(timezone="a" * 60),
        says="time zone",
    ),
    Case("NUL in a time zone", "POST", "/schedules", json=schedule(timezone="UTC\x00"), says="NUL"),
    Case(
        "approval id past int64",
        "POST",
        "/schedules",
        json=schedule(approval_id=2**63),
        says="approval_id",
    ),
    Case("schedule id past int64", "DELETE", "/schedules/9223372036854775808", says="schedule_id"),
    Case("schedule id 0", "DELETE", "/schedules/0", says="schedule_id"),
    Case("model id past int64", "GET", "/models/9223372036854775808", says="model_id"),
    Case(
        "NaN in an approval",
        "POST",
        f"/plans/{PLAN}/approvals",
        content='{"password": "x", "valid_for_h": NaN}',
        says="NaN",
    ),
    Case(
        "-Infinity in an approval",
        "POST",
        f"/plans/{PLAN}/approvals",
        content='{"password": "x", "valid_for_h": -Infinity}',
        says="-Infinity",
    ),
    Case("NUL in a run id", "GET", "/runs/ab%00cd", says="NUL"),
    Case("NUL in a stopped run id", "POST", "/runs/ab%00cd/stop", says="NUL"),
    Case("NUL in a run file's run id", "GET", "/runs/ab%00/files/models.json", says="NUL"),
    Case("NUL in pv=", "GET", "/models", params={"pv": "TIC\x00101.PV"}, says="pv"),
    Case("NUL in a plan to run", "POST", "/runs", json={"plan": "heater\x00"}, says="plan"),
    Case("NUL in a body's key", "POST", "/runs", json={"pl\x00an": PLAN}, says="NUL"),
    Case(
        "a lone surrogate in a body",
        "POST",
        "/runs",
        content='{"plan": "\\ud800"}',
        says="surrogate",
    ),
    Case("not JSON at all", "POST", "/runs", content='{"plan": ', says="not JSON"),
    Case(
        "NUL in a user name",
        "POST",
        "/token",
        data={"username": "eng\x00", "password": "x"},
        signed_in=False,
        says="username",
    ),
    Case(
        "a 209-character user name",
        "POST",
        "/token",
        status=401,
        data={"username": "u" * 209, "password": "x"},
        signed_in=False,
        says="wrong user",
    ),
]


async def test_hostile_values_are_a_4xx_sentence_and_an_audit_row(
    tmp_path: Path, db_url: str
) -> None:
    """Every case of the table is answered with its 4xx and a one-sentence detail
    naming what was wrong, and leaves an audit row with that status (the user's name cut
    to its column); none is a 500."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        eng = await api.user("eng", Role.ENGINEER)
        failures: list[str] = []
        for case in CASES:
            await api.served.service.audit.flush()
            before = await api.served.service.db.run(
                lambda s: s.scalar(select(AuditRow.id).order_by(AuditRow.id.desc()).limit(1))
            )
            r = await api.http.request(
                case.method,
                f"/api/v1{case.path}",
                json=case.json,
                content=case.content,
                data=case.data,
                params=case.params,
                headers={
                    **(eng if case.signed_in else {}),
                    **({"Content-Type": "application/json"} if case.content else {}),
                },
            )
            try:
                body = r.json()
            except ValueError:  # not JSON
                body = None
            detail = body.get("detail") if isinstance(body, dict) else body
            if r.status_code != case.status:
                failures.append(f"{case.name}: {r.status_code} {r.text[:200]}")
                continue
            if not isinstance(detail, str) or "\n" in detail or case.says not in detail:
                failures.append(f"{case.name}: detail {detail!r} lacks {case.says!r}")
                continue
            await api.served.service.audit.flush()
            rows = await api.served.service.db.run(partial(audit_after, before or 0))
            if [row.status for row in rows] != [case.status]:
                failures.append(f"{case.name}: audit rows {[(x.action, x.status) for x in rows]}")
            elif case.status == 422 and not rows[0].detail:
                failures.append(f"{case.name}: its audit row does not say why")
            elif len(rows[0].user) > 80:
                failures.append(f"{case.name}: audit user of {len(rows[0].user)} characters")
        assert not failures, "\n".join(failures)
