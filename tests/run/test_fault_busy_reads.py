"""Fault: the DCS answers Read requests with a service fault for a moment (busy).

A service fault (``BadTooManyOperations``) answers the request, not the node: it says
nothing about the MV, and a moment later the same Read is answered. On the way back the
walk took the refused *read* of the MV for "the plant refused the return write" and gave
that MV up at once, although the DCS answered again seconds later and nothing stopped the
write. Only a write the plant refuses (``WriteRejectedError``) gives an MV up now.

During the test a refused *scan* read ended the test ``internal_error`` (only a lost
connection was expected there); it is now a gap row, like a lost scan, and the monitor
ends the test ``connection_lost`` when the refusals last.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.dcs.client import DcsClient
from agent.dcs.gateway import WriteGateway
from agent.errors import PlantRejectedError
from agent.run import AbortCause, ReturnStatus
from agent.sim import Plant

from .faulting import Action, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


class Busy:
    """The DCS answering every Read request with BadTooManyOperations while a spell
    lasts (a service fault: the request refused, the connection kept)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.on = False
        self.plant: Plant | None = None
        self.refused: list[float] = []  # plant time of each Read refused, s
        original = UaClient.read

        async def read(client: UaClient, params: ua.ReadParameters) -> list[ua.DataValue]:
            if self.on:
                assert self.plant is not None
                self.refused.append(self.plant.t_s)
                raise uaerrors.BadTooManyOperations()
            answer: list[ua.DataValue] = await original(client, params)
            return answer

        monkeypatch.setattr(UaClient, "read", read)

    def spell(self, r: Rig, seconds: float) -> list[tuple[float, Action]]:
        """From the fault time, ``seconds`` of refused Reads (plant time)."""
        self.plant = r.plant

        async def start() -> None:
            self.on = True

        async def end() -> None:
            self.on = False

        return [(0.0, start), (seconds, end)]


async def test_scan_reads_refused_for_a_moment_are_gaps_and_the_test_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From 20 min into the test the DCS refuses every Read for 14 s (the scans at 0, 6
    and 12 s), then answers again: three gap rows naming the refusal, no reconnect (the
    connection stood), and the test goes on until the operator stops it, the OP then
    walked back. Before, the first refused scan read ended the test ``internal_error``."""
    busy = Busy(monkeypatch)
    reconnects: list[int] = []
    original = DcsClient.reconnect

    async def reconnect(self: DcsClient, *args: Any, **kw: Any) -> None:
        reconnects.append(1)
        await original(self, *args, **kw)

    monkeypatch.setattr(DcsClient, "reconnect", reconnect)
    stop = asyncio.Event()

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def press() -> None:
            stop.set()

        return [*busy.spell(r, 14.0), (600.0, press)]

    f = await run_with_faults(tmp_path, faults, stop=stop)
    assert busy.refused, "the busy spell did not come"
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
    status = f.data()["TIC-101.PV.status"]
    gaps = status[status.str.startswith("Gap")]
    assert len(gaps) == 3, list(gaps)
    assert gaps.str.contains("BadTooManyOperations").all(), list(gaps)
    assert gaps.str.contains("ns=2;s=").all(), list(gaps)  # the NodeId as OPC UA writes it
    assert reconnects == []


async def test_scan_reads_refused_for_longer_than_allowed_end_the_test_and_the_way_back_waits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """(No DCS watchdog in the plan.) From 20 min into the test the DCS refuses every
    Read for 60 s (30 s allowed): the test ends ``connection_lost`` naming the refusal,
    and the OP is walked back once the DCS answers, well within the return's 120 s — the
    walk's reads refused meanwhile are tried again, not taken for "the plant refused the
    return write" (only a refused write gives an MV up), and recorded as gap rows, then
    rows. Before, the first refused scan read ended the test ``internal_error``, and the
    first refused read of the return stopped its recording (no ``return`` rows)."""
    busy = Busy(monkeypatch)
    # No DCS watchdog: nothing but the agent puts the OP back.
    f = await run_with_faults(
        tmp_path,
        lambda r: busy.spell(r, 60.0),
        run={"heartbeat": None, "connection_lost_s": 30.0},
    )
    assert f.cause is AbortCause.CONNECTION_LOST, f.out.reason
    assert f.out.abort is not None
    assert "refused" in f.out.abort.message
    assert "BadTooManyOperations" in f.out.abort.message
    assert max(busy.refused) > f.t + 36.0, "no read of the way back was refused"
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED], f.out.returns
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
    # The way back is in the data: gap rows while refused, then the scans read again.
    back = f.data().query("phase == 'return'")["TIC-101.PV.status"]
    assert back.str.contains("BadTooManyOperations").any(), list(back)
    assert (back == "Good").any(), list(back)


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
