"""Fault: the DCS refuses the agent's watchdog writes, or the reads around them.

A watchdog write refused by its own status (the node made read-only, access denied) will
never be delivered: the DCS's watchdog then trips and its own fallback takes over the
loops, which need not put the MVs back where they were. The agent ends the test first,
``plant_refused``, and walks the MVs back itself (before, the test ended
``internal_error``). A refusal of the request (a service fault, the DCS busy) says
nothing about the next one: the write is in flight, and the next interval tries again.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.run import AbortCause, Journal, ReturnStatus, RunState
from agent.run.record.events import HeartbeatEvent, IntentEvent

from .faulting import Action, run_with_faults
from .harness import Rig, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

WATCHDOG = "WATCHDOG.COUNT"


def refuse_watchdog(
    monkeypatch: pytest.MonkeyPatch, answer: ua.StatusCode | Exception
) -> list[int]:
    """Once switched on (the returned list's first entry set to 1), every write of the
    watchdog node is answered ``answer`` (a status of its own, or a service fault raised);
    the switch's list counts them after it."""
    state = [0, 0]
    original = UaClient.write

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        if state[0] and params.NodesToWrite[0].NodeId.Identifier == WATCHDOG:
            state[1] += 1
            if isinstance(answer, Exception):
                raise answer
            return [answer]
        result: list[ua.StatusCode] = await original(self, params)
        return result

    monkeypatch.setattr(UaClient, "write", write)
    return state


def switch_on(state: list[int]) -> Action:
    async def act() -> None:
        state[0] = 1

    return act


async def test_a_watchdog_write_the_dcs_refuses_ends_the_test_and_the_mvs_go_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """BadNotWritable on every watchdog write from the fault time: the test ends
    ``plant_refused`` saying so, ABORTED with the OP walked back."""
    state = refuse_watchdog(monkeypatch, ua.StatusCode(ua.StatusCodes.BadNotWritable))
    f = await run_with_faults(tmp_path, lambda r: [(0.0, switch_on(state))])
    assert f.cause is AbortCause.PLANT_REFUSED, f.out.reason
    assert f.out.abort is not None
    assert "the DCS refused the watchdog write" in f.out.abort.message
    assert "BadNotWritable" in f.out.abort.message
    assert f.out.state is RunState.ABORTED
    # the disarm (count 0) is refused as well: the run says so rather than claim it
    assert f.events()[-1].to_record()["watchdog"] == "not_disarmed"
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_watchdog_write_refused_for_a_moment_is_sent_again_next_interval(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """BadTooManyOperations on the watchdog's writes for 25 s (two or three intervals of
    10 s): the test goes on, the count is sent again after it, and the operator's stop
    ends it with the OP returned."""
    state = refuse_watchdog(monkeypatch, uaerrors.BadTooManyOperations())
    stop = asyncio.Event()

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def off() -> None:
            state[0] = 0

        async def press() -> None:
            stop.set()

        return [(0.0, switch_on(state)), (25.0, off), (120.0, press)]

    f = await run_with_faults(tmp_path, faults, stop=stop)
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert state[1] >= 2  # refused more than once, and the test went on
    beats = [e for e in f.events() if isinstance(e, HeartbeatEvent) and e.value != 0]
    late = [e for e in beats if (e.t - f.plant.start).total_seconds() > f.t + 30.0]
    assert late  # sent again once the DCS took them
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_watchdog_the_dcs_will_not_arm_ends_the_run_before_anything_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """BadNotWritable on the watchdog from the start: its first count, at readiness,
    is refused. The run ends ABORTED ``plant_refused`` before the first move, saying so,
    the OP never written (before, a FAILED run, ``internal_error``)."""
    state = refuse_watchdog(monkeypatch, ua.StatusCode(ua.StatusCodes.BadNotWritable))
    state[0] = 1
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with rig(plant) as r, asyncio.timeout(120):
        out = await r.execute(r.plan("heater_tic101_open_loop.yaml"), tmp_path)
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause is AbortCause.PLANT_REFUSED
    assert "before the first move" in out.abort.message
    assert "BadNotWritable" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.UNMOVED]
    assert plant.value("TIC-101.OP") == op0
    assert not [e for e in Journal.read(out.run_dir.journal) if isinstance(e, IntentEvent)]
