"""The agent as a process: killed with SIGKILL mid-test and started again, or stopped with
SIGTERM. The simulated heater is served here in lockstep; the agent process drives its
clock over OPC UA (``stepagent run --lockstep``)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path

import pytest
import yaml

from agent.run import Journal, RunState
from agent.run.record.events import Event, IntentEvent, StateEvent, WrittenEvent
from agent.run.record.runstate import FINAL
from agent.sim import Plant

from .harness import PLANS, Rig, open_loop_plant, rig, run_dirs

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

POLL_S = 0.05  # how often the test looks at the agent's journal (a poll, not a timing)


def _plan_file(r: Rig, tmp_path: Path) -> Path:
    data = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    data["server"] = {"endpoint": r.server.endpoint, "policy": "None", "mode": "None"}
    data["server"]["username"] = None
    # A write in flight when the server restarts is given up at the reconnect and may
    # still land until its old session is gone: 1.5 session timeouts (+ 2 s). The default
    # 60 s made a restart test wait 92 s when the restart met a write (CI, loaded).
    data.setdefault("run", {})["connection"] = {"session_timeout_s": 10.0}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


async def _agent(tmp_path: Path, *args: str) -> asyncio.subprocess.Process:
    env = {
        **os.environ,
        "STEPAGENT_DATA_DIR": str(tmp_path / "data"),
        "STEPAGENT_LOG_LEVEL": "warning",
    }
    with (tmp_path / "agent.log").open("ab") as log:
        return await asyncio.create_subprocess_exec(
            sys.executable, "-m", "agent.cli", *args, env=env, stdout=log, stderr=log
        )


def _journal(tmp_path: Path) -> Path | None:
    found = sorted((tmp_path / "data" / "runs").glob("*/journal.jsonl"))
    return found[0] if found else None


async def _until_written(tmp_path: Path, writes: int) -> Path:
    """Wait until the agent's journal holds ``writes`` confirmed MV writes."""
    while True:
        path = await asyncio.to_thread(_journal, tmp_path)
        if path is not None:
            records = await asyncio.to_thread(Journal.read, path)
            if sum(isinstance(x, WrittenEvent) for x in records) >= writes:
                return path
        await asyncio.sleep(POLL_S)


async def _kill_mid_test(r: Rig, tmp_path: Path) -> Path:
    plan = _plan_file(r, tmp_path)
    proc = await _agent(tmp_path, "run", str(plan), "--approve-as", "tester", "--yes", "--lockstep")
    journal = await _until_written(tmp_path, 3)
    proc.send_signal(signal.SIGKILL)
    assert await proc.wait() == -signal.SIGKILL
    return journal


def _last_state(journal: Path) -> StateEvent:
    return [x for x in Journal.read(journal) if isinstance(x, StateEvent)][-1]


def _after_recovery(journal: Path) -> list[Event]:
    records = Journal.read(journal)
    return records[[x.kind for x in records].index("recovery") :]


async def test_sigkill_mid_test_then_recover_returns_the_mv(tmp_path: Path) -> None:
    """Killed mid-test, the run is found from its journal and the OP written back."""
    plant: Plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        journal = await _kill_mid_test(r, tmp_path)
        assert _last_state(journal).state is RunState.RUNNING
        assert plant.value("TIC-101.OP") != pytest.approx(op0)
        proc = await _agent(tmp_path, "recover", "--lockstep")
        assert await proc.wait() == 0, (tmp_path / "agent.log").read_text()
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    last = _last_state(journal)
    assert last.state is RunState.ABORTED
    assert "recovered" in last.reason
    assert [x.kind for x in Journal.read(journal)].count("recovery") == 1


async def test_sigkill_then_the_dcs_watchdog_returns_and_recovery_writes_nothing(
    tmp_path: Path,
) -> None:
    """The host dies and stays dead: the DCS sheds the agent; recovery finds the loop back."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        journal = await _kill_mid_test(r, tmp_path)
        await r.server.advance(120.0)  # two minutes with nobody refreshing the watchdog
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
        proc = await _agent(tmp_path, "recover", "--lockstep")
        assert await proc.wait() == 0, (tmp_path / "agent.log").read_text()
    after = _after_recovery(journal)
    assert [x for x in after if isinstance(x, IntentEvent)] == []
    last = after[-1]
    assert isinstance(last, StateEvent)
    assert last.extra["returns"][0]["status"] == "already_back"


async def test_sigterm_aborts_through_the_return(tmp_path: Path) -> None:
    """SIGTERM is an operator abort: OP back, exit status 1, journal ABORTED."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        plan = _plan_file(r, tmp_path)
        proc = await _agent(
            tmp_path, "run", str(plan), "--approve-as", "tester", "--yes", "--lockstep"
        )
        journal = await _until_written(tmp_path, 3)
        proc.send_signal(signal.SIGTERM)
        assert await proc.wait() == 1, (tmp_path / "agent.log").read_text()
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    _assert_aborted_and_returned(journal, "operator_abort")


def _assert_aborted_and_returned(
    journal: Path, cause: str, back: tuple[str, ...] = ("returned",)
) -> None:
    """The journal ends ABORTED for ``cause`` with the OP back (``back``: the statuses
    that say so)."""
    last = _last_state(journal)
    assert last.state is RunState.ABORTED
    assert last.extra["cause"] == cause
    assert last.extra["returns"][0]["status"] in back


async def _until_finished(journal: Path) -> StateEvent:
    """Wait until the journal's last state is a final one; return that record."""
    while True:
        last = await asyncio.to_thread(_last_state, journal)
        if last.state in FINAL:
            return last
        await asyncio.sleep(POLL_S)


async def test_the_next_run_recovers_a_killed_one_before_it_starts(tmp_path: Path) -> None:
    """`stepagent run` after a SIGKILL first returns the dead run's OP, then tests anew."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        journal = await _kill_mid_test(r, tmp_path)
        plan = tmp_path / "plan.yaml"
        proc = await _agent(
            tmp_path, "run", str(plan), "--approve-as", "tester", "--yes", "--lockstep"
        )
        last = await _until_finished(journal)
        proc.send_signal(signal.SIGTERM)
        assert await proc.wait() == 1, (tmp_path / "agent.log").read_text()
    assert last.state is RunState.ABORTED
    back = [x for x in _after_recovery(journal) if isinstance(x, WrittenEvent)]
    assert back
    assert back[-1].read_back == pytest.approx(op0)
    assert plant.value("TIC-101.OP") == pytest.approx(op0)  # and the new run's own return
    runs = run_dirs(tmp_path / "data" / "runs")
    assert len(runs) == 2  # the dead run, and the new one that then started


async def test_a_server_restart_under_a_lockstep_agent_ends_the_test_and_returns_the_mv(
    tmp_path: Path,
) -> None:
    """`stepagent run --lockstep` drives plant time over OPC UA: the server restarts (the
    plant kept), the agent reconnects instead of failing, ends the test as a restart and
    walks the OP back; exit 1, journal ABORTED."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        plan = _plan_file(r, tmp_path)
        proc = await _agent(
            tmp_path, "run", str(plan), "--approve-as", "tester", "--yes", "--lockstep"
        )
        journal = await _until_written(tmp_path, 3)
        await r.restart()
        assert await proc.wait() == 1, (tmp_path / "agent.log").read_text()
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    # After a DCS restart the agent no longer refreshes the watchdog (by design): whether
    # its walk or the DCS's watchdog puts the OP back first depends on where in the
    # heartbeat cycle the restart lands (wall-clock timing of this test); back it is.
    _assert_aborted_and_returned(journal, "server_restarted", back=("returned", "already_back"))


async def test_a_plan_approved_beforehand_runs_with_that_approval(tmp_path: Path) -> None:
    """`stepagent approve` first, then `stepagent run PLAN` (no --approve-as): the run
    carries exactly the stored, signed approval; SIGTERM still returns the OP."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(120), rig(plant) as r:
        plan = _plan_file(r, tmp_path)
        approve = await _agent(tmp_path, "approve", str(plan), "--as", "J. Operator", "--yes")
        assert await approve.wait() == 0, (tmp_path / "agent.log").read_text()
        proc = await _agent(tmp_path, "run", str(plan), "--lockstep")
        journal = await _until_written(tmp_path, 2)
        proc.send_signal(signal.SIGTERM)
        assert await proc.wait() == 1, (tmp_path / "agent.log").read_text()
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    (stored,) = (tmp_path / "data" / "approvals").glob("*.json")
    assert json.loads((journal.parent / "approval.json").read_text()) == json.loads(
        stored.read_text()
    )
