"""An MV on an integer node: the guard checks, journals and sends the value the node will
hold (the value asked, rounded), and the way back reaches the initial value in whole
steps within the maximum move."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.errors import GuardRefusedError
from agent.run import Guard, Journal, ReturnStatus
from agent.run.kernel.returning import return_mvs
from agent.run.record.events import IntentEvent

from .fakes import FakeClock, FakeGateway, one_mv_plan

pytestmark = pytest.mark.asyncio


class IntegerGateway(FakeGateway):
    """TIC-101.OP an integer node: it holds whole numbers, as the write gateway sends them."""

    async def held(self, node: str, value: float) -> float:
        return float(round(value))

    async def write(self, node: str, value: float) -> float:
        return await super().write(node, float(round(value)))

    async def precision(self, node: str, value: float) -> float:
        return 0.5  # the write gateway's precision of an integer node


async def test_a_move_is_checked_journalled_and_sent_as_the_node_holds_it(
    tmp_path: Path,
) -> None:
    """54.4 asked of an integer node at 50: 54 is what the guard journals, sends and
    keeps as its last value."""
    path = tmp_path / "j.jsonl"
    gw = IntegerGateway(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 5.0), gw, Journal(path))
    await guard.start()
    record = await guard.write("TIC-101.OP", 54.4)
    assert (record.value, record.read_back) == (54.0, 54.0)
    assert [after for _, after, _ in gw.writes] == [54.0]
    assert [e.value for e in Journal.read(path) if isinstance(e, IntentEvent)] == [54.0]
    assert guard.last["TIC-101.OP"] == 54.0


@pytest.mark.parametrize(
    ("high", "max_move", "asked", "match"),
    [
        (58.6, 7.2, 58.6, "58.6, sent as 59 .* outside the approved 40 .. 58.6"),
        (60.0, 4.6, 54.6, "a move of \\+5 to 54.6, sent as 55 .* exceeds .* 4.6"),
    ],
)
async def test_a_value_the_rounding_takes_out_of_the_envelope_is_refused(
    tmp_path: Path, high: float, max_move: float, asked: float, match: str
) -> None:
    """Inside the limits and the maximum move as asked, outside them as rounded (the
    value the node would hold): refused, naming both, and nothing sent."""
    gw = IntegerGateway(50.0)
    guard = Guard(one_mv_plan(40.0, high, max_move), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    with pytest.raises(GuardRefusedError, match=match):
        await guard.write("TIC-101.OP", asked)
    assert gw.writes == []


async def test_the_way_back_takes_whole_steps_within_the_maximum_move(tmp_path: Path) -> None:
    """From 58 to 50 with a maximum move of 4.6: a full step (to 53.4) would be sent as
    53, a move of 5; the walk steps to 54 and then 50 instead, and is returned."""
    gw = IntegerGateway(50.0)
    guard = Guard(one_mv_plan(40.0, 60.0, 4.6), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.write("TIC-101.OP", 54.0)
    await guard.write("TIC-101.OP", 58.0)
    (out,) = await return_mvs(guard, FakeClock(), deadline_s=5.0)
    assert out.status is ReturnStatus.RETURNED, out.message
    assert [after for _, after, _ in gw.writes] == [54.0, 58.0, 54.0, 50.0]
