"""The way back in the cases a fault hunt found it wrong: a Bad mode read, a Read the DCS
refused while busy, an MV found away from where the agent left it, a read-back that is
somebody else's value, a CV watch whose first read failed — each against the fakes, each
once a displaced MV."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.dcs.loops import ModeCheck
from agent.errors import OperatorTookOverError, PlantRejectedError, WriteUnconfirmedError
from agent.run import Guard, Journal, ReturnStatus, WatchdogFate
from agent.run.kernel.returning import return_and_release, return_mvs

from ..fakes import FakeClock, FakeGateway, mode_check, one_mv_plan

pytestmark = pytest.mark.asyncio
HB = {"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}}


class BadMode(FakeGateway):
    """The loop's MODE read Bad (``None``) for the first ``bad`` reads, though in MAN."""

    def __init__(self, value: float, bad: int) -> None:
        super().__init__(value)
        self.bad = bad

    async def mode(self, loop: str, want: str) -> ModeCheck:
        if self.bad > 0:
            self.bad -= 1
            return mode_check(loop, want, None)
        return mode_check(loop, want, self.mode_number)


async def test_a_bad_mode_read_is_not_a_takeover(tmp_path: Path) -> None:
    """Two Bad reads of TIC-101.MODE during the return: the walk waits them out and
    writes the OP back (returned), and the watchdog is disarmed — not left to the
    operator."""
    gw = BadMode(50.0, bad=0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0, run=HB), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.heartbeat(1)
    await guard.write("TIC-101.OP", 54.0)
    gw.bad = 2
    report = await return_and_release(guard, FakeClock(), deadline_s=5.0)
    assert [o.status for o in report.outcomes] == [ReturnStatus.RETURNED]
    assert gw.value == 50.0
    assert report.watchdog is WatchdogFate.DISARMED


class BusyReads(FakeGateway):
    """The DCS refuses the next ``busy`` Reads of ``what`` (``current`` or ``mode``) with
    a service fault, as a busy server does, then answers again."""

    def __init__(self, value: float, what: str) -> None:
        super().__init__(value)
        self.what, self.busy = what, 0

    def _refuse(self, what: str, node: str) -> None:
        if what == self.what and self.busy > 0:
            self.busy -= 1
            raise PlantRejectedError(node, "BadTooManyOperations", "read")

    async def current(self, node: str) -> float:
        self._refuse("current", node)
        return await super().current(node)

    async def mode(self, loop: str, want: str) -> ModeCheck:
        self._refuse("mode", loop)
        return await super().mode(loop, want)


@pytest.mark.parametrize("what", ["current", "mode"])
async def test_a_read_the_dcs_refuses_on_the_way_back_is_tried_again(
    tmp_path: Path, what: str
) -> None:
    """Three Reads of the OP (or of its mode) refused on the way back: not the plant
    refusing the return write — the walk waits them out and writes the OP back."""
    gw = BusyReads(50.0, what)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.write("TIC-101.OP", 54.0)
    gw.busy = 3
    (out,) = await return_mvs(guard, FakeClock(), deadline_s=5.0)
    assert out.status is ReturnStatus.RETURNED, out.message
    assert gw.busy == 0
    assert gw.value == 50.0


async def test_an_mv_moved_after_the_agent_put_it_back_is_the_operators(tmp_path: Path) -> None:
    """The schedule's last move went back to 50; the MV now shows 54 (the value that move
    replaced): not 'returned at its initial value' — the operator's, reported as 54."""
    gw = FakeGateway(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0, run=HB), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.heartbeat(1)
    await guard.write("TIC-101.OP", 54.0)
    await guard.write("TIC-101.OP", 50.0)
    gw.value = 54.0
    report = await return_and_release(guard, FakeClock())
    (out,) = report.outcomes
    assert out.status is ReturnStatus.OPERATOR
    assert "54" in out.message
    assert gw.value == 54.0  # not written: the operator's word wins


async def test_an_mv_found_back_at_its_initial_value_is_already_back(tmp_path: Path) -> None:
    """Moved to 54, then found at 50 (the DCS watchdog or the operator): 'already_back',
    nothing written, even though 50 is also the value the move replaced."""
    gw = FakeGateway(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.write("TIC-101.OP", 54.0)
    gw.value = 50.0
    (out,) = await return_mvs(guard, FakeClock())
    assert out.status is ReturnStatus.ALREADY_BACK
    assert len(gw.writes) == 1


async def test_a_read_back_that_is_somebody_elses_value_is_a_takeover(tmp_path: Path) -> None:
    """A write of 54 reads back 75 (the operator wrote right after it): not the agent's
    value — the guard calls it a takeover, the monitor does not own 75, and the return
    writes nothing (never 65, outside 40 .. 60)."""

    class OperatorRightAfter(FakeGateway):
        async def write(self, node: str, value: float) -> float:
            if value == 54.0:
                await super().write(node, value)
                self.value = 75.0
                raise WriteUnconfirmedError(node, value, 75.0, "read back 75")
            return await super().write(node, value)

    gw = OperatorRightAfter(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    with pytest.raises(OperatorTookOverError, match="read back 75"):
        await guard.write("TIC-101.OP", 54.0)
    assert not guard.owns("TIC-101.OP", 75.0)
    (out,) = await return_mvs(guard, FakeClock())
    assert out.status is ReturnStatus.OPERATOR
    assert [after for _, after, _ in gw.writes] == [54.0]


@pytest.mark.parametrize(("shown", "ours"), [(52.0, True), (54.01, True), (50.0, True)])
async def test_a_read_back_the_dcs_clamped_or_rounded_is_the_agents(
    tmp_path: Path, shown: float, ours: bool
) -> None:
    """Read back between the value replaced and the one asked (clamped), or a hair from
    the one asked (rounded): the agent's own, in flight, settled as such."""

    class Clamping(FakeGateway):
        async def write(self, node: str, value: float) -> float:
            await super().write(node, value)
            self.value = shown
            raise WriteUnconfirmedError(node, value, shown, f"read back {shown}")

    gw = Clamping(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    with pytest.raises(WriteUnconfirmedError):
        await guard.write("TIC-101.OP", 54.0)
    assert guard.owns("TIC-101.OP", shown) is ours
