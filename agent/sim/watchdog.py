"""The simulated DCS's watchdog for an advanced-control application (the agent).

APC installations keep a watchdog in the DCS: the application refreshes a counter, and
when it stops for longer than a timeout the DCS sheds it — here, puts the listed loops
back to the mode, OP and SP they had when the watchdog was armed, so the plant is safe
even if the agent's host dies.

Tags (served as ``WATCHDOG.COUNT``, Int32, written by the agent; ``WATCHDOG.STATE``,
Int32 read-only: 0 idle, 1 armed, 2 tripped; ``WATCHDOG.TIMEOUT``, Double, s):
writing a new non-zero count arms it (the first time, taking the snapshot) or refreshes
it; writing 0 disarms it (the agent finished and returned the loops itself).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from agent.sim.pid import Mode, PidController

__all__ = ["Watchdog", "WatchdogState"]


class WatchdogState(enum.IntEnum):
    """As served in ``WATCHDOG.STATE``."""

    IDLE = 0
    ARMED = 1
    TRIPPED = 2


@dataclass(frozen=True)
class _Held:
    mode: Mode
    op: float
    sp: float


class Watchdog:
    """Watchdog over some loops' controllers.

    Parameters
    ----------
    timeout_s
        Longest time without a refresh, s of plant time.
    loops
        ``{tag: controller}`` of the loops it returns.
    """

    def __init__(self, timeout_s: float, loops: dict[str, PidController]) -> None:
        self.timeout_s = timeout_s
        self._loops = loops
        self.state = WatchdogState.IDLE
        self.count = 0
        self._last = 0.0
        self._held: dict[str, _Held] = {}

    def write(self, count: int, t_s: float) -> None:
        """The agent writes the counter at plant time ``t_s``."""
        if count == 0:
            self.state, self._held = WatchdogState.IDLE, {}
        elif count != self.count:
            if self.state is not WatchdogState.ARMED:
                self._held = {
                    tag: _Held(pid.mode, pid.op, pid.sp) for tag, pid in self._loops.items()
                }
                self.state = WatchdogState.ARMED
            self._last = t_s
        self.count = count

    def check(self, t_s: float) -> bool:
        """Trip when the refresh is overdue; True when it tripped now."""
        if self.state is not WatchdogState.ARMED or t_s - self._last <= self.timeout_s:
            return False
        for tag, held in self._held.items():
            pid = self._loops[tag]
            pid.mode = held.mode
            pid.op = held.op
            if held.mode is Mode.AUTO:
                pid.sp = held.sp
        self.state = WatchdogState.TRIPPED
        return True
