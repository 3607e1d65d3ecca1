"""Each MV's value in force, as a step function of plant time, from the guard's writes.

The recorder reads every tag at the scan; a move written at that scan may land just
before or just after the read (in lockstep the two happen at one plant instant, on a
plant a few milliseconds apart). What the data must hold for an MV is the value *in
force over* each scan interval — the input a zero-order-hold model assumes — and that
is known from the writes themselves: the instant each was sent and the value the DCS
read back.

**A change is in the row whose interval holds it, from the row's time on**: row ``k``
holds the value in force at ``t_k`` — the last change sent before ``t_k`` plus
:data:`ON_THE_SCAN` of a scan (a move the writer woke to send at the scan instant, sent a
moment later after the guard's read before it). A change sent later inside the interval
``[t_k, t_k+1)`` (the way back after a refused step, a stop on a plant's own clock) is
not row ``k``'s: the value at ``t_k`` was still the old one, and the new one is in force
from row ``k+1`` on. Before, a change went to the scan *nearest* it, so a write 1 s into
a 3 s interval showed in a row stamped before it was sent.
"""

from __future__ import annotations

import bisect
import math
from datetime import datetime, timedelta

__all__ = ["ON_THE_SCAN", "MvTrace"]

#: How long after a scan's instant a change may be sent and still be that scan's, as a
#: fraction of the scan interval: the writer wakes on the scan and sends after the
#: guard's checks (a read of the MV) — none in lockstep, a link's round trip on a plant.
ON_THE_SCAN = 0.25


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
        """The value in force at the time ``start`` of a scan row (a change sent within
        :data:`ON_THE_SCAN` of a scan after it counted as at it).

        Parameters
        ----------
        node
            The MV's node.
        start
            The scan's time, UTC.
        scan_s
            The scan interval, s.
        """
        return self.at(node, start + timedelta(seconds=scan_s * ON_THE_SCAN))
