"""Fault: a second run of the same MV while the first is moving it.

Seen before the leases: both passed the gate, the second took the first's test value as
its "initial", its first move made the first abort as "operator took over", and the OP
was left 1.27 % off. Now the second refuses before it reads anything — by the lease on
one data directory, or, from another data directory, because the DCS watchdog is armed —
and the first finishes and returns the OP as if alone.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from agent.errors import LeaseError
from agent.run import (
    AbortCause,
    ReturnStatus,
    RunOutcome,
    WallClock,
    approve,
    execute,
)

from .faulting import Action, run_with_faults
from .harness import Rig, open_loop_plant, run_dirs, wall_rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_a_second_run_on_the_same_data_directory_is_refused(tmp_path: Path) -> None:
    """Started 2.5 s of plant time after the first has moved the OP: LeaseError naming
    the MV and the first run, no run directory of its own; the first ends as planned
    (here stopped by its operator) with the OP back where it was."""
    stop = asyncio.Event()
    refused: list[LeaseError] = []

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def second() -> None:
            plan = r.plan("heater_tic101_open_loop.yaml")
            try:
                await r.execute(plan, tmp_path)
            except LeaseError as exc:
                refused.append(exc)
            stop.set()

        return [(0.0, second)]

    f = await run_with_faults(tmp_path, faults, stop=stop, fault_after_s=2.5)
    (exc,) = refused
    assert "TIC-101.OP" in str(exc)
    assert "a run of 'TIC-101 open loop'" in str(exc)
    assert run_dirs(tmp_path) == [f.out.run_dir.path]  # the second made none
    assert f.cause is AbortCause.OPERATOR_ABORT
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_second_run_from_another_data_directory_finds_the_watchdog_armed(
    tmp_path: Path,
) -> None:
    """Another agent (its own data directory, so its own leases) starts the same plan:
    it reads the DCS watchdog armed, refuses before its first move (ABORTED, no write),
    and the first run's return is undisturbed."""
    stop = asyncio.Event()
    refused: list[LeaseError] = []

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def other_agent() -> None:
            plan = r.plan("heater_tic101_open_loop.yaml")
            try:
                await r.execute(plan, tmp_path / "other-agent")
            except LeaseError as exc:
                refused.append(exc)
            stop.set()

        return [(0.0, other_agent)]

    f = await run_with_faults(tmp_path / "first", faults, stop=stop, fault_after_s=2.5)
    (exc,) = refused
    assert "WATCHDOG.STATE is 1" in str(exc)
    assert "armed by another agent" in str(exc)
    assert not (tmp_path / "other-agent").exists() or run_dirs(tmp_path / "other-agent") == []
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_two_runs_on_the_wall_clock_the_second_refused(tmp_path: Path) -> None:
    """The same on the wall clock against the free-running heater: a second run started
    once the first's first move has reached the plant is refused; the first, stopped,
    returns the OP to its value before the test."""
    async with asyncio.timeout(60), wall_rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", scan_s=1.0, run={"baseline_s": 2.0})
        op0 = r.plant.value("TIC-101.OP")
        stop = asyncio.Event()
        clock = WallClock()

        async def run(who: str, **kw: object) -> RunOutcome:
            approval = approve(plan, who, r.keys, now=clock.now())
            return await execute(plan, approval, r.dcs, clock, tmp_path, keys=r.keys, stop=stop)

        async with asyncio.TaskGroup() as tg:
            first = tg.create_task(run("first operator"))
            while (await r.writes.get())[0] != "TIC-101.OP":
                pass  # the first move has reached the plant
            with pytest.raises(LeaseError, match=r"TIC-101\.OP"):
                await run("second operator")
            stop.set()
        out = first.result()
        assert r.plant.value("TIC-101.OP") == pytest.approx(op0), (out.reason, out.returns)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.OPERATOR_ABORT
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    assert len(run_dirs(tmp_path)) == 1
