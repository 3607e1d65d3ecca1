"""Fault: a write the DCS makes and answers with an Uncertain result (a gateway's
``UncertainEngineeringUnitsExceeded`` for a value it took beyond its engineering range,
another stack's ``Uncertain`` for "accepted, not yet confirmed by the controller").

Only a Bad result says the write was not made. An Uncertain one is no refusal: the
write is in flight, either value the agent's, and the read-back settles it.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.run import AbortCause, ReturnStatus, RunState

from .faulting import Action, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


@pytest.mark.parametrize("answer", ["Uncertain", "UncertainEngineeringUnitsExceeded"])
async def test_a_write_made_and_answered_uncertain_is_the_agents_and_walked_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, answer: str
) -> None:
    """The first OP move after the fault time is made by the DCS and answered Uncertain;
    the test goes on to the operator's STOP and the OP is walked back to its value
    before the test. Before, the answer was taken for the plant's refusal: the test
    ended ``plant_refused``, the move it had made read as the operator's, and the OP was
    left where the agent had put it."""
    original = UaClient.write
    stop = asyncio.Event()
    answered: list[float] = []
    armed = [False]

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        results: list[ua.StatusCode] = await original(self, params)
        request = params.NodesToWrite[0]
        if armed[0] and request.NodeId.Identifier == "TIC-101.OP" and not answered:
            answered.append(float(request.Value.Value.Value))
            return [ua.StatusCode(getattr(ua.StatusCodes, answer))]  # made, and so answered
        return results

    monkeypatch.setattr(UaClient, "write", write)

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def arm() -> None:
            armed[0] = True

        async def end() -> None:
            stop.set()

        return [(0.0, arm), (900.0, end)]

    f = await run_with_faults(tmp_path, faults, stop=stop)
    assert answered, "no move was answered Uncertain: the fault did not come"
    assert f.out.state is RunState.ABORTED, f.out.reason
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0, abs=1e-5)
