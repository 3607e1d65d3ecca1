"""Fault: a historian that answers a window holding no values with ``BadNoData`` (the
specification says ``GoodNoData``; several stacks answer the Bad one) — a held SP
stored on change, a quiet tag.

An empty window is no refusal: the read gives no values, and the gate judges the tag
on what it has (none: a NO-GO naming it), instead of the run failing on the answer.
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.common.utils import Buffer
from asyncua.ua.ua_binary import struct_to_binary

from agent.run import RunState

from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

QUIET = "TIC-101.SP"  # a held set point: nothing stored in the gate's window


def no_data_for(monkeypatch: pytest.MonkeyPatch, tag: str) -> list[int]:
    """Every history read of ``tag`` answered BadNoData; the count of them. Answered on
    the wire (the request's reply), so that both decodings see it: asyncua's and the
    one straight into arrays (:mod:`agent.dcs.historywire`)."""
    original = UaClient._send_request
    answered = [0]

    async def send_request(client: UaClient, request: Any, *args: Any, **kwargs: Any) -> Buffer:
        if (
            isinstance(request, ua.HistoryReadRequest)
            and request.Parameters.NodesToRead[0].NodeId.Identifier == tag
        ):
            answered[0] += 1
            result = ua.HistoryReadResult()
            result.StatusCode = ua.StatusCode(ua.StatusCodes.BadNoData)
            response = ua.HistoryReadResponse()
            response.Results = [result]
            return Buffer(struct_to_binary(response))
        reply: Buffer = await original(client, request, *args, **kwargs)
        return reply

    monkeypatch.setattr(UaClient, "_send_request", send_request)
    return answered


async def test_a_history_window_answered_bad_no_data_is_empty(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``history``, ``history_samples`` and ``history_chunks`` of a tag answered
    BadNoData give no values. Before, each raised PlantRejectedError (BadNoData)."""
    answered = no_data_for(monkeypatch, QUIET)
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        end = r.plant.now
        start = end - timedelta(minutes=30)
        assert await r.dcs.history(QUIET, start, end) == []
        assert len(await r.dcs.history_samples(QUIET, start, end)) == 0
        chunks = [c async for c in r.dcs.history_chunks(QUIET, start, end, 600.0)]
        assert sum(len(c) for c in chunks) == 0
    assert answered[0] >= 3


async def test_a_run_whose_tag_has_no_history_ends_at_its_gate_saying_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """TIC-101.SP's history answered BadNoData (nothing stored): the gate says NO-GO,
    naming the tag with no samples, nothing moved. Before, the run FAILED at its gate
    (``internal_error``: the server answered BadNoData) — and once that read was
    empty, on ``ValueError: operands could not be broadcast together with shapes (0,)
    (991,)``: the loop's control error paired the PV with ``sp[-0:]``, and paired an SP
    stored on change with the PV by sample count, not by time."""
    no_data_for(monkeypatch, QUIET)
    plant = open_loop_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        op0 = plant.value("TIC-101.OP")
        out = await r.execute(plan, tmp_path)
        assert r.plant.value("TIC-101.OP") == op0
    assert out.state is RunState.ABORTED, out.reason
    assert "pre-test gate NO-GO" in out.reason
    assert f"{QUIET}: no samples stored in the window" in out.reason
    assert "BadNoData" not in out.reason
