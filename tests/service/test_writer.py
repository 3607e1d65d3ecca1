"""The catalog writer: a run's end waits for its entry to be written, whatever state the
run's task is in, and never waits on a writer that has stopped."""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.orm import Session

import agent.service.service as service_module
from agent.run.runner import RunOutcome
from agent.run.runner import execute as real_execute
from agent.service.catalog import finish_run as real_finish
from agent.service.db import Database
from agent.service.live import DbWriter
from agent.service.schema import RunRow
from agent.service.users import Role

from ..run.harness import open_loop_plant
from .harness import service

pytestmark = pytest.mark.asyncio


def _new_run(session: Session) -> None:
    session.add(
        RunRow(
            id="r1",
            instance="unit-a",
            plan="p",
            trigger="manual",
            requested_by="op",
            state="RUNNING",
            reason="",
            created_at=datetime.now(UTC),
        )
    )


def _ended(session: Session) -> None:
    row = session.get(RunRow, "r1")
    assert row is not None
    row.state, row.cause = "ABORTED", "operator_abort"


def _how_it_ended(session: Session) -> tuple[str, str | None]:
    row = session.get(RunRow, "r1")
    assert row is not None
    return row.state, row.cause


async def _a_child_failed_while_the_group_exited() -> None:
    """What the test's task group does when the operator's STOP ends it: on Python 3.11
    the caller's ``cancelling()`` is left at 1 (cpython#116720)."""

    async def stop_watch() -> None:
        await asyncio.sleep(0)
        raise ValueError("operator abort")

    try:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(stop_watch())
    except* ValueError:
        pass


async def test_the_end_of_a_run_is_written_before_flush_returns(database: Database) -> None:
    """Even from a task whose cancel count a task group left raised, ``flush`` waits
    until the entry says how the run ended."""
    writer = DbWriter(database)
    async with asyncio.timeout(30), asyncio.TaskGroup() as tg:
        tg.create_task(writer.run())
        await _a_child_failed_while_the_group_exited()
        writer.put(_new_run)
        writer.put(_ended)
        await writer.flush()
        assert await database.run(_how_it_ended) == ("ABORTED", "operator_abort")
        writer.close()


async def test_flush_does_not_wait_on_a_writer_that_was_cancelled(database: Database) -> None:
    """The service's task group cancelled (the writer with it): a run's end, flushing,
    returns instead of hanging on updates nobody will apply."""
    writer = DbWriter(database)
    async with asyncio.timeout(30):
        task = asyncio.ensure_future(writer.run())
        await asyncio.sleep(0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        writer.put(_new_run)
        await writer.flush()


async def test_a_stopped_run_is_final_in_the_catalog_when_its_stream_ends(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The run's task left with a raised cancel count (as the test's task group leaves it
    on Python 3.11 when STOP ends it) and a slow catalog: the stream's end still comes
    after the entry says ABORTED by the operator, with the return."""

    async def execute(*args: Any, **kwargs: Any) -> RunOutcome:
        outcome = await real_execute(*args, **kwargs)
        await _a_child_failed_while_the_group_exited()
        return outcome

    def finish_run(session: Session, *args: Any) -> None:
        time.sleep(0.5)  # a busy database (in the writer's thread, not the loop)
        real_finish(session, *args)

    monkeypatch.setattr(service_module, "execute", execute)
    monkeypatch.setattr(service_module, "finish_run", finish_run)
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        await api.under_way(run_id, op)  # in execute, whose end this is about
        run = await api.stop(run_id, op)
        assert (run["state"], run["cause"], run["live"]) == ("ABORTED", "operator_abort", False)
        assert [r["status"] for r in run["returns"]] in (["returned"], ["unmoved"]), run
