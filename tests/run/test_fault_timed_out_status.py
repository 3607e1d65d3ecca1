"""Fault: a write whose own result (not the request's) says the server stopped waiting
(``BadTimeout``, ``BadWaitingForResponse``), then carried out anyway.

A server in front of a DCS may answer each operation of a Write with its own status:
a gateway whose controller did not confirm in time says ``BadTimeout`` for that node
and the controller takes the value a moment later. Such a result says the server gave
up waiting, not that the write was refused: read as a refusal, the landing after it was
taken for an operator's value and left, the MV off its value before the test.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.events import ResolvedEvent

from .faulting import Action, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.mark.parametrize("code", ["BadTimeout", "BadWaitingForResponse"])
async def test_a_write_whose_result_says_timed_out_and_that_lands_later_is_walked_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: str
) -> None:
    """The first OP move's own result is ``code``, the move not made yet, and the
    operator presses STOP; the way back reads the OP at its old value, and just after
    that read the DCS makes the move. The landing is the agent's own: walked back, the
    OP ends at its value before the test. Before, the result was taken for the plant's
    refusal (the test ended ``plant_refused``) and the landing for the operator's."""
    original = UaClient.write
    stop = asyncio.Event()
    pending: list[float] = []  # the value the DCS has still to make

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        request = params.NodesToWrite[0]
        if request.NodeId.Identifier == "TIC-101.OP" and not pending:
            pending.append(float(request.Value.Value.Value))
            stop.set()  # the operator's STOP while the write is out
            return [ua.StatusCode(getattr(ua.StatusCodes, code))]
        answer: list[ua.StatusCode] = await original(self, params)
        return answer

    monkeypatch.setattr(UaClient, "write", write)
    landed: list[float] = []

    def faults(r: Rig) -> list[tuple[float, Action]]:
        real = r.dcs.read

        async def read(tags: Any, **options: Any) -> Any:
            answer = await real(tags, **options)
            if pending and not landed and list(tags) == ["TIC-101.OP"]:
                # The controller makes the move just after the OP was read.
                landed.append(pending[0])
                await r.server.operator_write("TIC-101.OP", pending[0])
            return answer

        monkeypatch.setattr(r.dcs, "read", read)
        return []

    f = await run_with_faults(tmp_path, faults, stop=stop, fault_after_s=0.0)
    assert landed, "the timed-out write never landed: the fault did not come"
    assert abs(landed[0] - f.op0) > 1.0
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0, abs=1e-5)
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    resolved = [e for e in f.events() if isinstance(e, ResolvedEvent)]
    assert all(e.ours for e in resolved)
    assert any(e.value == pytest.approx(landed[0]) for e in resolved)
