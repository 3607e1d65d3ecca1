"""Fault: a DCS that sends a null timestamp as the DateTime 0 (1601-01-01, OPC UA's
MinDateTime) instead of leaving it out — another stack's habit, for a value it has no
time for (a Bad sensor, a value never stamped).

A timestamp at or before 1601-01-01 is none (OPC UA Part 6, 5.2.2.5): read as 1601, it
was a source time that "went back" 425 years, and the test ended as a DCS restart.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from asyncua import ua

from agent.dcs.reading import reading_of
from agent.run import AbortCause, ReturnStatus

from .faulting import answered_as, run_with_faults, switched_on_at_start

pytestmark = [pytest.mark.integration]

CV = "AIC-103.PV"


def test_a_null_datetime_is_no_timestamp() -> None:
    """A DataValue stamped 1601-01-01 (the DateTime 0) reads with no source or server
    time."""
    dv = ua.DataValue(
        ua.Variant(1.0, ua.VariantType.Double),
        ua.StatusCode(ua.StatusCodes.Good),
        SourceTimestamp=ua.get_win_epoch(),
        ServerTimestamp=ua.get_win_epoch(),
    )
    r = reading_of(dv)
    assert r.source_time is None
    assert r.server_time is None


@pytest.mark.asyncio
async def test_a_bad_cv_stamped_with_a_null_datetime_is_bad_quality_not_a_restart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From 20 min into the test AIC-103.PV reads BadSensorFailure stamped with the
    DateTime 0: the test ends ``bad_quality`` after its Bad scans and the OP is walked
    back. Before, the 1601 stamp was a source time gone back: ``server_restarted``."""

    def answer(dv: ua.DataValue) -> ua.DataValue:
        return ua.DataValue(
            StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure),
            SourceTimestamp=ua.get_win_epoch(),
            ServerTimestamp=dv.ServerTimestamp,
        )

    on = answered_as(monkeypatch, CV, answer)
    f = await run_with_faults(tmp_path, switched_on_at_start(on))
    assert f.cause is AbortCause.BAD_QUALITY, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
