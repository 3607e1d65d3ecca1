"""The lockstep clock: tasks wait, the last one advances the plant, in a fixed order."""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime, timedelta

import pytest

from agent.run.record.clock import LockstepClock, WallClock

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


class FakePlant:
    def __init__(self) -> None:
        self.t = T0
        self.advances: list[float] = []

    async def advance(self, seconds: float) -> datetime:
        self.advances.append(seconds)
        self.t += timedelta(seconds=seconds)
        return self.t


def test_three_tasks_on_their_own_intervals_share_one_plant_time() -> None:
    """Scans of 6, 10 and 15 s: the plant advances to each next wanted time, in order."""
    plant = FakePlant()
    clock = LockstepClock(T0, plant.advance)
    seen: list[tuple[str, float]] = []

    async def task(name: str, every: float, until: float) -> None:
        try:
            t = every
            while t <= until:
                await clock.sleep_until(T0 + timedelta(seconds=t))
                seen.append((name, (clock.now() - T0).total_seconds()))
                t += every
        finally:
            await clock.leave()

    async def main() -> None:
        for _ in range(3):
            clock.join()  # every participant joins before any of them waits
        async with asyncio.timeout(5), asyncio.TaskGroup() as tg:
            tg.create_task(task("a", 6.0, 30.0))
            tg.create_task(task("b", 10.0, 30.0))
            tg.create_task(task("c", 15.0, 60.0))

    asyncio.run(main())
    assert sum(plant.advances) == pytest.approx(60.0)
    assert list(plant.advances) == [6.0, 4.0, 2.0, 3.0, 3.0, 2.0, 4.0, 6.0, 15.0, 15.0]
    assert ("c", 60.0) in seen
    assert all(t % {"a": 6, "b": 10, "c": 15}[n] == 0 for n, t in seen)


def test_a_failed_advance_raises_in_the_waiting_task() -> None:
    """When the plant cannot be advanced the error reaches the run's task group."""

    async def broken(seconds: float) -> datetime:
        raise ConnectionError("server gone")

    clock = LockstepClock(T0, broken)

    async def main() -> None:
        clock.join()
        async with asyncio.timeout(5):
            await clock.sleep_until(T0 + timedelta(seconds=1))

    with pytest.raises(ConnectionError):
        asyncio.run(main())


def test_wall_clock_does_not_wait_for_the_past() -> None:
    """sleep_until a past time returns at once."""
    clock = WallClock()

    async def main() -> None:
        async with asyncio.timeout(1):
            await clock.sleep_until(clock.now() - timedelta(seconds=10))

    asyncio.run(main())
