"""Fault: a CV reads with an Uncertain status — a value the DCS still sends, but flags
(``UncertainEngineeringUnitsExceeded``: the transmitter past its range,
``UncertainLastUsableValue``, ``UncertainSubNormal``...).

An Uncertain value is not good enough to record, to fit or to judge a takeover on, but
it is the plant's best word on where the CV is: past its limit, the test ends at once,
``cv_limit``, as it would on a good value — not scans later as bad quality, nor never
while the status flickers between Good and Uncertain.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from asyncua import ua

from agent.run import AbortCause, ReturnStatus

from .faulting import answered_as, run_with_faults, switched_on_at_start

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

CV = "AIC-103.PV"  # limits 1.5 .. 6.0 in the plan
PAST_S = 6.5  # the value the Uncertain status comes with: past the CV's high limit


def uncertain_cv(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """From the switch's ``True`` on, every read of :data:`CV` answers Uncertain
    (EngineeringUnitsExceeded) with :data:`PAST_S`."""

    def answer(dv: ua.DataValue) -> ua.DataValue:
        return ua.DataValue(
            ua.Variant(PAST_S, ua.VariantType.Double),
            ua.StatusCode(ua.StatusCodes.UncertainEngineeringUnitsExceeded),
            SourceTimestamp=dv.SourceTimestamp,
            ServerTimestamp=dv.ServerTimestamp,
        )

    return answered_as(monkeypatch, CV, answer)


async def test_an_uncertain_cv_past_its_limit_ends_the_test_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """AIC-103.PV read Uncertain at 6.5 (its high limit 6.0) from 20 min into the test:
    ABORTED ``cv_limit`` at the first such scan, the message naming the status, the OP
    walked back. Before, the value was dropped with the status and the test ended
    ``bad_quality`` three scans later."""
    on = uncertain_cv(monkeypatch)
    f = await run_with_faults(tmp_path, switched_on_at_start(on))
    assert f.cause is AbortCause.CV_LIMIT, f.out.reason
    assert "UncertainEngineeringUnitsExceeded" in f.out.reason
    assert f.last_row_s() < f.t + 3 * 6.0  # the first scan after it, and the return's
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
