"""The way back watches the CVs: a CV that was inside its limits when the return began
and crosses one on the way stops the walk (the return itself is pushing it), the run
stays recoverable and the DCS watchdog armed; a CV already outside when the return began
(the reason for it) does not stop the cure."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import pytest

from agent.dcs.client import Reading
from agent.errors import TransportError
from agent.run import Guard, Journal, ReturnReport, ReturnStatus, WatchdogFate
from agent.run.kernel.returning import CvWatch, return_and_release

from ..fakes import FakeClock, FakeGateway, one_mv_plan

pytestmark = pytest.mark.asyncio


async def walk_back(
    tmp_path: Path, high: float, *, first_read_fails: bool = False, uncertain: bool = False
) -> tuple[FakeGateway, ReturnReport]:
    """The OP moved 40 -> 60 by the test; the CV follows it at once, 2.5 °C per % down
    (its first read failing, when asked: a return begun with the connection lost; read
    Uncertain, when asked, the value kept apart as the DCS flags it)."""
    plan = one_mv_plan(
        30.0,
        70.0,
        5.0,
        cvs=[{"tag": "TIC-101.PV", "low": 320.0, "high": high}],
        run={"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}},
    )
    gw = FakeGateway(40.0)
    reads = [0]

    async def read(tags: Sequence[str]) -> Mapping[str, Reading]:
        reads[0] += 1
        if first_read_fails and reads[0] == 1:
            raise TransportError("read failed (connection lost)")
        pv = 330.0 + 2.5 * (60.0 - gw.value)
        if uncertain:
            flagged = Reading(math.nan, "UncertainEngineeringUnitsExceeded", False, None, pv)
            return dict.fromkeys(tags, flagged)
        return {t: Reading(pv, "Good", True, None) for t in tags}

    guard = Guard(plan, gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.heartbeat(1)
    for op in (45.0, 50.0, 55.0, 60.0):
        await guard.write("TIC-101.OP", op)
    watch = CvWatch(plan, read)
    await watch.start()  # where the return begins (failing, when asked)
    report = await return_and_release(guard, FakeClock(), watch=watch)
    return gw, report


async def test_a_cv_crossing_its_limit_on_the_way_back_stops_the_walk(tmp_path: Path) -> None:
    """Inside 320 .. 360 when the return begins (330 °C), the CV reaches 367.5 at 45 %:
    the walk stops there, the MV is 'stopped', the run retryable, the watchdog armed."""
    gw, report = await walk_back(tmp_path, high=360.0)
    (out,) = report.outcomes
    assert out.status is ReturnStatus.STOPPED
    assert "TIC-101.PV went to 367.5" in out.message
    assert gw.value == 45.0
    assert report.retryable
    assert report.watchdog is WatchdogFate.LEFT_ARMED


async def test_a_cv_read_uncertain_crossing_its_limit_stops_the_walk_too(
    tmp_path: Path,
) -> None:
    """The same CV read Uncertain all the way (its value sent, the status flagged): it
    still stops the walk at 45 %. Before, an Uncertain CV was no reading at all and the
    walk pushed it past 360 °C to the end."""
    gw, report = await walk_back(tmp_path, high=360.0, uncertain=True)
    (out,) = report.outcomes
    assert out.status is ReturnStatus.STOPPED, out.message
    assert "TIC-101.PV went to 367.5" in out.message
    assert gw.value == 45.0


async def test_a_cv_staying_inside_lets_the_walk_end_and_the_watchdog_go(
    tmp_path: Path,
) -> None:
    """With room to 400 °C the walk ends at 40 % and the watchdog is disarmed."""
    gw, report = await walk_back(tmp_path, high=400.0)
    assert [o.status for o in report.outcomes] == [ReturnStatus.RETURNED]
    assert gw.value == 40.0
    assert report.watchdog is WatchdogFate.DISARMED
    assert math.isclose(gw.writes[-1][1], 40.0)


async def test_a_cv_already_outside_when_the_return_began_does_not_stop_it(
    tmp_path: Path,
) -> None:
    """Above a 325 °C limit already (330 °C: the abort's own cause), the CV is what the
    return cures: the walk goes on to 40 %."""
    gw, report = await walk_back(tmp_path, high=325.0)
    assert [o.status for o in report.outcomes] == [ReturnStatus.RETURNED]
    assert gw.value == 40.0


async def test_the_cv_watch_starts_once_a_read_succeeds(tmp_path: Path) -> None:
    """The return begins with the connection lost: the CV watch's first read fails, so it
    takes its reference at the next good read — and still stops the walk at 45 % when
    the PV crosses 360 °C on the way back."""
    gw, report = await walk_back(tmp_path, high=360.0, first_read_fails=True)
    assert [o.status for o in report.outcomes] == [ReturnStatus.STOPPED]
    assert gw.value == 45.0
