"""Fault: a designed move on an Int32 OP whose rounding leaves the approved envelope.

The node holds whole numbers, so every move is sent rounded (54.4 as 54). A designed
level at the edge of the envelope (53.6, the high limit) rounds out of it (54): the guard
refuses that, as it must — and the refusal, a plain ``GuardRefusedError``, ended the test
``internal_error``. The writer now sends the nearest whole number inside the envelope
(53), as the node would have rounded any other move, and ends the test with a clear
cause only when there is none that moves the MV.
"""

from __future__ import annotations

import asyncio
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.run import AbortCause, ReturnStatus
from agent.run.record.events import IntentEvent
from agent.run.tasks import Progress

from .faulting import now, run_with_faults
from .harness import PLANS

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

INT32_OP = {"int32": {"TIC-101.OP"}}  # the served heater's OP an Int32 node


def _mv(**changes: Any) -> list[dict[str, Any]]:
    """The open-loop plan's MV, with changes."""
    plan = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    return [{**plan["mvs"][0], **changes}]


async def test_a_designed_level_the_rounding_takes_out_is_sent_as_the_nearest_whole_number_inside(
    tmp_path: Path,
) -> None:
    """Approved 40 .. 53.6, a PRBS of 3.6 around the OP's 50 (levels 46.4 and 53.6):
    53.6 would be sent as 54, outside the limit; it is sent as 53 instead, every write
    stays inside the limits, and the test goes on until the operator stops it, the OP
    then walked back to 50. Before, the guard's refusal of 54 ended the test
    ``internal_error``."""
    stop = asyncio.Event()
    shown: list[float] = []

    def progress(p: Progress) -> None:
        if p.last_move is not None:
            shown.append(p.last_move.value)

    f = await run_with_faults(
        tmp_path,
        lambda r: [(1200.0, now(stop.set))],
        stop=stop,
        serve=INT32_OP,
        progress=progress,
        fault_after_s=0.0,  # from the first move: the operator stops it 20 min in
        mvs=_mv(high=53.6, signal={"kind": "prbs", "amplitude": 3.6}),
    )
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    sent = [e.value for e in f.events() if isinstance(e, IntentEvent)]
    assert 53.0 in sent, sent
    assert all(40.0 <= v <= 53.6 and v == round(v) for v in sent), sent
    # the progress line shows the value sent, not the one designed
    assert 53.0 in shown, shown
    assert all(v == round(v) for v in shown), shown
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == round(f.op0)


async def test_an_envelope_with_no_whole_number_to_move_to_ends_the_test_saying_so(
    tmp_path: Path,
) -> None:
    """Approved 49.4 .. 50.6 around the OP's 50 (a PRBS of 0.6): each designed level
    rounds out of the limits, and the only whole number inside is 50, where the OP is.
    The test ends ``move_outside_limits`` at the first move, naming the node, the value
    asked, the value it would be sent as and the limit; nothing is written."""
    f = await run_with_faults(
        tmp_path,
        lambda r: [],
        serve=INT32_OP,
        fault_after_s=0.0,
        mvs=_mv(low=49.4, high=50.6, signal={"kind": "prbs", "amplitude": 0.6}),
    )
    assert f.cause is AbortCause.MOVE_OUTSIDE_LIMITS, f.out.reason
    assert f.out.abort is not None
    message = f.out.abort.message
    assert re.search(
        r"TIC-101\.OP: the designed move to (50\.6|49\.4) would be sent as (51|49) .*"
        r"approved (high|low) limit (50\.6|49\.4)",
        message,
    ), message
    assert [e for e in f.events() if isinstance(e, IntentEvent)] == []
    assert [x.status for x in f.out.returns] == [ReturnStatus.UNMOVED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
