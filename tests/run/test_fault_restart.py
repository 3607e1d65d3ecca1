"""Fault: the DCS's OPC UA server restarts mid-test.

A restart is told apart from an operator takeover: the server's start time changes
(seen on the reconnect) and its source timestamps may go back. When the DCS kept its
state (only its OPC UA server restarted) the agent walks the MV back as after any abort;
when the restart reset the plant to its defaults, the agent cannot account for what it
finds, writes nothing, says so, and leaves the DCS watchdog alone.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from agent.run import (
    AbortCause,
    ReturnStatus,
    RunState,
    WallClock,
    WatchdogFate,
    approve,
    execute,
)
from agent.run.record.events import HeartbeatEvent, IntentEvent, StateEvent
from agent.sim import Mode, Plant, load_plant_file

from .faulting import Action, run_with_faults
from .harness import ROOT, Rig, open_loop_plant, wall_rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def fresh_plant_behind(r: Rig, behind_s: float) -> Plant:
    """The heater as its plant file starts it (TIC-101 in AUTO), its clock ``behind_s``
    behind the plant it replaces: a DCS that restarted from its defaults."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.advance(r.plant.t_s - behind_s)
    return plant


async def test_a_restart_to_defaults_is_not_an_operator_takeover(tmp_path: Path) -> None:
    """Restarted from its defaults (TIC-101 back in AUTO, timestamps 34 s back): the run
    ends as a restart, the MV's state is reported unknown (not the operator's), nothing is
    written after the restart, and the new server's watchdog is not touched."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def restart() -> None:
            await r.restart(fresh_plant_behind(r, 34.0))

        return [(0.0, restart)]

    f = await run_with_faults(tmp_path, faults)
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert f.cause is AbortCause.SERVER_RESTARTED
    (ret,) = f.out.returns
    assert ret.status is ReturnStatus.UNKNOWN
    assert "restarted" in ret.message
    assert "operator has taken over" not in f.out.reason
    events = f.events()
    restart_at = next(
        i
        for i, e in enumerate(events)
        if isinstance(e, StateEvent) and e.state is RunState.RETURNING
    )
    after = events[restart_at:]
    assert not [e for e in after if isinstance(e, IntentEvent | HeartbeatEvent)]
    last = after[-1]
    assert isinstance(last, StateEvent)
    assert last.extra["watchdog"] == WatchdogFate.NOT_OURS.value  # the new server's: count 0


async def test_a_server_restart_that_kept_the_plant_returns_the_mv(tmp_path: Path) -> None:
    """Only the OPC UA server restarted (the DCS kept its values): the run ends as a
    restart, and the OP the agent set is walked back to its value before the test."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def restart() -> None:
            await r.restart()

        return [(0.0, restart)]

    f = await run_with_faults(tmp_path, faults)
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert f.cause is AbortCause.SERVER_RESTARTED
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
    assert f.final.value("TIC-101.MODE") == Mode.MAN


async def test_source_timestamps_going_back_end_the_test_as_a_restart(
    tmp_path: Path,
) -> None:
    """The DCS's clock jumps back 34 s with no reconnect: the monitor calls it a restart
    (not a takeover), the MV, still the agent's, is walked back, and the watchdog — still
    showing this run's count — disarmed, so it cannot trip later and force TIC-101 back
    to MAN over the operator."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def jump() -> None:
            await r.server.shift_clock(-34.0)

        return [(0.0, jump)]

    f = await asyncio.wait_for(run_with_faults(tmp_path, faults), 120)
    assert f.cause is AbortCause.SERVER_RESTARTED, f.out.reason
    assert "went back 28 s" in f.out.reason  # 34 s back, 6 s on: one scan later
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    last = f.events()[-1]
    assert isinstance(last, StateEvent)
    assert last.extra["watchdog"] == WatchdogFate.DISARMED.value
    assert f.final.watchdog is not None
    assert f.final.watchdog.count == 0


async def test_a_restart_to_defaults_on_the_wall_clock(tmp_path: Path) -> None:
    """On the wall clock: the server restarts from its defaults 34 s behind while the OP
    is moved; the agent reconnects, sees the new start time and ends the test as a
    restart — the MV's state unknown, not the operator's, nothing written after."""
    async with asyncio.timeout(60), wall_rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", scan_s=1.0, run={"baseline_s": 2.0})
        clock = WallClock()
        async with asyncio.TaskGroup() as tg:
            approval = approve(plan, "test operator", r.keys, now=clock.now())
            run = tg.create_task(execute(plan, approval, r.dcs, clock, tmp_path, keys=r.keys))
            while (await r.writes.get())[0] != "TIC-101.OP":
                pass  # the first move has reached the plant
            fresh = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
            fresh.advance(r.plant.t_s - 34.0)
            await r.restart(fresh)
        out = run.result()
        writes_after = drain(r.writes)  # what the restarted plant was written
    assert out.abort is not None
    assert out.abort.cause is AbortCause.SERVER_RESTARTED, out.reason
    assert [x.status for x in out.returns] == [ReturnStatus.UNKNOWN]
    assert "operator has taken over" not in out.reason
    assert writes_after == []  # no MV write, no watchdog count on the new server


def drain(queue: asyncio.Queue[tuple[str, float]]) -> list[tuple[str, float]]:
    """What is in ``queue`` now."""
    out = []
    while not queue.empty():
        out.append(queue.get_nowait())
    return out
