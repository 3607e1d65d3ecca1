"""Fault: a write the server answers "timed out" (BadTimeout), then carries out anyway.

An OPC UA server in front of a DCS (a gateway to its controllers) may give up on a
Write request after its timeout hint and answer ``BadTimeout``, while the controller
takes the value a moment later: the answer says the server stopped waiting, not that
the write will never be made. A read of the MV on the same session before it is made
shows the old value, and proves nothing about a write that is still coming. The answer
comes as the request's service fault, or as the write's own result (``BadTimeout``,
``BadWaitingForResponse``: a gateway answering each node for itself), which was taken
for the plant's refusal (the test ended ``plant_refused``) and the landing after it for
the operator's.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.events import ResolvedEvent

from .faulting import Action, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.mark.parametrize("answer", ["request BadTimeout", "BadTimeout", "BadWaitingForResponse"])
async def test_a_write_answered_bad_timeout_that_lands_after_its_settle_is_walked_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, answer: str
) -> None:
    """The first OP move is answered BadTimeout without being made, and the operator
    presses STOP; the way back reads the OP at its old value (the value before the
    test), and just after that read the DCS makes the move. The landing is the agent's
    own: walked back, the OP ends at its value before the test. Before, the read settled
    the write as not made on its own session, the return said ``returned`` at once, and
    the move landed after it: the OP left 4 % off with the watchdog disarmed."""
    original = UaClient.write
    stop = asyncio.Event()
    pending: list[float] = []  # the value the DCS has still to make

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        request = params.NodesToWrite[0]
        if request.NodeId.Identifier == "TIC-101.OP" and not pending:
            pending.append(float(request.Value.Value.Value))
            stop.set()  # the operator's STOP while the write is out
            if answer.startswith("request"):
                raise uaerrors.BadTimeout()
            return [ua.StatusCode(getattr(ua.StatusCodes, answer))]  # the write's own
        results: list[ua.StatusCode] = await original(self, params)
        return results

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
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0, abs=1e-5)
    # The landing was seen as the agent's own write, never as an operator's value.
    resolved = [e for e in f.events() if isinstance(e, ResolvedEvent)]
    assert all(e.ours for e in resolved)
    assert any(e.value == pytest.approx(landed[0]) for e in resolved)
