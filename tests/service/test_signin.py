"""Sign-in held off the safety path: the password pool answers at once when full, the
limiter locks a name after too many failures until an admin lifts it, the audit log's
backlog is bounded and a flood's refusals counted together, and a STOP sent during a
sign-in flood is answered and its run's final row written within 2 s."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

import agent.service.routes.signin as api_module
from agent.errors import SignInBusyError, SignInLockedError
from agent.service.audit import BACKLOG, AuditLog
from agent.service.db import Database
from agent.service.schema import AuditRow, RunRow
from agent.service.signin import Limiter, PasswordPool, SignInLimits
from agent.service.users import Role
from agent.service.users import authenticate as real_authenticate

from ..run.harness import open_loop_plant
from .harness import config_dir, service

pytestmark = pytest.mark.asyncio
HASH_S = 0.2  # an argon2 check's cost, emulated so that it does not depend on the machine


def _slow_authenticate(session: Session, name: str, password: str) -> Any:
    time.sleep(HASH_S)  # in the thread that checks the password, never the event loop
    return real_authenticate(session, name, password)


async def test_a_full_password_pool_refuses_at_once() -> None:
    """With its one worker busy and its one queue place taken, a third check is refused
    at once (``SignInBusyError`` with ``Retry-After``), and taken again once one ends."""
    pool = PasswordPool(workers=1, queue=1)
    release = threading.Event()
    try:
        async with asyncio.timeout(5):
            first = asyncio.ensure_future(pool.run(lambda: release.wait(5)))
            second = asyncio.ensure_future(pool.run(lambda: release.wait(5)))
            await asyncio.sleep(0.01)
            t0 = time.perf_counter()
            with pytest.raises(SignInBusyError) as refused:
                await pool.run(lambda: True)
            assert time.perf_counter() - t0 < 0.1
            assert refused.value.retry_after_s == 1.0
            release.set()
            assert await first
            assert await second
            assert await pool.run(lambda: "again") == "again"
            assert pool.taken == 0
    finally:
        release.set()
        pool.close()


async def test_a_closed_pool_answers_its_checks_at_once_and_takes_no_more() -> None:
    """Closed (the service stopping) with one check running and one waiting: both are
    answered ``SignInBusyError`` at once (not a cancelled request, not a wait for the
    running hash), so are new ones; the running hash's thread ends by itself."""
    pool = PasswordPool(workers=1, queue=1)
    release = threading.Event()
    try:
        async with asyncio.timeout(5):
            running = asyncio.ensure_future(pool.run(lambda: release.wait(5)))
            waiting = asyncio.ensure_future(pool.run(lambda: True))
            await asyncio.sleep(0.01)
            pool.close()
            for check in (waiting, running):
                with pytest.raises(SignInBusyError, match="stopping"):
                    await check
            with pytest.raises(SignInBusyError, match="stopping"):
                await pool.run(lambda: True)
            assert not release.is_set()  # the running one was answered before its end
    finally:
        release.set()
        pool.close()


async def test_the_limiter_locks_a_name_and_an_address_for_their_lockout() -> None:
    """Five failures of one name lock it (the right password refused too) for the
    lockout, not before; fifty from one address lock the address for every name; both
    lift by themselves when the lockout ends, or when an admin lifts them."""
    now = [0.0]
    limiter = Limiter(SignInLimits(), clock=lambda: now[0])
    for _ in range(4):
        assert limiter.failed("op", "10.0.0.1") == []
        limiter.check("op", "10.0.0.1")
        now[0] += 10.0
    (lock,) = limiter.failed("op", "10.0.0.1")
    assert (lock.kind, lock.key, lock.failures) == ("user", "op", 5)
    with pytest.raises(SignInLockedError, match="user 'op' is locked for 900 s") as locked:
        limiter.check("op", "10.0.0.2")
    assert locked.value.retry_after_s == 900.0
    limiter.check("other", "10.0.0.1")  # another name from the same address
    now[0] += 900.0
    limiter.check("op", "10.0.0.1")  # the lockout over
    for k in range(50):
        limiter.failed(f"name {k}", "10.0.0.3")
    with pytest.raises(SignInLockedError, match=r"address 10\.0\.0\.3"):
        limiter.check("anyone", "10.0.0.3")
    assert [(x.kind, x.key, x.failures) for x in limiter.lockouts()] == [
        ("address", "10.0.0.3", 50)
    ]
    assert limiter.lift("address", "10.0.0.3")
    assert not limiter.lift("address", "10.0.0.3")
    limiter.check("anyone", "10.0.0.3")


async def test_failures_outside_the_window_do_not_count() -> None:
    """Failures 76 s apart (never five within the 300 s window) never lock the name."""
    now = [0.0]
    limiter = Limiter(SignInLimits(max_failures=5, window_s=300.0), clock=lambda: now[0])
    for _ in range(20):
        assert limiter.failed("op", "10.0.0.1") == []
        now[0] += 76.0  # five failures span 304 s: never five within 300 s
    limiter.check("op", "10.0.0.1")


async def test_the_audit_backlog_is_bounded_and_refusals_counted_together(
    database: Database,
) -> None:
    """Rows past the backlog are dropped and said in one row; ten thousand refusals of
    one kind are one row with their number."""
    audit = AuditLog(database, "unit-a")
    for k in range(BACKLOG + 500):
        audit.put("op", f"POST /api/v1/token {k}", 401)
    for _ in range(10_000):
        audit.count("admin from 127.0.0.1", "POST /api/v1/token", 429)
    assert audit.backlog == BACKLOG
    async with asyncio.timeout(30), asyncio.TaskGroup() as tg:
        tg.create_task(audit.run())
        await audit.flush()
        audit.close()

    def rows(session: Session) -> list[tuple[str, int, str]]:
        return [(r.user, r.status, r.detail) for r in session.scalars(select(AuditRow))]

    written = await database.run(rows)
    assert len(written) == BACKLOG + 2
    assert ("-", 0, f"500 audit rows dropped: more than {BACKLOG} were waiting") in written
    counted = [d for u, s, d in written if s == 429]
    assert len(counted) == 1
    assert counted[0].startswith("10000 such attempts since ")


async def test_five_wrong_passwords_lock_the_name_until_an_admin_lifts_it(
    tmp_path: Path, db_url: str
) -> None:
    """Five wrong passwords of ``op``: the sixth attempt, with the right password, is 429
    with ``Retry-After`` and nothing checked; the admin sees and lifts the lockout (which
    is audited once), and the right password is accepted again."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        http = api.http
        await api.user("op", Role.OPERATOR)
        right = {"username": "op", "password": "op has a long password"}
        for _ in range(5):
            r = await http.post("/api/v1/token", data={**right, "password": "a wrong guess"})
            assert r.status_code == 401, r.text
        r = await http.post("/api/v1/token", data=right)
        assert r.status_code == 429, r.text
        assert 890 <= int(r.headers["Retry-After"]) <= 900
        assert "user 'op' is locked for" in r.json()["detail"]
        served = api.served
        assert served.admin_password_file is not None
        admin = await api.login("admin", served.admin_password_file.read_text().strip())
        anonymous = await http.delete("/api/v1/lockouts/users/op")
        assert anonymous.status_code == 401
        listed = (await http.get("/api/v1/lockouts", headers=admin)).json()
        assert [(x["kind"], x["key"], x["failures"]) for x in listed] == [("user", "op", 5)]
        r = await http.delete("/api/v1/lockouts/users/op", headers=admin)
        assert r.status_code == 204, r.text
        r = await http.delete("/api/v1/lockouts/users/op", headers=admin)
        assert r.status_code == 404
        await api.login("op", right["password"])
        await served.service.audit.flush()

        def audited(session: Session) -> list[tuple[str, int]]:
            return [
                (r.action, r.status)
                for r in session.scalars(select(AuditRow).where(AuditRow.action.like("lockout%")))
            ]

        assert await served.service.db.run(audited) == [("lockout of user op", 429)]


async def test_an_approval_password_is_checked_through_the_limiter(
    tmp_path: Path, db_url: str
) -> None:
    """Wrong approval passwords count as failed sign-ins of the signer: after five the
    right one is refused 429 as well (the signature is no second oracle)."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        for _ in range(5):
            r = await api.approve(op, password="a wrong guess")
            assert r.status_code == 401, r.text
        r = await api.approve(op)
        assert r.status_code == 429, r.text
        assert "Retry-After" in r.headers


async def test_a_flood_of_sign_ins_gets_503_at_once_not_a_queue(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Sixteen sign-ins at once, each of another name and each check 0.2 s: the pool
    (2 workers, 8 waiting) checks ten and answers the others 503 with ``Retry-After``,
    before the last of the ten is checked."""
    monkeypatch.setattr(api_module, "authenticate", _slow_authenticate)
    async with service(tmp_path, db_url, open_loop_plant()) as api:

        async def attempt(k: int) -> tuple[int, float, str | None]:
            t0 = time.perf_counter()
            r = await api.http.post(
                "/api/v1/token", data={"username": f"user{k}", "password": "a wrong guess"}
            )
            return r.status_code, time.perf_counter() - t0, r.headers.get("Retry-After")

        got = await asyncio.wait_for(asyncio.gather(*(attempt(k) for k in range(16))), 30)
        codes = sorted(code for code, _, _ in got)
        assert codes == [401] * 10 + [503] * 6, got
        busy = [(s, after) for code, s, after in got if code == 503]
        assert all(after == "1" for _, after in busy)
        checked = max(s for code, s, _ in got if code == 401)  # five rounds of two checks
        assert max(s for s, _ in busy) < checked, got  # not queued behind them


async def test_a_stop_during_a_sign_in_flood_is_answered_and_its_end_written(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Sixteen clients loop wrong sign-ins (each check 0.2 s; each client at most five a
    second, in the test's own loop) while an operator STOPs a running test: the STOP is
    answered within 2 s, and within 2 s of the return the run's catalog row says ABORTED
    with its ``ended_at`` and its events stream ends."""
    monkeypatch.setattr(api_module, "authenticate", _slow_authenticate)
    config = config_dir(tmp_path, max_duration_s=21600.0)
    async with service(tmp_path, db_url, open_loop_plant(), config=config) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        live = api.served.service.live[run_id]
        returned = asyncio.get_running_loop().create_future()

        async def watch() -> None:
            async for event in live.events():
                if event.get("state") == "ABORTED":  # the return done
                    returned.set_result(time.perf_counter())
                    return

        async for event in live.events():
            if event.get("state") == "RUNNING":
                break
        flooding = asyncio.Event()
        answers: list[int] = []
        under_way = asyncio.Event()

        async def flood(k: int) -> None:
            async with httpx.AsyncClient(base_url=api.served.url, timeout=30) as http:
                while not flooding.is_set():
                    r = await http.post(
                        "/api/v1/token", data={"username": f"u{k % 4}", "password": "wrong"}
                    )
                    answers.append(r.status_code)
                    if len(answers) >= 8:
                        under_way.set()
                    await asyncio.sleep(0.2)  # each client at most 5 a second

        engine = create_engine(db_url)  # the test's own connection, not the service's

        def ended() -> tuple[str, bool]:
            with engine.connect() as c:
                row = c.execute(
                    select(RunRow.state, RunRow.ended_at).where(RunRow.id == run_id)
                ).one()
            return row.state, row.ended_at is not None

        try:
            async with asyncio.timeout(60), asyncio.TaskGroup() as tg:
                tg.create_task(watch())
                for k in range(16):
                    tg.create_task(flood(k))
                await under_way.wait()  # the flood at its height
                t0 = time.perf_counter()
                r = await asyncio.wait_for(
                    api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op), 2.0
                )
                assert r.status_code == 202, r.text
                stop_s = time.perf_counter() - t0
                t_return = await asyncio.wait_for(returned, 30)
                await asyncio.wait_for(live.ended.wait(), 2.0)  # its stream's `end`
                final_s = time.perf_counter() - t_return
                state, has_end = await asyncio.to_thread(ended)
                assert (state, has_end) == ("ABORTED", True), (state, has_end, stop_s)
                flooding.set()
        finally:
            engine.dispose()
        assert stop_s < 2.0
        assert final_s < 2.0  # the row written before `end`, within 2 s of the return
        assert set(answers) <= {401, 429, 503}, set(answers)  # wrong, locked out or busy


async def test_the_audit_rows_of_a_flood_are_few(tmp_path: Path, db_url: str) -> None:
    """Two hundred wrong sign-ins of one name: five checked and audited a row each, the
    rest refused 429 and audited as counted rows (one per 5 s), not a row each."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        for _ in range(200):
            await api.http.post("/api/v1/token", data={"username": "admin", "password": "x"})
        await api.served.service.audit.flush()

        def rows(session: Session) -> list[tuple[int, str]]:
            query = select(AuditRow).where(AuditRow.action == "POST /api/v1/token")
            return [(r.status, r.detail) for r in session.scalars(query)]

        written = await api.served.service.db.run(rows)
        assert [s for s, _ in written].count(401) == 5
        counted = [int(d.split()[0]) for s, d in written if s == 429]  # one every 5 s
        assert sum(counted) == 195, written
        total = await api.served.service.db.run(
            lambda s: s.scalar(select(func.count()).select_from(AuditRow))
        )
        assert total is not None
        assert total < 20
