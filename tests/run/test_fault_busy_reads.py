"""Fault: the DCS answers Read requests with a service fault for a moment (busy).

A service fault (``BadTooManyOperations``) answers the request, not the node: it says
nothing about the MV, and a moment later the same Read is answered. On the way back the
walk took the refused *read* of the MV for "the plant refused the return write" and gave
that MV up at once, although the DCS answered again seconds later and nothing stopped the
write. Only a write the plant refuses (``WriteRejectedError``) gives an MV up now.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.dcs.gateway import WriteGateway
from agent.errors import PlantRejectedError
from agent.run import AbortCause, ReturnStatus, RunState

from .faulting import Action, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

REFUSED = 3  # Read requests the DCS answers with BadTooManyOperations, once it is busy


async def test_a_read_refused_for_a_moment_on_the_way_back_is_tried_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """(No DCS watchdog in the plan.) From 20 min into the test the DCS answers the next
    three Read requests with BadTooManyOperations, then answers again. The test ends
    there (the scan cannot be read), and the OP must still be walked back once the DCS
    answers, well within the return's 120 s: no write of it was ever refused. Instead
    the walk's first read of the OP is refused, the OP is reported ``failed`` ("the
    plant refused the return write") and left where the test had it, the run
    RETURN_PENDING."""
    original = UaClient.read
    busy: list[int] = []  # the Read requests refused so far, once busy

    async def read(self: UaClient, params: ua.ReadParameters) -> list[ua.DataValue]:
        if busy and busy[0] < REFUSED:
            busy[0] += 1
            raise uaerrors.BadTooManyOperations()
        answer: list[ua.DataValue] = await original(self, params)
        return answer

    monkeypatch.setattr(UaClient, "read", read)

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def start() -> None:
            busy.append(0)

        return [(0.0, start)]

    # No DCS watchdog: nothing but the agent puts the OP back.
    f = await run_with_faults(tmp_path, faults, fault_after_s=1200.0, run={"heartbeat": None})
    assert busy, "the busy spell did not come"
    assert f.out.state is not RunState.DONE, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED], (
        f.out.state,
        f.out.returns,
    )
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_read_refused_before_a_move_is_tried_again_next_scan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From 20 min into the test the guard's next two reads of the OP, just before a
    move, are refused (a service fault: the DCS busy). Nothing was sent: the move is
    tried again next scan and the test goes on until the operator stops it, the OP then
    walked back. Before, a refused read ended the test ``plant_refused`` as if the plant
    had refused the write."""
    original = WriteGateway.current
    busy: list[int] = []  # reads refused so far, once busy

    async def current(self: WriteGateway, node: str) -> float:
        if busy and busy[0] < 2 and node == "TIC-101.OP":
            busy[0] += 1
            raise PlantRejectedError(node, "BadTooManyOperations", "read")
        return await original(self, node)

    monkeypatch.setattr(WriteGateway, "current", current)
    stop = asyncio.Event()

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def start() -> None:
            busy.append(0)

        async def press() -> None:
            stop.set()

        return [(0.0, start), (1200.0, press)]

    f = await run_with_faults(tmp_path, faults, stop=stop, fault_after_s=1200.0)
    assert busy == [2], "the reads were not refused"
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
