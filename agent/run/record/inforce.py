"""Each MV's value in force, as a step function of plant time, from the guard's writes.

The recorder reads every tag at the scan; a move written at that scan may land just
before or just after the read (in lockstep the two happen at one plant instant, on a
plant a few milliseconds apart). What the data must hold for an MV is the value *in
force over* each scan interval — the input a zero-order-hold model assumes — and that
is known from the writes themselves: the instant each was sent and the value the DCS
read back. A change sent at ``t`` belongs to the scan nearest ``t``: row ``k`` of the
data holds the last change sent before ``t_k + scan/2``.
"""

from __future__ import annotations

import bisect
import math
from datetime import datetime, timedelta

__all__ = ["MvTrace"]


class MvTrace:
    """The values each MV was set to, and when.

    A value of NaN means unknown from that instant (a write whose outcome is not known
    yet); the next change makes it known again.
    """

    def __init__(self) -> None:
        self._times: dict[str, list[datetime]] = {}
        self._values: dict[str, list[float]] = {}

    def set(self, node: str, when: datetime, value: float) -> None:
        """``node`` holds ``value`` from ``when`` (UTC) on."""
        times = self._times.setdefault(node, [])
        values = self._values.setdefault(node, [])
        i = bisect.bisect_right(times, when)
        times.insert(i, when)
        values.insert(i, value)

    def at(self, node: str, when: datetime) -> float:
        """The value set last before ``when`` (NaN before the first, or for a node never set)."""
        times = self._times.get(node, [])
        i = bisect.bisect_left(times, when)
        return self._values[node][i - 1] if i > 0 else math.nan

    def over(self, node: str, start: datetime, scan_s: float) -> float:
        """The value in force over the scan interval that starts at ``start``, s.

        Parameters
        ----------
        node
            The MV's node.
        start
            The scan's time, UTC.
        scan_s
            The scan interval, s.
        """
        return self.at(node, start + timedelta(seconds=scan_s / 2.0))
