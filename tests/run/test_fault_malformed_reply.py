"""Fault: a server's reply to a Read or a Write with the wrong number of results.

A server from another stack (or a proxy in front of it) can answer a request for one
node with no result, or with results for fewer nodes than were asked. On the way back
that is a reply the agent cannot use, like a busy server's refusal: the MV's step is
tried again. Before, it raised a plain ``ValueError`` out of the walk: the return ended
for every MV, each left where the test had moved it.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.run import AbortCause, ReturnStatus, RunState

from .faulting import run_with_faults

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.mark.parametrize("request_kind", ["write", "read"])
async def test_a_reply_with_the_wrong_number_of_results_on_the_way_back_is_tried_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, request_kind: str
) -> None:
    """The operator presses STOP after the first OP move; the return's first ``write``
    (made, then answered with no result) or ``read`` of the OP (answered with no value)
    is a malformed reply. The walk tries again: the OP ends at its value before the
    test, ``returned``."""
    write, read = UaClient.write, UaClient.read
    stop = asyncio.Event()
    moves: list[float] = []
    malformed: list[str] = []

    async def writes(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        answer: list[ua.StatusCode] = await write(self, params)
        if params.NodesToWrite[0].NodeId.Identifier == "TIC-101.OP":
            moves.append(float(params.NodesToWrite[0].Value.Value.Value))
            stop.set()  # the operator's STOP once the first move is made
            if request_kind == "write" and len(moves) == 2 and not malformed:
                malformed.append("write")
                return []  # the return's write made, its result missing
        return answer

    async def reads(self: UaClient, params: ua.ReadParameters) -> list[ua.DataValue]:
        answer: list[ua.DataValue] = await read(self, params)
        ids = [r.NodeId.Identifier for r in params.NodesToRead]
        if request_kind == "read" and stop.is_set() and not malformed and ids == ["TIC-101.OP"]:
            malformed.append("read")
            return answer[:-1]  # a value short
        return answer

    monkeypatch.setattr(UaClient, "write", writes)
    monkeypatch.setattr(UaClient, "read", reads)
    f = await run_with_faults(tmp_path, lambda r: [], stop=stop, fault_after_s=0.0)
    assert malformed == [request_kind], "the malformed reply never came: no fault"
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0, abs=1e-5)
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
