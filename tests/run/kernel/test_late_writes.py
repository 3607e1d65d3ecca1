"""The guard's account of writes that may still land: a write given up at a reconnect,
a watchdog refresh given up likewise, and an MV the DCS watchdog put back meanwhile."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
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
from agent.run.kernel import returning
from agent.run.kernel.returning import WatchdogFate, return_and_release
from agent.run.record.events import LateEvent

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


async def _refreshed(tmp_path: Path) -> tuple[Guard, Network, Wall]:
    """A guard of a plan with a heartbeat, started, its watchdog refreshed once (count 1);
    the network and the wall it runs on."""
    wall = Wall()
    gw = Network(50.0)
    heartbeat = {"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}}
    guard = _guard(tmp_path, gw, wall, run=heartbeat)
    await guard.start()
    await guard.heartbeat(1)
    return guard, gw, wall


async def _disarmed_once_it_cannot_land(
    guard: Guard, gw: Network, wall: Wall, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The return and the release, the wall moving a second a look: the watchdog is
    disarmed, and not before the refresh given up could land (1.5 session timeouts of
    60 s and 2 s after it was sent at 1,000 s)."""
    ticks = iter(range(10_000))

    def moving() -> float:
        wall.t = 1000.0 + next(ticks)  # a second each look
        return wall.t

    guard.monotonic = moving
    monkeypatch.setattr(returning, "LATE_POLL_S", 0.0)  # the wall moves a second a look
    report = await return_and_release(guard, FakeClock())
    assert report.watchdog is WatchdogFate.DISARMED
    assert wall.t >= 1000.0 + 1.5 * 60.0 + 2.0  # not before the refresh could land
    assert gw.heartbeats[-1] == 0.0


async def test_a_watchdog_refresh_given_up_holds_the_disarm_until_its_session_is_gone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A refresh given up at a reconnect would re-arm the watchdog if it landed after the
    disarm: the disarm waits until its session is gone (the walk's own wall clock)."""
    guard, gw, wall = await _refreshed(tmp_path)
    gw.hold = True
    with pytest.raises(WriteUnconfirmedError):
        await guard.heartbeat(2)
    gw.reconnect()
    await guard.heartbeat(3)
    assert guard.late_refresh_until() == pytest.approx(1000.0 + 1.5 * 60.0 + 2.0)

    await _disarmed_once_it_cannot_land(guard, gw, wall, monkeypatch)


async def test_a_watchdog_refresh_the_server_timed_out_holds_the_disarm_on_its_own_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A refresh the server answered "timed out" (``BadTimeout``: it stopped waiting for
    the DCS, which may make it later) holds the disarm though no reconnect came: made
    after the disarm, it would re-arm the watchdog on a state nobody watches, to trip a
    timeout later and put the loops back over the operator's changes. Before, only a
    refresh given up on another session held it: disarmed at once."""
    guard, gw, wall = await _refreshed(tmp_path)
    real = gw.write

    async def timed_out(node: str, value: float) -> float:
        raise WriteUnconfirmedError(node, value, math.nan, "answered BadTimeout", timed_out=True)

    gw.write = timed_out  # type: ignore[method-assign]  # the DCS's answer to this refresh
    with pytest.raises(WriteUnconfirmedError):
        await guard.heartbeat(2)
    gw.write = real  # type: ignore[method-assign]
    assert guard.late_refresh_until() == pytest.approx(1000.0 + 1.5 * 60.0 + 2.0)

    await _disarmed_once_it_cannot_land(guard, gw, wall, monkeypatch)


async def test_a_write_that_may_still_land_is_journalled_with_when_its_session_is_gone(
    tmp_path: Path,
) -> None:
    """Kept as late, the write is journalled too (a recovery in another process must
    watch it): its value, the value it would replace, and the wall time by which its
    session is gone — 1.5 session timeouts (60 s) and 2 s after it was sent."""
    wall, noon = Wall(), datetime(2026, 12, 23, 12, tzinfo=UTC)
    gw = Network(50.0)
    journal = tmp_path / "j"
    guard = Guard(one_mv_plan(40, 60, 10), gw, Journal(journal), monotonic=wall, wall=lambda: noon)
    await guard.start()
    gw.hold = True
    with pytest.raises(WriteUnconfirmedError):
        await guard.write("TIC-101.OP", 54.0)
    wall.t += 3.0  # the reconnect took 3 s
    gw.reconnect()
    assert await guard.settle("TIC-101.OP") == 50.0
    (late,) = [e for e in Journal.read(journal) if isinstance(e, LateEvent)]
    assert (late.node, late.value, late.replaced) == ("TIC-101.OP", 54.0, 50.0)
    assert late.gone_by == noon + timedelta(seconds=1.5 * 60.0 + 2.0 - 3.0)


async def test_a_late_landing_met_by_a_return_write_is_the_agents_own(tmp_path: Path) -> None:
    """The write lands between the return's read and its write: the write's own check
    finds the MV at the late write's value — the agent's, not a takeover (it was taken
    as the operator's, and the MV left displaced). Not sent; the next step goes from
    there."""
    wall = Wall()
    guard, gw = await _given_up(tmp_path, wall)
    gw.deliver()  # 54 lands: the guard has not read it yet
    with pytest.raises(WriteDeferredError, match="landed late"):
        await guard.write("TIC-101.OP", 50.0, returning=True)
    assert "TIC-101.OP" not in guard.taken_over
    assert guard.last["TIC-101.OP"] == 54.0
    await guard.write("TIC-101.OP", 50.0, returning=True)
    assert gw.value == 50.0
