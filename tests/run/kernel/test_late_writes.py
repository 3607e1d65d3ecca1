"""The guard's account of writes that may still land: a write given up at a reconnect,
a watchdog refresh given up likewise, and an MV the DCS watchdog put back meanwhile."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from agent.errors import (
    OperatorTookOverError,
    RestoredError,
    WriteDeferredError,
    WriteUnconfirmedError,
)
from agent.run import Guard, Journal
from agent.run.kernel.returning import WatchdogFate, return_and_release

from ..fakes import FakeClock, FakeGateway, one_mv_plan

pytestmark = pytest.mark.asyncio


class Network(FakeGateway):
    """A DCS whose next write of the OP (or the watchdog) is held in the network: not
    applied now, its reply lost; :meth:`deliver` lands it later."""

    def __init__(self, value: float) -> None:
        super().__init__(value)
        self.hold = False
        self.in_network: list[tuple[str, float]] = []

    async def write(self, node: str, value: float) -> float:
        if self.hold:
            self.in_network.append((node, value))
            raise WriteUnconfirmedError(node, value, math.nan, "sent, no reply: timed out")
        return await super().write(node, value)

    def reconnect(self) -> None:
        self.hold = False
        self.epoch += 1

    def deliver(self) -> None:
        for node, value in self.in_network:
            if node == "WATCHDOG.COUNT":
                self.heartbeats.append(value)
            else:
                self.value = value


class Wall:
    """Monotonic time the test moves."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _guard(tmp_path: Path, gw: Network, wall: Wall, **plan: Any) -> Guard:
    return Guard(one_mv_plan(40, 60, 10, **plan), gw, Journal(tmp_path / "j"), monotonic=wall)


async def _given_up(tmp_path: Path, wall: Wall) -> tuple[Guard, Network]:
    """54 sent and held; the agent reconnects and reads the OP still at 50."""
    gw = Network(50.0)
    guard = _guard(tmp_path, gw, wall)
    await guard.start()
    gw.hold = True
    with pytest.raises(WriteUnconfirmedError):
        await guard.write("TIC-101.OP", 54.0)
    gw.reconnect()
    assert await guard.settle("TIC-101.OP") == 50.0
    return guard, gw


async def test_a_write_given_up_at_a_reconnect_may_still_land_and_defers_the_next_move(
    tmp_path: Path,
) -> None:
    """Read back at the old value on a new session, the write is kept as one that may
    land: its value is the agent's, no other move is sent, and its landing is the agent's
    own move (never a takeover)."""
    wall = Wall()
    guard, gw = await _given_up(tmp_path, wall)
    assert [w.value for w in guard.late_writes("TIC-101.OP")] == [54.0]
    assert guard.owns("TIC-101.OP", 54.0)
    with pytest.raises(WriteDeferredError, match="may still land"):
        await guard.write("TIC-101.OP", 46.0)
    gw.deliver()
    assert guard.observe("TIC-101.OP", 54.0, FakeClock().now())
    assert guard.last["TIC-101.OP"] == 54.0
    assert guard.late_writes() == []
    await guard.write("TIC-101.OP", 46.0)  # from the value it landed at, within the move
    assert gw.value == 46.0


async def test_a_write_given_up_cannot_land_once_its_session_timed_out(tmp_path: Path) -> None:
    """1.5 session timeouts (60 s here) and 2 s after it was sent, its session is gone:
    the next move goes."""
    wall = Wall()
    guard, gw = await _given_up(tmp_path, wall)
    wall.t += 1.5 * 60.0 + 1.0
    assert guard.late_writes() != []
    wall.t += 1.5
    assert guard.late_writes() == []
    await guard.write("TIC-101.OP", 46.0)
    assert gw.value == 46.0


async def test_a_write_read_back_on_its_own_session_is_settled_by_that_read(
    tmp_path: Path,
) -> None:
    """No reconnect between: the server took the write before the read, in order, so the
    old value read is the outcome."""
    wall = Wall()
    gw = Network(50.0)
    guard = _guard(tmp_path, gw, wall)
    await guard.start()
    gw.hold = True
    with pytest.raises(WriteUnconfirmedError):
        await guard.write("TIC-101.OP", 54.0)
    gw.hold = False
    assert await guard.settle("TIC-101.OP") == 50.0
    assert guard.late_writes() == []


async def test_an_mv_put_back_to_its_initial_value_across_a_reconnect_is_restored(
    tmp_path: Path,
) -> None:
    """Moved to 54, then found at its initial 50 on a new session: the DCS watchdog put
    it back during the outage (RestoredError), not the operator; on the same session the
    same value is the operator's."""
    wall = Wall()
    gw = Network(50.0)
    guard = _guard(tmp_path, gw, wall)
    await guard.start()
    await guard.write("TIC-101.OP", 54.0)
    gw.value = 50.0  # the operator, on the session the agent last saw 54 on
    assert not guard.restored("TIC-101.OP", 50.0)
    with pytest.raises(OperatorTookOverError):
        await guard.write("TIC-101.OP", 46.0)
    guard = _guard(tmp_path, gw, wall)
    gw.value = 50.0
    await guard.start()
    await guard.write("TIC-101.OP", 54.0)
    gw.value = 50.0
    gw.reconnect()  # the DCS watchdog, while the connection was lost
    assert guard.restored("TIC-101.OP", 50.0)
    with pytest.raises(RestoredError, match="DCS watchdog"):
        await guard.write("TIC-101.OP", 46.0)


async def test_a_watchdog_refresh_given_up_holds_the_disarm_until_its_session_is_gone(
    tmp_path: Path,
) -> None:
    """A refresh given up at a reconnect would re-arm the watchdog if it landed after the
    disarm: the disarm waits until its session is gone (the walk's own wall clock)."""
    wall = Wall()
    gw = Network(50.0)
    heartbeat = {"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}}
    guard = _guard(tmp_path, gw, wall, run=heartbeat)
    await guard.start()
    await guard.heartbeat(1)
    gw.hold = True
    with pytest.raises(WriteUnconfirmedError):
        await guard.heartbeat(2)
    gw.reconnect()
    await guard.heartbeat(3)
    assert guard.late_refresh_until() == pytest.approx(1000.0 + 1.5 * 60.0 + 2.0)

    ticks = iter(range(10_000))

    def moving() -> float:
        wall.t = 1000.0 + next(ticks)  # a second each look
        return wall.t

    guard.monotonic = moving
    report = await return_and_release(guard, FakeClock())
    assert report.watchdog is WatchdogFate.DISARMED
    assert wall.t >= 1000.0 + 1.5 * 60.0 + 2.0  # not before the refresh's session was gone
    assert gw.heartbeats[-1] == 0.0
