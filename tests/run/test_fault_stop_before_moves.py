"""Fault: the operator's STOP while the run is still checking the plant, before any move.

The admission reads the plan's nodes and the watchdog's state, and the gate every analog
tag's history: a slow DCS or historian can take minutes over them. A STOP then (Ctrl-C,
``POST .../stop``) must end the run there: nothing more read, the DCS watchdog never
armed, nothing written.
"""

from __future__ import annotations

import asyncio
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from agent.run import AbortCause, Journal, ReturnStatus, RunState
from agent.run.kernel.stopswitch import StopSwitch
from agent.run.record.events import HeartbeatEvent, IntentEvent, StateEvent

from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

SLOW_READ_S = 600.0  # how long the historian takes over the first history read, s


async def test_a_stop_during_the_gates_history_reads_ends_the_run_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The operator presses STOP while the gate's first history read is out to a slow
    historian (ten minutes of plant time): the run ends ABORTED ``operator_abort`` at
    once, saying who stopped it, the history read given up; no RUNNING, no watchdog
    armed, no write: the OP said unmoved. Before, the STOP waited for the gate and the
    design to finish, then the agent armed the DCS watchdog — a write after the STOP —
    before ending."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        stop = StopSwitch()
        real = r.dcs.history
        began: list[datetime] = []
        answered: list[datetime] = []

        async def history(tag: str, start: datetime, end: datetime) -> Any:
            if not began:
                began.append(r.clock.now())
                stop.request(AbortCause.OPERATOR_ABORT, "STOP by the operator")
                r.clock.join()  # the historian's own time: plant time goes on meanwhile
                try:
                    await r.clock.sleep_until(began[0] + timedelta(seconds=SLOW_READ_S))
                finally:
                    await r.clock.leave()
                answered.append(r.clock.now())
            return await real(tag, start, end)

        monkeypatch.setattr(r.dcs, "history", history)
        async with asyncio.timeout(60):
            out = await r.execute(plan, tmp_path, stop=stop)
    assert began, "the gate read no history: the fault did not come"
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause is AbortCause.OPERATOR_ABORT
    assert "STOP by the operator" in out.reason
    assert answered == [], "the slow history read was waited for"
    assert [(x.node, x.status) for x in out.returns] == [("TIC-101.OP", ReturnStatus.UNMOVED)]
    events = Journal.read(out.run_dir.journal)
    states = [e.state for e in events if isinstance(e, StateEvent)]
    assert states == [RunState.PRECHECK, RunState.ABORTED]
    assert not [e for e in events if isinstance(e, HeartbeatEvent | IntentEvent)]


async def test_a_stop_during_the_admissions_reads_ends_the_run_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The operator presses STOP while the admission's first read (do the plan's nodes
    exist?) is out to a DCS slow to answer (ten minutes of plant time): the run ends
    ABORTED at its gate at once, the read given up, the OP unmoved. Before, the STOP
    waited for that read and the next (the watchdog's state), up to a request timeout
    each on a plant."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        stop = StopSwitch()
        real = r.dcs.read
        answered: list[datetime] = []

        async def read(tags: list[str]) -> Any:
            if not stop.is_set():
                began = r.clock.now()
                stop.request(AbortCause.OPERATOR_ABORT, "STOP by the operator")
                r.clock.join()  # the DCS's own time: plant time goes on meanwhile
                try:
                    await r.clock.sleep_until(began + timedelta(seconds=SLOW_READ_S))
                finally:
                    await r.clock.leave()
                answered.append(r.clock.now())
            return await real(tags)

        monkeypatch.setattr(r.dcs, "read", read)
        async with asyncio.timeout(60):
            out = await r.execute(plan, tmp_path, stop=stop)
    assert stop.is_set(), "the admission read nothing: the fault did not come"
    assert answered == [], "the slow admission read was waited for"
    assert out.state is RunState.ABORTED, out.reason
    assert "STOP by the operator" in out.reason
    assert [(x.node, x.status) for x in out.returns] == [("TIC-101.OP", ReturnStatus.UNMOVED)]
    events = Journal.read(out.run_dir.journal)
    assert not [e for e in events if isinstance(e, HeartbeatEvent | IntentEvent)]
