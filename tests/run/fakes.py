"""Fakes for the run's pure tests: a one-loop DCS, a clock that never waits, a plan."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from agent.dcs.client import Reading, SessionInfo
from agent.dcs.loops import LoopMap, ModeCheck
from agent.plan import Plan, parse_plan

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def mode_check(loop: str, want: str, number: float | None) -> ModeCheck:
    """The loop map's verdict on a one-node mode showing ``number`` (``None``: read bad)."""
    reading = None if number is None else Reading(float(number), "Good", True, None)
    return LoopMap().judge_values(loop, want, reading)


class FakeGateway:
    """A DCS with one loop: the operator may move the MV or the mode at any time."""

    def __init__(self, value: float, mode: int = 0) -> None:
        self.value, self.mode_number = value, mode
        self.writes: list[tuple[float, float, int]] = []  # (before, after, mode at write)
        self.heartbeats: list[float] = []  # counts written to the watchdog
        self.epoch = 1  # the session: a test's reconnect makes a new one

    def session(self) -> SessionInfo:
        return SessionInfo(self.epoch, 60.0)

    async def current(self, node: str) -> float:
        if node == "WATCHDOG.COUNT":
            return self.heartbeats[-1] if self.heartbeats else 0.0
        return self.value

    async def mode(self, loop: str, want: str) -> ModeCheck:
        return mode_check(loop, want, self.mode_number)

    async def write(self, node: str, value: float) -> float:
        if node == "WATCHDOG.COUNT":
            self.heartbeats.append(value)
            return value
        self.writes.append((self.value, value, self.mode_number))
        self.value = value
        return value

    async def precision(self, node: str, value: float) -> float:
        return 1e-9 * max(abs(value), 1.0)

    async def held(self, node: str, value: float) -> float:
        return value  # a floating-point node: holds the value asked


class FakeClock:
    """Time that jumps to whatever is asked for (no waiting, no other participants)."""

    def __init__(self) -> None:
        self.t = T0

    def now(self) -> datetime:
        return self.t

    async def sleep_until(self, when: datetime) -> None:
        self.t = max(self.t, when)

    def join(self) -> None:
        return None

    async def leave(self) -> None:
        return None


def one_mv_plan(
    low: float,
    high: float,
    max_move: float,
    *,
    signal: dict[str, Any] | None = None,
    min_hold_s: float = 6.0,
    **top: Any,
) -> Plan:
    """A plan moving TIC-101.OP (MAN) within ``low .. high``; ``top`` adds plan fields."""
    mv: dict[str, Any] = {
        "tag": "TIC-101",
        "write": "OP",
        "mode": "MAN",
        "low": low,
        "high": high,
        "max_move": max_move,
        "min_hold_s": min_hold_s,
        "signal": signal or {"kind": "steps", "amplitude": (high - low) / 4},
    }
    if "prior" in top:
        mv["prior"] = top.pop("prior")
    data = {"name": "p", "mvs": [mv], "scan_s": 6.0, "max_duration_s": 3600.0, **top}
    return parse_plan(data, "p")


def steps_plan(**top: Any) -> Plan:
    """TIC-101.OP stepped by 4 within 40 .. 60, held a minute, TIC-101.PV watched in
    320 .. 380, FIC-101 in CAS; ``top`` adds plan fields."""
    return one_mv_plan(
        40.0,
        60.0,
        4.0,
        signal={"kind": "steps", "amplitude": 4.0},
        min_hold_s=60.0,
        cvs=[{"tag": "TIC-101.PV", "low": 320.0, "high": 380.0}],
        required_modes={"FIC-101": "CAS"},
        **top,
    )
