"""The fit's input where a write landed inside a scan interval: the mean in force over it.

``data.csv`` holds each written MV as the value in force at the row's time
(:mod:`agent.run.record.inforce`): a write sent inside the interval ``[t_k, t_k+1)`` —
off the scan grid, as the way back can be after a refused step — shows from row ``k+1``
on. A zero-order-hold model reads row ``k``'s value as the input over the whole
interval, so taken as it is such a write reaches the fit up to a scan late (a quiet
record's gain 0.7937 against the plant's 0.8, the write 1 s into a 3 s scan). The fit
takes instead, for that row only, the mean of the values in force over its interval —
from the journal's writes, each in force from the instant it was sent at the value the
DCS read back — which is the held input of equal area (0.80005 on the same record). The
data file is not changed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from agent.run.record.events import IntentEvent, WrittenEvent

__all__ = ["held_over"]


def _landings(events: Sequence[object]) -> dict[str, list[tuple[float, float, float]]]:
    """Each MV's confirmed writes: the instant each was sent (POSIX s), the value it
    replaced and the value read back."""
    sent: dict[str, IntentEvent] = {}
    out: dict[str, list[tuple[float, float, float]]] = {}
    for e in events:
        if isinstance(e, IntentEvent):
            sent[e.node] = e
        elif isinstance(e, WrittenEvent) and e.node in sent:
            intent = sent.pop(e.node)
            landed = (intent.t.timestamp(), intent.replaces, e.read_back)
            out.setdefault(e.node, []).append(landed)
    return out


def held_over(
    df: pd.DataFrame, events: Sequence[object], mvs: Sequence[str], scan_s: float
) -> pd.DataFrame:
    """``df`` with each written MV, in the rows whose interval a write was sent inside
    (after the row's time), as the mean of the values in force over that interval.

    Parameters
    ----------
    df
        ``data.csv`` as :meth:`~agent.run.record.recorder.Recorder.read` gives it.
    events
        The run's journal.
    mvs
        The written MVs' tags (their columns in ``df``).
    scan_s
        The scan interval, s: a row's interval ends a scan after its time.

    Returns
    -------
    pandas.DataFrame
        A copy where anything changed; ``df`` itself otherwise.
    """
    landings = _landings(events)
    times = np.array([t.timestamp() for t in df["time"]], dtype=float)  # POSIX s
    out = df
    for tag in mvs:
        if tag not in df.columns:
            continue
        inside: dict[int, list[tuple[float, float, float]]] = {}
        for when, before, value in landings.get(tag, []):
            # The row whose interval holds the write; one sent at the scan instant (the
            # writer's moves in lockstep) holds from the row's start and changes nothing.
            rows = np.flatnonzero((times < when) & (when < times + scan_s))
            if rows.size == 1:
                k = int(rows[0])
                head = (when - times[k]) / scan_s  # the interval's share before it
                inside.setdefault(k, []).append((head, before, value))
        for k, writes in inside.items():
            mean, at, last = 0.0, 0.0, math.nan
            for head, before, value in sorted(writes):
                mean += before * (head - at)  # in force until this write
                at, last = head, value
            mean += last * (1.0 - at)
            if math.isfinite(mean):
                if out is df:
                    out = df.copy()
                out.loc[out.index[k], tag] = mean
    return out
